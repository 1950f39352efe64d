"""Normals and neighbours: analytic shapes, brute force, and PCL as oracles."""

from __future__ import annotations

import numpy as np
import pytest

import surfelcore
from conftest import noisy_plane


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def test_noisy_plane_normals_within_one_degree_and_facing_sensor():
    pts, normal = noisy_plane()
    s = surfelcore.make_surfels(pts, voxel_size=0.3)
    assert s.valid.mean() > 0.99
    to_sensor = -s.positions / np.linalg.norm(s.positions, axis=1, keepdims=True)
    expected = np.where((to_sensor @ normal)[:, None] > 0, normal, -normal)
    err = angle_deg(s.normals[s.valid].astype(np.float64), expected[s.valid])
    assert np.percentile(err, 95) < 1.0
    assert np.all(np.sum(s.normals * to_sensor, axis=1) >= 0)
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-5)


def test_sphere_normals_are_radial_and_point_inward_toward_the_centre_sensor():
    rng = np.random.default_rng(5)
    d = rng.normal(size=(40000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = 10.0 * d  # sensor at the centre of a 10 m sphere
    s = surfelcore.make_surfels(pts, voxel_size=0.4)
    radial = s.positions / np.linalg.norm(s.positions, axis=1, keepdims=True)
    err = angle_deg(s.normals.astype(np.float64), -radial)
    assert s.valid.all()
    assert np.percentile(err, 99) < 2.0


def test_knn_matches_brute_force():
    rng = np.random.default_rng(6)
    pts = rng.uniform(-3, 3, size=(3000, 3)).astype(np.float32)
    queries = rng.uniform(-3, 3, size=(200, 3)).astype(np.float32)
    idx, d2 = surfelcore.knn_search(pts, 16, queries)
    brute = ((queries[:, None, :].astype(np.float64) - pts[None].astype(np.float64)) ** 2).sum(-1)
    ref_d2 = np.sort(brute, axis=1)[:, :16]
    np.testing.assert_allclose(d2, ref_d2, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.take_along_axis(brute, idx, axis=1), ref_d2, rtol=1e-5, atol=1e-6)
    self_idx, self_d2 = surfelcore.knn_search(pts, 4)
    np.testing.assert_array_equal(self_idx[:, 0], np.arange(len(pts)))
    assert np.all(self_d2[:, 0] == 0)


def test_normals_agree_with_pcl_normal_estimation_on_real_scan(kitti_scan):
    from surfelcore import _pcl

    s = surfelcore.make_surfels(kitti_scan[:, :3], voxel_size=0.3, k=16)
    ref = _pcl.estimate_normals(np.ascontiguousarray(s.positions), 16, (0.0, 0.0, 0.0))
    ok = s.valid & np.all(np.isfinite(ref), axis=1)
    assert ok.mean() > 0.98
    err = angle_deg(s.normals[ok].astype(np.float64), ref[ok].astype(np.float64))
    # Same neighbourhoods, same estimator: PCL works in float32, we in float64.
    assert np.median(err) < 0.01
    assert np.percentile(err, 99) < 0.5


def test_collinear_and_duplicate_neighbourhoods_fall_back_and_are_flagged():
    line = np.column_stack([np.linspace(5, 15, 200), np.full(200, 2.0), np.zeros(200)])
    s = surfelcore.make_surfels(line, voxel_size=0.1, k=8)
    assert not s.valid.any()
    to_sensor = -s.positions / np.linalg.norm(s.positions, axis=1, keepdims=True)
    np.testing.assert_allclose(s.normals, to_sensor, atol=1e-5)

    same = np.tile([[4.0, 1.0, -1.0]], (50, 1))
    s = surfelcore.make_surfels(same, k=3)
    assert len(s) == 1 and not s.valid[0]
    assert np.all(np.isfinite(s.normals))


@pytest.mark.parametrize("k", [3, 8, 30])
def test_fewer_surfels_than_k_uses_all_of_them(k):
    rng = np.random.default_rng(7)
    pts = rng.normal([10, 0, 0], 0.05, size=(60, 3))  # a few voxels only
    s = surfelcore.make_surfels(pts, voxel_size=0.1, k=k)
    assert np.all(np.isfinite(s.normals)) and len(s) >= 1
