"""The camera ring of a scan in any frame: the spin axis, and radii that do not see the frame."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import surfelcore
from surfelcore.config import RegisterConfig
from surfelcore.surfels import SPIN_TOLERANCE, Camera, ring_cameras, scan_camera_arrays, spin_axis
from surfelcore.surfels._cameras import camera_arrays


def rotated(points: np.ndarray, R: np.ndarray) -> np.ndarray:
    out = np.array(points, dtype=np.float64)
    out[:, :3] = out[:, :3] @ R.T
    return out


def lidar_scan(n=30000, low=-25.0, high=3.0, seed=4) -> np.ndarray:
    """A rotating LiDAR's rays (elevations in [low, high] degrees) to a street-like scene: the
    ranges depend on azimuth (a wall on one side), which pulls a second-moment axis estimate."""
    rng = np.random.default_rng(seed)
    az = rng.uniform(-np.pi, np.pi, n)
    el = np.radians(rng.uniform(low, high, n))
    r = np.where(np.cos(az) > 0.3, 4.0, 40.0) * rng.uniform(0.8, 1.2, n)
    return np.column_stack(
        [r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)]
    )


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(min(1.0, abs(float(a @ b))))))


def test_spin_axis_follows_any_rotation_of_a_real_scan(kitti_scan):
    """The KITTI HDL-64E scan in its sensor frame: axis z, and z needs no wider band; rotated
    (tilts up to 180 degrees), the axis is the rotated z within the search's few degrees."""
    axis, band, z_band = spin_axis(kitti_scan)
    assert angle_deg(axis, np.array([0.0, 0, 1])) < 2.0
    assert z_band - band <= SPIN_TOLERANCE
    for i in range(6):
        R = Rotation.random(random_state=np.random.default_rng([7, i])).as_matrix()
        axis_r, band_r, _ = spin_axis(rotated(kitti_scan, R))
        assert angle_deg(axis_r, R[:, 2]) < 3.0
        assert axis_r[2] >= 0 and abs(np.linalg.norm(axis_r) - 1) < 1e-12
        assert abs(band_r - band) < 0.02  # the same rays: the same band


@pytest.mark.parametrize(("low", "high"), [(-25.0, 3.0), (-45.0, 45.0), (-15.0, 15.0)])
def test_spin_axis_of_asymmetric_and_wide_fields_of_view(low, high):
    pts = lidar_scan(low=low, high=high)
    R = Rotation.from_rotvec([1.2, -0.4, 0.3]).as_matrix()
    axis, band, _ = spin_axis(pts @ R.T)
    assert angle_deg(axis, R[:, 2]) < 1.5
    assert abs(np.degrees(np.arcsin(band)) - max(-low, high)) < 2.0


def test_a_scan_in_its_sensor_frame_keeps_the_default_radii(kitti_scan):
    default = surfelcore.make_surfels(kitti_scan)
    scan = surfelcore.make_surfels(kitti_scan, cameras="scan")
    np.testing.assert_array_equal(scan.radii, default.radii)
    np.testing.assert_array_equal(scan.positions, default.positions)


def test_a_tilted_scan_gets_the_radii_of_its_sensor_frame(kitti_scan):
    """Tilted by 90 degrees, the sensor ring sees a third of the surfels no longer (radius 1:
    no weight in the network) and the rest under other angles; the scan ring sees them all,
    with the sensor frame's distribution of radii."""
    R = Rotation.from_rotvec([np.pi / 2, 0, 0]).as_matrix()
    tilted = rotated(kitti_scan, R)
    upright = surfelcore.make_surfels(kitti_scan).radii
    ring = surfelcore.make_surfels(tilted).radii
    scan = surfelcore.make_surfels(tilted, cameras="scan").radii
    assert np.mean(ring >= 0.999) > 0.2
    assert np.mean(scan >= 0.999) <= np.mean(upright >= 0.999) + 0.005
    assert abs(np.mean(scan) - np.mean(upright)) < 0.01
    qs = [0.1, 0.5, 0.9]
    np.testing.assert_allclose(np.quantile(scan, qs), np.quantile(upright, qs), atol=0.02)


def test_scan_cameras_keep_the_ring_when_no_axis_is_better():
    """Directions all over the sphere (no spin axis; e.g. a rotating line scanner's full
    sphere): the frame's ring, unchanged."""
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(20000, 3)) * 10
    ring = [Camera(a, 115.0) for a in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0))]
    axes, half = scan_camera_arrays(pts, cameras=ring)
    expected = camera_arrays(ring)
    np.testing.assert_array_equal(axes, expected[0])
    np.testing.assert_array_equal(half, expected[1])


def test_scan_cameras_turn_the_ring_onto_the_axis():
    R = Rotation.from_rotvec([0.0, 1.3, 0.0]).as_matrix()
    axes, half = scan_camera_arrays(lidar_scan() @ R.T)
    axis, _, _ = spin_axis(lidar_scan() @ R.T)
    np.testing.assert_allclose(axes @ axis, 0.0, atol=1e-12)  # the ring is normal to the axis
    np.testing.assert_allclose(np.linalg.norm(axes, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.degrees(2 * half), 120.0)


def test_too_few_rays_keep_the_sensor_ring():
    pts = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 0], [np.nan, 0, 0]])
    axis, band, z_band = spin_axis(pts)
    assert axis.tolist() == [0.0, 0.0, 1.0] and band == z_band == 1.0


def test_cameras_argument_is_checked():
    pts = lidar_scan(n=3000)
    with pytest.raises(ValueError, match="points"):
        spin_axis(pts[:, :2])
    with pytest.raises(TypeError, match="points"):
        spin_axis("scan")
    with pytest.raises(ValueError, match="sensor_origin"):
        spin_axis(pts, sensor_origin=(0.0, np.nan, 0.0))
    with pytest.raises(TypeError, match="cameras"):
        scan_camera_arrays(pts, cameras=5)
    with pytest.raises(ValueError, match="cameras"):
        surfelcore.make_surfels(pts, cameras="sensor")
    with pytest.raises(ValueError, match="RegisterConfig.cameras"):
        RegisterConfig(cameras="ring")


def test_register_makes_its_surfels_with_the_configured_ring(hdl32_pair):
    """register(raw points) is register(make_surfels(raw, cameras=...)) for both rings."""
    src, tgt, _ = hdl32_pair
    src = rotated(src, Rotation.from_rotvec([0.0, 1.4, 0.0]).as_matrix())
    for ring, cameras in (("scan", "scan"), ("sensor", None)):
        config = RegisterConfig(cameras=ring)
        raw = surfelcore.register(src, tgt, refine=False, config=config, num_threads=2)
        made = surfelcore.register(
            surfelcore.make_surfels(src, cameras=cameras),
            surfelcore.make_surfels(tgt, cameras=cameras),
            refine=False,
            config=config,
            num_threads=2,
        )
        np.testing.assert_array_equal(raw.network_transformation, made.network_transformation)


def test_a_band_wider_than_the_ring_reaches_keeps_the_ring():
    """Rays within 75 degrees of a tilted plane: a thinnest band exists, but 4 cameras of 120
    degrees reach 60 degrees from their plane, so turning could not let them see it."""
    R = Rotation.from_rotvec([0.9, 0.0, 0.0]).as_matrix()
    pts = lidar_scan(low=-75.0, high=75.0) @ R.T
    _, band, z_band = spin_axis(pts)
    assert z_band - band > SPIN_TOLERANCE and band > np.sin(np.radians(60))
    axes, _ = scan_camera_arrays(pts)
    np.testing.assert_array_equal(axes, camera_arrays(ring_cameras())[0])
