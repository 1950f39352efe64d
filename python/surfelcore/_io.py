"""Point cloud readers: KITTI .bin, .npy, and .pcd/.ply through PCL (loaded on first use)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def read_points(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a point cloud file.

    Supported: KITTI ``.bin`` (little-endian float32 x, y, z, intensity), ``.npy`` ((N, 3) or
    (N, 4)), ``.pcd`` and ``.ply`` (PCL's readers; an ``intensity`` field is used when present).

    Returns
    -------
    points : (N, 3) float32 or float64
    intensity : (N,) or None
        None when the file has no intensity.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"path: no such file: {p}")
    suffix = p.suffix.lower()
    if suffix == ".bin":
        raw = np.fromfile(p, dtype="<f4")
        if raw.size % 4:
            raise ValueError(f"path: {p} is not a KITTI .bin file (size is not a multiple of 16 bytes)")
        raw = raw.reshape(-1, 4)
        return np.ascontiguousarray(raw[:, :3]), np.ascontiguousarray(raw[:, 3])
    if suffix == ".npy":
        arr = np.load(p, allow_pickle=False)
        if arr.ndim != 2 or arr.shape[1] not in (3, 4):
            raise ValueError(f"path: {p} must hold an (N, 3) or (N, 4) array, got {arr.shape}")
        return (arr[:, :3], arr[:, 3]) if arr.shape[1] == 4 else (arr, None)
    if suffix in (".pcd", ".ply"):
        from . import _pcl  # pulls in PCL, VTK and Boost: only when such a file is read

        reader = _pcl.read_pcd if suffix == ".pcd" else _pcl.read_ply
        return reader(str(p))
    raise ValueError(f"path: unsupported file type {suffix!r} (use .bin, .npy, .pcd or .ply)")
