"""Preprocessing benchmark: surfelcore against small_gicp, Open3D and PCL, side by side.

Run from the repository root (needs the ``[bench]`` extra)::

    python benchmarks/bench_preprocess.py --out out/bench     # full run
    python benchmarks/bench_preprocess.py --quick             # smoke run
    surfelcore bench --quick                                  # the same, through the CLI

Every tool does the same work on the same input: voxel downsampling, k-NN (k = 16) and PCA
normals (surfelcore adds its radius). The anchors are timed in the same process and run,
interleaved tool by tool (the order rotates every round), pinned to the same thread count:
small_gicp through ``num_threads``, Open3D through ``open3d.utility.set_max_threads`` (TBB),
PCL through ``NormalEstimationOMP(num_threads)`` (its VoxelGrid is serial).

"hot" is the median over ``--repeats`` rounds (after ``--warmup`` untimed calls per tool) of the
second of two back-to-back calls: the first absorbs what the previous tool left behind (libgomp
and TBB threads spin for milliseconds after a parallel region; two OpenMP runtimes are loaded,
ours and the copy in the small_gicp wheel) and wakes the tool's own idle threads. "cold" is the
median over ``--cold-repeats`` calls that each follow ``--idle`` seconds of sleep (the first
call after idle often starts both threads on one CPU). Ratios are anchor time / surfelcore
time. Other processes' CPU use during the run is measured (/proc/stat minus our own) and
printed, because it makes every number noisier.

Inputs are converted to each anchor's native form before the clock starts (float64 for
small_gicp, an ``open3d.geometry.PointCloud``, a ``pcl::PointCloud``), which favours the anchors;
surfelcore is timed from the (N, 4) float32 scan to the finished ``Surfels`` (numpy in, surfels
out, radius included). PCL is timed in C++ (``surfelcore._pcl.bench_voxel_normals``), the way a
C++ benchmark executable would time it.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ALL_TOOLS = ["surfelcore", "small_gicp", "small_gicp_stages", "open3d", "pcl"]
LABELS = {
    "surfelcore": "surfelcore make_surfels",
    "surfelcore_core": "surfelcore _core (no wrapper)",
    "small_gicp": "small_gicp preprocess_points",
    "small_gicp_stages": "small_gicp voxel+kdtree+normals",
    "open3d": "Open3D voxel_down_sample+estimate_normals",
    "pcl": "PCL VoxelGrid+NormalEstimationOMP",
}
SHORT = {
    "surfelcore": "surfelcore",
    "small_gicp_stages": "small_gicp\n(stages)",
    "open3d": "Open3D",
    "pcl": "PCL",
}
DEFAULT_SIZES = [10_000, 30_000, 100_000, 300_000, 1_000_000]

log = logging.getLogger("surfelcore.bench")


def _checked(kind: type, test: Callable[[Any], bool], must: str) -> Callable[[str], Any]:
    """An argparse type: ``kind(text)`` that passes ``test``, else an error saying ``must``."""

    def convert(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {kind.__name__}: {text!r}") from None
        if not test(value):
            raise argparse.ArgumentTypeError(f"must {must}, got {text!r}")
        return value

    convert.__name__ = kind.__name__
    return convert


_count = _checked(int, lambda x: x >= 1, "be at least 1")


def _thread_count(x: int) -> bool:
    # The library's own bound, max(256, cores): 1,000 passed a bound of 1,024 here, and the
    # run then stopped on "num_threads must be at most 256".
    from surfelcore.surfels._validation import max_threads

    return 1 <= x <= max_threads()


_threads = _checked(int, _thread_count, "lie in [1, max(256, cores)]")
_voxel = _checked(float, lambda x: math.isfinite(x) and x >= 1e-3, "be a finite voxel >= 0.001 m")
_seconds = _checked(float, lambda x: math.isfinite(x) and 0 <= x <= 60, "lie in [0, 60] s")


def _default_data() -> Path:
    try:
        from surfelcore.data import shared_data_dir
    except ImportError:
        return Path("../shared/data")
    return shared_data_dir()


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The harness's options (``surfelcore bench`` passes its arguments through)."""
    p.add_argument(
        "--data",
        type=Path,
        default=None,
        help="folder with kitti/*.bin (default: surfelcore.data.shared_data_dir(), i.e. "
        "$SURFELCORE_DATA or ../shared/data)",
    )
    p.add_argument("--out", type=Path, default=Path("out/bench"), help="folder for JSON and PNG")
    p.add_argument("--tools", nargs="+", default=ALL_TOOLS, choices=ALL_TOOLS)
    p.add_argument("--threads", type=_threads, nargs="+", default=[1, 2], help="thread counts")
    p.add_argument("--voxel-sizes", type=_voxel, nargs="+", default=[0.1, 0.3, 0.5])
    p.add_argument(
        "--main-voxel",
        type=_voxel,
        default=0.3,
        help="voxel size of the headline table, stage breakdown and size sweep",
    )
    p.add_argument(
        "--k",
        type=_checked(int, lambda x: 3 <= x <= 256, "lie in [3, 256]"),
        default=16,
        help="neighbours per normal",
    )
    p.add_argument(
        "--sizes",
        type=_checked(int, lambda x: 100 <= x <= 50_000_000, "lie in [100, 5e7]"),
        nargs="*",
        default=DEFAULT_SIZES,
        help="input sizes of the sweep (tiled/cut KITTI scans); none: no sweep",
    )
    p.add_argument("--repeats", type=_count, default=15, help="timed calls per tool (hot)")
    p.add_argument(
        "--warmup",
        type=_checked(int, lambda x: x >= 0, "be at least 0"),
        default=3,
        help="untimed calls per tool first",
    )
    p.add_argument("--cold-repeats", type=_count, default=7, help="cold calls per tool")
    p.add_argument("--idle", type=_seconds, default=0.2, help="sleep before a cold call (s)")
    p.add_argument(
        "--scans",
        nargs="+",
        default=["kitti/000000", "kitti/000049", "synthetic"],
        help="workloads: paths under --data without .bin, or 'synthetic'",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="smoke run: first scan, main voxel, 5 repeats, small sweep",
    )
    p.add_argument("--no-plot", action="store_true", help="skip the PNG")


