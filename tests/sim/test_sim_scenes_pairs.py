"""Scene types, mounts, pair kinds, overlap, motion distortion and the mixed generator."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

import surfelcore
from surfelcore.sim import (
    HDL64E,
    MIXED_DISTRIBUTION,
    MOUNT_NAMES,
    OS0_128,
    PAIR_KINDS,
    SCENE_TYPES,
    SENSOR_NAMES,
    VLP16,
    Material,
    MixedDistribution,
    Mount,
    cached_scene,
    cast_scan,
    draw_pair_options,
    get_mount,
    interpolate_pose,
    make_mixed_pair,
    make_scene,
    make_trajectory,
    relative_pose,
    scan_overlap,
    simulate_pair,
)

COARSE64 = HDL64E.replace(azimuth_step_deg=0.5)
COARSE_OS0 = OS0_128.replace(azimuth_step_deg=1.0)
PLACES = ("campus", "park", "corridor", "hall")


def _yaw_deg(T: np.ndarray) -> float:
    return float(np.degrees(np.arctan2(T[1, 0], T[0, 0])))


@pytest.mark.parametrize("kind", PLACES)
def test_scene_types_are_deterministic_and_walkable(kind):
    a, b = make_scene(3, kind), make_scene(3, kind)
    assert a.kind == kind and np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.mesh.faces, b.mesh.faces)
    assert np.array_equal(a.face_albedo, b.face_albedo) and a.counts == b.counts
    assert np.array_equal(make_trajectory(3, kind).xy, a.trajectory.xy)
    other = make_scene(4, kind)
    assert other.mesh.vertices.shape != a.mesh.vertices.shape or not np.array_equal(
        other.mesh.vertices, a.mesh.vertices
    )
    c = a.counts
    expected = {
        "campus": c["buildings"] >= 5 and c["trees"] >= 10 and c["furniture"] >= 1,
        "park": c["trees"] >= 50 and c["bushes"] >= 20,
        "corridor": c["doors"] >= 3 and c["furniture"] >= 3,
        "hall": c["pillars"] >= 1 and c["furniture"] >= 10,
    }[kind]
    assert expected, c
    # the path is clear of every object: a coarse sensor along it never starts inside one
    traj = a.trajectory
    assert traj.length > 30.0
    d = COARSE_OS0.ray_directions()
    for s in np.linspace(0.0, traj.length, 6):
        P = traj.pose(float(s), 1.5)
        dist, face = a.cast(P[:3, 3], d @ P[:3, :3].T)
        assert np.nanmin(dist) > 0.7
        if kind in ("corridor", "hall"):  # enclosed: every ray hits, the ceiling among them
            assert np.all(face >= 0)
            assert np.any(a.face_material[face] == Material.CEILING)
        else:
            assert np.mean(face >= 0) > 0.5


def test_street_is_the_default_scene_and_unchanged():
    a, b = make_scene(4), make_scene(4, "street")
    assert a.kind == "street" and np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert SCENE_TYPES == ("street", "campus", "park", "corridor", "hall")


def _ground_normal_in_sensor_frame(pair_pose: np.ndarray, points: np.ndarray, scene) -> np.ndarray:
    """Plane fit to the road points within 12 m, in the sensor frame (unit, z-up-ish)."""
    p = points[:, :3].astype(np.float64)
    w = p @ pair_pose[:3, :3].T + pair_pose[:3, 3]
    road = scene.layout.is_road(w[:, 0], w[:, 1])
    on_ground = np.abs(w[:, 2] - scene.layout.ground_height(w[:, 0], w[:, 1])) < 0.1
    near = np.linalg.norm(p, axis=1) < 12.0
    q = p[road & on_ground & near]
    assert len(q) > 200
    q = q - q.mean(0)
    n = np.linalg.svd(q, full_matrices=False)[2][-1]
    return n if n @ (pair_pose[:3, :3].T @ [0, 0, 1.0]) > 0 else -n


@pytest.mark.parametrize(
    "mount, expected",
    [
        ("vehicle", (0.0, 0.0, 1.0)),
        ("tilted_30", (-np.sin(np.radians(30)), 0.0, np.cos(np.radians(30)))),
        ("tilted_45", (-np.sin(np.radians(45)), 0.0, np.cos(np.radians(45)))),
        ("rolled_20", (0.0, np.sin(np.radians(20)), np.cos(np.radians(20)))),
    ],
)
def test_tilted_mount_tilts_the_ground_in_the_sensor_frame(mount, expected):
    # fixed bracket: pitch turns the ground normal towards -x, roll towards +y; the road's
    # gentle slope under the car (< 2 deg relative to the car body) is the tolerance
    p = simulate_pair(2, COARSE_OS0, mount=mount, min_distance=5.0)
    scene = cached_scene(2)
    n = _ground_normal_in_sensor_frame(p.pose_source, p.source, scene)
    angle = np.degrees(np.arccos(np.clip(n @ np.asarray(expected), -1, 1)))
    assert angle < 2.0, (mount, n, angle)
    # and the pose says the same: the sensor's z axis is tilted by the bracket angle
    tilt = np.degrees(np.arccos(p.pose_source[2, 2]))
    assert abs(tilt - np.degrees(np.arccos(expected[2]))) < 3.0


def test_handheld_mount_draws_a_tilt_per_scan():
    m = get_mount("handheld")
    rng = np.random.default_rng(0)
    draws = [m.draw(rng, 1.73) for _ in range(300)]
    tilt = np.degrees([np.arccos(R[2, 2]) for R, _, _ in draws])
    assert tilt.max() <= 40.0 + 1e-9 and tilt.max() > 35.0 and np.median(tilt) > 10.0
    heights = np.array([h for _, h, _ in draws])
    assert heights.min() >= 1.1 and heights.max() <= 1.6
    # in the scans: the ground normal seen by the sensor is tilted by the drawn angle
    tilts = []
    for seed in (0, 2):
        p = simulate_pair(seed, COARSE_OS0, mount="handheld", min_distance=2.0, max_distance=6.0)
        for pose, pts in ((p.pose_source, p.source), (p.pose_target, p.target)):
            n = _ground_normal_in_sensor_frame(pose, pts, cached_scene(seed))
            seen = np.degrees(np.arccos(np.clip(n[2], -1, 1)))
            assert abs(seen - np.degrees(np.arccos(pose[2, 2]))) < 3.0
            tilts.append(seen)
    assert np.ptp(tilts) > 5.0  # drawn per scan


@pytest.mark.parametrize("scene", ["street", "campus", "park", "corridor"])
def test_loop_closure_turns_the_target_around(scene):
    for seed in (0, 1):
        p = simulate_pair(
            seed, COARSE_OS0, scene=scene, kind="loop", min_distance=0.0, max_distance=12.0
        )
        yaw = _yaw_deg(p.T)
        assert 180.0 - abs(yaw) <= 10.0 + 2.0, yaw  # 180 +- 10 deg jitter, +- ground slope
        assert p.meta["kind"] == "loop" and p.meta["distance"] <= 12.0 + 0.6  # + lateral offset
        seq = simulate_pair(seed, COARSE_OS0, scene=scene, min_distance=0.0, max_distance=4.0)
        assert abs(_yaw_deg(seq.T)) < 30.0  # a few metres along a smooth path


def _surfel_fit(src, tgt, T: np.ndarray) -> tuple[float, float]:
    """Fraction of source surfels moved by T with a target surfel within 0.6 m, and the
    median point-to-plane distance (m) to that surfel's plane."""
    q = src.positions.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    d, i = cKDTree(tgt.positions).query(q)
    m = (d < 0.6) & src.valid & tgt.valid[i]
    plane = np.abs(np.einsum("ij,ij->i", q[m] - tgt.positions[i[m]], tgt.normals[i[m]]))
    return float(m.mean()), float(np.median(plane))


