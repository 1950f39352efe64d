"""Compare sets of weights on the simulated validation split (how the bundled weights are chosen).

Every pair gets a seeded uniformly random rotation and a 2 m translation of the source (the
same for every set of weights). For each set: the network alone (``refine=False``) and the whole
``register`` with its defaults: RR (RE < 5 deg, TE < 60 cm), median RE / TE, median time.

    python benchmarks/select_weights.py --weights v1 --weights PATH [--mixed 32] [--kitti 16]
        [--mixed-extra 64]

``v1``/``v2``/``v3`` name bundled weights; anything else is a checkpoint path. ``--mixed-extra N``
adds N further mixed val pairs (:func:`validation_sets`: the 112 pairs of the other selection
scripts with 64), and each set of weights then also prints how many pairs it registered.
Only simulated *val* pairs are used (``SimMixedPairs("val")``: every sensor, mount and scene
type of the simulator; ``SimKittiPairs("val")``: HDL-64E streets at KITTI's density) - never
../shared/data.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import surfelcore
from surfelcore.data import SimKittiPairs, SimMixedPairs, perturb_pair
from surfelcore.eval import is_success, registration_errors
from surfelcore.geometry import pose_matrix, random_rotation
from surfelcore.nn._checkpoint import BUNDLED_VERSIONS


def load_weights(weights: str):  # noqa: ANN201 (a SurfelRegNet)
    """``v1``/``v2``/``v3`` (bundled weights by name) or a checkpoint path: the ``--weights``
    rule of every val script."""
    if weights in BUNDLED_VERSIONS:
        return surfelcore.load_model(version=weights)
    return surfelcore.load_model(weights)


def perturbed(pairs, seed: int):  # noqa: ANN001, ANN201
    """Each pair with its source rotated uniformly on SO(3) and moved 2 m (seeded)."""
    rng = np.random.default_rng(seed)
    out = []
    for pair in pairs:
        direction = rng.normal(size=3)
        P = pose_matrix(random_rotation(rng, 180.0), 2.0 * direction / np.linalg.norm(direction))
        out.append(perturb_pair(pair, P))
    return out


def selection_pairs(mixed: int, kitti: int, seed: int) -> tuple[list, list]:
    """The weights' selection pairs: the first ``mixed`` mixed-sensor and ``kitti`` KITTI-like
    pairs of the val split, each source perturbed by :func:`perturbed` with ``seed``."""
    kitti_pairs = SimKittiPairs("val", num_scenes=max(1, kitti // 4), pairs_per_scene=4)
    return perturbed(SimMixedPairs("val", mixed), seed), perturbed(list(kitti_pairs)[:kitti], seed)


def validation_sets(mixed: int = 32, kitti: int = 16, mixed_extra: int = 64) -> dict[str, list]:
    """The simulated val pairs every selection script scores (never ../shared/data).

    The :func:`selection_pairs` of seed 0, and ``mixed_extra`` further mixed val pairs (pairs
    ``mixed``, ``mixed + 1``, ... of the split, seed 1).
    """
    mixed_pairs, kitti_pairs = selection_pairs(mixed, kitti, 0)
    end = mixed + mixed_extra
    return {
        f"sim-mixed val (seed 0, {mixed})": mixed_pairs,
        f"sim-kitti val (seed 0, {kitti})": kitti_pairs,
        f"sim-mixed val {mixed}-{end - 1} (seed 1)": perturbed(
            SimMixedPairs("val", end)[mixed:end], 1
        ),
    }


def score(model, pairs, refine: bool, config=None) -> dict[str, float]:  # noqa: ANN001
    ok, re, te, dt = [], [], [], []
    for p in pairs:
        t0 = time.perf_counter()
        r = surfelcore.register(
            p.source, p.target, model=model, refine=refine, config=config, num_threads=2
        )
        dt.append(time.perf_counter() - t0)
        e_r, e_t = registration_errors(r.transformation, p.T)
        ok.append(is_success(e_r, e_t, 5.0, 0.6))
        re.append(e_r)
        te.append(e_t)
    return {
        "registered": int(np.sum(ok)),
        "rr": 100.0 * float(np.mean(ok)),
        "re_med": float(np.median(re)),
        "te_med_cm": 100.0 * float(np.median(te)),
        "ms_med": 1000.0 * float(np.median(dt)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", action="append", required=True)
    parser.add_argument("--mixed", type=int, default=32, help="mixed val pairs")
    parser.add_argument("--kitti", type=int, default=16, help="KITTI-like val pairs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mixed-extra", type=int, default=0, help="further mixed val pairs")
    parser.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE", help="a RegisterConfig field"
    )
    args = parser.parse_args()
    from surfelcore.config import RegisterConfig
    from val_register_grid import parse_sets  # this script's folder is on sys.path

    config = RegisterConfig(**parse_sets(args.set))

    if args.mixed_extra > 0:
        if args.seed != 0:
            parser.error("--mixed-extra uses validation_sets(), whose seeds are fixed")
        sets = validation_sets(args.mixed, args.kitti, args.mixed_extra)
    else:
        mixed_pairs, kitti_pairs = selection_pairs(args.mixed, args.kitti, args.seed)
        sets = {"sim-mixed val": mixed_pairs, "sim-kitti val": kitti_pairs}
    print(
        "| weights | pairs | network alone RR % | RE med ° | TE med cm | register RR % "
        "| RE med ° | TE med cm | ms med |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for w in args.weights:
        model = load_weights(w)
        registered = {False: 0, True: 0}
        for name, pairs in sets.items():
            net = score(model, pairs, refine=False, config=config)
            reg = score(model, pairs, refine=True, config=config)
            registered[False] += net["registered"]
            registered[True] += reg["registered"]
            print(
                f"| {w} | {name} ({len(pairs)}) | {net['rr']:.0f} | {net['re_med']:.2f} | "
                f"{net['te_med_cm']:.1f} | {reg['rr']:.0f} | {reg['re_med']:.2f} | "
                f"{reg['te_med_cm']:.1f} | {reg['ms_med']:.0f} |",
                flush=True,
            )
        if args.mixed_extra > 0:
            total = sum(len(pairs) for pairs in sets.values())
            print(
                f"{w}: network alone {registered[False]} / {total}, register "
                f"{registered[True]} / {total}",
                flush=True,
            )


if __name__ == "__main__":
    main()
