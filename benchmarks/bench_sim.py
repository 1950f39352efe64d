"""Speed of the virtual LiDAR: scene building per type, scans per second per sensor, pairs.

Usage::

    python benchmarks/bench_sim.py [--scans 10] [--scenes 3] [--mixed 6] [--json out/bench_sim.json]

Prints the build time of each scene type, one row per named sensor (every entry of
``surfelcore.sim.SENSORS`` at its default resolution, cast in street scenes), and the time of
a default ``make_pair`` and of mixed pairs (``make_mixed_pair``). Scans are cast with Embree
(``embreex`` through ``trimesh.ray.ray_pyembree``), which uses every core; the rest is NumPy.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=10, help="scans per sensor and scene")
    parser.add_argument("--scenes", type=int, default=3, help="scenes to average over")
    parser.add_argument("--mixed", type=int, default=6, help="mixed pairs to time")
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args()

    import embreex
    import trimesh

    from surfelcore.sim import (
        HDL32E,
        SCENE_TYPES,
        SENSORS,
        make_mixed_pair,
        make_pair,
        make_scene,
        simulate_scan,
    )

    sensors = {f"{name} {s.num_beams}x{s.num_azimuths}": s for name, s in SENSORS.items()}
    build: dict[str, list[float]] = {kind: [] for kind in SCENE_TYPES}
    rows = {name: {"seconds": [], "points": []} for name in sensors}
    for k in range(args.scenes):
        for kind in SCENE_TYPES:
            t0 = time.perf_counter()
            scene = make_scene(500 + k, kind)
            build[kind].append(time.perf_counter() - t0)
        scene = make_scene(500 + k)
        traj = scene.trajectory
        simulate_scan(scene, traj.pose(1.0), HDL32E)  # builds the Embree BVH (first ray query)
        for name, sensor in sensors.items():
            for i, s in enumerate(np.linspace(0, traj.length, args.scans, endpoint=False)):
                t0 = time.perf_counter()
                scan = simulate_scan(
                    scene, traj.pose(float(s), sensor.mount_height), sensor, seed=i
                )
                rows[name]["seconds"].append(time.perf_counter() - t0)
                rows[name]["points"].append(len(scan))
    t0 = time.perf_counter()
    n_pairs = 3
    for seed in range(900, 900 + n_pairs):
        make_pair(seed=seed)  # includes building a new scene per pair
    pair_s = (time.perf_counter() - t0) / n_pairs
    mixed = []
    for seed in range(700, 700 + args.mixed):
        t0 = time.perf_counter()
        p = make_mixed_pair(seed)  # new scene, two scans, the overlap (and any redraws)
        o = p.meta["options"]
        mixed.append((time.perf_counter() - t0, o, p.overlap, len(p.source)))

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"trimesh {trimesh.__version__}, embreex {getattr(embreex, '__version__', '?')}"
    )
    print(
        "scene build (mesh only; the Embree BVH is built on the first scan, ~0.1-0.2 s), "
        f"mean over {args.scenes} scene(s): "
        + ", ".join(f"{kind} {np.mean(v) * 1e3:.0f} ms" for kind, v in build.items())
    )
    print(f"{'sensor (beams x columns)':<30}{'rays':>9}{'points':>10}{'ms/scan':>10}{'scans/s':>9}")
    out = {
        "scene_build_s": {kind: float(np.mean(v)) for kind, v in build.items()},
        "make_pair_s": pair_s,
        "sensors": {},
        "mixed": [],
    }
    for name, sensor in sensors.items():
        sec = float(np.median(rows[name]["seconds"]))
        pts = float(np.mean(rows[name]["points"]))
        print(f"{name:<30}{sensor.num_rays:>9,}{pts:>10,.0f}{sec * 1e3:>10.0f}{1 / sec:>9.1f}")
        out["sensors"][name] = {
            "rays": sensor.num_rays,
            "points": pts,
            "seconds": sec,
            "scans_per_second": 1 / sec,
        }
    print(f"make_pair (new street scene + 2 HDL-64E scans): {pair_s:.2f} s/pair")
    for sec, o, overlap, n in mixed:
        print(
            f"make_mixed_pair: {sec:5.2f} s  {o['scene']:<8} {o['sensor']:<11} {o['mount']:<9} "
            f"{o['kind']:<10} {o['min_distance']:4.1f}-{o['max_distance']:4.1f} m  "
            f"{o['speed']:4.1f} m/s  overlap {overlap:.2f}  {n:,} points"
        )
        out["mixed"].append({"seconds": sec, "options": o, "overlap": overlap, "points": n})
    if args.json:
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
