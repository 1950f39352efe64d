"""Open3D point clouds as input (the same surfels and poses as their arrays) and as output."""

from __future__ import annotations

import numpy as np
import pytest

import surfelcore
from surfelcore.data import shared_data_dir

o3d = pytest.importorskip("open3d")

HDL32 = shared_data_dir() / "hdl32"
needs_hdl32 = pytest.mark.skipif(
    not (HDL32 / "source.bin").is_file(),
    reason=f"shared real scans not found in {shared_data_dir()}",
)


def _scan(name: str) -> tuple[np.ndarray, np.ndarray]:
    return surfelcore.read_points(HDL32 / f"{name}.bin")


def _same(a: surfelcore.Surfels, b: surfelcore.Surfels) -> None:
    for name in ("positions", "normals", "radii", "intensity", "valid"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@needs_hdl32
def test_legacy_point_cloud_gives_its_points_surfels():
    xyz, _ = _scan("source")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.astype(np.float64)))
    got = surfelcore.make_surfels(cloud, num_threads=1)
    _same(got, surfelcore.make_surfels(xyz.astype(np.float64), num_threads=1))
    assert got.intensity is None


@needs_hdl32
def test_tensor_point_cloud_gives_positions_and_intensity():
    xyz, intensity = _scan("source")
    cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor(xyz))
    cloud.point.intensity = o3d.core.Tensor(intensity[:, None])
    got = surfelcore.make_surfels(cloud, num_threads=1)
    _same(got, surfelcore.make_surfels(xyz, intensity, num_threads=1))
    assert got.intensity is not None
    # an explicit intensity wins over the cloud's, as it does over a fourth column
    flat = np.ones_like(intensity)
    _same(
        surfelcore.make_surfels(cloud, flat, num_threads=1),
        surfelcore.make_surfels(xyz, flat, num_threads=1),
    )


@needs_hdl32
def test_register_takes_open3d_clouds():
    (src, src_i), (tgt, tgt_i) = _scan("source"), _scan("target")
    clouds = []
    for xyz, intensity in ((src, src_i), (tgt, tgt_i)):
        cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor(xyz))
        cloud.point.intensity = o3d.core.Tensor(intensity[:, None])
        clouds.append(cloud)
    got = surfelcore.register(*clouds, refine=False)
    want = surfelcore.register(
        np.column_stack([src, src_i]), np.column_stack([tgt, tgt_i]), refine=False
    )
    assert np.array_equal(got.transformation, want.transformation)


def test_empty_clouds_are_named():
    with pytest.raises(ValueError, match="points is empty"):
        surfelcore.make_surfels(o3d.geometry.PointCloud())
    with pytest.raises(
        ValueError, match="points: the open3d.t.geometry.PointCloud has no positions"
    ):
        surfelcore.make_surfels(o3d.t.geometry.PointCloud())


@needs_hdl32
def test_to_open3d_holds_positions_and_normals_in_order():
    xyz, intensity = _scan("source")
    s = surfelcore.make_surfels(xyz, intensity, num_threads=1)
    cloud = s.to_open3d()
    assert np.array_equal(np.asarray(cloud.points), s.positions.astype(np.float64))
    assert np.array_equal(np.asarray(cloud.normals), s.normals.astype(np.float64))


def test_register_names_the_empty_cloud():
    with pytest.raises(
        ValueError, match="^target: the open3d.t.geometry.PointCloud has no positions"
    ):
        surfelcore.register(np.zeros((100, 3)), o3d.t.geometry.PointCloud())
