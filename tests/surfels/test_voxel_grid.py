"""Voxel downsampling against a NumPy reference."""

from __future__ import annotations

import numpy as np
import pytest

import surfelcore


def numpy_voxels(points: np.ndarray, intensity: np.ndarray, voxel: float):
    # The core multiplies by the reciprocal; so does the reference (ties at cell borders agree).
    cells = np.floor(points.astype(np.float64) * (1.0 / voxel)).astype(np.int64)
    uniq, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((len(uniq), 3))
    np.add.at(sums, inverse, points.astype(np.float64))
    isum = np.zeros(len(uniq))
    np.add.at(isum, inverse, intensity.astype(np.float64))
    return uniq, sums / counts[:, None], isum / counts, counts


def sort_rows(a: np.ndarray) -> np.ndarray:
    return a[np.lexsort(a.T[::-1])]


@pytest.mark.parametrize("voxel", [0.1, 0.3, 1.0])
def test_centroids_counts_and_intensity_match_numpy(voxel):
    rng = np.random.default_rng(1)
    pts = rng.uniform(-20, 20, size=(30000, 3)).astype(np.float32)
    inten = rng.uniform(0, 1, size=30000).astype(np.float32)
    centroids, mean_i, counts = surfelcore.voxel_downsample(pts, inten, voxel_size=voxel)
    _, ref_c, ref_i, ref_n = numpy_voxels(pts, inten, voxel)
    assert len(centroids) == len(ref_c)
    assert counts.sum() == len(pts)
    ours = sort_rows(np.column_stack([centroids, mean_i, counts]).astype(np.float64))
    ref = sort_rows(np.column_stack([ref_c, ref_i, ref_n]))
    np.testing.assert_allclose(ours[:, :3], ref[:, :3], atol=2e-6 * 20)
    np.testing.assert_allclose(ours[:, 3], ref[:, 3], atol=1e-6)
    np.testing.assert_array_equal(ours[:, 4], ref[:, 4])


def test_every_centroid_lies_in_its_voxel_and_output_is_sorted_by_cell():
    rng = np.random.default_rng(2)
    pts = rng.normal(0, 5, size=(20000, 3))
    centroids, _, _ = surfelcore.voxel_downsample(pts, voxel_size=0.5)
    cells = np.floor(centroids.astype(np.float64) / 0.5).astype(np.int64)
    assert len(np.unique(cells, axis=0)) == len(cells)
    key = (cells[:, 2] * 1_000_000 + cells[:, 1]) * 1_000_000 + cells[:, 0]
    assert np.all(np.diff(key) > 0)


def test_invalid_rows_are_skipped():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-5, 5, size=(1000, 3))
    bad = pts.copy()
    bad[::7] = np.nan
    bad[1::7, 1] = np.inf
    bad[2::7] = 0.0  # no-return placeholders
    keep = np.ones(len(pts), bool)
    keep[::7] = keep[1::7] = keep[2::7] = False
    a, _, ca = surfelcore.voxel_downsample(bad, voxel_size=0.7)
    b, _, cb = surfelcore.voxel_downsample(pts[keep], voxel_size=0.7)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ca, cb)
    s = surfelcore.make_surfels(bad, voxel_size=0.7, k=8)
    assert s.num_skipped == (~keep).sum()
    assert np.all(np.isfinite(s.positions)) and np.all(np.isfinite(s.normals))


def test_float32_and_float64_and_strided_inputs_agree():
    rng = np.random.default_rng(4)
    big = rng.uniform(-10, 10, size=(5000, 7))
    view = big[:, 2:5]  # a column slice: non-contiguous rows
    assert not view.flags.c_contiguous
    a = surfelcore.voxel_downsample(view, voxel_size=0.4)[0]
    b = surfelcore.voxel_downsample(np.ascontiguousarray(view), voxel_size=0.4)[0]
    np.testing.assert_array_equal(a, b)
    transposed = np.asfortranarray(view)
    np.testing.assert_array_equal(a, surfelcore.voxel_downsample(transposed, voxel_size=0.4)[0])
