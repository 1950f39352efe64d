"""Choose ``RegisterConfig.visibility_weight`` (and the ``fallback_fitness`` it pairs with) on the
simulated validation split.

``register`` compares refined poses by fitness minus ``visibility_weight`` times their
free-space contradiction (``surfelcore.registration.PoseVerifier``). This scores every
(weight, fallback_fitness) of the grid with the bundled weights on the 112 val pairs every
selection script uses (``select_weights.validation_sets``: mixed sensors, mounts and places,
KITTI-like streets; seeded source perturbations), each pair's surfels made once and every
setting run on them in one loop, and prints the pairs each registers (RE < 5 deg, TE < 60 cm),
the pairs where it and the first row disagree, the searched share and the median time of a call.
The real pairs of ../shared/data are never used.

    python benchmarks/choose_visibility.py [--weights 0 1 2 3 5] [--fallback 0.53 0.65]
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time

import numpy as np

import surfelcore
from select_weights import validation_sets
from surfelcore.config import RegisterConfig
from surfelcore.eval import is_success, registration_errors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", nargs="+", type=float, default=[0.0, 1.0, 2.0, 3.0, 5.0])
    parser.add_argument("--fallback", nargs="+", type=float, default=[0.53, 0.65])
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    model = surfelcore.load_model()
    grid = list(itertools.product(args.weights, args.fallback))
    configs = {
        g: RegisterConfig(
            network_precision="float32", visibility_weight=g[0], fallback_fitness=g[1]
        )
        for g in grid
    }
    ok = {g: [] for g in grid}
    searched = {g: [] for g in grid}
    ms = {g: [] for g in grid}
    pairs = [p for group in validation_sets().values() for p in group]
    for i, pair in enumerate(pairs):
        src = surfelcore.make_surfels(pair.source, num_threads=args.threads)
        tgt = surfelcore.make_surfels(pair.target, num_threads=args.threads)
        for g, config in configs.items():
            t0 = time.perf_counter()
            r = surfelcore.register(src, tgt, model=model, config=config, num_threads=args.threads)
            ms[g].append(1e3 * (time.perf_counter() - t0))
            ok[g].append(is_success(*registration_errors(r.transformation, pair.T), 5.0, 0.6))
            searched[g].append(bool(r.searched))
        print(f"pair {i + 1}/{len(pairs)}", flush=True)
    first = grid[0]
    head = ["visibility_weight", "fallback_fitness", "registered", "gained / lost vs first"]
    print("| " + " | ".join([*head, "searched", "ms med"]) + " |")
    print("|---:|---:|---:|---:|---:|---:|")
    for g in grid:
        a, b = np.array(ok[g]), np.array(ok[first])
        print(
            f"| {g[0]:g} | {g[1]:g} | {a.sum()} / {len(a)} | +{int((a & ~b).sum())} / "
            f"-{int((b & ~a).sum())} | {100 * np.mean(searched[g]):.0f} % | "
            f"{statistics.median(ms[g]):.0f} |"
        )


if __name__ == "__main__":
    main()
