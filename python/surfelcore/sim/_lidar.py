"""The virtual LiDAR: cast a sensor's beam pattern into a scene and model its returns."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..surfels._validation import (
    _as_numeric_array,
    boolean,
    ordered_floats,
    rigid_pose,
    shown_sequence,
)
from ._mesh import MATERIALS, Material
from ._scene import Scene
from ._sensors import Sensor, get_sensor

_MATERIAL_DROPOUT = np.array([MATERIALS[m].dropout for m in sorted(Material)], dtype=np.float64)


@dataclass(eq=False)
class ScanResult:
    """One simulated revolution and what produced each return.

    Attributes
    ----------
    points : (N, 4) float32
        x, y, z (metres, sensor frame: x forward, y left, z up) and intensity in [0, 1]; the
        KITTI ``.bin`` layout.
    ring : (N,) int16
        Beam index of each return (0: the highest beam).
    face : (N,) int64
        Scene face that produced each return.
    range_true : (N,) float64
        Noiseless range of each return (metres).
    pose : (4, 4) float64
        ``T_world_sensor`` at the first firing: ``p_world = pose @ p_sensor`` (every point,
        when the sensor stands still).
    num_rays : int
        Rays fired (returns plus misses plus dropouts).
    pose_end : (4, 4) float64
        ``T_world_sensor`` at the last firing (equal to ``pose`` for a static scan).
    sweep : (N,) float64
        Firing time of each return as a fraction of the revolution in [0, 1): a point is
        expressed in the sensor frame ``interpolate_pose(pose, pose_end, sweep)``.
    """

    points: np.ndarray
    ring: np.ndarray
    face: np.ndarray
    range_true: np.ndarray
    pose: np.ndarray
    num_rays: int
    pose_end: np.ndarray | None = None
    sweep: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.pose_end is None:
            self.pose_end = self.pose

    @property
    def reference_pose(self) -> np.ndarray:
        """The pose at mid-sweep, ``interpolate_pose(pose, pose_end, 0.5)``: the one that best
        describes a distorted scan as a whole (the pairs' ground truth uses it)."""
        return interpolate_pose(self.pose, self.pose_end, 0.5)


def _log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of ``R`` (angle in [0, pi])."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(c))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-12:
        return w / 2.0
    if angle > np.pi / 2 and np.sin(angle) < 1e-6:
        # Near a half turn the skew part vanishes (exactly at pi it is 0, and the vector was 0:
        # an interpolation to the identity). The axis is then the dominant column of
        # (R + I) / 2 = a a^T, its sign the one the skew part still shows.
        B = (R + np.eye(3)) / 2.0
        j = int(np.argmax(np.diag(B)))
        axis = B[:, j] / np.sqrt(max(B[j, j], 1e-300))
        axis /= np.linalg.norm(axis)
        if axis @ w < 0:
            axis = -axis
        return axis * angle
    return w * (angle / (2.0 * np.sin(angle)))


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotations of rotation vectors ``w`` (..., 3) -> (..., 3, 3) (Rodrigues)."""
    w = np.asarray(w, dtype=np.float64)
    angle = np.linalg.norm(w, axis=-1, keepdims=True)
    k = np.divide(w, angle, out=np.zeros_like(w), where=angle > 0)
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    a = angle[..., None]
    return np.eye(3) + np.sin(a) * K + (1.0 - np.cos(a)) * (K @ K)


def interpolate_pose(
    pose_start: np.ndarray, pose_end: np.ndarray, u: float | np.ndarray
) -> np.ndarray:
    """Poses between two rigid poses: rotation along the geodesic, translation linear.

    Parameters
    ----------
    pose_start, pose_end : (4, 4) array_like
    u : float or (K,) array
        Fractions in [0, 1] (0: ``pose_start``, 1: ``pose_end``).

    Returns
    -------
    (4, 4) or (K, 4, 4) float64
    """
    A = _check_pose(pose_start, "pose_start")
    B = _check_pose(pose_end, "pose_end")
    if isinstance(u, bool):  # True read as 1
        raise TypeError("u must be a number in [0, 1] or a 1-D array of them, got bool")
    uu = np.atleast_1d(_as_numeric_array(u, "u").astype(np.float64))  # 'abc', complex: named
    if uu.ndim != 1 or not np.all((uu >= 0.0) & (uu <= 1.0)):  # NaN too; 2.0 extrapolated
        raise ValueError("u must be a fraction in [0, 1] or a 1-D array of them")
    w = _log_so3(A[:3, :3].T @ B[:3, :3])
    out = np.zeros((len(uu), 4, 4))
    out[:, :3, :3] = A[:3, :3] @ _exp_so3(uu[:, None] * w)
    out[:, :3, 3] = A[:3, 3] + uu[:, None] * (B[:3, 3] - A[:3, 3])
    out[:, 3, 3] = 1.0
    return out[0] if np.ndim(u) == 0 else out


def _check_pose(pose: np.ndarray, name: str = "pose") -> np.ndarray:
    # The simulator stores the pose in ScanResult.pose and casts rays with it: rigid to float64
    # round-off.
    return rigid_pose(pose, name, 1e-6)


def _sector(value: object) -> tuple[float, float]:
    """``blocked_sector_deg`` as (centre, width in [0, 360]) degrees, or an error naming it."""
    message = (
        "blocked_sector_deg must be (centre, width in [0, 360]) degrees, got "
        f"{shown_sequence(value)}"
    )
    centre, width = ordered_floats(value, message, 2)
    if not (np.isfinite(centre) and np.isfinite(width) and 0.0 <= width <= 360.0):
        raise ValueError(message)
    return centre, width


def cast_scan(
    scene: Scene,
    pose: np.ndarray,
    sensor: str | Sensor = "hdl64",
    *,
    seed: int = 0,
    noise: bool = True,
    pose_end: np.ndarray | None = None,
    blocked_sector_deg: tuple[float, float] | None = None,
) -> ScanResult:
    """Simulate one revolution of ``sensor`` at ``pose`` in ``scene``.

    Model, per ray (all random draws from ``seed``):

    - first hit by Embree; hits outside [min_range, max_range] are misses;
    - intensity ``I0 = gain * albedo * |cos(incidence)| / (1 + (r / falloff_range)^2)``, with the
      material albedo (lane markings painted on the road); returns with ``I0 < min_return``
      are too weak and dropped (this removes grazing and dark, far returns);
    - dropout with probability ``1 - (1 - sensor.dropout) * (1 - material dropout)``
      (foliage, fences and car windows lose more returns);
    - range noise ``N(0, range_noise_std)`` along the ray; intensity noise
      ``N(0, intensity_noise_std)``; intensity clipped to [0, 1];
    - motion distortion (``pose_end`` given): the sensor moves from ``pose`` to ``pose_end``
      during the revolution; the column fired at fraction ``u`` of the sweep is cast from
      ``interpolate_pose(pose, pose_end, u)`` and its points are expressed in that frame, as
      a real driver outputs them (no de-skewing).

    Parameters
    ----------
    scene : Scene
    pose : (4, 4) array_like
        ``T_world_sensor`` (metres).
    sensor : str or Sensor
        A name of :data:`SENSOR_NAMES` (``"hdl64"``, ``"vlp16"``, ``"os0_128"``, ...) or a
        :class:`Sensor`.
    seed : int
        Seed of the scan's randomness (azimuth phase, noise, dropout).
    noise : bool
        False: no range/intensity noise and no random dropout (weak returns are still dropped),
        so every point lies exactly on the scene surface.
    pose_end : (4, 4) array_like, optional
        ``T_world_sensor`` at the last firing of the revolution (motion distortion); None: the
        sensor stands still at ``pose``.
    blocked_sector_deg : (float, float), optional
        ``(centre, width)`` of an azimuth sector (degrees, sensor frame, 0 = +x, 90 = +y)
        whose rays return nothing: the operator's body behind a hand-held or backpack
        scanner, closer than the minimum range.

    Returns
    -------
    ScanResult
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a Scene, got {type(scene).__name__}")
    T = _check_pose(pose)
    sensor = get_sensor(sensor)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    noise = boolean(noise, "noise")  # "no" read as True
    if blocked_sector_deg is not None:  # before the cast: its errors named nothing
        centre, width = _sector(blocked_sector_deg)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x11DA5]))
    phase = float(rng.uniform(0.0, sensor.azimuth_step_deg))
    d_sensor = sensor.ray_directions(phase)
    n_rays = len(d_sensor)
    u_drop = rng.random(n_rays)
    e_range = rng.standard_normal(n_rays)
    e_int = rng.standard_normal(n_rays)
    column = np.arange(n_rays) % sensor.num_azimuths
    u = column / sensor.num_azimuths
    if pose_end is None:
        T_end = T
        R, t = T[:3, :3], T[:3, 3]
        d_world = d_sensor @ R.T
        origin = np.broadcast_to(t, d_world.shape)
    else:
        T_end = _check_pose(pose_end, "pose_end")
        # one pose per column (firing time), shared by the column's lasers
        P = interpolate_pose(T, T_end, np.arange(sensor.num_azimuths) / sensor.num_azimuths)
        Rc, tc = P[column, :3, :3], P[column, :3, 3]
        d_world = np.einsum("rij,rj->ri", Rc, d_sensor)
        origin = tc
    dist, face = scene.cast(origin, d_world)
    hit = (face >= 0) & (dist >= sensor.min_range) & (dist <= sensor.max_range)
    if blocked_sector_deg is not None:
        az = np.degrees(np.arctan2(d_sensor[:, 1], d_sensor[:, 0]))
        hit &= np.abs((az - centre + 180.0) % 360.0 - 180.0) > width / 2
    idx = np.nonzero(hit)[0]
    f, r = face[idx], dist[idx]
    p_world = origin[idx] + d_world[idx] * r[:, None]
    cos = np.abs(np.einsum("ij,ij->i", scene.face_normals[f], d_world[idx]))
    albedo = scene.surface_albedo(p_world, f)
    i0 = sensor.intensity_gain * albedo * cos / (1.0 + (r / sensor.falloff_range) ** 2)
    keep = i0 >= sensor.min_return
    if noise:
        p_keep = (1.0 - sensor.dropout) * (1.0 - _MATERIAL_DROPOUT[scene.face_material[f]])
        keep &= u_drop[idx] < p_keep
    idx, f, r, i0 = idx[keep], f[keep], r[keep], i0[keep]
    if noise:
        r_meas = r + sensor.range_noise_std * e_range[idx]
        inten = np.clip(i0 + sensor.intensity_noise_std * e_int[idx], 0.0, 1.0)
    else:
        r_meas, inten = r, np.clip(i0, 0.0, 1.0)
    xyz = d_sensor[idx] * r_meas[:, None]
    points = np.column_stack([xyz, inten]).astype(np.float32)
    ring = (idx // sensor.num_azimuths).astype(np.int16)
    return ScanResult(points, ring, f, r, T, n_rays, T_end, u[idx])


def simulate_scan(
    scene: Scene,
    pose: np.ndarray,
    sensor: str | Sensor = "hdl64",
    *,
    seed: int = 0,
    noise: bool = True,
    pose_end: np.ndarray | None = None,
    blocked_sector_deg: tuple[float, float] | None = None,
) -> np.ndarray:
    """One simulated scan as an (N, 4) float32 array (x, y, z, intensity) in the sensor frame.

    See :func:`cast_scan` for the sensor model and parameters.
    """
    return cast_scan(
        scene,
        pose,
        sensor,
        seed=seed,
        noise=noise,
        pose_end=pose_end,
        blocked_sector_deg=blocked_sector_deg,
    ).points


def write_bin(path: str | os.PathLike[str], scan: np.ndarray) -> None:
    """Write an (N, 4) scan as a KITTI ``.bin`` file (little-endian float32 rows)."""
    arr = np.asarray(scan)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"scan must have shape (N, 4), got {arr.shape}")
    if arr.dtype.kind not in "fiu":  # None became NaN, complex lost its imaginary part
        raise TypeError(f"scan must hold real numbers, got dtype {arr.dtype}")
    with np.errstate(over="ignore"):  # checked on the next line
        out = np.ascontiguousarray(arr, dtype="<f4")
    if np.any(np.isinf(out) & ~np.isinf(arr)):  # 1e300 would be written as inf
        raise ValueError("scan holds values beyond float32's range (~3.4e38)")
    out.tofile(os.fspath(path))
