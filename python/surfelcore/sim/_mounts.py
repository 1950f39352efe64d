"""How the sensor is carried: upright on a car, tilted on a fixed bracket, or hand-held.

A mount turns the carrier's pose (x along the path, z along the ground normal, at the mount
height) into the sensor's pose: ``pose_sensor = pose_carrier @ [R_mount, 0; 0, 1]`` with

``R_mount = Rz(yaw) @ Ry(pitch) @ Rx(roll)``

(fixed roll / pitch / yaw of the bracket, plus, for hand-held mounts, a random tilt about a
random horizontal axis drawn per scan). Positive pitch turns the sensor's x axis down towards
the ground, positive roll turns its y axis up.
"""

from __future__ import annotations

import dataclasses
import numbers
from dataclasses import dataclass

import numpy as np

from ..surfels._validation import _real, ordered_floats, shown_sequence

MAX_MOUNT_HEIGHT = 100.0
"""Highest sensor above its carrier's ground (m): the scenes are tens of metres tall, and from
1 km up a scan held no return at all (an empty pair, without a word)."""


def rot_x(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about x."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about y."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about z."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation by ``angle`` radians about the (normalised) ``axis``."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


@dataclass(frozen=True)
class Mount:
    """A sensor mount.

    Attributes
    ----------
    name : str
        Identifier (see :data:`MOUNTS`).
    roll_deg, pitch_deg, yaw_deg : float
        Fixed bracket angles (degrees); positive pitch points the sensor's x axis down.
    height : float or None
        Height of the optical centre above the ground (metres); None: the sensor's
        ``mount_height`` (1.73 m for every built-in sensor, the KITTI car).
    height_range : (float, float) or None
        Hand-held: the height is drawn uniformly in this range per scan (overrides ``height``).
    max_tilt_deg : float
        Hand-held: an extra tilt, uniform in [0, max_tilt_deg], about a horizontal axis of
        uniform direction, drawn per scan (0: none).
    yaw_jitter_deg : float
        Hand-held: extra yaw, uniform in [-yaw_jitter_deg, yaw_jitter_deg], per scan.
    max_rate_deg_s : float
        Hand-held: largest angular rate (deg/s) of the sensor during a sweep; with motion
        distortion the sensor turns by up to ``max_rate_deg_s / rate_hz`` over one revolution.
    occluded_deg : float
        Width of the azimuth sector behind the sensor (centred on -x) blocked by the person
        carrying it (degrees; 0: none). Those rays return nothing.
    """

    name: str
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    height: float | None = None
    height_range: tuple[float, float] | None = None
    max_tilt_deg: float = 0.0
    yaw_jitter_deg: float = 0.0
    max_rate_deg_s: float = 0.0
    occluded_deg: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:  # None reached the pairs' meta
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("name", "height_range") or (f.name == "height" and v is None):
                continue
            # pitch_deg="30" was numpy's "ufunc 'isfinite' not supported"
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise TypeError(f"{f.name} must be a number, got {v!r}")
            # as a float: 2**70 failed in np.isfinite (a Python int beyond int64)
            object.__setattr__(self, f.name, _real(v, f.name))
        for f in ("roll_deg", "pitch_deg", "yaw_deg"):
            v = getattr(self, f)
            if not np.isfinite(v) or abs(v) > 180.0:
                raise ValueError(f"{f} must be a finite angle in [-180, 180], got {v}")
        for f in ("max_tilt_deg", "yaw_jitter_deg", "max_rate_deg_s", "occluded_deg"):
            v = getattr(self, f)
            if not np.isfinite(v) or v < 0 or v > 180.0:
                raise ValueError(f"{f} must lie in [0, 180], got {v}")
        if self.height is not None and not (
            np.isfinite(self.height) and 0 < self.height <= MAX_MOUNT_HEIGHT
        ):
            raise ValueError(f"height must be in (0, {MAX_MOUNT_HEIGHT:g}] m, got {self.height}")
        if self.height_range is not None:
            # 1.5 was "'float' object is not iterable"
            shown = shown_sequence(self.height_range)
            message = f"height_range must be (lo, hi) metres, got {shown}"
            lo, hi = ordered_floats(self.height_range, message, 2)
            if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi <= MAX_MOUNT_HEIGHT):
                raise ValueError(
                    f"height_range must be 0 < lo <= hi <= {MAX_MOUNT_HEIGHT:g} m, got {shown}"
                )
            object.__setattr__(self, "height_range", (lo, hi))

    @property
    def blocked_sector_deg(self) -> tuple[float, float] | None:
        """``(180, occluded_deg)`` for :func:`cast_scan`, None when nothing is occluded."""
        return (180.0, float(self.occluded_deg)) if self.occluded_deg else None

    @property
    def is_random(self) -> bool:
        """True when the mount draws something per scan (hand-held)."""
        return bool(self.height_range or self.max_tilt_deg or self.yaw_jitter_deg)

    def replace(self, **changes: object) -> Mount:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def fixed_rotation(self) -> np.ndarray:
        """``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` of the bracket (3, 3) float64."""
        r, p, y = np.deg2rad([self.roll_deg, self.pitch_deg, self.yaw_deg])
        return rot_z(y) @ rot_y(p) @ rot_x(r)

    def draw(
        self, rng: np.random.Generator, default_height: float
    ) -> tuple[np.ndarray, float, np.ndarray]:
        """One scan's mount: rotation (3, 3), height (m) and angular velocity (3,) in rad/s.

        Always consumes the same number of draws from ``rng`` (deterministic streams).
        """
        u = rng.random(6)
        R = self.fixed_rotation()
        if self.max_tilt_deg:
            phi = 2 * np.pi * u[0]
            tilt = np.deg2rad(self.max_tilt_deg) * u[1]
            R = axis_angle(np.array([np.cos(phi), np.sin(phi), 0.0]), tilt) @ R
        if self.yaw_jitter_deg:
            R = rot_z(np.deg2rad(self.yaw_jitter_deg) * (2 * u[2] - 1)) @ R
        if self.height_range is not None:
            height = self.height_range[0] + (self.height_range[1] - self.height_range[0]) * u[3]
        else:
            height = default_height if self.height is None else float(self.height)
        omega = np.zeros(3)
        if self.max_rate_deg_s:
            axis = rng.normal(size=3)
            omega = axis / np.linalg.norm(axis) * np.deg2rad(self.max_rate_deg_s) * u[4]
        else:
            rng.normal(size=3)
        return R, float(height), omega


