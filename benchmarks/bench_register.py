"""Latency of a whole ``surfelcore.register`` call on the real pairs in ../shared/data.

From raw points to the refined pose: both scans' surfels, the network (bundled weights) and the
refinement, median over ``--runs`` calls after ``--warmup`` calls, pairs interleaved, with the
median of every stage. ``--precision float32 auto`` times the network's two precisions
(``RegisterConfig.network_precision``) in the same loop. Run from the repository root:

    .venv/bin/python benchmarks/bench_register.py --runs 9 [--precision float32 auto]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import surfelcore
from surfelcore.config import NETWORK_PRECISIONS, RegisterConfig
from surfelcore.data import load_shared_pair
from surfelcore.eval import rotation_error_deg
from surfelcore.nn import native_bfloat16


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", nargs="+", default=["kitti", "hdl32"])
    parser.add_argument("--runs", type=int, default=9)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=None, help="default: every core")
    parser.add_argument(
        "--precision",
        nargs="+",
        default=["auto"],
        choices=NETWORK_PRECISIONS,
        help="RegisterConfig.network_precision values, each timed in the same loop",
    )
    args = parser.parse_args()
    model = surfelcore.load_model()
    print(f"surfelcore.nn.native_bfloat16(): {native_bfloat16()}")
    loaded = {name: load_shared_pair(name) for name in args.pairs}
    configs = {p: RegisterConfig(network_precision=p) for p in args.precision}
    # Every (pair, precision) is a row, all interleaved in one loop (this machine is noisy).
    pairs = {
        f"{name} [{p}]" if len(configs) > 1 else name: (pair, configs[p])
        for name, pair in loaded.items()
        for p in configs
    }
    walls: dict[str, list[float]] = {name: [] for name in pairs}
    stages: dict[str, dict[str, list[float]]] = {name: {} for name in pairs}
    errors: dict[str, tuple[float, float]] = {}
    for r in range(args.warmup + args.runs):
        for name, (pair, config) in pairs.items():
            t0 = time.perf_counter()
            src = surfelcore.make_surfels(pair.source, num_threads=args.threads)
            tgt = surfelcore.make_surfels(pair.target, num_threads=args.threads)
            t1 = time.perf_counter()
            result = surfelcore.register(
                src, tgt, model=model, config=config, num_threads=args.threads
            )
            wall = time.perf_counter() - t0
            if r < args.warmup:
                continue
            walls[name].append(wall)
            for key, value in {"make_surfels x2": t1 - t0, **result.timings}.items():
                stages[name].setdefault(key, []).append(value)
            T = result.transformation
            errors[name] = (
                rotation_error_deg(T[:3, :3], pair.T[:3, :3]),
                float(np.linalg.norm(T[:3, 3] - pair.T[:3, 3])),
            )
    for name in pairs:
        med = {k: statistics.median(v) * 1e3 for k, v in stages[name].items()}
        q = np.percentile(np.array(walls[name]) * 1e3, [25, 50, 75])
        print(
            f"{name}: register from raw points {q[1]:.0f} ms (q25-q75 {q[0]:.0f}-{q[2]:.0f}), "
            f"RE {errors[name][0]:.2f} deg, TE {errors[name][1] * 100:.1f} cm"
        )
        print("    " + ", ".join(f"{k} {v:.0f}" for k, v in med.items() if k != "total") + " (ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
