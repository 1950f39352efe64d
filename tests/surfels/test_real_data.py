"""The pipeline on real scans from ../shared/data (skipped with a reason when absent)."""

from __future__ import annotations

import numpy as np

import surfelcore


def test_kitti_scan_surfels(kitti_scan):
    s = surfelcore.make_surfels(kitti_scan)
    assert 25_000 < len(s) < 32_000  # ~28.8k at 0.3 m
    assert s.valid.mean() > 0.98
    assert np.all((s.radii >= 0) & (s.radii <= 1))
    for arr in (s.positions, s.normals, s.radii, s.intensity):
        assert arr.dtype == np.float32 and arr.flags.c_contiguous and np.all(np.isfinite(arr))
    to_sensor = -s.positions
    assert np.all(np.sum(s.normals * to_sensor, axis=1) >= -1e-6)
    ground = (
        s.valid & (s.positions[:, 2] < -1.4) & (np.linalg.norm(s.positions[:, :2], axis=1) < 20)
    )
    assert np.median(np.abs(s.normals[ground, 2])) > 0.99  # the road is level


def test_kitti_mean_radius_grows_with_range(kitti_scan):
    # gamma = 1 isolates the geometric part of equations 1-3 (with intensity, KITTI's
    # reflectance, which falls with range, dominates the product).
    s = surfelcore.make_surfels(kitti_scan[:, :3])
    rng = np.linalg.norm(s.positions, axis=1)
    edges = [0, 5, 10, 20, 40, 80]
    means = [
        s.radii[(rng >= a) & (rng < b)].mean() for a, b in zip(edges[:-1], edges[1:], strict=True)
    ]
    assert np.all(np.diff(means) > 0), means


def test_hdl32_scan_with_integer_intensity(hdl32_scan):
    s = surfelcore.make_surfels(hdl32_scan)
    assert s.valid.mean() > 0.98
    assert s.intensity.max() > 1.0  # raw values are kept; gamma uses the 0-255 rule
    assert np.all((s.radii >= 0) & (s.radii <= 1))