MOUNTS: dict[str, Mount] = {
    m.name: m
    for m in (
        Mount("vehicle"),
        Mount("tilted_15", pitch_deg=15.0),
        Mount("tilted_30", pitch_deg=30.0),
        Mount("tilted_45", pitch_deg=45.0),
        Mount("rolled_20", roll_deg=20.0),
        Mount("backpack", pitch_deg=20.0, height=2.0, occluded_deg=60.0),
        Mount(
            "handheld",
            height_range=(1.1, 1.6),
            max_tilt_deg=40.0,
            yaw_jitter_deg=30.0,
            max_rate_deg_s=40.0,
            occluded_deg=90.0,
        ),
    )
}
"""Named mounts: ``vehicle`` (upright, the default), ``tilted_15/30/45`` (pitched down on a
fixed bracket), ``rolled_20``, ``backpack`` (pitched 20 deg, 2 m, the wearer's head hides 60 deg
behind), ``handheld`` (1.1-1.6 m, a random tilt up to 40 deg and yaw up to +-30 deg per scan,
turning up to 40 deg/s, the operator hides 90 deg behind)."""

MOUNT_NAMES: tuple[str, ...] = tuple(MOUNTS)


def get_mount(mount: str | Mount) -> Mount:
    """Resolve a mount name of :data:`MOUNT_NAMES`; a :class:`Mount` passes through."""
    if isinstance(mount, Mount):
        return mount
    if not isinstance(mount, str):
        raise TypeError(f"mount must be a name or a Mount, got {type(mount).__name__}")
    key = mount.lower().replace("-", "_")
    if key not in MOUNTS:
        raise ValueError(f"mount must be one of {list(MOUNT_NAMES)}, got {mount!r}")
    return MOUNTS[key]
