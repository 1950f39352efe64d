"""The virtual LiDAR: determinism, beam geometry, pose consistency, sensor model, validation."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from surfelcore import read_points
from surfelcore.sim import (
    HDL32E,
    HDL64E,
    MATERIALS,
    Material,
    Sensor,
    cached_scene,
    cast_scan,
    get_sensor,
    make_pair,
    make_scene,
    make_trajectory,
    relative_pose,
    simulate_scan,
    write_bin,
)

COARSE64 = HDL64E.replace(azimuth_step_deg=0.5)  # same 64 rings, 720 instead of 2083 azimuths


@pytest.fixture(scope="module")
def scene():
    return make_scene(11)


def _elevations_deg(points: np.ndarray) -> np.ndarray:
    p = points[:, :3].astype(np.float64)
    return np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))


def _runs(occupied: np.ndarray) -> int:
    """Number of runs of consecutive True bins."""
    return int(np.sum(occupied[1:] & ~occupied[:-1]) + occupied[0])


def test_make_pair_same_seed_same_arrays():
    a = make_pair(seed=5, sensor=COARSE64)
    cached_scene.cache_clear()  # rebuild the scene from scratch as well
    b = make_pair(seed=5, sensor=COARSE64)
    for x, y in zip(a, b, strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        assert np.array_equal(x, y)
    c = make_pair(seed=6, sensor=COARSE64)
    assert a[0].shape != c[0].shape or not np.array_equal(a[0], c[0])
    assert not np.allclose(a[2], c[2])


def test_make_pair_same_in_a_fresh_process():
    code = (
        "import hashlib, numpy as np; from surfelcore.sim import HDL64E, make_pair;"
        "s, t, T = make_pair(seed=5, sensor=HDL64E.replace(azimuth_step_deg=0.5));"
        "print(hashlib.sha1(s.tobytes() + t.tobytes() + T.tobytes()).hexdigest())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    s, t, T = make_pair(seed=5, sensor=COARSE64)
    import hashlib

    assert out.stdout.strip() == hashlib.sha1(s.tobytes() + t.tobytes() + T.tobytes()).hexdigest()


def test_make_pair_layout_and_distance():
    s, t, T = make_pair(seed=2, sensor=COARSE64, min_distance=10.0)
    assert s.ndim == 2 and s.shape[1] == 4 and s.dtype == np.float32
    assert t.shape[1] == 4 and t.dtype == np.float32
    assert T.dtype == np.float64 and T.shape == (4, 4)
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert np.array_equal(T[3], [0, 0, 0, 1])
    assert 10.0 <= np.linalg.norm(T[:3, 3]) <= 12.5
    assert np.all((s[:, 3] >= 0) & (s[:, 3] <= 1))
    _, _, T0 = make_pair(seed=2, sensor=COARSE64, min_distance=0.0)
    assert np.linalg.norm(T0[:3, 3]) <= 2.5


def test_full_hdl64_scan_matches_the_datasheet(scene):
    pose = scene.trajectory.pose(40.0, HDL64E.mount_height)
    r = cast_scan(scene, pose, "hdl64", seed=3)
    # KITTI's density: 0.1728 deg, 2083 firings per laser and revolution
    assert HDL64E.azimuth_step_deg == 0.1728
    assert HDL64E.num_azimuths == 2083 and r.num_rays == 64 * 2083
    rng = np.linalg.norm(r.points[:, :3], axis=1)
    assert rng.max() <= HDL64E.max_range + 0.2 and rng.min() >= HDL64E.min_range - 0.2
    # a street canyon returns most rays: ~127k points, as KITTI's ~120-130k
    assert 115_000 < len(r.points) < 135_000
    el = _elevations_deg(r.points)
    assert el.max() < 2.0 + 0.01 and el.min() > -24.8 - 0.01


@pytest.mark.parametrize(
    "sensor, rings", [(COARSE64, 64), (HDL32E.replace(azimuth_step_deg=0.5), 32)]
)
def test_elevation_histogram_shows_one_peak_per_beam(scene, sensor, rings):
    pose = scene.trajectory.pose(60.0, sensor.mount_height)
    r = cast_scan(scene, pose, sensor, seed=1)
    el = _elevations_deg(r.points)
    hist, _ = np.histogram(el, bins=np.arange(-32.0, 12.0, 0.05))
    assert _runs(hist > 0) == rings
    # every point sits on its beam's elevation (range noise is along the ray)
    beams = np.asarray(sensor.elevations_deg)
    assert np.abs(el - beams[r.ring]).max() < 0.01
    assert len(np.unique(r.ring)) == rings


def test_static_scene_aligns_exactly_under_the_pose(scene):
    """Source points moved by T into the target frame lie where the target sensor sees
    surfaces: never in free space in front of a surface, often exactly on the first hit."""
    traj = scene.trajectory
    h = COARSE64.mount_height
    P0, P1 = traj.pose(30.0, h), traj.pose(41.0, h)
    src = cast_scan(scene, P0, COARSE64, seed=0, noise=False)
    T = relative_pose(P0, P1)
    assert np.linalg.norm(T[:3, 3]) > 10.0

    def recast(T_used: np.ndarray) -> tuple[float, float]:
        q = src.points[:, :3].astype(np.float64) @ T_used[:3, :3].T + T_used[:3, 3]
        dist = np.linalg.norm(q, axis=1)
        keep = (dist > 2.0) & (dist < 80.0)
        q, dist = q[keep], dist[keep]
        d_world = (q / dist[:, None]) @ P1[:3, :3].T
        hit, _ = scene.cast(P1[:3, 3], d_world)
        beyond = np.mean(hit > dist + 0.01)  # ray passed the point: it floats in free space
        exact = np.mean(np.abs(hit - dist) < 0.002)
        return float(beyond), float(exact)

    beyond, exact = recast(T)
    print(f"under T: {beyond:.4f} beyond, {exact:.3f} exact")
    assert beyond < 0.002
    assert exact > 0.4
    wrong = T.copy()
    wrong[:3, 3] += [0.05, 0.0, 0.05]  # 7 cm off
    beyond_w, exact_w = recast(wrong)
    assert beyond_w > 0.1 and exact_w < exact / 4


def test_noiseless_points_lie_on_their_faces(scene):
    pose = scene.trajectory.pose(20.0, COARSE64.mount_height)
    r = cast_scan(scene, pose, COARSE64, seed=0, noise=False)
    world = r.points[:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
    v0 = scene.mesh.triangles[r.face, 0]
    n = scene.mesh.face_normals[r.face]
    plane = np.abs(np.einsum("ij,ij->i", world - v0, n))
    assert np.percentile(plane, 99.9) < 1e-4  # float32 storage of ~100 m coordinates
    assert np.allclose(np.linalg.norm(r.points[:, :3], axis=1), r.range_true, atol=1e-4)


def test_intensity_model(scene):
    s = COARSE64
    pose = scene.trajectory.pose(50.0, s.mount_height)
    r = cast_scan(scene, pose, s, seed=0, noise=False)
    world = r.points[:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
    d = (world - pose[:3, 3]) / r.range_true[:, None]
    cos = np.abs(np.einsum("ij,ij->i", scene.mesh.face_normals[r.face], d))
    expected = s.intensity_gain * scene.surface_albedo(world, r.face) * cos
    expected /= 1.0 + (r.range_true / s.falloff_range) ** 2
    assert np.allclose(r.points[:, 3], np.clip(expected, 0, 1), atol=1e-6)
    assert r.points[:, 3].min() >= s.min_return - 1e-6
    noisy = cast_scan(scene, pose, s, seed=0)
    lost = 1 - len(noisy.points) / len(r.points)
    foliage = MATERIALS[Material.CROWN].dropout
    assert s.dropout * 0.7 < lost < foliage  # random + material dropout
    assert np.all((noisy.points[:, 3] >= 0) & (noisy.points[:, 3] <= 1))


def test_scene_and_trajectory_are_deterministic():
    a, b = make_scene(4), make_scene(4)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.mesh.faces, b.mesh.faces)
    assert np.array_equal(a.face_albedo, b.face_albedo)
    assert a.counts == b.counts and a.counts["buildings"] > 10 and a.counts["cars"] > 5
    t = make_trajectory(4)
    assert np.array_equal(t.xy, a.trajectory.xy)
    assert make_scene(5).mesh.vertices.shape != a.mesh.vertices.shape or not np.array_equal(
        make_scene(5).mesh.vertices, a.mesh.vertices
    )


def test_trajectory_poses_are_rigid_and_follow_the_path(scene):
    traj = scene.trajectory
    assert traj.length > 50.0
    for s in np.linspace(0.0, traj.length, 7):
        T = traj.pose(float(s), 1.73)
        R = T[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
        ground = scene.layout.ground_height(T[0, 3], T[1, 3])
        assert abs(T[2, 3] - ground - 1.73) < 1e-9
        ahead = traj.position_xy(min(s + 0.5, traj.length)) - traj.position_xy(max(s - 0.5, 0))
        ahead /= np.linalg.norm(ahead)
        assert ahead @ R[:2, 0] / np.linalg.norm(R[:2, 0]) > 0.99  # x axis along the drive
        assert R[2, 2] > np.cos(np.radians(5))  # gentle slopes only
        assert scene.layout.is_road(T[0, 3], T[1, 3])


def test_write_bin_round_trip(tmp_path, scene):
    scan = simulate_scan(scene, scene.trajectory.pose(10.0), COARSE64, seed=2)
    path = tmp_path / "000000.bin"
    write_bin(path, scan)
    assert path.stat().st_size == scan.size * 4
    pts, inten = read_points(path)
    assert np.array_equal(pts, scan[:, :3]) and np.array_equal(inten, scan[:, 3])
    assert np.array_equal(np.fromfile(path, np.float32).reshape(-1, 4), scan)


def test_rejects_bad_input(scene):
    with pytest.raises(ValueError, match="sensor"):
        get_sensor("vlp32")
    with pytest.raises(TypeError, match="sensor"):
        get_sensor(64)
    assert get_sensor("HDL-64E") is HDL64E and get_sensor("hdl32e") is HDL32E
    with pytest.raises(ValueError, match="azimuth_step_deg"):
        HDL64E.replace(azimuth_step_deg=0.0)
    # accepted before, and cast_scan then asked for terabytes
    with pytest.raises(ValueError, match="rays per revolution .* raise azimuth_step_deg"):
        HDL64E.replace(azimuth_step_deg=1e-9)
    assert HDL64E.replace(azimuth_step_deg=0.002).num_azimuths == 180_000  # 11.5 M rays: allowed
    with pytest.raises(ValueError, match="more than 1000000 frames"):
        scene.trajectory.frames(1e-12)
    with pytest.raises(ValueError, match="elevations_deg"):
        Sensor("x", (95.0,), 1.0, 10.0)
    with pytest.raises(ValueError, match="dropout"):
        HDL64E.replace(dropout=1.0)
    with pytest.raises(ValueError, match="min_distance"):
        make_pair(seed=0, sensor=COARSE64, min_distance=-1.0)
    with pytest.raises(ValueError, match="seed"):
        make_pair(seed=-1)
    with pytest.raises(TypeError, match="seed"):
        make_scene(1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="pose"):
        cast_scan(scene, np.eye(3), COARSE64)
    with pytest.raises(ValueError, match="pose"):
        cast_scan(scene, np.diag([1.0, 1.0, -1.0, 1.0]), COARSE64)
    with pytest.raises(TypeError, match="scene"):
        cast_scan("street", np.eye(4))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="scan"):
        write_bin("/dev/null", np.zeros((3, 3)))


def test_sensor_and_trajectory_name_their_bad_values():
    """numpy's "ufunc 'isfinite' not supported", an IndexError for a one-point path, a
    ZeroDivisionError for sway_wavelength=0 and a NaN pose for s=NaN or height=NaN named
    nothing."""
    from surfelcore.sim import Trajectory

    for change, error, words in (
        ({"azimuth_step_deg": "1"}, TypeError, "azimuth_step_deg must be a number"),
        ({"azimuth_step_deg": True}, TypeError, "azimuth_step_deg must be a number"),
        ({"dropout": None}, TypeError, "dropout must be a number"),
        ({"elevations_deg": 5.0}, TypeError, "elevations_deg must be a sequence"),
        ({"name": None}, ValueError, "name must be a non-empty string"),
    ):
        with pytest.raises(error, match=words):
            HDL64E.replace(**change)
    flat = lambda x, y: 0.0 * x  # noqa: E731
    with pytest.raises(ValueError, match="two distinct points"):
        Trajectory(np.zeros((3, 2)), flat)
    with pytest.raises(ValueError, match="xy must be finite"):
        Trajectory([[0.0, 0.0], [np.nan, 1.0]], flat)
    with pytest.raises(ValueError, match="sway_wavelength must be positive"):
        Trajectory([[0.0, 0.0], [1.0, 1.0]], flat, sway_wavelength=0.0)
    with pytest.raises(ValueError, match="s must be finite"):
        Trajectory([[0.0, 0.0], [10.0, 0.0]], flat).pose(float("nan"))
    with pytest.raises(ValueError, match="height must be a finite number"):
        Trajectory([[0.0, 0.0], [10.0, 0.0]], flat).pose(5.0, height=float("nan"))  # NaN pose
    with pytest.raises(TypeError, match="height must be a number"):
        Trajectory([[0.0, 0.0], [10.0, 0.0]], flat).pose(5.0, height="1.7")  # type: ignore[arg-type]


def test_a_scene_built_by_hand_needs_triangles_and_one_value_per_face():
    """An empty mesh failed in the first cast with NumPy's "zero-size array to reduction
    operation minimum"; per-face arrays of another length would colour the wrong faces."""
    import dataclasses

    import trimesh

    scene = cached_scene(0)
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), process=False)
    with pytest.raises(ValueError, match="mesh has no triangle"):
        dataclasses.replace(
            scene, mesh=empty, face_material=np.zeros(0, np.uint8), face_albedo=np.zeros(0)
        )
    with pytest.raises(ValueError, match=r"face_albedo must hold one value per face"):
        dataclasses.replace(scene, face_albedo=np.zeros(3, np.float32))


