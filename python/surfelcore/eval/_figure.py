"""Top-view figure of a pair before and after registration."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..surfels._validation import finite_xyz, integer, positive_float, rigid_pose
from ..surfels._validation import seed as checked_seed

SOURCE_COLOUR = "#ff7f0e"
"""Source points (orange)."""
TARGET_COLOUR = "#1f77b4"
"""Target points (blue)."""


def _drawn_xyz(value: object, name: str) -> np.ndarray:
    """The finite rows' xyz as float64 (NaN rows are not drawn), at least one of them."""
    xyz = finite_xyz(value, name).astype(np.float64)
    if len(xyz) == 0:
        raise ValueError(f"{name} has no finite point to draw")
    return xyz


POSE_ATOL = 1e-4
"""Rigidity tolerance of the drawn poses: a NaN or a scaled matrix would draw an empty or a
silently wrong panel; file and float32 round-off (eval's JSON poses) pass."""


def _subsample(points: np.ndarray, limit: int, seed: int) -> np.ndarray:
    if len(points) <= limit:
        return points
    idx = np.random.default_rng(seed).choice(len(points), limit, replace=False)
    return points[np.sort(idx)]


def plot_registration(
    source: np.ndarray,
    target: np.ndarray,
    T_est: np.ndarray,
    path: str | os.PathLike[str],
    *,
    T_gt: np.ndarray | None = None,
    title: str = "",
    method: str = "estimate",
    max_points: int = 40_000,
    extent: float | None = None,
    seed: int = 0,
) -> Path:
    """Write a PNG: the target (blue) and the source (orange) seen from above, in the target frame.

    Panels: "before" (source as given, identity), "after" (source moved by ``T_est``), and
    "reference" (by ``T_gt``) when given.

    Parameters
    ----------
    source, target : (N, 3+) float
        Points in their own frames (metres).
    T_est : (4, 4) float
        Estimated ``p_target = T @ p_source``.
    path : path
        PNG to write (folders are created).
    T_gt : (4, 4) float, optional
    title, method : str
        Figure title; the method's name for the "after" panel.
    max_points : int
        Random subsample per cloud (seeded) to keep the file small; at least 1.
    extent : float or None
        Half-width of the view around the target origin (metres, positive); None: fit the
        target's points (their 99th-percentile distance along x or y, plus 5 %), so no panel
        is mostly empty margin.
    seed : int
        Of the subsample.

    Rows holding NaN or Inf (an organised scan's missing returns) are not drawn.

    Returns
    -------
    Path

    Raises
    ------
    TypeError, ValueError
        Naming the argument: points that are not (N, 3+) numbers or hold no finite row, a pose
        that is not a finite rigid 4x4 matrix, a non-positive ``max_points`` or ``extent``.
    """
    # Every argument before matplotlib: a bad one fails before any drawing, naming itself.
    max_points = integer(max_points, "max_points", 1, 2**63 - 1)
    seed = checked_seed(seed)
    if extent is not None:
        extent = positive_float(extent, "extent")
    src = _subsample(_drawn_xyz(source, "source"), max_points, seed)
    tgt = _subsample(_drawn_xyz(target, "target"), max_points, seed + 1)
    panels = [
        ("before (identity)", np.eye(4)),
        (f"after: {method}", rigid_pose(T_est, "T_est", POSE_ATOL)),
    ]
    if T_gt is not None:
        panels.append(("reference pose", rigid_pose(T_gt, "T_gt", POSE_ATOL)))
    if extent is None:
        # a target all at its origin has no spread to fit: a metre either side
        extent = 1.05 * float(np.percentile(np.abs(tgt[:, :2]).max(axis=1), 99)) or 1.0

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 6.0), layout="constrained")
    for ax, (label, T) in zip(np.atleast_1d(axes), panels, strict=True):
        moved = src @ T[:3, :3].T + T[:3, 3]
        ax.scatter(tgt[:, 0], tgt[:, 1], s=0.3, c=TARGET_COLOUR, linewidths=0, label="target")
        ax.scatter(moved[:, 0], moved[:, 1], s=0.3, c=SOURCE_COLOUR, linewidths=0, label="source")
        ax.set_title(label)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        if extent is not None:
            ax.set_xlim(-extent, extent)
            ax.set_ylim(-extent, extent)
        ax.legend(loc="upper right", markerscale=15)
    if title:
        # a suptitle under constrained layout gets its own row; bbox "tight" keeps the labels
        fig.suptitle(title, fontsize="x-large")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    # The format given: without one matplotlib wrote "<path>.png" for a path without a suffix,
    # not the path this returns ("/tmp" became /tmp.png). The suffix's own when matplotlib
    # writes it (a fixed "png" put PNG bytes into x.pdf and x.svg), else PNG.
    suffix = out.suffix.lower().lstrip(".")
    fmt = suffix if suffix in fig.canvas.get_supported_filetypes() else "png"
    fig.savefig(out, format=fmt, dpi=100, bbox_inches="tight", pad_inches=0.1)
    plt.close(fig)
    return out