@pytest.mark.parametrize(
    "options",
    [
        {"scene": "street", "mount": "vehicle", "kind": "sequential", "min_distance": 15.0},
        {"scene": "campus", "mount": "tilted_30", "kind": "loop", "min_distance": 8.0},
        {"scene": "park", "mount": "handheld", "kind": "sequential", "min_distance": 5.0},
        {"scene": "hall", "mount": "backpack", "kind": "loop", "min_distance": 3.0},
    ],
    ids=lambda o: f"{o['scene']}-{o['mount']}-{o['kind']}",
)
def test_pose_maps_source_surfels_onto_target_surfels(options):
    """p_target = T @ p_source: the source's surfels moved by T lie on the target's."""
    p = simulate_pair(1, COARSE_OS0, max_distance=options["min_distance"] + 2.0, **options)
    s = surfelcore.make_surfels(p.source[:, :3], voxel_size=0.3, k=8)
    t = surfelcore.make_surfels(p.target[:, :3], voxel_size=0.3, k=8)
    near, plane = _surfel_fit(s, t, p.T)
    # measured: 65-93 % near, 1-2 cm median off the plane (range noise 3 cm)
    assert near > 0.5 and plane < 0.035, (near, plane)
    c, sn = np.cos(np.radians(2.0)), np.sin(np.radians(2.0))
    off = np.array([[c, -sn, 0, 0.2], [sn, c, 0, -0.2], [0, 0, 1, 0.1], [0, 0, 0, 1.0]])
    near_w, plane_w = _surfel_fit(s, t, off @ p.T)  # 2 deg and 30 cm off: 8-19 cm
    assert plane_w > 3 * plane and near_w < near
    assert abs(p.overlap - scan_overlap(p.source, p.target, p.T)) < 1e-12
    assert p.overlap > scan_overlap(p.source, p.target, off @ p.T)


