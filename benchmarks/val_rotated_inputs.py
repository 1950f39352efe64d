"""Simulated val pairs with the source rotated *before* its surfels are made: camera rings.

``eval_network_alone.py`` and ``select_weights.py`` rotate a source's surfels, which keeps the
radii the sensor frame gave them. A caller's scan comes in any frame (a robustness study
rotates the raw points; a map frame tilts a scan), and ``register`` makes its surfels there,
so the radii, hence the network's input weights, see the frame. This script rotates each val
source's raw points by a seeded Haar-uniform rotation (the draws of ``eval_network_alone.py``)
and registers it with ``RegisterConfig(cameras=...)`` for each ring and weights given: the
network alone (``network_transformation`` of a ``refine=False`` call) and ``register`` with its
defaults. Selection split only: the real pairs are not read here.

    python benchmarks/val_rotated_inputs.py --pairs 112 --cameras sensor scan
    python benchmarks/val_rotated_inputs.py --cameras scan --weights v3 --weights NEW.pt
    python benchmarks/val_rotated_inputs.py --cameras scan --set final_surfels=0
    python benchmarks/val_rotated_inputs.py --cameras scan --translation 3

``--translation M`` also moves each source M metres in a seeded random direction, so that its
sensor sits off the frame's origin (Table 3's protocol moves the raw scan so).

``--set NAME=VALUE`` (repeatable) changes a ``RegisterConfig`` field for every arm (the value
read as the field's default type), for setting studies on this protocol.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", type=int, default=112, help="sim-mixed val pairs")
    p.add_argument("--cameras", nargs="+", default=["sensor", "scan"])
    p.add_argument(
        "--weights", action="append", default=None, help="bundled version or file (repeat)"
    )
    p.add_argument(
        "--translation",
        type=float,
        default=0.0,
        help="also move each source this many metres (a seeded random direction) before its "
        "surfels are made: its sensor then sits off the frame's origin, as in Table 3",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", type=Path, default=None, help="write every trial here")
    p.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE", help="a RegisterConfig field"
    )
    args = p.parse_args()
    from val_register_grid import parse_sets  # this script's folder is on sys.path

    changes = parse_sets(args.set)

    from scipy.spatial.transform import Rotation

    import surfelcore
    from select_weights import load_weights
    from surfelcore.config import RegisterConfig
    from surfelcore.data import SimMixedPairs
    from surfelcore.eval import RR_ROTATION_DEG, RR_TRANSLATION_M, registration_errors

    models = {w: load_weights(w) for w in args.weights or ["v3"]}
    arms = [(w, ring) for w in models for ring in args.cameras]
    label = (lambda w, ring: ring) if len(models) == 1 else (lambda w, ring: f"{w} {ring}")
    pairs = SimMixedPairs("val", args.pairs)
    rows = []
    for i in range(args.pairs):
        pair = pairs[i]
        P = np.eye(4)
        rng = np.random.default_rng([args.seed, 0x5E1, i])  # eval_network_alone's draw
        P[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        source = np.array(pair.source, dtype=np.float64)
        if args.translation:  # its own stream: the rotations stay eval_network_alone's draws
            direction = np.random.default_rng([args.seed, 0x7A5, i]).standard_normal(3)
            P[:3, 3] = args.translation * direction / np.linalg.norm(direction)
        source[:, :3] = source[:, :3] @ P[:3, :3].T + P[:3, 3]
        truth = pair.T @ np.linalg.inv(P)
        row: dict = {"pair": i, "sensor": pair.meta.get("sensor"), "scene": pair.meta.get("scene")}
        for w, ring in arms:
            config = RegisterConfig(**{"cameras": ring, **changes})
            for refine in (False, True):
                t0 = time.perf_counter()
                res = surfelcore.register(
                    source, pair.target, model=models[w], refine=refine, config=config,
                    num_threads=args.threads,
                )  # fmt: skip
                seconds = time.perf_counter() - t0
                T = res.transformation if refine else res.network_transformation
                re, te = registration_errors(T, truth)
                what = "register" if refine else "network"
                row[f"{label(w, ring)}/{what}"] = [re, te, seconds]
        rows.append(row)
        print(json.dumps(row), flush=True)
    moved = f", moved {args.translation:g} m" if args.translation else ""
    print(
        f"\nsim val, {args.pairs} pairs, sources rotated{moved} before their surfels "
        f"(seed {args.seed})"
    )
    print("| arm | network alone | register | register median call |")
    print("|---|---:|---:|---:|")
    for w, ring in arms:
        arm = label(w, ring)
        ok = {}
        for what in ("network", "register"):
            trials = [r[f"{arm}/{what}"] for r in rows]
            ok[what] = sum(re < RR_ROTATION_DEG and te < RR_TRANSLATION_M for re, te, _ in trials)
        median = np.median([r[f"{arm}/register"][2] for r in rows]) * 1e3
        n = len(rows)
        print(f"| {arm} | {ok['network']} / {n} | {ok['register']} / {n} | {median:.0f} ms |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
