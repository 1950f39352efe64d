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
            raise ValueError(
                f"path: {p} is not a KITTI .bin file (size is not a multiple of 16 bytes)"
            )
        raw = raw.reshape(-1, 4)
        return np.ascontiguousarray(raw[:, :3]), np.ascontiguousarray(raw[:, 3])
    if suffix == ".npy":
        arr = np.load(p, allow_pickle=False)
        if arr.ndim != 2 or arr.shape[1] not in (3, 4):
            raise ValueError(f"path: {p} must hold an (N, 3) or (N, 4) array, got {arr.shape}")
        return (arr[:, :3], arr[:, 3]) if arr.shape[1] == 4 else (arr, None)
    if suffix in (".pcd", ".ply"):
        # PCL's readers crash the process on some malformed files (a text file named .pcd
        # segfaults PCL 1.13), so the header is checked here before PCL sees the file.
        (_check_pcd_header if suffix == ".pcd" else _check_ply_header)(p)
        from . import _pcl  # pulls in PCL, VTK and Boost: only when such a file is read

        reader = _pcl.read_pcd if suffix == ".pcd" else _pcl.read_ply
        return reader(str(p))
    raise ValueError(f"path: unsupported file type {suffix!r} (use .bin, .npy, .pcd or .ply)")


def _header_lines(path: Path, end_marker: str, kind: str) -> list[list[str]]:
    lines: list[list[str]] = []
    with open(path, "rb") as f:
        for _ in range(64):
            raw = f.readline(4096)
            if not raw:
                break
            words = raw.decode("ascii", errors="replace").split()
            if words and not words[0].startswith("#"):
                lines.append(words)
                if words[0].lower() == end_marker:
                    return lines
    raise ValueError(f"path: cannot read {kind} file {path}: no {end_marker.upper()} line")


def _check_pcd_header(path: Path) -> None:
    fields = {w[0].upper(): w[1:] for w in _header_lines(path, "data", "PCD")}
    needed = ("FIELDS", "SIZE", "TYPE", "WIDTH", "POINTS", "DATA")
    missing = [k for k in needed if not fields.get(k)]
    if missing:
        raise ValueError(f"path: cannot read PCD file {path}: header lacks {', '.join(missing)}")
    if not {"x", "y", "z"} <= set(fields["FIELDS"]):
        raise ValueError(f"path: cannot read PCD file {path}: no x, y, z fields")
    if not fields["POINTS"][0].isdigit() or int(fields["POINTS"][0]) <= 0:
        raise ValueError(f"path: cannot read PCD file {path}: no points")
    if len(fields["SIZE"]) != len(fields["FIELDS"]) or len(fields["TYPE"]) != len(fields["FIELDS"]):
        raise ValueError(f"path: cannot read PCD file {path}: FIELDS/SIZE/TYPE disagree")


def _check_ply_header(path: Path) -> None:
    lines = _header_lines(path, "end_header", "PLY")
    if lines[0] != ["ply"] or len(lines) < 2 or lines[1][0] != "format":
        raise ValueError(f"path: cannot read PLY file {path}: not a PLY header")
    vertex = [w for w in lines if w[:2] == ["element", "vertex"]]
    if not vertex or len(vertex[0]) < 3 or not vertex[0][2].isdigit() or int(vertex[0][2]) <= 0:
        raise ValueError(f"path: cannot read PLY file {path}: no vertices")
    props = {w[-1] for w in lines if w[0] == "property"}
    if not {"x", "y", "z"} <= props:
        raise ValueError(f"path: cannot read PLY file {path}: no x, y, z properties")
