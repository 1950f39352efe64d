"""Vehicle trajectories: a planar path draped on the ground, with exact poses."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..surfels._validation import _real, number_in

GroundFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


_MAX_FRAMES = 1_000_000
"""Frames Trajectory.frames returns at most (a millimetre apart on a 1 km path)."""


class Trajectory:
    """A drive along a 2-D path on the ground; poses are exact functions of the arc length.

    Parameters
    ----------
    xy : (P, 2) float64
        Densely sampled path in world coordinates (metres), in driving order.
    ground : callable
        ``ground(x, y) -> z``: road surface height (metres), vectorised.
    sway_deg : (2,) float
        Amplitudes of a smooth roll and pitch oscillation of the body (degrees).
    sway_phase : (2,) float
        Phases of that oscillation (radians).
    sway_wavelength : float
        Wavelength of the oscillation along the path (metres).
    """

    def __init__(
        self,
        xy: np.ndarray,
        ground: GroundFn,
        sway_deg: tuple[float, float] = (0.0, 0.0),
        sway_phase: tuple[float, float] = (0.0, 0.0),
        sway_wavelength: float = 23.0,
    ) -> None:
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 2:
            raise ValueError(f"xy must have shape (P, 2) with P >= 2, got {xy.shape}")
        if not np.all(np.isfinite(xy)):
            raise ValueError("xy must be finite")
        step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        if not np.any(step > 1e-9):  # all one point: an IndexError further down
            raise ValueError("xy must hold at least two distinct points")
        # by name: "1" was Python's bare "must be real number, not str"
        wavelength = _real(sway_wavelength, "sway_wavelength")
        if not (math.isfinite(wavelength) and wavelength > 0):  # ZeroDivisionError
            raise ValueError(f"sway_wavelength must be positive and finite, got {sway_wavelength}")
        # NaN or Inf gave NaN poses without a word, a bare number an IndexError in pose()
        sway = _pair(sway_deg, "sway_deg")
        phase = _pair(sway_phase, "sway_phase")
        keep = np.concatenate([[True], step > 1e-9])
        self.xy = xy[keep]
        self.s = np.concatenate([[0.0], np.cumsum(step[step > 1e-9])])
        d = np.gradient(self.xy, self.s, axis=0)
        self._heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        self._ground = ground
        self._sway = np.deg2rad(sway)
        self._phase = phase
        self._wavelength = wavelength

    @property
    def length(self) -> float:
        """Path length in metres."""
        return float(self.s[-1])

    def position_xy(self, s: float | np.ndarray) -> np.ndarray:
        """(..., 2) planar position at arc length ``s`` (clipped to the path)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        return np.stack(
            [np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])], -1
        )

    def heading(self, s: float) -> float:
        """Yaw of the path's tangent at arc length ``s`` (radians, unwrapped)."""
        return float(np.interp(float(np.clip(s, 0.0, self.length)), self.s, self._heading))

    def pose(self, s: float, height: float = 1.73) -> np.ndarray:
        """Sensor pose ``T_world_sensor`` (4, 4) float64 at arc length ``s`` (metres).

        The sensor sits ``height`` metres above the road; its z axis follows the ground normal
        (so slope gives pitch and roll) tilted by the body sway, its x axis points along the path.
        """
        s = float(s)
        if not math.isfinite(s):  # a NaN pose otherwise
            raise ValueError(f"s must be finite, got {s}")
        height = number_in(height, "height", -math.inf)  # NaN: a NaN pose as well
        s = min(max(s, 0.0), self.length)
        x, y = self.position_xy(s)
        yaw = float(np.interp(s, self.s, self._heading))
        e = 0.25  # finite-difference step for the ground gradient (m)
        gx = (
            self._ground(np.array([x + e]), np.array([y]))
            - self._ground(np.array([x - e]), np.array([y]))
        )[0] / (2 * e)
        gy = (
            self._ground(np.array([x]), np.array([y + e]))
            - self._ground(np.array([x]), np.array([y - e]))
        )[0] / (2 * e)
        z = float(self._ground(np.array([x]), np.array([y]))[0]) + height
        normal = np.array([-gx, -gy, 1.0])
        normal /= np.linalg.norm(normal)
        forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        forward -= normal * forward.dot(normal)
        forward /= np.linalg.norm(forward)
        R = np.column_stack([forward, np.cross(normal, forward), normal])
        w = 2 * np.pi * s / self._wavelength
        roll = self._sway[0] * np.sin(w + self._phase[0])
        pitch = self._sway[1] * np.sin(0.71 * w + self._phase[1])
        T = np.eye(4)
        T[:3, :3] = R @ _rot_y(pitch) @ _rot_x(roll)
        T[:3, 3] = (x, y, z)
        return T

    def poses(self, s: np.ndarray, height: float = 1.73) -> np.ndarray:
        """(K, 4, 4) poses at the arc lengths ``s``."""
        return np.stack([self.pose(float(v), height) for v in np.atleast_1d(s)])

    def frames(self, spacing: float, start: float = 0.0) -> np.ndarray:
        """Arc lengths of scans taken every ``spacing`` metres from ``start`` to the end."""
        # by name: start=NaN or Inf was NumPy's "arange: cannot compute length", spacing="1" a
        # bare '>' TypeError, and a start before the path repeated its first pose (clamped)
        spacing = _real(spacing, "spacing")
        if not spacing > 0:
            raise ValueError(f"spacing must be positive, got {spacing}")
        start = number_in(start, "start", 0.0, self.length)
        if (self.length - start) / spacing > _MAX_FRAMES:  # 1e-12 m asked for 484 TiB
            raise ValueError(
                f"spacing {spacing} m gives more than {_MAX_FRAMES} frames on a "
                f"{self.length:.1f} m path"
            )
        return np.arange(start, self.length + 1e-9, spacing)


def _pair(value: object, name: str) -> np.ndarray:
    """``value`` as two finite floats, (2,) float64, or an error naming ``name``."""
    if isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be two numbers, got {value!r}")
    try:
        arr = np.asarray(value)
    except Exception:  # ragged lists and the like
        raise TypeError(f"{name} must be two numbers, got {value!r}") from None
    if arr.dtype.kind not in "fiu":  # bool, complex, object, str
        raise TypeError(f"{name} must be two numbers, got {value!r}")
    if arr.shape != (2,):
        raise ValueError(f"{name} must be two numbers (roll, pitch), got shape {arr.shape}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])
