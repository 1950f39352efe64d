"""Scan pairs along a simulated drive or walk, with exact relative poses.

Two kinds of pairs:

- ``"sequential"``: the target lies ahead of the source on the path (odometry-like);
- ``"loop"``: a revisit with the opposite heading (a loop closure): the target stands on the
  path ``min_distance .. max_distance`` away, turned ~180 deg (+-``LOOP_YAW_JITTER_DEG``) from
  the source's heading, up to ``LOOP_LATERAL_OFFSET`` metres to the side.

The overlap of a pair (:func:`scan_overlap`) is the smaller of the two directed fractions of
voxel-downsampled points that have a point of the other scan within ``2 * voxel_size`` once
aligned by the exact pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import ROTATION_ATOL
from ..surfels._validation import (
    _real,
    _shown_number,
    finite_xyz,
    integer,
    number_in,
    positive_float,
    rigid_pose,
)
from ._lidar import _check_pose, cast_scan, interpolate_pose
from ._mounts import Mount, get_mount, rot_z
from ._scene import INDOOR_SCENES, Scene, _check_kind, _check_seed, make_scene
from ._sensors import Sensor, get_sensor

_MAX_TRIES = 1000
"""Most redraws of a pair's positions (make_pair's max_tries)."""

PAIR_KINDS: tuple[str, ...] = ("sequential", "loop")
"""Pair kinds of :func:`simulate_pair`."""

LOOP_YAW_JITTER_DEG = 10.0
"""A loop closure's target heading is the source's + 180 deg + U(-10, 10) deg."""

LOOP_LATERAL_OFFSET = 0.5
"""A loop closure's target stands up to this many metres to the side of the path."""


@lru_cache(maxsize=4)
def cached_scene(seed: int, kind: str = "street") -> Scene:
    """``make_scene(seed, kind)``, memoised per process (the last four scenes)."""
    return make_scene(seed, kind)


MAX_SWEEP_TRAVEL = 10.0
"""Most metres the carrier may move during one sweep (``speed / rate_hz``)."""


def relative_pose(pose_source: np.ndarray, pose_target: np.ndarray) -> np.ndarray:
    """``T = inv(pose_target) @ pose_source``: maps source-frame points into the target frame.

    Both poses are rigid ``T_world_sensor`` (4, 4); the result is float64 with an exact bottom
    row.
    """
    Ps = _check_pose(pose_source, "pose_source")
    Pt = _check_pose(pose_target, "pose_target")
    Rt, tt = Pt[:3, :3], Pt[:3, 3]
    T = np.eye(4)
    T[:3, :3] = Rt.T @ Ps[:3, :3]
    T[:3, 3] = Rt.T @ (Ps[:3, 3] - tt)
    return T


def pair_arc_lengths(
    seed: int,
    length: float,
    min_distance: float,
    positions: callable,  # type: ignore[valid-type]
    max_distance: float | None = None,
    attempt: int = 0,
) -> tuple[float, float]:
    """Arc lengths (s_source, s_target) of a pair at least ``min_distance`` apart (chord).

    The path gap is ``min_distance + U(0, 2)`` metres, or ``U(min_distance, max_distance)``
    when ``max_distance`` is given (then the chord is also at most ``max_distance``).
    ``attempt`` > 0 draws another pair (retries for an overlap floor).
    """
    key = [seed, 0x9A1E] if attempt == 0 else [seed, 0x9A1E, attempt]
    rng = np.random.default_rng(np.random.SeedSequence(key))
    if max_distance is None:
        gap = min_distance + float(rng.uniform(0.0, 2.0))
    else:
        gap = float(rng.uniform(min_distance, max_distance))
    if gap >= length:
        if max_distance is not None and min_distance < length:
            # The gap drawn up to max_distance was too long: the message blamed min_distance
            # (max_distance=500 said "min_distance (10.0 m) is too long for a 199 m path").
            raise ValueError(
                f"max_distance ({max_distance} m) is too long for a {length:.0f} m path: the "
                f"gap drawn in [min_distance, max_distance] was {gap:.0f} m"
            )
        raise ValueError(f"min_distance ({min_distance} m) is too long for a {length:.0f} m path")
    s0 = float(rng.uniform(0.0, length - gap))
    s1 = s0 + gap
    while np.linalg.norm(positions(s1) - positions(s0)) < min_distance and s1 < length:
        s1 = min(length, s1 + 0.25)
    chord = float(np.linalg.norm(positions(s1) - positions(s0)))
    if chord < min_distance or (max_distance is not None and chord > max_distance + 1e-9):
        raise ValueError(f"no scan pair {min_distance}-{max_distance} m apart on this path")
    return s0, s1


