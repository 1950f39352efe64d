"""Farthest-point sampling for the network's fixed-count input."""

from __future__ import annotations

import numpy as np
import pytest

import surfelcore


def numpy_fps(points: np.ndarray, n: int, start: int) -> np.ndarray:
    """Brute force; once every point coincides with a sample (distance 0 everywhere), the rest
    are the unpicked points in index order (the sampler's rule, so indices stay distinct)."""
    picked = [start]
    d = np.full(len(points), np.inf, dtype=np.float32)
    for _ in range(n - 1):
        diff = points - points[picked[-1]]
        d = np.minimum(d, np.einsum("ij,ij->i", diff, diff))
        if d.max() == 0:
            rest = np.setdiff1d(np.arange(len(points)), picked)
            return np.array(picked + rest[: n - len(picked)].tolist())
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


@pytest.mark.parametrize("cloud", ["grid", "duplicates", "clusters", "line", "scan"])
def test_fps_skipping_buckets_matches_the_full_scan(cloud):
    # The sampler skips buckets whose box cannot get closer: on ties (a grid), duplicates, very
    # uneven density, a degenerate (flat) box and a scan-sized cloud of many buckets (512 points
    # each) it must still pick what a full scan picks.
    rng = np.random.default_rng(21)
    if cloud == "grid":
        pts = np.stack(np.meshgrid(*[np.arange(12)] * 3), -1).reshape(-1, 3)
    elif cloud == "duplicates":
        pts = np.repeat(rng.normal(size=(150, 3)), 5, axis=0)
    elif cloud == "clusters":
        centres = rng.uniform(-50, 50, size=(6, 3))
        scales = [0.05, 0.2, 1.0, 3.0, 8.0, 0.01]
        pts = np.concatenate(
            [c + s * rng.normal(size=(700, 3)) for c, s in zip(centres, scales, strict=True)]
        )
    elif cloud == "line":
        pts = np.zeros((2500, 3))
        pts[:, 0] = np.round(rng.uniform(0, 30, 2500), 1)
    else:  # a LiDAR-like density: dense near the origin, sparse far away, a ground plane
        r = 80.0 * rng.random(30_000) ** 2
        phi = rng.uniform(0, 2 * np.pi, 30_000)
        pts = np.stack([r * np.cos(phi), r * np.sin(phi), rng.normal(0, 0.05, 30_000)], -1)
    pts = np.ascontiguousarray(pts, dtype=np.float32)
    a = surfelcore.farthest_point_sampling(pts, 600, seed=5)
    np.testing.assert_array_equal(a, numpy_fps(pts, 600, int(a[0])))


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


def test_the_core_sampler_refuses_non_finite_points():
    # The public function checks its input; the core's own check keeps its median splits and
    # bucket bounds well defined for any caller (NaN has no order).
    from surfelcore import _core

    pts = np.random.default_rng(22).normal(size=(500, 3)).astype(np.float32)
    pts[17, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        _core.farthest_point_sampling(pts, 10, 0, 1)
    with pytest.raises(ValueError, match="finite"):
        surfelcore.farthest_point_sampling(pts, 10)


def test_fewer_distinct_points_than_samples_still_gives_distinct_indices():
    """Once every point coincides with a sample the argmax picked a sample again ([35, 0, 0, 0,
    0] for two distinct points); the rest are now the unpicked points in index order."""
    P = np.zeros((50, 3), np.float32)
    P[0] = [1.0, 0.0, 0.0]
    picked = surfelcore.farthest_point_sampling(P, 5, num_threads=1)
    assert len(set(picked.tolist())) == 5
    assert picked[1] == 0 and list(picked[2:]) == [1, 2, 3]  # 35 is the seeded start
    # a cloud of distinct points never reaches that branch: exact farthest-point order
    Q = np.random.default_rng(3).random((300, 3)).astype(np.float32)
    fast = surfelcore.farthest_point_sampling(Q, 40, num_threads=1)
    assert len(set(fast.tolist())) == 40
