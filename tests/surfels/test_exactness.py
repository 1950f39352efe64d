"""The exactness behind the benchmark's numbers.

1. Voxel centroids, counts and mean intensity against a NumPy reference (float64 np.add.at):
   real scans, a shuffled scan, +1e7 m coordinates, dense voxels, NaN/Inf/(0, 0, 0) rows.
2. k-NN exactness through the normals: a brute-force reference computes float32 squared
   distances in the core's operation order, breaks ties by index, then does the PCA in float64,
   on grids with many exact distance ties, a lattice cloud, tiny and collinear sets, and a
   KITTI scan with k = 3 and k = 40. Inputs are exactly representable, so the reference sees
   the same local coordinates as the core.
3. make_surfels bitwise identical for 1-4 threads on tiled real scans of 10k-1M points.
"""

from __future__ import annotations

import importlib.util
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import surfelcore


def _load_harness():
    # The benchmark harness is not part of the package: load it from the checkout by path.
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_preprocess.py"
    spec = importlib.util.spec_from_file_location("bench_preprocess", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


sized_scan = _load_harness().sized_scan


def reference_voxels(pts, inten, v):
    p = pts.astype(np.float64)
    ok = np.all(np.isfinite(p), 1) & ~np.all(p == 0, 1)
    if inten is not None:
        ok &= np.isfinite(inten)
    p = p[ok]
    cells = np.floor(p / v).astype(np.int64)
    u, inv, cnt = np.unique(
        (cells - cells.min(0))[:, ::-1], axis=0, return_inverse=True, return_counts=True
    )
    inv = inv.ravel()
    s = np.zeros((len(u), 3))
    np.add.at(s, inv, p)
    mean_i = None
    if inten is not None:
        si = np.zeros(len(u))
        np.add.at(si, inv, inten[ok].astype(np.float64))
        mean_i = si / cnt
    return s / cnt[:, None], cnt, mean_i


VOXEL_CASES = ["kitti 0.3", "kitti 0.1", "shuffled", "offset 1e7", "dense voxels", "bad rows"]


@pytest.mark.parametrize("case", VOXEL_CASES)
def test_voxel_grid_matches_numpy_reference(case, kitti_scan):
    rng = np.random.default_rng(0)
    pts, inten, v = {
        "kitti 0.3": lambda: (kitti_scan[:, :3], kitti_scan[:, 3], 0.3),
        "kitti 0.1": lambda: (kitti_scan[:, :3], kitti_scan[:, 3], 0.1),
        "shuffled": lambda: (kitti_scan[rng.permutation(len(kitti_scan))][:, :3], None, 0.3),
        "offset 1e7": lambda: (kitti_scan[:, :3].astype(np.float64) + 1e7, None, 0.3),
        "dense voxels": lambda: (rng.normal(0, 0.5, (200_000, 3)), None, 0.25),
        "bad rows": lambda: (
            np.vstack([kitti_scan[:1000, :3], [[np.nan, 0, 0], [0, 0, 0], [np.inf, 1, 1]]]),
            None,
            0.3,
        ),
    }[case]()
    mean, cnt, mean_i = reference_voxels(pts, inten, v)
    with warnings.catch_warnings():
        # the 1e7 m case warns about float32 positions (tested in test_bad_input); its
        # centroids are compared with the NumPy reference at the documented resolution below
        warnings.simplefilter("ignore", UserWarning)
        outs = [
            surfelcore.voxel_downsample(pts, inten, voxel_size=v, num_threads=t) for t in (1, 2, 3)
        ]
    cen, out_i, counts = outs[0]
    for other in outs[1:]:
        np.testing.assert_array_equal(other[0], cen)
        np.testing.assert_array_equal(other[2], counts)
    np.testing.assert_array_equal(counts, cnt)
    assert np.max(np.abs(cen - mean) / np.maximum(1, np.abs(mean))) < 1e-6  # float32 output
    if inten is not None:
        assert np.max(np.abs(out_i - mean_i)) < 1e-6


def reference_normals(local, k, sensor_local):
    m = len(local)
    kk = min(k, m)
    normals, valid, spacing = np.zeros((m, 3)), np.zeros(m, bool), np.zeros(m)
    for i in range(m):
        d = local - local[i]
        d2 = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2]  # float32, core order
        order = np.lexsort((np.arange(m), d2))[:kk]
        p = local[order].astype(np.float64)
        w, vec = np.linalg.eigh(np.cov(p.T, bias=True) * kk)
        ok = w[2] > 0 and w[1] > 1e-6 * w[2]
        to_sensor = sensor_local - local[i]
        n = vec[:, 0]
        if ok:
            n = -n if n @ to_sensor < 0 else n
        else:
            length = np.linalg.norm(to_sensor)
            n = to_sensor / length if length > 0 else np.array([0.0, 0.0, 1.0])
        normals[i], valid[i] = n, ok
        spacing[i] = np.sqrt(d2[order].astype(np.float64)).sum() / max(kk - 1, 1)
    return normals, valid, spacing


