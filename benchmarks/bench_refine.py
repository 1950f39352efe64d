"""Fine-alignment benchmark: surfelcore.refine_pose vs small_gicp GICP and Open3D point-to-plane.

Every method starts from the same perturbed poses (reference pose times a rotation of D degrees
about a random axis and a shift of M metres, one per seed) and is timed in the same run, calls
interleaved, on ``--threads`` threads. RE/TE are measured against the pairs' reference poses,
which are estimates themselves (../shared/data/README.md); "ok" counts RE < 0.5 deg and
TE < 5 cm. Preprocessing (surfels / downsampling + covariances or normals + kd-tree) is timed
separately, once per cloud; the per-call time is the alignment alone (Open3D builds its target
kd-tree inside every call, which is its API).

Run from the repository root so that ``../shared/data`` resolves:

    .venv/bin/python benchmarks/bench_refine.py                 # hdl32, kitti, sim; 8 seeds
    .venv/bin/python benchmarks/bench_refine.py --quick         # smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

THREADS_DEFAULT = 2
# Open3D reads its OpenMP thread count at import: fix it before anything imports it.
_threads_arg = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--threads=")), None)
os.environ.setdefault("OMP_NUM_THREADS", _threads_arg or str(THREADS_DEFAULT))

import numpy as np  # noqa: E402

import surfelcore  # noqa: E402
from surfelcore.data import random_perturbation  # noqa: E402
from surfelcore.eval import registration_errors  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = surfelcore.data.shared_data_dir()  # $SURFELCORE_DATA or ../shared/data
PAIRS = {
    "hdl32": ("hdl32", "source.bin", "target.bin", "T_target_source.txt"),
    "kitti": ("kitti", "000049.bin", "000000.bin", "T_000000_000049.txt"),
}
MAX_CORRESPONDENCE = 1.0  # metres, every method
MAX_ITERATIONS = 30


def perturbed(T: np.ndarray, deg: float, metres: float, seed: int) -> np.ndarray:
    """T with an extra seeded rotation of ``deg`` and shift of ``metres`` (the data's one)."""
    return random_perturbation(deg, metres, np.random.default_rng(seed)) @ T


def load_pair(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if name == "sim":
        from surfelcore.sim import make_pair

        return make_pair(seed=0)
    folder, src, tgt, pose = PAIRS[name]
    base = SHARED / folder
    if not base.is_dir():
        raise SystemExit(f"{base} is missing: run from the repository root with ../shared present")
    load = lambda f: np.fromfile(base / f, dtype=np.float32).reshape(-1, 4)  # noqa: E731
    return load(src), load(tgt), np.loadtxt(base / pose)


def timed(f: Callable[[], object]) -> tuple[object, float]:
    t0 = time.perf_counter()
    out = f()
    return out, time.perf_counter() - t0


def timed_cpu(f: Callable[[], object]) -> tuple[object, float, float]:
    """Result, wall seconds and process CPU seconds (all threads) of one call."""
    c0, t0 = time.process_time(), time.perf_counter()
    out = f()
    return out, time.perf_counter() - t0, time.process_time() - c0


# --- methods: prepare(source, target) -> (align(T0) -> (T, iterations), prep seconds) ----------


def surfelcore_method(residual: str) -> Callable:
    def prepare(src: np.ndarray, tgt: np.ndarray, threads: int):
        (a, b), dt = timed(
            lambda: (
                surfelcore.make_surfels(src, num_threads=threads),
                surfelcore.make_surfels(tgt, num_threads=threads),
            )
        )

        def align(T0: np.ndarray):
            r = surfelcore.refine_pose(
                a,
                b,
                T0,
                residual=residual,
                max_correspondence_distance=MAX_CORRESPONDENCE,
                max_iterations=MAX_ITERATIONS,
                num_threads=threads,
            )
            return r.transformation, r.iterations

        return align, dt, f"{len(a)}/{len(b)} surfels"

    return prepare


def small_gicp_method(resolution: float) -> Callable:
    def prepare(src: np.ndarray, tgt: np.ndarray, threads: int):
        import small_gicp

        def pre():
            # small_gicp's recommended pipeline: voxel grid, 10-neighbour covariances, kd-tree.
            s, _ = small_gicp.preprocess_points(
                src[:, :3].astype(np.float64),
                downsampling_resolution=resolution,
                num_neighbors=10,
                num_threads=threads,
            )
            t, tree = small_gicp.preprocess_points(
                tgt[:, :3].astype(np.float64),
                downsampling_resolution=resolution,
                num_neighbors=10,
                num_threads=threads,
            )
            return s, t, tree

        (s, t, tree), dt = timed(pre)

        def align(T0: np.ndarray):
            r = small_gicp.align(
                t,
                s,
                tree,
                init_T_target_source=T0,
                registration_type="GICP",
                max_correspondence_distance=MAX_CORRESPONDENCE,
                num_threads=threads,
                max_iterations=MAX_ITERATIONS,
            )
            return np.asarray(r.T_target_source), int(r.iterations)

        return align, dt, f"{s.size()}/{t.size()} points"

    return prepare


def open3d_method(resolution: float) -> Callable:
    def prepare(src: np.ndarray, tgt: np.ndarray, threads: int):
        import open3d as o3d

        reg = o3d.pipelines.registration

        def pre():
            clouds = []
            for pts in (src, tgt):
                pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[:, :3].astype(float)))
                pc = pc.voxel_down_sample(resolution)
                pc.estimate_normals(
                    o3d.geometry.KDTreeSearchParamHybrid(radius=3 * resolution, max_nn=30)
                )
                clouds.append(pc)
            return clouds

        (s, t), dt = timed(pre)
        criteria = reg.ICPConvergenceCriteria(max_iteration=MAX_ITERATIONS)

        def align(T0: np.ndarray):
            r = reg.registration_icp(
                s, t, MAX_CORRESPONDENCE, T0, reg.TransformationEstimationPointToPlane(), criteria
            )
            return np.asarray(r.transformation), -1  # Open3D does not report iterations

        return align, dt, f"{len(s.points)}/{len(t.points)} points"

    return prepare


