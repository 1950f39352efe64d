"""The Pair record shared by every pair source (simulated, KITTI, perturbed, shared real scans)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..geometry import check_pose
from ..surfels._validation import masked_as_missing, narrowed

SCALES = ("outdoor", "indoor")


def as_scan(points: object, name: str) -> np.ndarray:
    """(N, 4) float32 x, y, z, intensity; an (N, 3) input gets a zero intensity column. A
    masked entry (``numpy.ma``) is missing: NaN, as make_surfels reads it."""
    try:
        # masked_as_missing: np.asarray dropped the mask, and the hidden values were scored
        arr = np.asarray(masked_as_missing(points))
    except ValueError:  # ragged: NumPy's "inhomogeneous shape", naming nothing
        raise TypeError(f"{name} must be an (N, 3) or (N, 4) array of numbers") from None
    if arr.ndim != 2 or arr.shape[1] not in (3, 4) or len(arr) == 0:
        raise ValueError(f"{name} must be a non-empty (N, 3) or (N, 4) array, got {arr.shape}")
    if arr.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be numeric, got dtype {arr.dtype}")
    if arr.shape[1] == 3:
        arr = np.column_stack([arr, np.zeros(len(arr))])
    # finite float64 values beyond 3.4e38 became Inf without a word
    return np.ascontiguousarray(narrowed(arr, np.dtype(np.float32), name))


@dataclass(eq=False)
class Pair:
    """Two scans and the pose that aligns them.

    Attributes
    ----------
    name : str
        Unique, human-readable identifier (e.g. ``"sim-test-3000001-0042-0053"``).
    source, target : (N, 4), (M, 4) float32
        x, y, z (metres) and intensity, each in its own sensor frame.
    T : (4, 4) float64
        Reference pose, ``p_target = T @ p_source``.
    scale : {"outdoor", "indoor"}
        Which parameter profile suits the pair (LiDAR street scale or RGB-D room scale).
    meta : dict
        Provenance: dataset, frames, how ``T`` was obtained, perturbation level, ...
    """

    name: str
    source: np.ndarray
    target: np.ndarray
    T: np.ndarray
    scale: str = "outdoor"
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a str, got {type(self.name).__name__}")
        if not isinstance(self.meta, dict):  # read as a dict everywhere (pair.meta.get)
            raise TypeError(f"meta must be a dict, got {type(self.meta).__name__}")
        self.source = as_scan(self.source, "source")
        self.target = as_scan(self.target, "target")
        self.T = check_pose(self.T, "T")
        if self.scale not in SCALES:
            raise ValueError(f"scale must be one of {SCALES}, got {self.scale!r}")

    def __repr__(self) -> str:
        dist = float(np.linalg.norm(self.T[:3, 3]))
        return (
            f"Pair({self.name!r}, source={len(self.source)}, target={len(self.target)}, "
            f"|t|={dist:.2f} m, scale={self.scale!r})"
        )
