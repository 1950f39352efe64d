"""Surfel radius: the paper's equations 1-3 against a NumPy implementation."""

from __future__ import annotations

import math
from contextlib import nullcontext

import numpy as np
import pytest

import surfelcore


def numpy_radius(positions, intensity, cameras, min_range, max_range, scale, origin=(0, 0, 0)):
    rays = positions.astype(np.float64) - np.asarray(origin)
    axes = np.array([c.axis for c in cameras])
    half = np.array([c.half_fov for c in cameras])
    cos = (rays @ axes.T) / np.linalg.norm(rays, axis=1, keepdims=True)
    best = np.argmax(cos, axis=1)
    a = axes[best]
    depth = np.sum(rays * a, axis=1)
    theta = np.arctan2(np.linalg.norm(np.cross(rays, a), axis=1), depth)
    # C = (1 + exp(-tan(theta_max))) * exp(1 / max_range); C * exp(-rho_hat) is written
    # exp(1 / max_range - rho_hat), which stays finite for millimetre ranges.
    c_angle = 1 + np.exp(-np.tan(half.max()))
    rho_hat = np.clip(1 / np.where(depth > 0, depth, np.inf), 1 / max_range, 1 / min_range)
    gamma = np.ones(len(rays)) if intensity is None else np.clip(intensity / scale, 0, 1)
    with np.errstate(over="ignore"):  # rays behind the camera: tan < 0; masked out below
        eps = gamma * c_angle * np.exp(1 / max_range - rho_hat) / (1 + np.exp(-np.tan(theta)))
    seen = (depth > 0) & (theta <= half[best])
    return np.where(seen, np.clip(eps, 0, 1), 1.0)


def scan(n=40000, seed=8):
    rng = np.random.default_rng(seed)
    az = rng.uniform(-np.pi, np.pi, n)
    el = rng.uniform(np.radians(-25), np.radians(3), n)
    r = rng.uniform(0.5, 150, n)
    pts = np.column_stack(
        [r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)]
    )
    return pts, rng.uniform(0, 1, n)


@pytest.mark.parametrize(
    "cameras",
    [None, surfelcore.front_camera(90.0), surfelcore.ring_cameras(6, 80.0)],
    ids=["ring4", "front", "ring6"],
)
def test_radius_matches_numpy_equations(cameras):
    pts, inten = scan()
    front = cameras is not None and len(cameras) == 1
    # The front camera sees a quarter of an all-around scan: make_surfels says most is unseen.
    with (
        pytest.warns(UserWarning, match="outside every virtual camera") if front else nullcontext()
    ):
        s = surfelcore.make_surfels(pts, inten, cameras=cameras, voxel_size=0.2, k=5)
    cams = cameras or surfelcore.ring_cameras()
    ref = numpy_radius(s.positions, s.intensity, cams, 1.0, 120.0, 1.0)
    np.testing.assert_allclose(s.radii, ref, atol=1e-5)
    if front:  # the front camera does not see behind it
        behind = s.positions[:, 0] < 0
        assert np.all(s.radii[behind] == 1.0)


def test_millimetre_ranges_give_the_equations_radii_not_nan():
    """C's factor exp(1 / max_range) alone overflows below max_range = 1.41 mm: 0.6.7 returned
    NaN radii there (inf * exp(-rho_hat) = inf * 0) with no error."""
    pts, inten = scan(8000, seed=3)
    pts *= 1e-5  # a scan shrunk to 1.5 mm
    s = surfelcore.make_surfels(
        pts, inten, voxel_size=2e-6, k=5, min_range=1e-5, max_range=1e-3, intensity_scale=1.0
    )
    assert np.isfinite(s.radii).all() and s.radii.min() >= 0 and s.radii.max() <= 1
    ref = numpy_radius(s.positions, s.intensity, surfelcore.ring_cameras(), 1e-5, 1e-3, 1.0)
    np.testing.assert_allclose(s.radii, ref, atol=1e-5)
    assert np.ptp(s.radii) > 0.1  # the formula at work, not a constant


def test_normaliser_makes_the_largest_attainable_radius_one():
    # gamma = 1, far away (rho_hat = 1/max_range) at the edge of a camera's cone: eps = 1.
    cam = surfelcore.Camera((1, 0, 0), 100.0)
    half = cam.half_fov - 1e-9
    d = 500.0
    edge = np.array([[d, d * math.tan(half), 0.0]])
    pts = edge + np.random.default_rng(0).normal(0, 1e-3, (20, 3))
    s = surfelcore.make_surfels(pts, cameras=[cam], voxel_size=10.0, k=3)
    assert s.radii.max() == pytest.approx(1.0, abs=1e-4)
    # ... and on the axis, close by, the radius is the smallest: C * exp(-1/min_range) / 2.
    near = np.array([[1.0, 0.0, 0.0]]) + np.random.default_rng(0).normal(0, 1e-3, (20, 3))
    s = surfelcore.make_surfels(near, cameras=[cam], voxel_size=10.0, k=3)
    c_norm = (1 + math.exp(-math.tan(cam.half_fov))) * math.exp(1 / 120.0)
    assert s.radii[0] == pytest.approx(c_norm * math.exp(-1.0) / 2, rel=1e-3)


def test_intensity_rule_and_explicit_scale():
    assert surfelcore.intensity_scale_for(None) == 1.0
    assert surfelcore.intensity_scale_for(np.array([0.1, 0.99])) == 1.0
    assert surfelcore.intensity_scale_for(np.array([0.0, 128.0])) == 255.0
    assert surfelcore.intensity_scale_for(np.array([10.0, 4000.0, np.nan])) == 4000.0
    assert surfelcore.intensity_scale_for(np.array([0.5, np.inf, -np.inf])) == 1.0
    assert surfelcore.intensity_scale_for(np.array([np.nan, np.nan])) == 1.0
    assert surfelcore.intensity_scale_for(np.zeros(0)) == 1.0