def _normal_case(case, kitti_scan):
    rng = np.random.default_rng(0)
    if case == "grid with exact ties":
        g = np.stack(np.meshgrid(np.arange(40), np.arange(40), indexing="ij"), -1).reshape(-1, 2)
        z = np.round(np.sin(g[:, 0] / 5) * 8) / 8
        return np.column_stack([g + 0.5, z + 10.5]), 1.0, 16
    if case == "lattice cloud":
        c = np.unique(rng.integers(0, 30, size=(3000, 3)), axis=0)
        return c + 0.5 + np.round(rng.uniform(-0.4, 0.4, c.shape) * 16) / 16, 1.0, 16
    if case == "5 points, k=5":
        pts = [[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [2.5, 0.75, 0.5], [0.5, 3.5, 1.5], [5.5, 2.5, 0.5]]
        return np.array(pts), 1.0, 5
    if case == "collinear":
        return np.column_stack([np.arange(50) + 0.5, np.full(50, 0.5), np.full(50, 0.5)]), 1.0, 16
    k = int(case.rsplit("=", 1)[1])
    return kitti_scan[::7, :3], 0.5, k


NORMAL_CASES = ["grid with exact ties", "lattice cloud", "5 points, k=5", "collinear"]


@pytest.mark.parametrize("case", NORMAL_CASES + ["kitti/7, k=40", "kitti/7, k=3"])
def test_knn_and_pca_match_brute_force_with_index_tie_break(case, kitti_scan):
    pts, v, k = _normal_case(case, kitti_scan)
    # The density radius is the mean neighbour spacing / (scale * voxel): it exposes the spacing.
    s = surfelcore.make_surfels(
        pts, voxel_size=v, k=k, num_threads=2, radius_mode="density", density_scale=1e6
    )
    pos = s.positions.astype(np.float64)
    cells = np.floor(pos / v)
    origin = 0.5 * (cells.min(0) + cells.max(0) + 1) * v
    local = (pos - origin).astype(np.float32)
    n, valid, spacing = reference_normals(local, k, -origin)
    np.testing.assert_array_equal(valid, s.valid)
    both = valid & s.valid
    assert np.all(np.abs(np.sum(n * s.normals, 1))[both] >= 1 - 1e-5)
    rel = np.abs(s.radii * 1e6 * v - spacing) / np.maximum(spacing, 1e-12)
    assert np.max(rel) < 1e-5


@pytest.mark.parametrize(("n", "voxel"), [(10_000, 0.3), (300_000, 0.1), (1_000_000, 0.3)])
def test_make_surfels_bitwise_identical_for_one_to_four_threads(
    n, voxel, kitti_scan, kitti_scan_000049
):
    pts = sized_scan([kitti_scan, kitti_scan_000049], n)
    ref = surfelcore.make_surfels(pts, voxel_size=voxel, num_threads=1)
    for threads in (2, 3, 4):
        out = surfelcore.make_surfels(pts, voxel_size=voxel, num_threads=threads)
        for name in ("positions", "normals", "radii", "valid"):
            np.testing.assert_array_equal(getattr(out, name), getattr(ref, name), err_msg=name)