def test_pose_interpolation_through_a_half_turn_and_its_checks():
    """interpolate_pose to an exact half turn returned the identity at u = 0.5 (the log map's
    skew part vanishes there); u outside [0, 1] extrapolated, NaN gave NaN; a pose with a
    garbage bottom row was stored by cast_scan."""
    from surfelcore.geometry import rotation_error_deg
    from surfelcore.sim import interpolate_pose, relative_pose

    half = np.diag([-1.0, -1.0, 1.0, 1.0])  # 180 degrees about z
    mid = interpolate_pose(np.eye(4), half, 0.5)
    assert rotation_error_deg(mid[:3, :3], np.eye(3)) == pytest.approx(90.0, abs=1e-6)
    np.testing.assert_allclose(mid[:3, :3] @ mid[:3, :3], half[:3, :3], atol=1e-7)
    for u in (2.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match=r"u must be a fraction in \[0, 1\]"):
            interpolate_pose(np.eye(4), half, u)
    with pytest.raises(ValueError, match="pose_end must be a rigid pose"):
        interpolate_pose(np.eye(4), np.diag([2.0, 2.0, 2.0, 1.0]), 0.5)
    with pytest.raises(ValueError, match="pose_source must be"):
        relative_pose(np.full((4, 4), np.nan), np.eye(4))
    garbage = np.eye(4)
    garbage[3] = [5.0, 5.0, 5.0, 7.0]
    with pytest.raises(ValueError, match="pose_target must have the last row"):
        relative_pose(np.eye(4), garbage)
    # 'abc' and 1j got NumPy's messages, True read as u = 1
    for bad, error in (("abc", TypeError), (1j, TypeError), (True, TypeError)):
        with pytest.raises(error, match="u must be"):
            interpolate_pose(np.eye(4), half, bad)