@pytest.mark.parametrize("top", [0.9, 128.0, 4000.0])
def test_core_applies_the_same_gamma_rule(top):
    # make_surfels finds the maximum in the core; an explicit intensity_scale_for must agree,
    # rows the core skips (a (0, 0, 0) placeholder, a NaN coordinate) included.
    rng = np.random.default_rng(int(top))
    pts = np.column_stack([rng.uniform(-20, 20, (4000, 3)), rng.uniform(0, top / 2, 4000)])
    pts[0] = (0.0, 0.0, 0.0, top)  # skipped row holding the largest intensity
    pts[1, 0], pts[1, 3] = np.nan, top / 3
    pts[2, 3] = np.inf  # skipped: infinite intensity, and not counted by the rule
    scale = surfelcore.intensity_scale_for(pts[:, 3])
    auto = surfelcore.make_surfels(pts, voxel_size=0.8, k=6)
    given = surfelcore.make_surfels(pts, voxel_size=0.8, k=6, intensity_scale=scale)
    np.testing.assert_array_equal(auto.radii, given.radii)
    assert auto.num_skipped == 3
    halved = surfelcore.make_surfels(pts, voxel_size=0.8, k=6, intensity_scale=scale / 2)
    assert not np.array_equal(auto.radii, halved.radii)
    pts, inten = scan(5000)
    a = surfelcore.make_surfels(pts, inten * 255, voxel_size=0.5, k=4)
    b = surfelcore.make_surfels(pts, inten, voxel_size=0.5, k=4)
    np.testing.assert_allclose(a.radii, b.radii, atol=1e-6)
    c = surfelcore.make_surfels(pts, inten, voxel_size=0.5, k=4, intensity_scale=0.5)
    assert np.all(c.radii >= b.radii - 1e-7)


def test_no_intensity_means_gamma_one_and_weights_are_one_minus_radii():
    pts, _ = scan(5000)
    s = surfelcore.make_surfels(pts, voxel_size=0.5, k=4)
    assert s.intensity is None
    ref = numpy_radius(s.positions, None, surfelcore.ring_cameras(), 1.0, 120.0, 1.0)
    np.testing.assert_allclose(s.radii, ref, atol=1e-5)
    np.testing.assert_allclose(s.weights, 1 - s.radii)
    valid = s.valid.copy()
    valid[::7] = False  # as if no plane had been fitted there
    marked = surfelcore.Surfels(s.positions, s.normals, s.radii, None, valid)
    w = marked.valid_weights
    assert w.dtype == np.float32 and np.all(w[~valid] == 0)
    np.testing.assert_array_equal(w[valid], marked.weights[valid])


def test_density_mode_follows_point_spacing():
    rng = np.random.default_rng(9)
    dense = np.column_stack([rng.uniform(0, 4, 20000), rng.uniform(0, 4, 20000), np.zeros(20000)])
    sparse = np.column_stack([rng.uniform(10, 30, 400), rng.uniform(0, 20, 400), np.zeros(400)])
    pts = np.vstack([dense, sparse]) + [5.0, 5.0, -1.5]
    s = surfelcore.make_surfels(pts, radius_mode="density", voxel_size=0.2, k=8)
    idx, d2 = surfelcore.knn_search(s.positions, 8)
    spacing = np.sqrt(d2[:, 1:]).mean(axis=1)
    np.testing.assert_allclose(s.radii, np.clip(spacing / (4.0 * 0.2), 0, 1), atol=1e-5)
    is_dense = s.positions[:, 0] < 9.5
    assert s.radii[is_dense].mean() < s.radii[~is_dense].mean()


def test_sensor_origin_moves_the_rays():
    pts, inten = scan(8000)
    origin = np.array([3.0, -2.0, 1.5])
    a = surfelcore.make_surfels(pts, inten, voxel_size=0.5, k=4)
    b = surfelcore.make_surfels(pts + origin, inten, voxel_size=0.5, k=4, sensor_origin=origin)
    ref = numpy_radius(b.positions, b.intensity, surfelcore.ring_cameras(), 1.0, 120.0, 1.0, origin)
    np.testing.assert_allclose(b.radii, ref, atol=1e-5)
    assert abs(len(a) - len(b)) < 0.05 * len(a)  # the grid moved, the scene did not


def test_only_a_cloud_mostly_outside_the_cameras_is_warned_about(hdl32_scan):
    """make_surfels warns when most valid surfels get radius 1 (unseen by every camera), as
    the default ring leaves a depth camera's view along z (a 3DMatch fragment): here the
    HDL-32E's points within 30 degrees of its x axis, turned so that x becomes z. The scan
    itself, and that view under a camera looking along z, are not warned about."""
    import warnings

    pts = np.asarray(hdl32_scan, dtype=np.float64)[:, :3]
    cone = pts[pts[:, 0] > np.linalg.norm(pts, axis=1) * np.cos(np.radians(30.0))]
    view = cone[:, [1, 2, 0]]  # x, y, z -> z, x, y: a proper rotation, x onto z
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        surfelcore.make_surfels(pts)
        surfelcore.make_surfels(view, cameras=[surfelcore.Camera((0.0, 0.0, 1.0), 70.0)])
    with pytest.warns(UserWarning, match=r"make_surfels: \d+ of \d+ valid surfels lie outside"):
        surfelcore.make_surfels(view)
