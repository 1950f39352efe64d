"""Virtual perspective cameras that define theta and the depth of the surfel radius."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..config import SURFEL_DEFAULTS
from ._validation import (
    MAX_RING_CAMERAS,
    MIN_FOV_DEG,
    _as_numeric_array,
    integer,
    number_in,
    points_and_intensity,
    vector3,
)

_MAX_PINHOLE_FOV_DEG = 179.9
"""Widest image a pinhole K may span (degrees): a wider one (focal lengths of a small fraction
of a pixel) puts its corner pixels' points thousands of depths to the side."""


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
        fov = number_in(self.fov_deg, "fov_deg", MIN_FOV_DEG, 180.0, high_included=False)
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
    n = integer(n, "n", 1, MAX_RING_CAMERAS)  # 2**31 - 1 took hours and hundreds of GB
    return [
        Camera((math.cos(2 * math.pi * i / n), math.sin(2 * math.pi * i / n), 0.0), fov_deg)
        for i in range(n)
    ]


# -- the ring of a scan that is not in its sensor frame -----------------------------------

_SPIN_RAYS = 1024
"""Rays (an even stride through the points) :func:`spin_axis` looks at."""
_SPIN_QUANTILE = 0.99
"""The band is the one that holds this share of the rays (1 %: motion blur, stray returns)."""
SPIN_TOLERANCE = 0.02
""":func:`scan_camera_arrays` turns the ring only when the frame's z axis needs a band wider by more
than this (in sin(elevation), about 1.2 degrees at the horizon): the frame is then not the
sensor's. Over the 120 raw scans of the first 60 simulated val pairs (every sim sensor and
mount, each in its sensor frame) z needed at most 0.008 more than the best axis found."""


def _hemisphere(n: int) -> np.ndarray:
    """``n`` near-uniform unit vectors with z > 0 (a Fibonacci lattice): axes up to sign."""
    i = np.arange(n) + 0.5
    z = i / n
    phi = math.pi * (1.0 + math.sqrt(5.0)) * i
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


_COARSE_AXES = _hemisphere(192)  # ~9 degrees apart
_COARSE_AXES32 = _COARSE_AXES.astype(np.float32)
_NEIGHBOURS = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)], dtype=np.float64)
_REFINE_STEPS_DEG = (5.0, 2.5, 1.25, 0.6, 0.3)


