"""The Pair record shared by every pair source (simulated, KITTI, perturbed, shared real scans)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

SCALES = ("outdoor", "indoor")


def check_pose(T: object, name: str = "T") -> np.ndarray:
    """A finite rigid (4, 4) float64 pose, or ValueError naming ``name``."""
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite 4x4 matrix, got shape {arr.shape}")
    R = arr[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) <= 0:
        raise ValueError(f"{name} must be rigid (orthonormal rotation, det +1)")
    if not np.allclose(arr[3], [0, 0, 0, 1]):
        raise ValueError(f"{name} must have the bottom row (0, 0, 0, 1)")
    return arr


def as_scan(points: object, name: str) -> np.ndarray:
    """(N, 4) float32 x, y, z, intensity; an (N, 3) input gets a zero intensity column."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] not in (3, 4) or len(arr) == 0:
        raise ValueError(f"{name} must be a non-empty (N, 3) or (N, 4) array, got {arr.shape}")
    if arr.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be numeric, got dtype {arr.dtype}")
    if arr.shape[1] == 3:
        arr = np.column_stack([arr, np.zeros(len(arr))])
    return np.ascontiguousarray(arr, dtype=np.float32)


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


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 pose to the xyz columns of (N, 3+) points; extra columns are kept.

    Computed in float64; returned in the input's dtype.
    """
    p = np.asarray(points)
    xyz = p[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    out = p.copy()
    out[:, :3] = xyz
    return out
