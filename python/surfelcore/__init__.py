"""surfelcore: fast CPU surfels from LiDAR scans and depth maps, and SE(3)-equivariant registration.

The front door is :func:`make_surfels`. The registration network lives in :mod:`surfelcore.nn`
and is imported (with torch) only when used.
"""

from __future__ import annotations

from typing import Any

from . import _fork  # noqa: F401  (registers the fork hook: one thread in forked children)
from ._core import build_info as _build_info
from .io import read_points
from .surfels import (
    Camera,
    Surfels,
    farthest_point_sampling,
    front_camera,
    intensity_scale_for,
    knn_search,
    make_surfels,
    make_surfels_from_depth,
    pinhole_camera,
    read_surfels,
    ring_cameras,
    voxel_downsample,
    write_surfels,
)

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
    "read_surfels",
    "ring_cameras",
    "voxel_downsample",
    "write_surfels",
]

# Resolved on first access: the registration (its module graph) and the checkpoints (torch).
_LAZY = {
    "register": (".registration", "register", ("torch", "scipy")),
    "RegistrationResult": (".registration", "RegistrationResult", ()),
    "refine_pose": (".registration", "refine_pose", ()),
    "RefineResult": (".registration", "RefineResult", ()),
    "load_model": (".nn", "load_model", ("torch",)),
    "save_model": (".nn", "save_model", ("torch",)),
}
_SUBPACKAGES = ("cli", "data", "eval", "geometry", "nn", "registration", "sim", "surfels", "train")


def build_info() -> dict[str, Any]:
    """Version, OpenMP version (0: off), max threads, build type and compiler of the core."""
    return dict(_build_info())


def __getattr__(name: str) -> Any:
    import importlib

    if name in _LAZY:
        from ._extras import require

        module, attr, needs = _LAZY[name]
        if needs:
            require(*needs, feature=f"surfelcore.{name}")
        value = getattr(importlib.import_module(module, __name__), attr)
        globals()[name] = value
        return value
    if name in _SUBPACKAGES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'surfelcore' has no attribute {name!r}")