def _band(axes: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """|sin(elevation)| that ``_SPIN_QUANTILE`` of the unit ``rays`` stay within, per axis."""
    k = int(_SPIN_QUANTILE * (len(rays) - 1))
    # (axes, rays): each axis's row is contiguous for the partition. Broadcast products, not a
    # matrix product: two clouds' calls on two threads (register) serialised inside BLAS.
    rows = np.ascontiguousarray(rays.T)
    dots = axes[:, :1] * rows[0]
    dots += axes[:, 1:2] * rows[1]
    dots += axes[:, 2:] * rows[2]
    return np.partition(np.abs(dots, out=dots), k, axis=1)[:, k]


def _unit_rays(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    step = max(1, len(points) // _SPIN_RAYS)
    rays = np.asarray(points[::step, :3], dtype=np.float64) - origin
    rays = rays[np.isfinite(rays).all(axis=1)]
    norm = np.linalg.norm(rays, axis=1)
    keep = norm > 0  # (0, 0, 0) placeholders, the sensor itself
    return rays[keep] / norm[keep, None]


def spin_axis(
    points: np.ndarray, sensor_origin: Sequence[float] = (0.0, 0.0, 0.0)
) -> tuple[np.ndarray, float, float]:
    """The spin axis of a rotating LiDAR's scan, whatever frame its points are in.

    A rotating LiDAR sees every azimuth within its vertical field of view, so its rays fill a
    band about the plane normal to its spin axis, and about no other axis a band as thin
    (tilting the axis widens the band on one side for every elevation profile, symmetric or
    not). The axis is found as the one whose band holds 99 % of the rays with the smallest
    half-width: a coarse lattice of the hemisphere, then a local search down to 0.3 degrees.
    It uses the directions alone, so scene content does not pull it (the rays' second moment
    did, by up to 16 degrees on simulated hand-held scans), and a rotation of the points
    rotates it (the same rays are looked at). Over the first 60 simulated val pairs (120 scans,
    every sim sensor and mount) it lay within 0.95 degrees of the true axis for 95 % of them
    (at most 3.7 degrees), in the sensor frame and under random rotations; ~2 ms a scan.

    Parameters
    ----------
    points : (N, 3) or (N, 4) array_like
        Rows with NaN/Inf and (0, 0, 0) placeholders are ignored, as ``make_surfels`` does.
    sensor_origin : (3,) float
        Where the rays start.

    Returns
    -------
    axis : (3,) float64
        Unit vector, sign chosen with z >= 0.
    band : float
        Its band's half-width, as the sine of the elevation.
    z_band : float
        The band about the frame's own z axis (``band`` when the frame is the sensor's).
    """
    return _spin_axis(*_checked_scan(points, sensor_origin))


def _checked_scan(points: object, sensor_origin: object) -> tuple[np.ndarray, np.ndarray]:
    """``make_surfels``' checks of ``points`` (xyz view) and ``sensor_origin`` (float64)."""
    xyz, _ = points_and_intensity(points, None)
    return xyz, np.array(vector3(sensor_origin, "sensor_origin"))


def _spin_axis(xyz: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, float, float]:
    """:func:`spin_axis` of checked (N, 3) points and a float64 origin."""
    rays = _unit_rays(xyz, origin)
    z_axis = np.array([[0.0, 0.0, 1.0]])
    if len(rays) < 16:  # too few to say: the frame's own axis
        return z_axis[0], 1.0, 1.0
    # The lattice in float32 (its products took 3.5 ms in float64, 0.3 ms so): it only picks
    # the start of the local search below, which runs in float64.
    bands = _band(_COARSE_AXES32, rays.astype(np.float32))
    axis = _COARSE_AXES[int(np.argmin(bands))]
    width = float(_band(axis[None], rays)[0])
    for step in _REFINE_STEPS_DEG:
        u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)
        t = math.tan(math.radians(step))
        cand = axis + t * (_NEIGHBOURS[:, :1] * u + _NEIGHBOURS[:, 1:] * v)
        cand /= np.linalg.norm(cand, axis=1)[:, None]
        bands = _band(cand, rays)
        j = int(np.argmin(bands))
        if bands[j] < width:
            axis, width = cand[j], float(bands[j])
    z_band = float(_band(z_axis, rays)[0])
    return (axis if axis[2] >= 0 else -axis), width, z_band


def _rotation_from_z(axis: np.ndarray) -> np.ndarray:
    """The smallest rotation taking +z to the unit ``axis`` (z >= 0)."""
    c = float(axis[2])
    k = np.array([-axis[1], axis[0], 0.0])  # z x axis
    s = float(np.linalg.norm(k))
    if s < 1e-12:
        return np.eye(3)
    k /= s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def scan_camera_arrays(
    points: np.ndarray,
    sensor_origin: Sequence[float] = (0.0, 0.0, 0.0),
    cameras: Sequence[Camera] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The ring cameras' (C, 3) axes and (C,) half angles for a scan in any frame.

    A ring of cameras about the sensor's z axis models a rotating LiDAR in its own frame. The
    same scan rotated (a tilted copy, a source perturbed for a robustness study, a frame
    chosen by a map) keeps its rays but not their angles to that ring: rays more than ~45
    degrees off the ring get no camera (radius 1, no weight in the network) and theta changes
    for the others, so the radii, hence the network's input, depend on the frame. Here the ring
    is turned onto the scan's :func:`spin_axis` (the smallest rotation from z) whenever the
    frame's z axis needs a band wider by more than :data:`SPIN_TOLERANCE`; a scan in its
    sensor frame keeps the ring exactly, and so does a scan whose thinnest band is wider than
    the ring's widest camera reaches (no spin axis to turn to). ``cameras``: the ring (default
    ``ring_cameras()``), about the frame's z axis.
    """
    ring = camera_arrays(ring_cameras() if cameras is None else cameras)
    return _scan_ring(*_checked_scan(points, sensor_origin), ring)


def _scan_ring(
    xyz: np.ndarray, origin: np.ndarray, ring: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`scan_camera_arrays` of checked points, origin and ring arrays (make_surfels has
    checked them already)."""
    axis, width, z_width = _spin_axis(xyz, origin)
    # A band wider than the ring's widest camera sees is no rotating LiDAR's (a line scanner
    # turned about two axes fills most of the sphere): its thinnest band has no stable axis,
    # and no turn would let the ring see it.
    reach = math.sin(float(np.max(ring[1])))
    if z_width - width <= SPIN_TOLERANCE or width > reach:
        return ring
    turn = _rotation_from_z(axis)
    return ring[0] @ turn.T, ring[1]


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
    fov = image_fov_deg(K, width, height)
    return [Camera((0.0, 0.0, 1.0), min(max(fov * 1.0001, MIN_FOV_DEG), _MAX_PINHOLE_FOV_DEG))]


def image_fov_deg(K: object, width: int, height: int) -> float:
    """Full angle (degrees) between the optical axis of ``K`` and its image's farthest corner,
    doubled; ``ValueError`` naming K when that reaches 179.9 degrees (no pinhole lens does;
    the camera was clamped to that silently, and the corner points ran to 1e30 m, an error
    about ``points``)."""
    K = check_intrinsics(K)
    width, height = integer(width, "width", 1), integer(height, "height", 1)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    corners = [(u, v) for u in (-0.5, width - 0.5) for v in (-0.5, height - 0.5)]
    half = max(math.atan(math.hypot((u - cx) / fx, (v - cy) / fy)) for u, v in corners)
    fov = math.degrees(2 * half)
    if not fov < _MAX_PINHOLE_FOV_DEG:
        raise ValueError(
            f"K: focal lengths fx={fx:g}, fy={fy:g} px span {fov:.4g} degrees across a "
            f"{width}x{height} image (a pinhole camera spans less than {_MAX_PINHOLE_FOV_DEG:g}); "
            "are they in pixels?"
        )
    return fov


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