def _private(name: str, *modules: str) -> Any:
    """``name`` from the first of the surfelcore ``modules`` that has it.

    The harness times the compiled call without the wrapper, so it needs a few private helpers;
    the package's private modules move between releases, hence the candidate list.
    """
    import importlib

    for module in modules:
        try:
            return getattr(importlib.import_module(f"surfelcore.{module}"), name)
        except (ImportError, AttributeError):
            continue
    raise ImportError(f"surfelcore has no private helper {name} (looked in {list(modules)})")


# --------------------------------------------------------------------------------------------
# Tools: prepare() converts the scan to the tool's native input (untimed), call() does the work
# and returns (wall seconds, {stage: seconds}, number of surfels).


@dataclass
class Tool:
    name: str
    prepare: Callable[[np.ndarray], Any]
    call: Callable[[Any, float, int, int], tuple[float, dict[str, float], int]]
    prepare_seconds: dict[str, float] = field(default_factory=dict)


def _surfelcore_tool() -> Tool:
    import surfelcore

    def call(scan: np.ndarray, voxel: float, k: int, nt: int):
        t0 = time.perf_counter()
        s = surfelcore.make_surfels(scan, voxel_size=voxel, k=k, num_threads=nt)
        wall = time.perf_counter() - t0
        stages = {
            name: float(s.timings[name])
            for name in ("downsample", "index", "knn_pca", "radius", "sampling")
        }
        stages["python_binding"] = wall - sum(stages.values())
        return wall, stages, len(s)

    return Tool("surfelcore", lambda scan: scan, call)


