"""Scan pairs along a simulated drive, with exact relative poses."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ._lidar import simulate_scan
from ._scene import Scene, _check_seed, make_scene
from ._sensors import Sensor, get_sensor


@lru_cache(maxsize=4)
def cached_scene(seed: int) -> Scene:
    """``make_scene(seed)``, memoised per process (the last four scenes)."""
    return make_scene(seed)


def relative_pose(pose_source: np.ndarray, pose_target: np.ndarray) -> np.ndarray:
    """``T = inv(pose_target) @ pose_source``: maps source-frame points into the target frame.

    Both poses are ``T_world_sensor`` (4, 4); the result is float64 with an exact bottom row.
    """
    Ps = np.asarray(pose_source, dtype=np.float64)
    Pt = np.asarray(pose_target, dtype=np.float64)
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
) -> tuple[float, float]:
    """Arc lengths (s_source, s_target) of a pair at least ``min_distance`` apart (chord)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x9A1E]))
    gap = min_distance + float(rng.uniform(0.0, 2.0))
    if gap >= length:
        raise ValueError(f"min_distance ({min_distance} m) is too long for a {length:.0f} m drive")
    s0 = float(rng.uniform(0.0, length - gap))
    s1 = s0 + gap
    while np.linalg.norm(positions(s1) - positions(s0)) < min_distance and s1 < length:
        s1 = min(length, s1 + 0.25)
    if np.linalg.norm(positions(s1) - positions(s0)) < min_distance:
        raise ValueError(f"no scan pair {min_distance} m apart on this drive")
    return s0, s1


def make_pair(
    seed: int = 0, sensor: str | Sensor = "hdl64", min_distance: float = 10.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two simulated scans of one static street scene and their exact relative pose.

    The scene is ``make_scene(seed)``; both scans lie on its drive, the target ahead of the
    source by ``min_distance`` to ``min_distance + 2`` metres of path (and at least
    ``min_distance`` in a straight line).

    Parameters
    ----------
    seed : int
        Scene and scan seed; same seed, same arrays.
    sensor : str or Sensor
        ``"hdl64"`` (default), ``"hdl32"`` or a :class:`Sensor`.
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
    seed = _check_seed(seed)
    sensor = get_sensor(sensor)
    if isinstance(min_distance, bool) or not np.isfinite(min_distance) or min_distance < 0:
        raise ValueError(f"min_distance must be a non-negative number, got {min_distance!r}")
    scene = cached_scene(seed)
    traj = scene.trajectory
    s0, s1 = pair_arc_lengths(seed, traj.length, float(min_distance), traj.position_xy)
    P0 = traj.pose(s0, sensor.mount_height)
    P1 = traj.pose(s1, sensor.mount_height)
    source = simulate_scan(scene, P0, sensor, seed=2 * seed)
    target = simulate_scan(scene, P1, sensor, seed=2 * seed + 1)
    return source, target, relative_pose(P0, P1)