def voxel_points(points: np.ndarray, voxel_size: float, name: str = "points") -> np.ndarray:
    """One point (the centroid) per occupied voxel of ``voxel_size`` (float64, sorted)."""
    p = np.asarray(points, dtype=np.float64)[:, :3]
    with np.errstate(over="ignore"):  # checked just below, by name
        q = np.floor(p / voxel_size)
    if q.size and not np.abs(q).max() < 2.0**62:
        # The int64 cast wrapped (voxel_size=1e-300, or a 1e300 coordinate) with a
        # RuntimeWarning only: distant points shared a voxel and the overlap came out wrong.
        raise ValueError(
            f"{name}: coordinates up to {np.abs(p).max():.3g} m over voxel_size {voxel_size:g} "
            "give voxel indices beyond int64; raise voxel_size"
        )
    key = q.astype(np.int64)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    out = np.zeros((len(cnt), 3))
    np.add.at(out, inv, p)
    return out / cnt[:, None]


def scan_overlap(
    source: np.ndarray, target: np.ndarray, T: np.ndarray, voxel_size: float = 0.3
) -> float:
    """Overlap of two scans under the pose ``T`` (``p_target = T @ p_source``), in [0, 1].

    Both scans are voxel-downsampled at ``voxel_size``; a voxel point overlaps when the other
    scan has a voxel point within ``2 * voxel_size`` after alignment. The overlap is the
    smaller of the two directed fractions (source in target, target in source), so a pair
    where one scan sees much more than the other counts as little overlap.
    """
    # Checked by name: a scaled T, an infinite voxel (every pair "overlapped" fully) or a 1-D
    # array (an IndexError) gave an answer or another error.
    voxel_size = positive_float(voxel_size, "voxel_size")
    T = rigid_pose(T, "T", ROTATION_ATOL)
    s = voxel_points(finite_xyz(source, "source"), voxel_size, "source")
    t = voxel_points(finite_xyz(target, "target"), voxel_size, "target")
    if len(s) == 0 or len(t) == 0:
        return 0.0
    s = s @ T[:3, :3].T + T[:3, 3]
    r = 2.0 * voxel_size
    a = np.mean(cKDTree(t).query(s, distance_upper_bound=r)[0] <= r)
    b = np.mean(cKDTree(s).query(t, distance_upper_bound=r)[0] <= r)
    return float(min(a, b))


