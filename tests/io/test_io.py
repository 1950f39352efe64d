"""read_points for KITTI .bin, .npy, .pcd and .ply."""

from __future__ import annotations

import numpy as np
import pytest

import surfelcore


def cloud(n=1000):
    rng = np.random.default_rng(19)
    return rng.uniform(-20, 20, (n, 3)).astype(np.float32), rng.uniform(0, 1, n).astype(np.float32)


def test_kitti_bin_round_trip(tmp_path):
    pts, inten = cloud()
    path = tmp_path / "000001.bin"
    np.column_stack([pts, inten]).astype("<f4").tofile(path)
    p, i = surfelcore.read_points(path)
    np.testing.assert_array_equal(p, pts)
    np.testing.assert_array_equal(i, inten)
    (tmp_path / "bad.bin").write_bytes(b"\0" * 10)
    with pytest.raises(ValueError, match="not a KITTI .bin"):
        surfelcore.read_points(tmp_path / "bad.bin")


def test_real_kitti_file(kitti_scan):
    from conftest import SHARED_DATA

    p, i = surfelcore.read_points(SHARED_DATA / "kitti" / "000000.bin")
    assert p.shape == (123_389, 3) and i.shape == (123_389,)
    np.testing.assert_array_equal(p, kitti_scan[:, :3])


def test_npy(tmp_path):
    pts, inten = cloud()
    np.save(tmp_path / "a.npy", pts)
    np.save(tmp_path / "b.npy", np.column_stack([pts, inten]))
    p, i = surfelcore.read_points(tmp_path / "a.npy")
    assert i is None and np.array_equal(p, pts)
    p, i = surfelcore.read_points(tmp_path / "b.npy")
    np.testing.assert_array_equal(i, inten)


def test_pcd_through_pcl(tmp_path):
    from surfelcore import _pcl

    pts, _ = cloud()
    _pcl.write_pcd(str(tmp_path / "c.pcd"), pts)
    p, i = surfelcore.read_points(tmp_path / "c.pcd")
    assert i is None
    np.testing.assert_array_equal(p, pts)


def test_ply_with_intensity_through_pcl(tmp_path):
    pts, inten = cloud(50)
    header = (
        "ply\nformat ascii 1.0\nelement vertex 50\nproperty float x\nproperty float y\n"
        "property float z\nproperty float intensity\nend_header\n"
    )
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in np.column_stack([pts, inten]))
    (tmp_path / "d.ply").write_text(header + body + "\n")
    p, i = surfelcore.read_points(tmp_path / "d.ply")
    np.testing.assert_allclose(p, pts, atol=1e-5)
    np.testing.assert_allclose(i, inten, atol=1e-5)


def test_missing_and_unsupported_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        surfelcore.read_points(tmp_path / "nope.bin")
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="unsupported file type"):
        surfelcore.read_points(tmp_path / "x.xyz")
    (tmp_path / "broken.pcd").write_text("not a pcd")
    with pytest.raises(ValueError, match="cannot read PCD"):
        surfelcore.read_points(tmp_path / "broken.pcd")


def test_every_reader_refuses_a_file_of_no_points(tmp_path):
    """An empty PCD or PLY was refused while an empty .bin or .npy came back as a (0, 3) cloud
    (make_surfels then said "points is empty", naming no file)."""
    (tmp_path / "empty.bin").write_bytes(b"")
    np.save(tmp_path / "empty.npy", np.zeros((0, 4), np.float32))
    for name in ("empty.bin", "empty.npy"):
        with pytest.raises(ValueError, match=f"{name} holds no points"):
            surfelcore.read_points(tmp_path / name)
    with pytest.raises(ValueError, match="holds no points"):  # the data loaders' reader too
        from surfelcore.io import _read_kitti_bin

        _read_kitti_bin(tmp_path / "empty.bin")


def test_malformed_pcd_and_ply_raise_instead_of_crashing(tmp_path):
    (tmp_path / "a.pcd").write_text(
        "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 0\nPOINTS 0\nDATA ascii\n"
    )
    with pytest.raises(ValueError, match="no points"):
        surfelcore.read_points(tmp_path / "a.pcd")
    (tmp_path / "b.ply").write_text("ply\nformat ascii 1.0\nelement face 3\nend_header\n")
    with pytest.raises(ValueError, match="no vertices"):
        surfelcore.read_points(tmp_path / "b.ply")
    (tmp_path / "c.ply").write_bytes(b"\x00\x01garbage")
    with pytest.raises(ValueError, match="PLY"):
        surfelcore.read_points(tmp_path / "c.ply")