def _surfelcore_core_tool() -> Tool | None:
    """The compiled call alone, arguments prepared once: wall minus this is the wrapper's cost."""
    try:
        from surfelcore import _core, intensity_scale_for
        from surfelcore.config import SURFEL_DEFAULTS as D

        camera_arrays = _private("camera_arrays", "_cameras", "surfels._cameras", "surfels")
        ring_cameras = _private("ring_cameras", "_cameras", "surfels._cameras", "surfels")
        points_and_intensity = _private(
            "points_and_intensity", "_validation", "surfels._validation", "surfels"
        )
    except ImportError:
        return None

    def prepare(scan: np.ndarray):
        xyz, col = points_and_intensity(scan, None)
        axes, fov = camera_arrays(ring_cameras(D.ring_cameras, D.ring_fov_deg))
        return xyz, col, intensity_scale_for(col), axes, fov

    def call(inp, voxel: float, k: int, nt: int):
        xyz, col, scale, axes, fov = inp
        t0 = time.perf_counter()
        out = _core.make_surfels(
            xyz,
            col,
            voxel,
            k,
            0,
            D.seed,
            (0.0, 0.0, 0.0),
            axes,
            fov,
            D.min_range,
            D.max_range,
            D.radius_mode,
            D.density_scale,
            scale,
            nt,
        )
        wall = time.perf_counter() - t0
        stages = {name: float(v) for name, v in out["timings"].items()}
        stages["binding"] = wall - sum(stages.values())
        return wall, stages, len(out["radii"])

    return Tool("surfelcore_core", prepare, call)


def _small_gicp_tool() -> Tool:
    import small_gicp

    def call(pts: np.ndarray, voxel: float, k: int, nt: int):
        t0 = time.perf_counter()
        down, _ = small_gicp.preprocess_points(
            pts, downsampling_resolution=voxel, num_neighbors=k, num_threads=nt
        )
        wall = time.perf_counter() - t0
        return wall, {}, down.size()

    return Tool("small_gicp", lambda scan: np.ascontiguousarray(scan[:, :3], np.float64), call)


def _small_gicp_stages_tool() -> Tool:
    import small_gicp

    def call(pts: np.ndarray, voxel: float, k: int, nt: int):
        t0 = time.perf_counter()
        down = small_gicp.voxelgrid_sampling(pts, voxel, num_threads=nt)
        t1 = time.perf_counter()
        tree = small_gicp.KdTree(down, num_threads=nt)
        t2 = time.perf_counter()
        small_gicp.estimate_normals(down, tree, num_neighbors=k, num_threads=nt)
        t3 = time.perf_counter()
        return t3 - t0, {"voxel": t1 - t0, "kdtree": t2 - t1, "normals": t3 - t2}, down.size()

    return Tool(
        "small_gicp_stages", lambda scan: np.ascontiguousarray(scan[:, :3], np.float64), call
    )


def _open3d_tool() -> Tool:
    import open3d as o3d

    tool = Tool("open3d", lambda scan: None, lambda *a: (0.0, {}, 0))

    def prepare(scan: np.ndarray):
        t0 = time.perf_counter()
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(scan[:, :3].astype(np.float64)))
        tool.prepare_seconds["numpy_to_open3d"] = time.perf_counter() - t0
        return pcd

    def call(pcd, voxel: float, k: int, nt: int):
        o3d.utility.set_max_threads(nt)
        t0 = time.perf_counter()
        down = pcd.voxel_down_sample(voxel)
        t1 = time.perf_counter()
        down.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=k))
        t2 = time.perf_counter()
        return t2 - t0, {"voxel": t1 - t0, "kdtree_normals": t2 - t1}, len(down.points)

    tool.prepare, tool.call = prepare, call
    return tool


def _pcl_tool() -> Tool:
    from surfelcore import _pcl

    def call(pts: np.ndarray, voxel: float, k: int, nt: int):
        r = _pcl.bench_voxel_normals(pts, voxel, k, nt)
        stages = {"voxel": r["voxel"], "kdtree": r["tree"], "normals": r["normals"]}
        return sum(stages.values()), stages, int(r["num_surfels"])

    return Tool("pcl", lambda scan: np.ascontiguousarray(scan[:, :3], np.float32), call)


_FACTORIES = {
    "surfelcore": _surfelcore_tool,
    "small_gicp": _small_gicp_tool,
    "small_gicp_stages": _small_gicp_stages_tool,
    "open3d": _open3d_tool,
    "pcl": _pcl_tool,
}


