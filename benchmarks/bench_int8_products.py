"""What int8 products could save the encoder: its CPU products timed in float32 and int8.

On the CPU the encoder's anchor convolutions end in ``torch.mm`` of orbit sums by the weight
(``KernelConv.orbit_product``). This script records those products' shapes in one
``surfelcore.register`` call on a real pair (the bundled model), then times each shape, one
thread, as float32 ``torch.mm`` and as PyTorch's dynamically quantised int8 linear (fbgemm:
int8 weights, activations quantised per call), and prints the ratio per shape and for the whole
call's products. Only speed is measured: whether int8 keeps the poses is a further question,
for the simulated val split.

    python benchmarks/bench_int8_products.py [--pair kitti] [--repeats 50]
"""

from __future__ import annotations

import argparse
import collections
import time
import warnings

import numpy as np
import torch

import surfelcore
import surfelcore.nn._layers as layers

PAIRS = {
    "kitti": ("../shared/data/kitti/000000.bin", "../shared/data/kitti/000049.bin"),
    "hdl32": ("../shared/data/hdl32/source.bin", "../shared/data/hdl32/target.bin"),
}


def product_shapes(pair: str) -> collections.Counter:
    """(rows, inner, out) of every torch.mm the encoder's orbit products run in one call."""
    shapes: collections.Counter = collections.Counter()
    mm = torch.mm

    class Recording:  # the module's `torch`, with mm recorded
        def __getattr__(self, name: str) -> object:
            return getattr(torch, name)

        @staticmethod
        def mm(a: torch.Tensor, b: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
            shapes[(a.shape[0], a.shape[1], b.shape[1])] += 1
            return mm(a, b, out=out)

    source, target = (np.fromfile(p, np.float32).reshape(-1, 4) for p in PAIRS[pair])
    layers.torch = Recording()  # type: ignore[assignment]
    try:
        surfelcore.register(source, target)
    finally:
        layers.torch = torch
    return shapes


def seconds(call: object, repeats: int) -> float:
    call()  # type: ignore[operator]
    start = time.perf_counter()
    for _ in range(repeats):
        call()  # type: ignore[operator]
    return (time.perf_counter() - start) / repeats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pair", choices=sorted(PAIRS), default="kitti")
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    shapes = product_shapes(args.pair)
    torch.set_num_threads(1)
    total_f32 = total_int8 = 0.0
    print("rows  inner  out  count  float32 ms  GFLOP/s  int8 ms  float32/int8")
    for (rows, inner, out), count in sorted(shapes.items()):
        a, w = torch.randn(rows, inner), torch.randn(inner, out)
        result = torch.empty(rows, out)
        with warnings.catch_warnings():  # the quantised tensor API is deprecated in 2.13
            warnings.simplefilter("ignore")
            q = torch.ao.nn.quantized.dynamic.Linear(inner, out, bias_=False)
            scale = float(w.abs().max()) / 127
            q.set_weight_bias(
                torch.quantize_per_tensor(w.T.contiguous(), scale, 0, torch.qint8), None
            )
        f32 = seconds(lambda a=a, w=w, result=result: torch.mm(a, w, out=result), args.repeats)
        int8 = seconds(lambda a=a, q=q: q(a), args.repeats)
        total_f32, total_int8 = total_f32 + count * f32, total_int8 + count * int8
        flops = 2 * rows * inner * out / f32 / 1e9
        print(
            f"{rows:4d} {inner:6d} {out:4d} {count:6d} {f32 * 1e3:11.3f} {flops:8.0f} "
            f"{int8 * 1e3:8.3f} {f32 / int8:13.2f}"
        )
    print(
        f"one call's products ({sum(shapes.values())}): float32 {total_f32 * 1e3:.1f} ms, "
        f"int8 {total_int8 * 1e3:.1f} ms ({total_f32 / total_int8:.2f}x)"
    )


if __name__ == "__main__":
    main()