def test_overlap_measure_and_floor():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-20, 20, (5000, 3))
    assert scan_overlap(pts, pts, np.eye(4)) == 1.0
    far = np.eye(4)
    far[0, 3] = 100.0
    assert scan_overlap(pts, pts, far) == 0.0
    half = pts[pts[:, 0] < 0]  # the target sees half of what the source sees
    assert 0.4 < scan_overlap(pts, half, np.eye(4)) < 0.6
    p = simulate_pair(7, COARSE_OS0, min_distance=16.0, max_distance=20.0, min_overlap=0.4)
    assert p.overlap >= 0.4 and 16.0 <= p.meta["distance"] <= 20.0
    with pytest.raises(ValueError, match="overlap"):
        simulate_pair(7, COARSE_OS0, min_distance=16.0, max_distance=20.0, min_overlap=0.999)


def test_distance_range_is_respected():
    for lo, hi in ((0.0, 1.0), (5.0, 7.0), (18.0, 20.0)):
        for seed in (0, 3):
            p = simulate_pair(seed, COARSE_OS0, min_distance=lo, max_distance=hi)
            assert lo - 1e-9 <= p.meta["distance"] <= hi + 1e-9


def test_range_noise_and_dropout_overrides():
    quiet = simulate_pair(2, COARSE_OS0, range_noise_std=0.0, dropout=0.0, min_distance=3.0)
    loud = simulate_pair(2, COARSE_OS0, range_noise_std=0.2, dropout=0.0, min_distance=3.0)
    # same rays kept (dropout draws do not depend on the noise), ranges differ by 0.2 * N(0, 1)
    assert quiet.source.shape == loud.source.shape
    dr = np.linalg.norm(loud.source[:, :3], axis=1) - np.linalg.norm(quiet.source[:, :3], axis=1)
    assert 0.17 < np.std(dr) < 0.23
    lossy = simulate_pair(2, COARSE_OS0, dropout=0.3, min_distance=3.0)
    assert len(lossy.source) < 0.8 * len(quiet.source)


