"""The correspondence head's dual-softmax matching: the core's statistics against torch's forms.

``register`` matches the 1,024 input surfels of each cloud (the upsampled rounds) and the 512
of the matching level. Everything the head takes from ``P = softmax(S, rows) * softmax(S,
columns)`` follows from the two softmaxes' log normalisers (``surfelcore.nn._matching``); this
script times, on one thread and interleaved in one loop, for score matrices of the head's sizes
(unit descriptors times a scale of 20, as trained):

- ``core``: ``surfelcore._core.dual_softmax_maxima`` (inference since 0.7.11),
- ``logsumexp``: torch's form of the same statistics (training's, autograd),
- ``product``: the two softmaxes, their product and its maxima (0.7.10's inference),

and prints each one's median and its ratio to ``core``. Only speed: the three agree to float
rounding (tests/nn/test_nn_matching.py).

    python benchmarks/bench_matching.py [--sizes 512 1024] [--repeats 30]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch

from check_inference import use  # this script's folder is on sys.path
from surfelcore.nn._matching import dual_softmax_maxima


def scores(n: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(n)
    d1 = torch.nn.functional.normalize(torch.randn(1, n, 64, generator=g), dim=-1)
    d2 = torch.nn.functional.normalize(d1 + 0.3 * torch.randn(1, n, 64, generator=g), dim=-1)
    return 20.0 * d1 @ d2.transpose(1, 2)


def statistics_in(form: str) -> Callable[[torch.Tensor], object]:
    """``dual_softmax_maxima`` in one of ``check_inference.FORMS`` ("core" or "torch")."""

    def run(s: torch.Tensor) -> object:
        use(form)
        return dual_softmax_maxima(s)

    return run


def product(s: torch.Tensor) -> object:
    prob = torch.softmax(s, dim=2) * torch.softmax(s, dim=1)
    return prob.max(dim=2), prob.argmax(dim=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[512, 1024])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(1)  # the network's one thread in register
    forms = {"core": statistics_in("core"), "logsumexp": statistics_in("torch"), "product": product}
    with torch.inference_mode():
        for n in args.sizes:
            s = scores(n)
            times: dict[str, list[float]] = {name: [] for name in forms}
            for r in range(args.repeats + 3):
                for name, form in forms.items():
                    t0 = time.perf_counter()
                    form(s)
                    if r >= 3:  # warm-up
                        times[name].append(time.perf_counter() - t0)
            base = statistics.median(times["core"])
            row = ", ".join(
                f"{name} {1e3 * statistics.median(t):.2f} ms ({statistics.median(t) / base:.1f}x)"
                for name, t in times.items()
            )
            print(f"{n} x {n}: {row}")
    use("core")


if __name__ == "__main__":
    main()
