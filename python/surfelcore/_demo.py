"""``surfelcore demo``: surfels for one scan, with stage timings, radius statistics and a figure."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="build surfels for a scan and write a figure")
    p.add_argument(
        "--input", type=Path, help="a .bin/.npy/.pcd/.ply scan (default: a simulated HDL-64E scan)"
    )
    p.add_argument("--output", type=Path, default=Path("out/demo_surfels.png"), help="PNG to write")
    p.add_argument("--voxel-size", type=float, default=None, help="voxel edge in metres")
    p.add_argument("--num-threads", type=int, default=None, help="OpenMP threads (default: all)")
    p.set_defaults(func=run)


def _load(path: Path | None) -> tuple[np.ndarray, np.ndarray | None, str]:
    from . import read_points

    if path is not None:
        pts, inten = read_points(path)
        return pts, inten, str(path)
    from .sim import make_pair

    scan, _, _ = make_pair(seed=0)
    return scan[:, :3], scan[:, 3], "simulated HDL-64E street scan (surfelcore.sim, seed 0)"


def run(args: argparse.Namespace) -> int:
    from . import make_surfels
    from .config import SURFEL_DEFAULTS

    pts, inten, label = _load(args.input)
    voxel = args.voxel_size or SURFEL_DEFAULTS.voxel_size
    make_surfels(pts, inten, voxel_size=voxel, num_threads=args.num_threads)  # warm-up
    t0 = time.perf_counter()
    s = make_surfels(pts, inten, voxel_size=voxel, num_threads=args.num_threads)
    total = time.perf_counter() - t0

    rng = np.linalg.norm(s.positions, axis=1)
    print(f"input     {label}: {len(pts):,} points ({s.num_skipped:,} skipped)")
    print(f"surfels   {len(s):,} at voxel {voxel} m, {s.valid.mean():.1%} valid")
    print(
        "timing    "
        + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in s.timings.items())
        + f", total {total * 1e3:.1f} ms"
    )
    q = np.percentile(s.radii, [0, 25, 50, 75, 100])
    print("radius    min/q1/median/q3/max " + " / ".join(f"{v:.3f}" for v in q))
    for lo, hi in ((0, 10), (10, 20), (20, 40), (40, 80), (80, 1e9)):
        sel = (rng >= lo) & (rng < hi)
        if sel.any():
            print(
                f"          range {lo:>3}-{hi if hi < 1e9 else 'inf':>3} m: mean radius "
                f"{s.radii[sel].mean():.3f} over {sel.sum():,} surfels"
            )
    _figure(s, args.output)
    print(f"figure    {args.output}")
    return 0


def _figure(s, path: Path) -> None:  # noqa: ANN001 (Surfels)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    xy = s.positions[:, :2]
    inten = s.intensity if s.intensity is not None else np.ones(len(s))
    panels = [
        ("intensity", dict(c=inten, cmap="viridis")),
        ("normals as RGB", dict(c=np.clip(0.5 * (s.normals + 1.0), 0, 1))),
        ("radius (grey: 0 black, 1 white)", dict(c=s.radii, cmap="gray", vmin=0, vmax=1)),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(18, 6.5), constrained_layout=True)
    for ax, (title, kw) in zip(axes, panels, strict=True):
        ax.scatter(xy[:, 0], xy[:, 1], s=0.4, linewidths=0, **kw)
        ax.set_title(title)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_facecolor("#404040" if "radius" not in title else "#6080a0")
    fig.suptitle(f"surfelcore: {len(s):,} surfels (top view)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