def test_motion_distortion_puts_each_column_in_its_own_frame():
    scene = cached_scene(5)
    traj = scene.trajectory
    P0, P1 = traj.pose(40.0), traj.pose(41.5)  # 15 m/s at 10 Hz
    r = cast_scan(scene, P0, COARSE64, seed=0, noise=False, pose_end=P1)
    assert np.array_equal(r.pose, P0) and np.array_equal(r.pose_end, P1)
    assert r.sweep.min() >= 0.0 and r.sweep.max() < 1.0
    p = r.points[:, :3].astype(np.float64)

    def off_surface(poses: np.ndarray) -> np.ndarray:
        w = np.einsum("nij,nj->ni", poses[:, :3, :3], p) + poses[:, :3, 3]
        v0 = scene.mesh.triangles[r.face, 0]
        return np.abs(np.einsum("ij,ij->i", w - v0, scene.face_normals[r.face]))

    per_column = interpolate_pose(P0, P1, r.sweep)
    assert np.percentile(off_surface(per_column), 99) < 1e-3  # exact with the firing poses
    one = np.broadcast_to(r.reference_pose, (len(p), 4, 4))
    assert np.percentile(off_surface(one), 90) > 0.05  # distorted w.r.t. any single pose
    static = cast_scan(scene, P0, COARSE64, seed=0, noise=False)
    assert np.array_equal(
        cast_scan(scene, P0, COARSE64, seed=0, noise=False, pose_end=P0).points, static.points
    )
    # pairs: T relates the mid-sweep poses
    d = simulate_pair(5, COARSE64, speed=12.0, min_distance=8.0)
    assert np.allclose(d.T, relative_pose(d.pose_source, d.pose_target), atol=1e-12)
    s = simulate_pair(5, COARSE64, min_distance=8.0)
    assert not np.array_equal(d.source, s.source)
    assert np.allclose(d.T, s.T, atol=0.2)  # the same positions, to within the sweep


def test_interpolate_pose_endpoints_and_midpoint():
    A = make_trajectory(1).pose(10.0)
    B = A.copy()
    c, s = np.cos(0.4), np.sin(0.4)
    B[:3, :3] = A[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    B[:3, 3] += [1.0, 2.0, 0.0]
    assert np.allclose(interpolate_pose(A, B, 0.0), A, atol=1e-12)
    assert np.allclose(interpolate_pose(A, B, 1.0), B, atol=1e-12)
    M = interpolate_pose(A, B, 0.5)
    rel = A[:3, :3].T @ M[:3, :3]
    assert np.isclose(np.arctan2(rel[1, 0], rel[0, 0]), 0.2)
    assert interpolate_pose(A, B, np.array([0.2, 0.7])).shape == (2, 4, 4)


def test_mixed_generator_covers_everything_and_is_seeded():
    opts = [draw_pair_options(s) for s in range(400)]
    assert {o["scene"] for o in opts} == set(SCENE_TYPES)
    assert {o["sensor"] for o in opts} == set(SENSOR_NAMES)
    assert {o["mount"] for o in opts} == set(MOUNT_NAMES)
    assert {o["kind"] for o in opts} == set(PAIR_KINDS)
    assert 0.1 < np.mean([o["speed"] > 0 for o in opts]) < 0.9
    dist = np.array([o["max_distance"] for o in opts])
    assert dist.min() >= 2.0 - 1e-9 and dist.max() <= 20.0 + 1e-9
    scenes = np.array([o["scene"] for o in opts])
    assert abs(np.mean(scenes == "street") - MIXED_DISTRIBUTION.scenes["street"]) < 0.08
    assert draw_pair_options(11) == draw_pair_options(11)
    indoor_only = MixedDistribution(scenes={"corridor": 1.0})
    assert {draw_pair_options(s, indoor_only)["scene"] for s in range(20)} == {"corridor"}


def test_mixed_pair_is_bitwise_reproducible_in_a_fresh_process():
    code = (
        "import hashlib; from surfelcore.sim import make_mixed_pair;"
        "p = make_mixed_pair(10);"
        "print(hashlib.sha1(p.source.tobytes() + p.target.tobytes() + p.T.tobytes()).hexdigest())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    p = make_mixed_pair(10)
    import hashlib

    digest = hashlib.sha1(p.source.tobytes() + p.target.tobytes() + p.T.tobytes()).hexdigest()
    assert out.stdout.strip() == digest
    assert p.overlap >= MIXED_DISTRIBUTION.min_overlap
    assert p.meta["options"] == draw_pair_options(10, attempt=p.meta["redraws"])


def test_bad_options_name_the_argument():
    with pytest.raises(ValueError, match="scene"):
        simulate_pair(0, COARSE64, scene="forest")
    with pytest.raises(ValueError, match="scene"):
        make_scene(0, "forest")
    with pytest.raises(ValueError, match="mount"):
        simulate_pair(0, COARSE64, mount="roof")
    with pytest.raises(TypeError, match="mount"):
        get_mount(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="kind"):
        simulate_pair(0, COARSE64, kind="random")
    with pytest.raises(ValueError, match="max_distance"):
        simulate_pair(0, COARSE64, min_distance=5.0, max_distance=2.0)
    with pytest.raises(ValueError, match="min_overlap"):
        simulate_pair(0, COARSE64, min_overlap=1.5)
    with pytest.raises(ValueError, match="speed"):
        simulate_pair(0, COARSE64, speed=-1.0)
    with pytest.raises(TypeError, match="min_distance"):
        simulate_pair(0, COARSE64, min_distance="far")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="pitch_deg"):
        Mount("x", pitch_deg=200.0)
    with pytest.raises(ValueError, match="height_range"):
        Mount("x", height_range=(2.0, 1.0))
    with pytest.raises(ValueError, match="pose_end"):
        cast_scan(cached_scene(0), np.eye(4), VLP16, pose_end=np.eye(3))
    with pytest.raises(ValueError, match="scenes"):
        MixedDistribution(scenes={"moon": 1.0})
    # Ranges NumPy would have drawn outside of, silently, and scalars compared as strings.
    with pytest.raises(ValueError, match="extra_dropout must be .low, high. with low <= high"):
        MixedDistribution(extra_dropout=(0.1, 0.0))
    with pytest.raises(ValueError, match=r"extra_dropout\[1\] must be a finite number in \[0, 1\]"):
        MixedDistribution(extra_dropout=(0.0, 2.0))
    with pytest.raises(ValueError, match=r"speed_vehicle\[1\]"):
        MixedDistribution(speed_vehicle=(3.0, float("nan")))
    with pytest.raises(TypeError, match="range_noise_scale must be a .low, high. pair"):
        MixedDistribution(range_noise_scale=5.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="distance_window"):
        MixedDistribution(distance_window=-1.0)
    with pytest.raises(TypeError, match="motion_probability"):
        MixedDistribution(motion_probability="often")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="too long|no scan pair"):
        simulate_pair(0, COARSE64, scene="hall", min_distance=80.0)
    with pytest.raises(ValueError, match="max_redraws must be at least 1"):
        make_mixed_pair(0, max_redraws=0)
    with pytest.raises(TypeError, match="max_redraws"):
        make_mixed_pair(0, max_redraws=2.5)  # type: ignore[arg-type]


