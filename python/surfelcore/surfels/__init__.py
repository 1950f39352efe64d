"""Surfels: the container, their extraction from scans and depth images, the virtual cameras of
the radius model, surfel files, and the core's stages (voxel grid, k-NN, farthest-point sampling).

NumPy only: everything here runs in the C++ core (``surfelcore._core``).
"""

from __future__ import annotations

from ._cameras import (
    SPIN_TOLERANCE,
    Camera,
    front_camera,
    pinhole_camera,
    ring_cameras,
    scan_camera_arrays,
    spin_axis,
)
from ._files import SURFEL_SUFFIXES, read_surfels, write_surfels
from ._make import (
    as_surfels,
    farthest_point_sampling,
    intensity_scale_for,
    knn_search,
    make_surfels,
    make_surfels_from_depth,
    voxel_downsample,
)
from ._surfels import Surfels

__all__ = [
    "SPIN_TOLERANCE",
    "SURFEL_SUFFIXES",
    "Camera",
    "Surfels",
    "as_surfels",
    "farthest_point_sampling",
    "front_camera",
    "intensity_scale_for",
    "knn_search",
    "make_surfels",
    "make_surfels_from_depth",
    "pinhole_camera",
    "read_surfels",
    "ring_cameras",
    "scan_camera_arrays",
    "spin_axis",
    "voxel_downsample",
    "write_surfels",
]
