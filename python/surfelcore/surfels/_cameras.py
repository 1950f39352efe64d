"""Virtual perspective cameras that define theta and the depth of the surfel radius."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..config import SURFEL_DEFAULTS
from ._validation import _as_numeric_array, integer, number_in

_MIN_FOV_DEG = 1e-3
"""Narrowest camera cone (degrees)."""
_MAX_RING_CAMERAS = 3600
"""Most cameras of a ring (one per 0.1 degree)."""


@dataclass(frozen=True)
class Camera:
    """A virtual perspective camera at the sensor origin.

    Parameters
    ----------
    axis : (3,) array_like
        Principal axis in the sensor frame; normalised on construction.
    fov_deg : float
        Full opening angle of the cone it sees, in degrees, in (0, 180). A ray at angle
        theta <= fov_deg / 2 from the axis is seen; others are not (their radius is 1).
    """

    axis: tuple[float, float, float]
    fov_deg: float

    def __post_init__(self) -> None:
        axis = _as_numeric_array(self.axis, "axis").astype(np.float64)
        if axis.shape != (3,) or not np.all(np.isfinite(axis)) or not np.any(axis):
            raise ValueError(f"axis must be a finite non-zero 3-vector, got {self.axis!r}")
        with np.errstate(over="ignore", under="ignore"):
            norm = float(np.linalg.norm(axis))
        if not 1e-150 < norm < 1e150:
            # (1e308, 1e308, 0) overflowed to an axis of zeros, (1e-200, 1e-200, 0) underflowed
            # to "zero": scale by the largest component first (only there, so that every other
            # axis keeps its bits).
            axis = axis / np.abs(axis).max()
            norm = float(np.linalg.norm(axis))
        # A lower bound above 0: 5e-324 degrees gave a half angle of 0.
        fov = number_in(self.fov_deg, "fov_deg", _MIN_FOV_DEG, 180.0, high_included=False)
        axis = axis / norm
        object.__setattr__(self, "axis", tuple(float(a) for a in axis))
        object.__setattr__(self, "fov_deg", fov)

    @property
    def half_fov(self) -> float:
        """Half opening angle in radians."""
        return math.radians(self.fov_deg) / 2.0


def ring_cameras(
    n: int = SURFEL_DEFAULTS.ring_cameras, fov_deg: float = SURFEL_DEFAULTS.ring_fov_deg
) -> list[Camera]:
    """``n`` horizontal cameras at azimuths 0, 360/n, ... degrees about the sensor's z axis.

    The default (``SurfelConfig.ring_cameras`` = 4 cameras, ``ring_fov_deg`` = 120-degree
    cones) covers every LiDAR ray within +-45 degrees of the horizon: the ring the surfel radius
    uses for a 360-degree scanner.
    """
    n = integer(n, "n", 1, _MAX_RING_CAMERAS)  # 2**31 - 1 took hours and hundreds of GB
    return [
        Camera((math.cos(2 * math.pi * i / n), math.sin(2 * math.pi * i / n), 0.0), fov_deg)
        for i in range(n)
    ]


def front_camera(fov_deg: float = 90.0) -> list[Camera]:
    """The paper's single forward-looking camera (axis +x, the vehicle's heading in KITTI)."""
    return [Camera((1.0, 0.0, 0.0), fov_deg)]


def check_intrinsics(K: object) -> np.ndarray:
    """``K`` as a (3, 3) float64 pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], or a
    TypeError/ValueError naming K (a NaN focal length used to surface as "fov_deg must be
    positive", a wrong shape as an IndexError)."""
    K = _as_numeric_array(K, "K").astype(np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be a 3x3 pinhole matrix, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError("K must be finite (it holds NaN or Inf)")
    fx, fy = K[0, 0], K[1, 1]
    if not (fx > 0 and fy > 0):
        raise ValueError(f"K must have positive focal lengths, got fx={fx:g}, fy={fy:g}")
    # The back-projection uses fx, fy, cx, cy only: a skew or a last row other than (0, 0, 1)
    # would be ignored silently, so it is refused.
    if abs(K[0, 1]) > 1e-9 * fx or K[1, 0] != 0 or np.abs(K[2] - [0.0, 0.0, 1.0]).max() > 1e-9:
        raise ValueError(
            f"K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew), got {K.tolist()}"
        )
    return K


def pinhole_camera(K: object, width: int, height: int) -> list[Camera]:
    """The real camera of a depth image: axis +z, opening angle reaching the image corners
    (at least the narrowest cone a Camera has, 0.001 degrees: a longer lens's image lies inside
    it)."""
    K = check_intrinsics(K)
    width, height = integer(width, "width", 1), integer(height, "height", 1)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    corners = [(u, v) for u in (-0.5, width - 0.5) for v in (-0.5, height - 0.5)]
    half = max(math.atan(math.hypot((u - cx) / fx, (v - cy) / fy)) for u, v in corners)
    fov = min(max(math.degrees(2 * half) * 1.0001, _MIN_FOV_DEG), 179.9)
    return [Camera((0.0, 0.0, 1.0), fov)]


def camera_arrays(cameras: Sequence[Camera]) -> tuple[np.ndarray, np.ndarray]:
    """(C, 3) axes and (C,) half angles, as the core takes them."""
    if isinstance(cameras, Camera):
        cameras = [cameras]
    message = "cameras must be a non-empty sequence of surfelcore.Camera"
    try:
        cameras = list(cameras)
    except TypeError:  # cameras=5 said "'int' object is not iterable"
        raise TypeError(f"{message}, got {type(cameras).__name__}") from None
    if not cameras or not all(isinstance(c, Camera) for c in cameras):
        raise TypeError(message)
    axes = np.array([c.axis for c in cameras], dtype=np.float64)
    half = np.array([c.half_fov for c in cameras], dtype=np.float64)
    return axes, half
