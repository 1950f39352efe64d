"""``surfelcore demo``: surfels for one scan (stage timings, radius statistics, a figure), then a
registration of a simulated pair with the bundled network (RE/TE, per-stage timings, a
before/after figure)."""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path

import numpy as np

from ._args import (
    CliError,
    add_num_threads,
    add_voxel_size,
    check_output,
    check_scan,
    finite_float,
    same_file,
)

# Formats every matplotlib backend writes without extra packages.
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="build surfels for a scan and write a figure")
    p.add_argument(
        "--input", type=Path, help="a .bin/.npy/.pcd/.ply scan (default: a simulated HDL-64E scan)"
    )
    p.add_argument("--output", type=Path, default=Path("out/demo_surfels.png"), help="PNG to write")
    p.add_argument(
        "--registration-output",
        type=Path,
        default=Path("out/demo_registration.png"),
        help="before/after PNG of the registration demo",
    )
    p.add_argument(
        "--no-register", action="store_true", help="skip the registration of a simulated pair"
    )
    p.add_argument(
        "--rotation-deg",
        type=finite_float,
        default=30.0,
        help="extra rotation of the source about a tilted axis in the registration demo",
    )
    add_voxel_size(p)
    add_num_threads(p)
    p.set_defaults(func=run)


def _check_paths(args: argparse.Namespace) -> None:
    """Refuse bad paths before minutes of work, naming the option."""
    if args.input is not None:
        check_scan("--input", args.input)
    figures = [("--output", args.output)]
    if not args.no_register:
        figures.append(("--registration-output", args.registration_output))
    for option, path in figures:
        # The figures' writers make missing folders (the default out/).
        check_output(option, path, FIGURE_SUFFIXES, makes_folders=True)
    if len(figures) == 2 and same_file(args.output, args.registration_output):
        # The registration figure replaced the surfel figure without a word ("figure X" was
        # printed twice), after all the work.
        raise CliError(
            f"--output {args.output} and --registration-output {args.registration_output} are "
            "one file; the second figure would replace the first: give two names"
        )


def _load(path: Path | None) -> tuple[np.ndarray, np.ndarray | None, str]:
    from surfelcore import read_points

    if path is not None:
        pts, inten = read_points(path)  # a file of no points is read_points' error
        return pts, inten, str(path)
    from surfelcore.sim import make_pair

    scan, _, _ = make_pair(seed=0)
    return scan[:, :3], scan[:, 3], "simulated HDL-64E street scan (surfelcore.sim, seed 0)"


def run(args: argparse.Namespace) -> int:
    from surfelcore import make_surfels
    from surfelcore.config import SURFEL_DEFAULTS

    _check_paths(args)
    pts, inten, label = _load(args.input)
    # `is None`, not `or`: an explicit 0 is refused by the option's type, never replaced.
    voxel = SURFEL_DEFAULTS.voxel_size if args.voxel_size is None else args.voxel_size
    make_surfels(pts, inten, voxel_size=voxel, num_threads=args.num_threads)  # warm-up
    t0 = time.perf_counter()
    s = make_surfels(pts, inten, voxel_size=voxel, num_threads=args.num_threads)
    total = time.perf_counter() - t0
    if len(s) == 0:
        raise CliError(
            f"{label}: no surfels at voxel {voxel} m ({len(pts):,} points, {s.num_skipped:,} "
            "skipped as non-finite, (0, 0, 0) or out of range)"
        )

    rng = np.linalg.norm(s.positions, axis=1)
    # The text is printed after the figures are written, as register does: printed first, a
    # closed stdout (`demo | head -c0`) failed the command before either figure was made. On
    # an error the lines so far are printed all the same, before the error line, and a failure
    # to print them then does not hide that error.
    lines = [
        f"input     {label}: {len(pts):,} points ({s.num_skipped:,} skipped)",
        f"surfels   {len(s):,} at voxel {voxel} m, {s.valid.mean():.1%} valid",
        "timing    "
        + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in s.timings.items())
        + f", total {total * 1e3:.1f} ms",
    ]
    q = np.percentile(s.radii, [0, 25, 50, 75, 100])
    lines.append("radius    min/q1/median/q3/max " + " / ".join(f"{v:.3f}" for v in q))
    for lo, hi in ((0, 10), (10, 20), (20, 40), (40, 80), (80, 1e9)):
        sel = (rng >= lo) & (rng < hi)
        if sel.any():
            lines.append(
                f"          range {lo:>3}-{hi if hi < 1e9 else 'inf':>3} m: mean radius "
                f"{s.radii[sel].mean():.3f} over {sel.sum():,} surfels"
            )
    try:
        _figure(s, args.output)
        lines.append(f"figure    {args.output}")
        if not args.no_register:
            _register_demo(args, lines)
    except BaseException:
        with contextlib.suppress(OSError):  # a closed or full stdout: the error is the news
            print("\n".join(lines), flush=True)
        raise
    print("\n".join(lines))
    return 0


