"""surfelcore: fast CPU surfels from LiDAR scans and depth maps, and SE(3)-equivariant registration.

The front door is :func:`make_surfels`. The registration network lives in :mod:`surfelcore.nn`
and is imported (with torch) only when used.
"""

from __future__ import annotations

from typing import Any

from . import _fork  # noqa: F401  (registers the fork hook: one thread in forked children)
from ._cameras import Camera, front_camera, pinhole_camera, ring_cameras
from ._core import build_info as _build_info
from ._io import read_points
from ._preprocess import (
    farthest_point_sampling,
    intensity_scale_for,
    knn_search,
    make_surfels,
    make_surfels_from_depth,
    voxel_downsample,
)
from ._surfels import Surfels

# One source: pyproject.toml, compiled into the core by CMake.
__version__: str = _build_info()["version"]

__all__ = [
    "Camera",
    "Surfels",
    "__version__",
    "build_info",
    "farthest_point_sampling",
    "front_camera",
    "intensity_scale_for",
    "knn_search",
    "make_surfels",
    "make_surfels_from_depth",
    "pinhole_camera",
    "read_points",
    "ring_cameras",
    "voxel_downsample",
]

# Names that need torch (or other heavy imports): resolved on first access.
_LAZY = {
    "register": ("._register", "register"),
    "RegistrationResult": ("._register", "RegistrationResult"),
    "load_model": ("._model_io", "load_model"),
    "save_model": ("._model_io", "save_model"),
    "refine_pose": ("._refine", "refine_pose"),
    "RefineResult": ("._refine", "RefineResult"),
}


def build_info() -> dict[str, Any]:
    """Version, OpenMP version (0: off), max threads, build type and compiler of the core."""
    return dict(_build_info())


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        from ._extras import require

        require("torch", "scipy", feature=f"surfelcore.{name}")

        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module, __name__), attr)
        globals()[name] = value
        return value
    if name in ("nn", "sim", "data", "eval"):
        import importlib

        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'surfelcore' has no attribute {name!r}")
