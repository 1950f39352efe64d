"""Speed of the virtual LiDAR: scene building, scans per second, pairs per second.

Usage::

    python benchmarks/bench_sim.py [--scans 10] [--scenes 3] [--json out/bench_sim.json]

Prints one row per sensor configuration. Scans are cast with Embree (``embreex`` through
``trimesh.ray.ray_pyembree``), which uses every core; the rest of the pipeline is NumPy.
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
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args()

    import embreex
    import trimesh

    from surfelcore.sim import HDL32E, HDL64E, make_pair, make_scene, simulate_scan

    sensors = {
        "HDL-64E 0.08 deg (default)": HDL64E,
        "HDL-64E 0.1728 deg (10 Hz)": HDL64E.replace(azimuth_step_deg=0.1728),
        "HDL-32E 0.16 deg (default)": HDL32E,
    }
    build = []
    rows = {name: {"seconds": [], "points": []} for name in sensors}
    for k in range(args.scenes):
        t0 = time.perf_counter()
        scene = make_scene(500 + k)
        build.append(time.perf_counter() - t0)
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

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"trimesh {trimesh.__version__}, embreex {getattr(embreex, '__version__', '?')}"
    )
    print(
        f"scene build: {np.mean(build) * 1e3:.0f} ms mean over {args.scenes} scenes "
        "(mesh only; the Embree BVH is built on the first scan, ~0.1-0.2 s)"
    )
    print(f"{'sensor':<30}{'rays':>9}{'points':>10}{'ms/scan':>10}{'scans/s':>9}")
    out = {"scene_build_s": float(np.mean(build)), "make_pair_s": pair_s, "sensors": {}}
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
    print(f"make_pair (new scene + 2 HDL-64E scans): {pair_s:.2f} s/pair")
    if args.json:
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