def test_a_sweep_cannot_outrun_the_path():
    """speed=1e6 m/s clamped both sweeps to the path's ends: a pair 0 m apart for
    min_distance=2."""
    from surfelcore.sim import VLP16, simulate_pair

    coarse = VLP16.replace(azimuth_step_deg=4.0)
    with pytest.raises(ValueError, match="travelled per sweep"):
        simulate_pair(0, coarse, scene="hall", min_distance=2.0, speed=1e6)
    with pytest.raises(ValueError, match="travelled per sweep"):
        simulate_pair(0, coarse, scene="hall", min_distance=2.0, speed=1.0, rate_hz=1e-300)
    pair = simulate_pair(0, coarse, scene="hall", min_distance=2.0, speed=10.0)
    assert pair.meta["distance"] >= 2.0 - 0.5  # the sweep's middle, within its travel


def test_cast_scan_and_mount_arguments_are_checked_naming_them(scene):
    """noise="no" read as True; blocked_sector_deg=30.0 or (1, 2, 3) and Mount(height_range=1.5)
    raised Python's unpacking errors, Mount(pitch_deg="30") numpy's, all naming nothing."""
    from surfelcore.sim import Mount

    pose = scene.trajectory.pose(40.0, COARSE64.mount_height)
    cases = [
        ({"noise": "no"}, TypeError, "noise"),
        ({"blocked_sector_deg": 30.0}, TypeError, "blocked_sector_deg"),
        ({"blocked_sector_deg": (1, 2, 3)}, TypeError, "blocked_sector_deg"),
        ({"blocked_sector_deg": (0.0, 400.0)}, ValueError, "blocked_sector_deg"),
    ]
    for kwargs, error, match in cases:
        with pytest.raises(error, match=match):
            cast_scan(scene, pose, COARSE64, seed=0, **kwargs)
    with pytest.raises(TypeError, match="height_range must be"):
        Mount("m", height_range=1.5)
    with pytest.raises(TypeError, match="pitch_deg must be a number"):
        Mount("m", pitch_deg="30")
    assert Mount("m", height_range=(1.0, 2.0)).height_range == (1.0, 2.0)
    # A sensor 1 km up (or 1e300 m) scanned nothing: an empty pair, without a word; 2**70
    # degrees failed in np.isfinite, naming no field.
    with pytest.raises(ValueError, match=r"height_range must be 0 < lo <= hi <= 100 m"):
        Mount("m", height_range=(1.0, 1e300))
    with pytest.raises(ValueError, match=r"height must be in \(0, 100\] m"):
        Mount("m", height=1000.0)
    with pytest.raises(ValueError, match="roll_deg must be a finite angle"):
        Mount("m", roll_deg=2**70)


def test_frames_checks_start_and_spacing_by_name():
    """start=NaN or Inf was NumPy's "arange: cannot compute length", spacing="1" a bare '>'
    TypeError, and start=-50 gave 50 frames clamped onto the path's first pose."""
    traj = make_trajectory(0)
    for bad in (float("nan"), float("inf"), -50.0, traj.length + 1.0):
        with pytest.raises(ValueError, match="start must be a finite number in"):
            traj.frames(1.0, bad)
    with pytest.raises(TypeError, match="spacing must be a number"):
        traj.frames("1")
    with pytest.raises(TypeError, match="start must be a number"):
        traj.frames(1.0, "0")
    s = traj.frames(10.0, 5.0)
    assert s[0] == 5.0 and np.allclose(np.diff(s), 10.0) and s[-1] <= traj.length
    assert traj.frames(10.0).tolist() == np.arange(0.0, traj.length + 1e-9, 10.0).tolist()
