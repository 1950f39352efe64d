"""The network alone and ``register`` on far HDL-64E pairs, per scene type (simulated val only).

The test split's KITTI pair is 16 m apart, and there the network alone's misses are near misses
(right cell, translation 0.6-1.7 m off), a kind the 112 val pairs of the selection scripts do
not show. This script asks which simulated conditions show it: HDL-64E pairs at KITTI's density,
sequential, the two sensors 14-18 m apart, in each scene type asked for (``street``,
``campus``, ``park``, ...). Pair ``k`` of a scene type is scene ``FIRST_SEED + k`` of that type
(val's seed block, a range no other script draws from); each source is rotated uniformly and
moved 2 m as the selection pairs are (``select_weights.perturbed``, seed 11). Never
../shared/data.

Per scene type and ``RegisterConfig`` arm (``--arm``, as in ``val_fresh_pairs.py``; default the
shipped settings) it prints how many pairs the network alone and ``register`` register (RE < 5
deg, TE < 60 cm), the network alone's misses by class (``val_alone_misses.miss_class``: flip,
near, wrong), its median TE over the pairs whose rotation it has (RE < 5 deg), ``register``'s
median call (ms, from raw points), and the median spacing of the matching level's 512 surfels
(the real KITTI scans': 4.4-4.6 m).
``--anchor`` adds KISS-Matcher + GICP (``surfelcore eval``'s ``kiss_matcher_gicp``) on the same
pairs.

    python benchmarks/val_far_scenes.py --scenes street campus park --pairs 24
    python benchmarks/val_far_scenes.py --scenes park --first 96 --arm search_prefilter=48 --anchor
    python benchmarks/val_far_scenes.py --scenes park --first 96 --weights v3 --weights PATH

``--weights`` (repeatable; ``v1``/``v2``/``v3`` name bundled weights, anything else is a
checkpoint path, as in ``select_weights.py``; default the bundled default) runs every arm under
every set of weights, on the same pairs (``val_register_grid.weighted_arms``, shared with
``val_fresh_pairs.py``).

Sets 1-4 (``--first 0``, ``24``, ``48``, ``72``) chose and checked ``search_prefilter`` (0.7.10,
docs/results.md); park sets 5-8 (``--first 96`` to ``168``) judged the two far-pair
candidate weights (0.7.12, neither shipped); a next choice takes ``--first 192`` on.
"""

from __future__ import annotations

import argparse
import collections
import time

import numpy as np
from scipy.spatial import cKDTree

import surfelcore
from select_weights import perturbed  # this script's folder is on sys.path
from surfelcore.config import SURFEL_DEFAULTS
from surfelcore.data import Pair
from surfelcore.eval import is_success, make_method, registration_errors
from surfelcore.nn import SurfelBatch
from val_alone_misses import miss_class
from val_register_grid import weighted_arms

FIRST_SEED = 2_500_000
"""In val's block (``SIM_SPLIT_SEEDS["val"]`` = 2,000,000) beyond every pair SimMixedPairs and
SimKittiPairs draw there."""
PERTURBATION_SEED = 11


def far_pairs(scene: str, count: int, first: int = 0) -> list[Pair]:
    """``count`` HDL-64E pairs 14-18 m apart in scenes of type ``scene``, sources perturbed."""
    from surfelcore.sim import simulate_pair

    base = []
    for k in range(first, first + count):
        seed = FIRST_SEED + k
        sim = simulate_pair(seed, "hdl64", scene=scene, min_distance=14.0, max_distance=18.0)
        base.append(Pair(f"far-{scene}-{seed}", sim.source, sim.target, sim.T))
    return perturbed(base, PERTURBATION_SEED)


def matching_spacing(pair: Pair, num_points: int) -> float:
    """Median nearest-neighbour distance among the source's matching-level surfels (the first
    half of the network's farthest-point sample)."""
    # The source is rotated: its virtual cameras come from the scan's own rings (register's).
    surfels = surfelcore.make_surfels(pair.source[:, :3], pair.source[:, 3], cameras="scan")
    batch = SurfelBatch.from_surfels(surfels, num_points=num_points, seed=SURFEL_DEFAULTS.seed)
    level = batch.positions[0, : num_points // 2].numpy()
    return float(np.median(cKDTree(level).query(level, k=2)[0][:, 1]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=["street", "campus", "park"])
    parser.add_argument("--pairs", type=int, default=24, help="pairs per scene type")
    parser.add_argument("--first", type=int, default=0, help="first pair index (a new set)")
    parser.add_argument("--arm", action="append", default=None, metavar="NAME=VALUE[,...]")
    parser.add_argument("--anchor", action="store_true", help="also KISS-Matcher + GICP")
    parser.add_argument("--weights", action="append", default=None, help="default: bundled")
    args = parser.parse_args()
    arms = weighted_arms(args.arm, args.weights)
    num_points = next(iter(arms.values()))[0].config.num_points
    anchor = make_method("kiss_matcher_gicp", num_threads=2) if args.anchor else None
    print("| scene | arm | alone | misses | TE med cm (RE < 5) | register | ms | spacing m |")
    print("|---|---|---:|---|---:|---:|---:|---:|")
    for scene in args.scenes:
        t0 = time.perf_counter()
        pairs = far_pairs(scene, args.pairs, args.first)
        spacing = np.median([matching_spacing(p, num_points) for p in pairs])
        print(f"({len(pairs)} {scene} pairs in {time.perf_counter() - t0:.0f} s)", flush=True)
        for name, (model, config) in arms.items():
            alone, refined, near_te, walls = [], [], [], []
            misses: collections.Counter[str] = collections.Counter()
            for p in pairs:
                # the network alone, then register (timed)
                net = surfelcore.register(
                    p.source, p.target, model=model, refine=False, config=config, num_threads=2
                )
                re_deg, te_m = registration_errors(net.transformation, p.T)
                alone.append(is_success(re_deg, te_m, 5.0, 0.6))
                if re_deg < 5.0:
                    near_te.append(te_m)
                if not alone[-1]:
                    misses[miss_class(re_deg, te_m)] += 1
                started = time.perf_counter()
                result = surfelcore.register(
                    p.source, p.target, model=model, config=config, num_threads=2
                )
                walls.append(time.perf_counter() - started)
                refined.append(
                    is_success(*registration_errors(result.transformation, p.T), 5.0, 0.6)
                )
            shown = ", ".join(f"{k} {v}" for k, v in sorted(misses.items())) or "-"
            te_cm = 100.0 * float(np.median(near_te)) if near_te else float("nan")
            print(
                f"| {scene} | {name} | {sum(alone)} / {len(pairs)} | {shown} | {te_cm:.1f} | "
                f"{sum(refined)} / {len(pairs)} | {1000 * np.median(walls):.0f} | {spacing:.2f} |",
                flush=True,
            )
        if anchor is not None:
            oks = [
                is_success(*registration_errors(anchor(p.source, p.target), p.T), 5.0, 0.6)
                for p in pairs
            ]
            print(
                f"| {scene} | KISS-Matcher + GICP | - | - | - | {sum(oks)} / {len(pairs)} | - | - |"
            )


if __name__ == "__main__":
    main()
