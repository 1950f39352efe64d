"""Farthest-point sampling for the network's fixed-count input."""

from __future__ import annotations

import numpy as np

import surfelcore


def numpy_fps(points: np.ndarray, n: int, start: int) -> np.ndarray:
    picked = [start]
    d = np.full(len(points), np.inf, dtype=np.float32)
    for _ in range(n - 1):
        diff = points - points[picked[-1]]
        d = np.minimum(d, np.einsum("ij,ij->i", diff, diff))
        picked.append(int(np.argmax(d)))
    return np.array(picked)


def test_fps_matches_reference_and_is_seeded():
    pts = np.random.default_rng(13).uniform(-5, 5, size=(3000, 3)).astype(np.float32)
    a = surfelcore.farthest_point_sampling(pts, 200, seed=3)
    np.testing.assert_array_equal(a, numpy_fps(pts, 200, int(a[0])))
    np.testing.assert_array_equal(a, surfelcore.farthest_point_sampling(pts, 200, seed=3))
    assert surfelcore.farthest_point_sampling(pts, 200, seed=4)[0] != a[0]
    np.testing.assert_array_equal(a[:50], surfelcore.farthest_point_sampling(pts, 50, seed=3))
    assert len(np.unique(a)) == 200


def test_num_surfels_keeps_a_deterministic_fps_subset(kitti_scan):
    full = surfelcore.make_surfels(kitti_scan)
    s = surfelcore.make_surfels(kitti_scan, num_surfels=1024, seed=7)
    t = surfelcore.make_surfels(kitti_scan, num_surfels=1024, seed=7, num_threads=1)
    assert len(s) == 1024
    np.testing.assert_array_equal(s.positions, t.positions)
    # Every kept surfel is one of the full set, with the same normal and radius.
    idx, d2 = surfelcore.knn_search(full.positions, 1, s.positions)
    assert np.all(d2[:, 0] == 0)
    np.testing.assert_array_equal(full.normals[idx[:, 0]], s.normals)
    np.testing.assert_array_equal(full.radii[idx[:, 0]], s.radii)
    # FPS spreads out: the sample covers the scan far better than its first 1024 voxels.
    spread = np.linalg.norm(s.positions - s.positions.mean(0), axis=1).mean()
    assert spread > np.linalg.norm(full.positions - full.positions.mean(0), axis=1).mean()


def test_fewer_surfels_than_requested_keeps_all():
    pts = np.random.default_rng(14).uniform(0, 2, size=(500, 3)) + [3, 0, 0]
    full = surfelcore.make_surfels(pts, voxel_size=0.5, k=4)
    s = surfelcore.make_surfels(pts, voxel_size=0.5, k=4, num_surfels=10_000)
    assert len(s) == len(full) < 10_000
    np.testing.assert_array_equal(s.positions, full.positions)
