"""Simulated val pairs with both scans in a map frame: ``register`` with and without
``sensor_origins``.

A scan in a map or odometry frame has its sensor far from the frame's origin, where
``register`` assumes it (the radii's rays and depths, the correlation's box, the free-space
check). Each val pair's target is moved by a seeded "map" pose (a yaw uniform in [-180, 180)
degrees, a horizontal translation of ``--distance`` metres in a uniform direction, up to 2 m
of height), its source to where the map's drift puts it (its true map pose times a drift of a
uniform yaw and up to 5 m), and the pair is registered as given and with the two sensors'
positions (the map poses' translations) as ``sensor_origins``. Errors are those of the pose
between the sensor frames: in a frame 150 m away a 0.2 degree rotation error alone moves the
translation by half a metre (the lever arm), which is no registration error. Selection split
only: the real pairs are not read here.

    python benchmarks/val_map_frame.py --pairs 112 --distance 150 --distance 400000
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def map_pose(rng: np.random.Generator, distance: float) -> np.ndarray:
    """A gravity-aligned map pose: random yaw, ``distance`` m away horizontally, +-2 m high."""
    from surfelcore.geometry import axis_angle_matrix

    M = np.eye(4)
    M[:3, :3] = axis_angle_matrix([0.0, 0.0, 1.0], rng.uniform(-180.0, 180.0))
    phi = rng.uniform(0.0, 2.0 * np.pi)
    M[:3, 3] = (distance * np.cos(phi), distance * np.sin(phi), rng.uniform(-2.0, 2.0))
    return M


def drift(rng: np.random.Generator) -> np.ndarray:
    """A loop closure's map error: any yaw, up to 5 m horizontally."""
    from surfelcore.geometry import axis_angle_matrix

    E = np.eye(4)
    E[:3, :3] = axis_angle_matrix([0.0, 0.0, 1.0], rng.uniform(-180.0, 180.0))
    E[:2, 3] = rng.uniform(-5.0, 5.0, 2)
    return E


def moved(M: np.ndarray, points: np.ndarray) -> np.ndarray:
    out = np.array(points, dtype=np.float64)
    out[:, :3] = out[:, :3] @ M[:3, :3].T + M[:3, 3]
    return out


def shift(origin: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = origin
    return T


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", type=int, default=112, help="sim-mixed val pairs")
    p.add_argument("--distance", type=float, action="append", default=None, help="m (repeat)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None, help="write every trial here")
    args = p.parse_args()

    import surfelcore
    from surfelcore.data import SimMixedPairs
    from surfelcore.eval import RR_ROTATION_DEG, RR_TRANSLATION_M, registration_errors

    distances = args.distance or [150.0]
    arms = [(d, known) for d in distances for known in (False, True)]
    label = {False: "frame origin", True: "sensor_origins"}
    pairs = SimMixedPairs("val", args.pairs)
    rows = []
    for i in range(args.pairs):
        pair = pairs[i]
        row: dict = {"pair": i, "sensor": pair.meta.get("sensor"), "scene": pair.meta.get("scene")}
        for d in distances:
            rng = np.random.default_rng([args.seed, 0x3A9, i])  # the same map poses at every d
            Mt = map_pose(rng, d)
            Ms = Mt @ pair.T @ drift(rng)  # the source's map pose: true, then the drift
            source, target = moved(Ms, pair.source), moved(Mt, pair.target)
            to_sensors = np.linalg.inv(shift(Mt[:3, 3])), shift(Ms[:3, 3])
            truth = to_sensors[0] @ Mt @ pair.T @ np.linalg.inv(Ms) @ to_sensors[1]
            for known in (False, True):
                origins = (Ms[:3, 3], Mt[:3, 3]) if known else None
                t0 = time.perf_counter()
                res = surfelcore.register(
                    source, target, sensor_origins=origins, num_threads=args.threads
                )
                seconds = time.perf_counter() - t0
                for what, T in (
                    ("network", res.network_transformation),
                    ("register", res.transformation),
                ):
                    re, te = registration_errors(to_sensors[0] @ T @ to_sensors[1], truth)
                    row[f"{d:g}/{label[known]}/{what}"] = [re, te, seconds]
        rows.append(row)
        print(json.dumps(row), flush=True)
    n = len(rows)
    print(f"\nsim val, {n} pairs, both scans in a map frame (seed {args.seed})")
    print("| sensors at | arm | network alone | register | register median call |")
    print("|---|---|---:|---:|---:|")
    for d, known in arms:
        arm = f"{d:g}/{label[known]}"
        ok = {}
        for what in ("network", "register"):
            trials = [r[f"{arm}/{what}"] for r in rows]
            ok[what] = sum(re < RR_ROTATION_DEG and te < RR_TRANSLATION_M for re, te, _ in trials)
        median = np.median([r[f"{arm}/register"][2] for r in rows]) * 1e3
        print(
            f"| {d:g} m | {label[known]} | {ok['network']} / {n} | {ok['register']} / {n} | "
            f"{median:.0f} ms |"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