def _register_demo(args: argparse.Namespace, lines: list[str]) -> None:
    """Register a simulated pair (a scene no training split uses) with the bundled weights;
    the text for stdout goes to ``lines``."""
    from surfelcore import load_model, make_surfels, register
    from surfelcore.data import axis_angle_matrix
    from surfelcore.eval import plot_registration, rotation_error_deg, translation_error_m
    from surfelcore.sim import make_pair

    source, target, T_sim = make_pair(seed=0)
    # The scans as simulated are 10-12 m apart; turn the source further about a tilted axis,
    # which no LiDAR odometry prior would give, so that the network has something to find.
    A = np.eye(4)
    A[:3, :3] = axis_angle_matrix(np.array([0.3, -0.2, 1.0]), args.rotation_deg)
    moved = source.copy()
    moved[:, :3] = (source[:, :3].astype(np.float64) @ A[:3, :3].T).astype(np.float32)
    T_gt = T_sim @ np.linalg.inv(A)  # p_target = T_gt @ p_moved

    model = load_model()
    register(make_surfels(moved), make_surfels(target), model=model)  # warm-up (torch, caches)
    t0 = time.perf_counter()
    src = make_surfels(moved, num_threads=args.num_threads)
    tgt = make_surfels(target, num_threads=args.num_threads)
    t_surfels = time.perf_counter() - t0
    result = register(src, tgt, model=model, num_threads=args.num_threads)
    total = time.perf_counter() - t0
    re = rotation_error_deg(result.transformation[:3, :3], T_gt[:3, :3])
    te = translation_error_m(result.transformation[:3, 3], T_gt[:3, 3])
    net_re = rotation_error_deg(result.network_transformation[:3, :3], T_gt[:3, :3])
    lines.append(
        f"register  simulated HDL-64E pair (scene seed 0, not in any training split), "
        f"{np.linalg.norm(T_sim[:3, 3]):.1f} m apart, source turned {args.rotation_deg:g} deg more"
    )
    lines.append(
        f"          RE {re:.3f} deg, TE {te * 100:.2f} cm (network alone: RE {net_re:.1f} deg), "
        f"fitness {result.fitness:.3f}, hypothesis {result.hypothesis}"
    )
    stages = {"make_surfels x2": t_surfels, **result.timings}
    stages.pop("total", None)
    lines.append(
        "timing    "
        + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in stages.items())
        + f", total {total * 1e3:.0f} ms"
    )
    plot_registration(
        moved,
        target,
        result.transformation,
        args.registration_output,
        T_gt=T_gt,
        title=f"surfelcore.register: RE {re:.2f} deg, TE {te * 100:.1f} cm",
        method="surfelcore",
    )
    lines.append(f"figure    {args.registration_output}")


def _figure(s, path: Path) -> None:  # noqa: ANN001 (Surfels)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    xy = s.positions[:, :2]
    inten = s.intensity if s.intensity is not None else np.ones(len(s))
    # The view is the 99th-percentile extent of the surfels (a few far returns would otherwise
    # leave most of each panel empty), square, with a 5 % margin.
    half = 1.05 * float(np.percentile(np.abs(xy).max(axis=1), 99))
    panels = [
        ("intensity", dict(c=inten, cmap="viridis"), "black"),
        ("normals as RGB", dict(c=np.clip(0.5 * (s.normals + 1.0), 0, 1)), "black"),
        # a grey scale needs a background outside it: pale yellow is neither black nor white
        (
            "radius eps (black 0: certain, white 1)",
            dict(c=s.radii, cmap="gray", vmin=0, vmax=1),
            "#f3e7b3",
        ),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.8), layout="constrained")
    for ax, (title, kw, background) in zip(axes, panels, strict=True):
        points = ax.scatter(xy[:, 0], xy[:, 1], s=0.6, linewidths=0, **kw)
        ax.set_title(title)
        ax.set_aspect("equal")
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_facecolor(background)
        if "cmap" in kw:
            fig.colorbar(points, ax=ax, shrink=0.8, pad=0.01)
    fig.suptitle(f"surfelcore: {len(s):,} surfels (top view)", fontsize="x-large")
    fig.savefig(path, dpi=110, bbox_inches="tight", pad_inches=0.1)
    plt.close(fig)