@dataclass(eq=False)
class SimPair:
    """A simulated pair, its exact pose and how it was made.

    Attributes
    ----------
    source, target : (N, 4), (M, 4) float32
        x, y, z (metres) and intensity in [0, 1]; each in its own sensor frame.
    T : (4, 4) float64
        Exact pose, ``p_target = T @ p_source`` (between the mid-sweep poses when the scans are
        motion-distorted).
    pose_source, pose_target : (4, 4) float64
        World poses ``T_world_sensor`` of the two scans (mid-sweep).
    meta : dict
        seed, sensor, mount, scene, kind, arc lengths, distance (m), yaw (deg, of ``T``),
        speed (m/s), attempts.
    """

    source: np.ndarray
    target: np.ndarray
    T: np.ndarray
    pose_source: np.ndarray
    pose_target: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    @cached_property
    def overlap(self) -> float:
        """:func:`scan_overlap` of the pair at 0.3 m voxels."""
        return scan_overlap(self.source, self.target, self.T, 0.3)

    def astuple(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(source, target, T)``, what :func:`make_pair` returns."""
        return self.source, self.target, self.T


def _check_distance(value: object, name: str) -> float:
    # As a float first (as Mount's fields): 10**400 was NumPy's unnamed "ufunc 'isfinite' not
    # supported"; it reads as infinity and is refused by name, a Fraction as its float.
    out = _real(value, name)
    if not math.isfinite(out) or out < 0:
        raise ValueError(f"{name} must be a non-negative number, got {_shown_number(value)}")
    return out


def _sensor_pose(
    scene: Scene,
    s: float,
    mount: Mount,
    sensor: Sensor,
    rng: np.random.Generator,
    speed: float,
    rate_hz: float,
    yaw: float | None = None,
    lateral: float = 0.0,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Sensor pose at the sweep's start and end (None: static) for arc length ``s``.

    ``yaw``: the carrier's world heading (radians) instead of the path's (loop closures).
    The carrier moves ``speed / rate_hz`` metres along its heading during the revolution,
    centred on ``s``; a hand-held sensor also turns at its drawn angular rate.
    """
    traj = scene.trajectory
    R_mount, height, omega = mount.draw(rng, sensor.mount_height)
    mount_is_identity = not mount.is_random and np.array_equal(R_mount, np.eye(3))
    direction = 1.0 if yaw is None else -1.0  # a revisit drives the path backwards

    def carrier(at: float) -> np.ndarray:
        P = traj.pose(at, height)
        if yaw is not None:
            P = P.copy()
            P[:3, :3] = P[:3, :3] @ rot_z(yaw - traj.heading(at))
        if lateral:
            P = P.copy()
            P[:3, 3] += P[:3, 1] * lateral
        return P

    def sensor_at(P: np.ndarray, turn: np.ndarray | None = None) -> np.ndarray:
        if mount_is_identity and turn is None:
            return P  # keeps the upright vehicle's poses (and scans) exactly as before
        out = P.copy()
        R = P[:3, :3] @ R_mount
        if turn is not None:
            from ._lidar import _exp_so3

            R = R @ _exp_so3(turn)
        out[:3, :3] = R
        return out

    if speed <= 0:
        return sensor_at(carrier(s)), None
    half = 0.5 * speed / rate_hz
    s0 = s - direction * half
    s1 = s + direction * half
    turn = omega / rate_hz
    return sensor_at(carrier(s0), -turn / 2), sensor_at(carrier(s1), turn / 2)


def simulate_pair(
    seed: int = 0,
    sensor: str | Sensor = "hdl64",
    *,
    scene: str = "street",
    mount: str | Mount = "vehicle",
    kind: str = "sequential",
    min_distance: float = 10.0,
    max_distance: float | None = None,
    speed: float = 0.0,
    rate_hz: float = 10.0,
    range_noise_std: float | None = None,
    dropout: float | None = None,
    min_overlap: float | None = None,
    max_tries: int = 8,
) -> SimPair:
    """Two simulated scans of one static scene, their exact relative pose and provenance.

    Parameters
    ----------
    seed : int
        Scene and scan seed; same arguments, same arrays (bitwise).
    sensor : str or Sensor
        A name of :data:`SENSOR_NAMES` (``"hdl64"``, ``"vlp16"``, ``"os1_64"``, ``"os0_128"``,
        ...) or a :class:`Sensor`.
    scene : str
        Scene type of :data:`SCENE_TYPES`; scene ``seed`` of that type.
    mount : str or Mount
        A name of :data:`MOUNT_NAMES` (``"vehicle"``, ``"tilted_30"``, ``"handheld"``, ...)
        or a :class:`Mount`; a hand-held mount draws its tilt and height per scan.
    kind : {"sequential", "loop"}
        Target ahead on the path, or a revisit with the opposite heading (loop closure).
    min_distance, max_distance : float
        Distance between the two sensor positions (metres): at least ``min_distance``; with
        ``max_distance`` the path gap is drawn in ``[min_distance, max_distance]`` and the
        straight-line distance is at most ``max_distance``; without it the gap is
        ``min_distance + U(0, 2)`` m.
    speed : float
        Carrier speed during each sweep (m/s); > 0 gives motion distortion (each column's
        points are in the sensor frame at its firing time). 0: static scans.
    rate_hz : float
        Revolutions per second (the sweep lasts ``1 / rate_hz`` s).
    range_noise_std, dropout : float, optional
        Override the sensor's range noise (m) and random dropout probability.
    min_overlap : float, optional
        Redraw the pair positions (up to ``max_tries`` times, deterministically) until
        :func:`scan_overlap` reaches this; ValueError if it never does.

    Returns
    -------
    SimPair
    """
    seed = _check_seed(seed)
    sensor = get_sensor(sensor)
    kind_scene = _check_kind(scene)
    mount = get_mount(mount)
    if kind not in PAIR_KINDS:
        raise ValueError(f"kind must be one of {list(PAIR_KINDS)}, got {kind!r}")
    min_distance = _check_distance(min_distance, "min_distance")
    if max_distance is not None:
        max_distance = _check_distance(max_distance, "max_distance")
        if max_distance < min_distance:
            raise ValueError(f"max_distance ({max_distance}) is below min_distance")
    speed = _check_distance(speed, "speed")
    rate_hz = _check_distance(rate_hz, "rate_hz")
    if rate_hz == 0:
        raise ValueError("rate_hz must be positive")
    if speed / rate_hz > MAX_SWEEP_TRAVEL:
        # The sweep's ends are clamped to the path: the two scans' reference poses then
        # collapse together (speed=1e6 gave a pair 0 m apart for min_distance=2).
        raise ValueError(
            f"speed / rate_hz is {speed / rate_hz:.3g} m travelled per sweep, at most "
            f"{MAX_SWEEP_TRAVEL:g} (a car at 180 km/h and 5 Hz)"
        )
    changes: dict[str, float] = {}
    if range_noise_std is not None:
        changes["range_noise_std"] = _check_distance(range_noise_std, "range_noise_std")
    if dropout is not None:
        changes["dropout"] = _check_distance(dropout, "dropout")
    if changes:
        sensor = sensor.replace(**changes)
    overlap_floor = None
    if min_overlap is not None:
        # "0.1" was taken as 0.1, True ran every try and then said "overlap >= True", "a" and
        # [0.1] were float()'s unnamed errors: a number in [0, 1], checked before any scan.
        overlap_floor = number_in(min_overlap, "min_overlap", 0.0, 1.0)
    # Bounded: each try simulates two scans (1-2 s at HDL-64E density), and an overlap that is
    # never reached (min_overlap=1.0) with max_tries=10**6 ran for days.
    max_tries = integer(max_tries, "max_tries", 1, _MAX_TRIES)
    sc = cached_scene(seed, kind_scene)
    traj = sc.trajectory
    best: SimPair | None = None
    for attempt in range(max_tries if overlap_floor is not None else 1):
        s0, s1 = pair_arc_lengths(
            seed, traj.length, min_distance, traj.position_xy, max_distance, attempt
        )
        key = [seed, 0x3047] if attempt == 0 else [seed, 0x3047, attempt]
        r_src, r_tgt, r_loop = (
            np.random.default_rng(s) for s in np.random.SeedSequence(key).spawn(3)
        )
        yaw = lateral = None
        if kind == "loop":
            u = r_loop.random(2)
            yaw = traj.heading(s0) + np.pi + np.deg2rad(LOOP_YAW_JITTER_DEG) * (2 * u[0] - 1)
            lateral = LOOP_LATERAL_OFFSET * (2 * u[1] - 1)
        P0, P0e = _sensor_pose(sc, s0, mount, sensor, r_src, speed, rate_hz)
        P1, P1e = _sensor_pose(
            sc, s1, mount, sensor, r_tgt, speed, rate_hz, yaw, float(lateral or 0.0)
        )
        scan_seed = (2 * seed, 2 * seed + 1) if attempt == 0 else (2 * seed, 2 * seed + 1, attempt)
        blocked = mount.blocked_sector_deg
        src = cast_scan(
            sc, P0, sensor, seed=_mix(scan_seed, 0), pose_end=P0e, blocked_sector_deg=blocked
        )
        tgt = cast_scan(
            sc, P1, sensor, seed=_mix(scan_seed, 1), pose_end=P1e, blocked_sector_deg=blocked
        )
        ref0 = P0 if P0e is None else interpolate_pose(P0, P0e, 0.5)
        ref1 = P1 if P1e is None else interpolate_pose(P1, P1e, 0.5)
        T = relative_pose(ref0, ref1)
        meta = {
            "seed": seed,
            "sensor": sensor.name,
            "mount": mount.name,
            "scene": kind_scene,
            "kind": kind,
            "arc_lengths": (s0, s1),
            "distance": float(np.linalg.norm(T[:3, 3])),
            "yaw_deg": float(np.degrees(np.arctan2(T[1, 0], T[0, 0]))),
            "speed": speed,
            "attempts": attempt + 1,
            "indoor": kind_scene in INDOOR_SCENES,
        }
        pair = SimPair(src.points, tgt.points, T, ref0, ref1, meta)
        if overlap_floor is None or pair.overlap >= overlap_floor:
            return pair
        if best is None or pair.overlap > best.overlap:
            best = pair
    assert best is not None
    raise ValueError(
        f"no pair with overlap >= {min_overlap} in {max_tries} tries (best {best.overlap:.2f}); "
        "lower min_overlap or max_distance"
    )


def _mix(scan_seed: tuple[int, ...], which: int) -> int:
    """The scan seed: ``2 * seed + which`` on the first attempt (as before), else a hash."""
    if len(scan_seed) == 2:
        return scan_seed[which]
    return int(np.random.SeedSequence(list(scan_seed) + [which]).generate_state(1)[0])


def make_pair(
    seed: int = 0,
    sensor: str | Sensor = "hdl64",
    min_distance: float = 10.0,
    **options: Any,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two simulated scans of one static scene and their exact relative pose.

    The scene is ``make_scene(seed, scene)``; both scans lie on its path, the target ahead of
    the source by ``min_distance`` to ``min_distance + 2`` metres of path (and at least
    ``min_distance`` in a straight line). ``options`` are those of :func:`simulate_pair`
    (``scene``, ``mount``, ``kind``, ``max_distance``, ``speed``, ``range_noise_std``,
    ``dropout``, ``min_overlap``, ...), which also returns the overlap and provenance.

    Parameters
    ----------
    seed : int
        Scene and scan seed; same seed, same arrays.
    sensor : str or Sensor
        ``"hdl64"`` (default), a name of :data:`SENSOR_NAMES` or a :class:`Sensor`.
    min_distance : float
        Smallest distance between the two sensor positions (metres, >= 0).

    Returns
    -------
    source, target : (N, 4), (M, 4) float32
        x, y, z (metres), intensity in [0, 1]; each in its own sensor frame.
    T : (4, 4) float64
        Exact pose with ``p_target = T @ p_source``.

    Examples
    --------
    >>> import numpy as np
    >>> from surfelcore.sim import HDL64E, make_pair
    >>> src, tgt, T = make_pair(seed=3, sensor=HDL64E.replace(azimuth_step_deg=1.0))
    >>> src.shape[1], src.dtype, T.dtype, bool(np.linalg.norm(T[:3, 3]) >= 10.0)
    (4, dtype('float32'), dtype('float64'), True)
    """
    return simulate_pair(seed, sensor, min_distance=min_distance, **options).astuple()