def test_carried_sensors_lose_the_sector_behind_them():
    scene = cached_scene(0)
    pose = scene.trajectory.pose(30.0, 1.4)
    free = cast_scan(scene, pose, COARSE_OS0, seed=0)
    blocked = cast_scan(scene, pose, COARSE_OS0, seed=0, blocked_sector_deg=(180.0, 90.0))
    az = np.degrees(np.arctan2(blocked.points[:, 1], blocked.points[:, 0]))
    assert np.all(np.abs(az) < 135.0 + 1.0)  # nothing within +-45 deg of -x
    az_free = np.degrees(np.arctan2(free.points[:, 1], free.points[:, 0]))
    assert np.sum(np.abs(az_free) >= 136.0) > 1000
    kept = np.abs(az_free) < 134.0
    assert np.array_equal(free.points[kept], blocked.points[np.abs(az) < 134.0])
    assert get_mount("handheld").blocked_sector_deg == (180.0, 90.0)
    assert get_mount("vehicle").blocked_sector_deg is None
    with pytest.raises(ValueError, match="blocked_sector_deg"):
        cast_scan(scene, pose, COARSE_OS0, blocked_sector_deg=(0.0, 400.0))


def test_scan_overlap_refuses_voxel_indices_beyond_int64():
    """voxel_size=1e-300 (or a 1e300 coordinate) wrapped the int64 voxel keys with a warning
    only: distant points shared a voxel, and a scan's overlap with itself came out 0.0."""
    X = np.random.default_rng(0).uniform(-50.0, 50.0, (500, 3))
    assert scan_overlap(X, X, np.eye(4), 1e-6) == 1.0  # still fine: indices of 5e7
    with pytest.raises(ValueError, match="source: .*voxel_size .*raise voxel_size"):
        scan_overlap(X, X, np.eye(4), 1e-300)
    far = np.array([[1e300, 0.0, 0.0], [-1e300, 0.0, 0.0]])  # was overlap 1.0 with the origin
    with pytest.raises(ValueError, match="target: .*beyond int64"):
        scan_overlap(np.zeros((1, 3)), far, np.eye(4))
