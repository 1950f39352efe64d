"""Latency of a whole ``surfelcore.register`` call on the real pairs in ../shared/data.

From raw points to the refined pose: both scans' surfels, the network (bundled weights) and the
refinement, median over ``--runs`` calls after ``--warmup`` calls, pairs interleaved, with the
median of every stage. ``--precision float32 auto`` times the network's two precisions
(``RegisterConfig.network_precision``) in the same loop; ``--forms core torch`` the encoder's
float32 inference in the core's kernels (the default since 0.5.1) and in 0.5.0's torch form
(see ``benchmarks/check_inference.py``); ``--anchor`` also times KISS-Matcher + GICP (``surfelcore
eval``'s ``kiss_matcher_gicp``) on the same pairs in the loop and prints its median over every
row's. Run from the repository root:

    .venv/bin/python benchmarks/bench_register.py --runs 9 [--precision float32 auto]
        [--forms core torch] [--anchor]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import surfelcore
from check_inference import FORMS, use
from surfelcore.config import NETWORK_PRECISIONS, RegisterConfig
from surfelcore.data import load_shared_pair
from surfelcore.eval import make_method, rotation_error_deg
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
    parser.add_argument("--forms", nargs="+", default=["core"], choices=list(FORMS))
    parser.add_argument("--anchor", action="store_true", help="also KISS-Matcher + GICP")
    args = parser.parse_args()
    model = surfelcore.load_model()
    print(f"surfelcore.nn.native_bfloat16(): {native_bfloat16()}")
    loaded = {name: load_shared_pair(name) for name in args.pairs}
    configs = {p: RegisterConfig(network_precision=p) for p in args.precision}
    # Every (pair, precision, form) is a row, all interleaved in one loop (this machine is noisy).
    pairs = {}
    for name, pair in loaded.items():
        for p in configs:
            for form in args.forms:
                tags = [t for t, n in ((p, len(configs)), (form, len(args.forms))) if n > 1]
                pairs[f"{name} [{', '.join(tags)}]" if tags else name] = (pair, configs[p], form)
    anchor = make_method("kiss_matcher_gicp", num_threads=args.threads) if args.anchor else None
    anchor_walls: list[float] = []
    walls: dict[str, list[float]] = {name: [] for name in pairs}
    stages: dict[str, dict[str, list[float]]] = {name: {} for name in pairs}
    errors: dict[str, tuple[float, float]] = {}
    for r in range(args.warmup + args.runs):
        if anchor is not None:
            for pair in loaded.values():
                t0 = time.perf_counter()
                anchor(pair.source, pair.target)
                if r >= args.warmup:
                    anchor_walls.append(time.perf_counter() - t0)
        for name, (pair, config, form) in pairs.items():
            use(form)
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
    use("core")
    # Over every call of the pairs: each row kind against the anchor's calls on the same pairs.
    kinds = {}
    for name, (_, config, form) in pairs.items():
        kinds.setdefault((config.network_precision, form), []).extend(walls[name])
    for (precision, form), values in kinds.items():
        line = f"register [{precision}, {form}]: median {statistics.median(values) * 1e3:.0f} ms"
        if anchor_walls:
            ratio = statistics.median(anchor_walls) / statistics.median(values)
            line += (
                f"; KISS-Matcher + GICP {statistics.median(anchor_walls) * 1e3:.0f} ms, "
                f"{ratio:.2f}x the time"
            )
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