def _make_tools(names: list[str]) -> tuple[list[Tool], dict[str, str]]:
    tools, missing = [], {}
    for name in names:
        try:
            tools.append(_FACTORIES[name]())
        except Exception as exc:  # an optional anchor is not installed: say so, keep going
            missing[name] = f"{type(exc).__name__}: {exc}"
    return tools, missing


# --------------------------------------------------------------------------------------------
# Measurement


def _quantiles(xs: list[float]) -> dict[str, float]:
    q = np.quantile(np.asarray(xs), [0.25, 0.5, 0.75])
    return {
        "median": float(q[1]),
        "q25": float(q[0]),
        "q75": float(q[2]),
        "min": float(min(xs)),
        "n": len(xs),
    }


def _peak_rss_supported() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return 0


def _malloc_trim() -> None:
    """Give freed heap pages back to the OS, so that a call's peak shows as resident growth."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _peak_memory_mb(fn: Callable[[], object]) -> float | None:
    """Resident memory the call adds at its peak (VmHWM after a reset, minus VmRSS before).

    Approximate: freed heap is trimmed first, but allocators that keep their own pools (TBB's
    in Open3D) can reuse memory without it showing.
    """
    if not _peak_rss_supported():
        return None
    _malloc_trim()
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # resets VmHWM to the current VmRSS
    before = _status_kb("VmRSS")
    result = fn()
    peak = _status_kb("VmHWM")
    del result
    return max(0, peak - before) / 1024.0


def measure_config(
    tools: list[Tool],
    inputs: dict[str, Any],
    voxel: float,
    k: int,
    nt: int,
    args: argparse.Namespace,
    cold: bool,
    memory: bool,
) -> dict[str, Any]:
    """Hot (and optionally cold) timings of every tool on one input, interleaved."""
    res: dict[str, Any] = {}
    for _ in range(args.warmup):
        for t in tools:
            t.call(inputs[t.name], voxel, k, nt)
    walls: dict[str, list[float]] = {t.name: [] for t in tools}
    stages: dict[str, dict[str, list[float]]] = {t.name: {} for t in tools}
    counts: dict[str, int] = {}
    for r in range(args.repeats):
        for j in range(len(tools)):
            t = tools[(j + r) % len(tools)]  # rotate the order: nobody always goes first
            # Hot: the second of two back-to-back calls. The first absorbs what the previous
            # tool left behind (its OpenMP/TBB threads spin for a few ms after a parallel
            # region) and wakes this tool's own idle threads; sleeping instead would let the
            # CPUs idle down and time a half-cold call.
            t.call(inputs[t.name], voxel, k, nt)
            wall, st, m = t.call(inputs[t.name], voxel, k, nt)
            walls[t.name].append(wall)
            for key, v in st.items():
                stages[t.name].setdefault(key, []).append(v)
            counts[t.name] = m
    for t in tools:
        res[t.name] = {
            "hot": _quantiles(walls[t.name]),
            "stages": {key: float(np.median(v)) for key, v in stages[t.name].items()},
            "num_surfels": counts[t.name],
        }
        if t.prepare_seconds:
            res[t.name]["prepare"] = dict(t.prepare_seconds)
    if cold:
        cold_walls: dict[str, list[float]] = {t.name: [] for t in tools}
        for r in range(args.cold_repeats):
            for j in range(len(tools)):
                t = tools[(j + r) % len(tools)]
                time.sleep(args.idle)
                cold_walls[t.name].append(t.call(inputs[t.name], voxel, k, nt)[0])
        for t in tools:
            res[t.name]["cold"] = _quantiles(cold_walls[t.name])
    if memory:
        for t in tools:
            t.call(inputs[t.name], voxel, k, nt)
            res[t.name]["peak_mb"] = _peak_memory_mb(
                lambda t=t: t.call(inputs[t.name], voxel, k, nt)
            )
    return res


def _determinism(scan: np.ndarray, voxel: float, k: int, threads: list[int]) -> bool:
    import surfelcore

    outs = [surfelcore.make_surfels(scan, voxel_size=voxel, k=k, num_threads=nt) for nt in threads]
    ref = outs[0]
    return all(
        np.array_equal(ref.positions, o.positions)
        and np.array_equal(ref.normals, o.normals)
        and np.array_equal(ref.radii, o.radii)
        and np.array_equal(ref.valid, o.valid)
        for o in outs[1:]
    )


# --------------------------------------------------------------------------------------------
# Workloads


def _load_scans(args: argparse.Namespace) -> dict[str, np.ndarray]:
    scans: dict[str, np.ndarray] = {}
    for name in args.scans:
        if name == "synthetic":
            synthetic_scan = _private(
                "synthetic_scan", "_synthetic", "sim._synthetic", "sim", "data._synthetic"
            )
            scans["synthetic"] = synthetic_scan(seed=0)
            continue
        path = args.data / f"{name}.bin"
        if not path.exists():
            log.warning("skipped %s: %s not found (set --data or $SURFELCORE_DATA)", name, path)
            continue
        scans[name] = np.fromfile(path, np.float32).reshape(-1, 4)
    return scans


def sized_scan(bases: list[np.ndarray], n: int, seed: int = 0) -> np.ndarray:
    """An (n, 4) scan with a real scan's local structure: whole scans tiled on a 200 m grid
    (each copy jittered by 1 cm), then an azimuth wedge of the next one for the remainder.

    A wedge (not a random subset) keeps the point density, so the work per point stays the
    same across sizes and the time should grow linearly.
    """
    rng = np.random.default_rng(seed)
    parts, total, tile = [], 0, 0
    while total < n:
        base = bases[tile % len(bases)]
        take = min(len(base), n - total)
        if take < len(base):
            order = np.argsort(np.arctan2(base[:, 1], base[:, 0]), kind="stable")
            base = base[np.sort(order[:take])]
        shift = np.array([200.0 * (tile % 3), 200.0 * (tile // 3), 0.0], np.float32)
        copy = base.copy()
        copy[:, :3] += shift + rng.normal(0.0, 0.01, (take, 3)).astype(np.float32)
        parts.append(copy)
        total += take
        tile += 1
    return np.concatenate(parts)


# --------------------------------------------------------------------------------------------
# Reporting


def _machine() -> dict[str, Any]:
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    return {
        "cpu": cpu,
        "logical_cpus": os.cpu_count(),
        "affinity": affinity,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "loadavg_start": list(os.getloadavg()),
    }


def _cpu_counters() -> tuple[float, float, float] | None:
    """(busy CPU seconds of the whole machine, this process's CPU seconds, wall time)."""
    try:
        with open("/proc/stat") as f:
            fields = [float(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    tick = os.sysconf("SC_CLK_TCK")
    busy = (sum(fields) - fields[3] - (fields[4] if len(fields) > 4 else 0.0)) / tick
    own = sum(os.times()[:4])
    return busy, own, time.monotonic()


def _other_cpu_share(start, end) -> float | None:
    """Fraction of the machine's CPU capacity that other processes used between two samples."""
    if start is None or end is None:
        return None
    cpus = os.cpu_count() or 1
    wall = end[2] - start[2]
    other = (end[0] - start[0]) - (end[1] - start[1])
    return max(0.0, other / (wall * cpus)) if wall > 0 else None


def _versions(missing: dict[str, str]) -> dict[str, Any]:
    import importlib.metadata as md

    import surfelcore

    v: dict[str, Any] = {"surfelcore": surfelcore.build_info(), "numpy": np.__version__}
    for dist in ("small_gicp", "open3d"):
        try:
            v[dist] = md.version(dist)
        except md.PackageNotFoundError:
            v[dist] = None
    try:
        from surfelcore import _pcl

        v["pcl"] = _pcl.pcl_version
    except (ImportError, AttributeError):
        v["pcl"] = None
    v["unavailable"] = missing
    return v


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{1e3 * x:.2f}"


def _print_config(title: str, res: dict[str, dict[str, Any]], ref: str = "surfelcore") -> None:
    print(f"\n== {title}")
    has_cold = any("cold" in r for r in res.values())
    head = f"  {'tool':<44}{'surfels':>8}{'hot ms':>9}{'(q25-q75)':>16}{'x ours':>8}"
    if has_cold:
        head += f"{'cold ms':>9}{'x ours':>8}"
    print(head)
    base = res.get(ref)
    for name, r in res.items():
        if name == "surfelcore_core":
            continue
        hot = r["hot"]
        line = (
            f"  {LABELS.get(name, name):<44}{r['num_surfels']:>8}{_ms(hot['median']):>9}"
            f"{'(' + _ms(hot['q25']) + '-' + _ms(hot['q75']) + ')':>16}"
        )
        line += f"{hot['median'] / base['hot']['median']:>8.2f}" if base else f"{'':>8}"
        if has_cold and "cold" in r:
            line += f"{_ms(r['cold']['median']):>9}"
            if base and "cold" in base:
                line += f"{r['cold']['median'] / base['cold']['median']:>8.2f}"
        print(line)


def _print_stages(res: dict[str, dict[str, Any]]) -> None:
    print("  stages (hot medians, ms):")
    for name, r in res.items():
        if not r["stages"]:
            continue
        parts = " | ".join(f"{key} {_ms(v)}" for key, v in r["stages"].items())
        extra = ""
        if "prepare" in r:
            extra = (
                "   [not counted: "
                + ", ".join(f"{key} {_ms(v)}" for key, v in r["prepare"].items())
                + "]"
            )
        print(f"    {LABELS.get(name, name)}: {parts}{extra}")
    ours, core = res.get("surfelcore"), res.get("surfelcore_core")
    if ours and "python_binding" in ours["stages"]:
        # Paired, per call: wall time of make_surfels minus the C++ stage timers of that call.
        total, over = ours["hot"]["median"], ours["stages"]["python_binding"]
        split = ""
        if core and "binding" in core["stages"]:
            binding = core["stages"]["binding"]
            split = f" (binding {_ms(binding)} ms, Python wrapper ~{_ms(over - binding)} ms)"
        print(
            f"    surfelcore Python overhead: {_ms(over)} ms{split} = {100 * over / total:.1f}% "
            f"of {_ms(total)} ms"
        )


def _fit(sizes: list[int], times: list[float]) -> dict[str, float]:
    x, y = np.asarray(sizes, float), np.asarray(times, float)
    exponent = float(np.polyfit(np.log(x), np.log(y), 1)[0])
    slope, intercept = np.polyfit(x, y, 1)
    pred = slope * x + intercept
    r2 = 1.0 - float(np.sum((y - pred) ** 2) / max(np.sum((y - y.mean()) ** 2), 1e-30))
    return {
        "loglog_exponent": exponent,
        "ms_per_100k": float(slope * 1e8),
        "intercept_ms": float(intercept * 1e3),
        "r2_linear": r2,
    }


def _plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 5))
    sweep = report.get("sweep")
    if sweep:
        for name, series in sweep["times"].items():
            exponent = sweep["fit"][name]["loglog_exponent"]
            ax.loglog(
                sweep["sizes"],
                [1e3 * t for t in series],
                "o-",
                label=f"{LABELS.get(name, name)} (exponent {exponent:.2f})",
            )
        ax.set_xlabel("input points")
        ax.set_ylabel("hot median, ms")
        ax.set_title(
            f"time vs input size (voxel {sweep['voxel']} m, k {report['k']}, "
            f"{sweep['threads']} threads)"
        )
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    main = report.get("main")
    if main:
        res = main["results"]
        names = [n for n in res if n != "surfelcore_core" and res[n]["stages"]]
        keys: list[str] = []
        for n in names:
            keys += [k for k in res[n]["stages"] if k not in keys]
        bottom = np.zeros(len(names))
        for key in keys:
            vals = np.array([1e3 * res[n]["stages"].get(key, 0.0) for n in names])
            bx.bar(range(len(names)), vals, bottom=bottom, label=key)
            bottom += vals
        bx.set_xticks(range(len(names)))
        bx.set_xticklabels([SHORT.get(n, n) for n in names], fontsize=8)
        bx.set_ylabel("ms (hot median per stage)")
        bx.set_title(f"stages: {main['title']}")
        bx.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# --------------------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    if args.quick:
        args.scans = args.scans[:1]
        args.voxel_sizes = [args.main_voxel]
        args.repeats, args.warmup, args.cold_repeats = 5, 1, 3
        args.sizes = [s for s in args.sizes if s <= 300_000][:3]
    if args.data is None:
        args.data = _default_data()
    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out {args.out} is a file, not a folder")
    tools, missing = _make_tools(args.tools)
    if not tools or tools[0].name != "surfelcore":
        raise ValueError("--tools: the surfelcore tool must come first")
    report: dict[str, Any] = {
        "machine": _machine(),
        "versions": _versions(missing),
        "k": args.k,
        "method": {
            "repeats": args.repeats,
            "warmup": args.warmup,
            "cold_repeats": args.cold_repeats,
            "idle_s": args.idle,
            "hot": "second of two back-to-back calls per tool and round",
            "interleaved": True,
            "ratio": "anchor time / surfelcore time",
        },
        "configs": [],
    }
    m, v = report["machine"], report["versions"]
    sc = v["surfelcore"]
    print(
        f"machine: {m['cpu']}, {m['logical_cpus']} logical CPUs ({m['affinity']} usable), "
        f"{m['platform']}, Python {m['python']}, load average {m['loadavg_start'][0]:.2f}"
    )
    print(
        f"versions: surfelcore {sc['version']} ({sc['build_type']}, {sc['compiler']}, OpenMP "
        f"{sc['openmp']}), small_gicp {v['small_gicp']}, Open3D {v['open3d']}, "
        f"PCL {v['pcl']}, numpy {v['numpy']}"
    )
    for name, why in missing.items():
        log.warning("anchor %s unavailable: %s", name, why)
    print(
        f"method: hot = median of {args.repeats} (second of two back-to-back calls, after "
        f"{args.warmup} warm-up calls), interleaved; cold = median of {args.cold_repeats} "
        f"calls each after {args.idle:.2f} s idle; ratio 'x ours' = tool / surfelcore"
    )
    if m["loadavg_start"][0] > 0.5 * (m["affinity"] or 1):
        log.warning(
            "load average %.2f before starting: other processes are running, timings will be noisy",
            m["loadavg_start"][0],
        )
    cpu_start = _cpu_counters()

    scans = _load_scans(args)
    if not scans:
        raise FileNotFoundError(2, "no workload found (set --data or $SURFELCORE_DATA)", args.data)
    core_tool = _surfelcore_core_tool()
    main_scan = next(iter(scans))
    threads = sorted(set(args.threads))
    for scan_name, scan in scans.items():
        inputs = {t.name: t.prepare(scan) for t in tools}
        for voxel in args.voxel_sizes:
            is_main_voxel = voxel == args.main_voxel
            for nt in threads:
                main = scan_name == main_scan and is_main_voxel
                run_tools = tools + ([core_tool] if main and core_tool else [])
                if main and core_tool:
                    inputs["surfelcore_core"] = core_tool.prepare(scan)
                cold = is_main_voxel
                title = (
                    f"{scan_name} ({len(scan):,} pts), voxel {voxel} m, k {args.k}, "
                    f"{nt} thread{'s' if nt > 1 else ''}"
                )
                res = measure_config(
                    run_tools, inputs, voxel, args.k, nt, args, cold=cold, memory=main
                )
                cfg = {
                    "scan": scan_name,
                    "num_points": len(scan),
                    "voxel": voxel,
                    "threads": nt,
                    "title": title,
                    "results": res,
                }
                report["configs"].append(cfg)
                _print_config(title, res)
                if main:
                    _print_stages(res)
                    mem = {n: r.get("peak_mb") for n, r in res.items() if n != "surfelcore_core"}
                    if any(x is not None for x in mem.values()):
                        print(
                            "  peak extra resident memory per call (MB): "
                            + ", ".join(f"{n} {x:.1f}" for n, x in mem.items() if x is not None)
                        )
                    if nt == threads[-1]:
                        report["main"] = cfg
        if len(threads) > 1:
            report.setdefault("determinism", {})[scan_name] = _determinism(
                scan, args.main_voxel, args.k, threads
            )

    # Thread scaling on the headline configuration.
    if len(threads) > 1:
        lo, hi = threads[0], threads[-1]
        rows = {
            c["threads"]: c["results"]
            for c in report["configs"]
            if c["scan"] == main_scan and c["voxel"] == args.main_voxel
        }
        if lo in rows and hi in rows:
            print(
                f"\n== thread scaling {lo} -> {hi} threads ({main_scan}, voxel "
                f"{args.main_voxel} m, hot medians)"
            )
            scaling = {}
            for name in rows[hi]:
                if name == "surfelcore_core":
                    continue
                a, b = rows[lo][name]["hot"]["median"], rows[hi][name]["hot"]["median"]
                scaling[name] = a / b
                print(f"  {LABELS.get(name, name):<44}{_ms(a):>9} -> {_ms(b):>8} ms   x{a / b:.2f}")
            report["thread_scaling"] = {"from": lo, "to": hi, "speedup": scaling}
        det = report.get("determinism", {})
        print(
            "  surfelcore output bitwise identical across thread counts "
            f"{threads}: " + ", ".join(f"{n} {'yes' if ok else 'NO'}" for n, ok in det.items())
        )

    # Size sweep.
    if args.sizes:
        bases = [s for n, s in scans.items() if n.startswith("kitti")] or list(scans.values())
        nt = threads[-1]
        print(
            f"\n== size sweep: voxel {args.main_voxel} m, k {args.k}, {nt} threads, hot medians "
            "(ms); inputs: KITTI scans tiled on a 200 m grid + an azimuth wedge, 1 cm jitter"
        )
        times: dict[str, list[float]] = {t.name: [] for t in tools}
        surfels: list[int] = []
        for n in sorted(args.sizes):
            scan = sized_scan(bases, n)
            inputs = {t.name: t.prepare(scan) for t in tools}
            res = measure_config(
                tools, inputs, args.main_voxel, args.k, nt, args, cold=False, memory=False
            )
            for t in tools:
                times[t.name].append(res[t.name]["hot"]["median"])
            surfels.append(res["surfelcore"]["num_surfels"])
            print(
                f"  {n:>9,} pts ({surfels[-1]:>7,} surfels): "
                + "  ".join(f"{t.name} {_ms(res[t.name]['hot']['median'])}" for t in tools)
            )
        sizes = sorted(args.sizes)
        fit = {name: _fit(sizes, ts) for name, ts in times.items()} if len(sizes) > 1 else {}
        for name, f in fit.items():
            print(
                f"  fit {LABELS.get(name, name):<44} log-log exponent {f['loglog_exponent']:.3f}"
                f", {f['ms_per_100k']:.2f} ms per 100k points (linear R^2 {f['r2_linear']:.4f})"
            )
        report["sweep"] = {
            "voxel": args.main_voxel,
            "threads": nt,
            "sizes": sizes,
            "num_surfels": surfels,
            "times": times,
            "fit": fit,
        }

    report["machine"]["loadavg_end"] = list(os.getloadavg())
    other = _other_cpu_share(cpu_start, _cpu_counters())
    report["machine"]["other_processes_cpu_share"] = other
    args.out.mkdir(parents=True, exist_ok=True)
    json_path = args.out / "bench_preprocess.json"
    json_path.write_text(json.dumps(report, indent=1))
    print(f"\nwrote {json_path}")
    if not args.no_plot:
        png = args.out / "bench_preprocess.png"
        _plot(report, png)
        print(f"wrote {png}")
    if other is not None:
        busy = " (WARNING: busy machine, rerun when it is idle)" if other > 0.05 else ""
        print(f"other processes used {100 * other:.1f}% of the machine's CPU during the run{busy}")
    return 0


def main(argv: list[str] | None = None, prog: str = "bench_preprocess.py") -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run the benchmark.

    Bad options exit 2 (argparse); a bad value found later (a file for ``--out``, no workload)
    raises ``ValueError``/``OSError``, which ``surfelcore bench`` reports in one line.
    """
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    return int(run(args) or 0)


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        sys.exit(main())
    except (OSError, ValueError) as exc:
        sys.exit(f"bench_preprocess.py: error: {exc}")