METHODS = {
    "surfelcore plane_to_plane (default)": surfelcore_method("plane_to_plane"),
    "surfelcore point_to_plane": surfelcore_method("point_to_plane"),
    "surfelcore symmetric": surfelcore_method("symmetric"),
    "small_gicp GICP 0.25 m": small_gicp_method(0.25),
    "small_gicp GICP 0.30 m": small_gicp_method(0.30),
    "Open3D point-to-plane 0.25 m": open3d_method(0.25),
}


def run(args: argparse.Namespace) -> dict:
    perturbations = [tuple(float(v) for v in p.split(":")) for p in args.perturbations.split(",")]
    rows = []
    for pair in args.pairs.split(","):
        src, tgt, T_ref = load_pair(pair)
        prepared = {name: m(src, tgt, args.threads) for name, m in METHODS.items()}
        for deg, metres in perturbations:
            starts = [perturbed(T_ref, deg, metres, seed) for seed in range(args.seeds)]
            results = {name: [] for name in METHODS}
            times = {name: [] for name in METHODS}
            cpu_times: dict[str, list[float]] = {name: [] for name in METHODS}
            for T0 in starts:
                per_call: dict[str, list[float]] = {name: [] for name in METHODS}
                per_call_cpu: dict[str, list[float]] = {name: [] for name in METHODS}
                for rep in range(args.repeats):  # interleaved: load bursts hit every method alike
                    for name, (align, _, _) in prepared.items():
                        (T, its), dt, cpu = timed_cpu(lambda align=align, T0=T0: align(T0))
                        per_call[name].append(dt)
                        per_call_cpu[name].append(cpu)
                        if rep == 0:  # every method is deterministic: one result per start
                            results[name].append((*registration_errors(T, T_ref), its))
                for name in METHODS:
                    times[name].append(min(per_call[name]))
                    cpu_times[name].append(min(per_call_cpu[name]))
            for name in METHODS:
                r = np.array(results[name], dtype=float)
                ok = (r[:, 0] < 0.5) & (r[:, 1] < 0.05)
                rows.append(
                    {
                        "pair": pair,
                        "start": f"{deg:g} deg / {metres:g} m",
                        "method": name,
                        "ok": f"{int(ok.sum())}/{len(ok)}",
                        "RE_median_deg": float(np.median(r[ok, 0])) if ok.any() else float("nan"),
                        "TE_median_cm": 100 * float(np.median(r[ok, 1]))
                        if ok.any()
                        else float("nan"),
                        "RE_max_deg": float(r[:, 0].max()),
                        "TE_max_cm": 100 * float(r[:, 1].max()),
                        "iterations_mean": float(r[:, 2].mean()) if r[0, 2] >= 0 else None,
                        "ms_per_call_median": 1e3 * float(np.median(times[name])),
                        "cpu_ms_per_call_median": 1e3 * float(np.median(cpu_times[name])),
                        "prep_ms": 1e3 * prepared[name][1],
                        "size": prepared[name][2],
                    }
                )
    return {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "threads": args.threads,
            "load_average": os.getloadavg(),
            "surfelcore": surfelcore.build_info(),
            "versions": _versions(),
        },
        "rows": rows,
    }


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {}
    for dist in ("numpy", "small_gicp", "open3d"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "missing"
    return out


def markdown(report: dict) -> str:
    lines = [
        "| pair | start | method | ok | RE med (deg) | TE med (cm) | RE max | TE max (cm) | iters |"
        " wall ms/call | CPU ms/call | prep ms (both clouds) | size |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["rows"]:
        its = "-" if r["iterations_mean"] is None else f"{r['iterations_mean']:.1f}"
        lines.append(
            f"| {r['pair']} | {r['start']} | {r['method']} | {r['ok']} | {r['RE_median_deg']:.3f} "
            f"| {r['TE_median_cm']:.2f} | {r['RE_max_deg']:.2f} | {r['TE_max_cm']:.1f} | {its} "
            f"| {r['ms_per_call_median']:.1f} | {r['cpu_ms_per_call_median']:.1f} "
            f"| {r['prep_ms']:.0f} | {r['size']} |"
        )
    m = report["machine"]
    lines.append("")
    lines.append(
        f"{m['platform']}, {m['cpus']} CPUs, {m['threads']} threads, load average "
        f"{', '.join(f'{x:.2f}' for x in m['load_average'])}; versions {m['versions']}; "
        f"surfelcore {m['surfelcore']}"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", default="hdl32,kitti,sim", help="comma list of hdl32, kitti, sim")
    p.add_argument("--perturbations", default="5:1,10:2", help="DEG:METRES,... starts")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--repeats", type=int, default=3, help="timed calls per start (min taken)")
    p.add_argument("--threads", type=int, default=THREADS_DEFAULT)
    p.add_argument("--out", type=Path, default=None, help="also write the report as JSON")
    p.add_argument("--quick", action="store_true", help="hdl32 only, 2 seeds, 1 repeat")
    args = p.parse_args(argv)
    if args.quick:
        args.pairs, args.perturbations, args.seeds, args.repeats = "hdl32", "5:1", 2, 1
    report = run(args)
    print(markdown(report))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
