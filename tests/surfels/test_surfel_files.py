"""write_surfels / read_surfels: .npz and .ply round trips bit for bit, the files other tools
read (Open3D, surfelcore's own PCL-backed read_points), and the files that are refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import surfelcore
from surfelcore import Surfels, read_surfels, write_surfels
from surfelcore.data import shared_data_dir

KITTI = shared_data_dir() / "kitti" / "000000.bin"
needs_kitti = pytest.mark.skipif(not KITTI.is_file(), reason=f"{KITTI} not found")

FIELDS = ("positions", "normals", "radii", "intensity", "valid", "num_input", "num_skipped")


def _same(a: Surfels, b: Surfels) -> None:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), name
            assert x.flags.c_contiguous, name
        else:
            assert x == y, name


@pytest.fixture(scope="module")
def small() -> Surfels:
    rng = np.random.default_rng(3)
    points = rng.uniform(-8, 8, (6000, 3))
    points[:50] = np.nan  # counted in num_skipped
    s = surfelcore.make_surfels(points, rng.uniform(0, 40, 6000), voxel_size=0.8)
    assert s.num_skipped == 50 and s.intensity is not None
    # some invalid rows, so that the valid mask is checked in both directions
    return dataclasses.replace(s, valid=np.arange(len(s)) % 7 != 0)


@pytest.mark.parametrize("suffix", [".npz", ".ply"])
def test_round_trip_is_bit_for_bit(tmp_path, small, suffix):
    path = write_surfels(tmp_path / f"s{suffix}", small)
    assert path == tmp_path / f"s{suffix}"
    _same(read_surfels(path), small)
    # without intensity too, and an empty set
    plain = dataclasses.replace(small, intensity=None)
    _same(read_surfels(write_surfels(tmp_path / f"p{suffix}", plain)), plain)
    empty = small.select(np.zeros(len(small), dtype=bool))
    _same(read_surfels(write_surfels(tmp_path / f"e{suffix}", empty)), empty)


@needs_kitti
@pytest.mark.parametrize("suffix", [".npz", ".ply"])
def test_a_real_scan_round_trips(tmp_path, suffix):
    s = surfelcore.make_surfels(*surfelcore.read_points(KITTI))
    _same(read_surfels(write_surfels(tmp_path / f"kitti{suffix}", s)), s)


def test_other_tools_read_the_ply_as_points_with_normals(tmp_path, small):
    path = write_surfels(tmp_path / "s.ply", small)
    points, intensity = surfelcore.read_points(path)  # the PCL-backed reader
    assert np.array_equal(points, small.positions)
    assert np.array_equal(intensity, small.intensity)
    o3d = pytest.importorskip("open3d", reason="Open3D comes with the [bench] extra")
    cloud = o3d.io.read_point_cloud(str(path))
    assert cloud.has_normals()
    assert np.array_equal(np.asarray(cloud.points, dtype=np.float32), small.positions)
    assert np.array_equal(np.asarray(cloud.normals, dtype=np.float32), small.normals)


def test_writing_replaces_a_file_and_leaves_no_temporary_file(tmp_path, small):
    path = tmp_path / "s.npz"
    path.write_bytes(b"old")
    write_surfels(path, small.select(np.arange(10)))
    assert len(read_surfels(path)) == 10
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.npz"]


def test_write_refuses_what_it_cannot_write(tmp_path, small):
    with pytest.raises(TypeError, match="surfels must be a surfelcore.Surfels"):
        write_surfels(tmp_path / "s.npz", small.positions)
    with pytest.raises(ValueError, match=r"suffix, one of \.npz, \.ply"):
        write_surfels(tmp_path / "s.pcd", small)
    with pytest.raises(IsADirectoryError):
        write_surfels(tmp_path, small)
    (tmp_path / "d.ply").mkdir()
    with pytest.raises(IsADirectoryError):
        write_surfels(tmp_path / "d.ply", small)
    with pytest.raises(FileNotFoundError, match="no such folder"):
        write_surfels(tmp_path / "missing" / "s.ply", small)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.ply"]


def test_read_refuses_files_that_are_not_surfels(tmp_path, small):
    with pytest.raises(FileNotFoundError):
        read_surfels(tmp_path / "none.npz")
    with pytest.raises(ValueError, match="suffix"):
        read_surfels(tmp_path / "s.bin")
    other = tmp_path / "other.npz"
    np.savez(other, positions=small.positions)
    with pytest.raises(ValueError, match="not a surfel file written by"):
        read_surfels(other)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"not a \.npz \(zip\) file"):
        read_surfels(junk)
    renamed = tmp_path / "renamed.npz"  # a .npy under the wrong suffix
    np.save(tmp_path / "a.npy", small.positions)
    (tmp_path / "a.npy").rename(renamed)
    with pytest.raises(ValueError, match=r"renamed.npz: .*not a \.npz \(zip\) file"):
        read_surfels(renamed)
    # an edited file goes through the Surfels checks, which name the array
    good = dict(np.load(write_surfels(tmp_path / "s.npz", small)))
    good["radii"] = good["radii"] + 2.0
    edited = tmp_path / "edited.npz"
    np.savez(edited, **good)
    with pytest.raises(ValueError, match=r"edited.npz: radii must lie in \[0, 1\]"):
        read_surfels(edited)


def test_read_refuses_ply_files_it_did_not_write(tmp_path, small):
    path = write_surfels(tmp_path / "s.ply", small)
    data = path.read_bytes()
    truncated = tmp_path / "t.ply"
    truncated.write_bytes(data[:-5])
    with pytest.raises(ValueError, match="bytes, the file has"):
        read_surfels(truncated)
    ascii_ply = tmp_path / "a.ply"
    ascii_ply.write_bytes(data.replace(b"binary_little_endian 1.0", b"ascii 1.0", 1))
    with pytest.raises(ValueError, match="binary_little_endian 1.0 only"):
        read_surfels(ascii_ply)
    no_radius = tmp_path / "r.ply"
    no_radius.write_bytes(data.replace(b"property float radius", b"property float radiu_", 1))
    with pytest.raises(ValueError, match="property float radiu_"):
        read_surfels(no_radius)
    flipped = tmp_path / "n.ply"
    head, _, body = data.partition(b"end_header\n")
    rows = np.frombuffer(
        body,
        dtype=np.dtype(
            [(n, "<f4") for n in ("x", "y", "z", "nx", "ny", "nz", "radius", "intensity")]
            + [("valid", "u1")]
        ),
    ).copy()
    rows["nx"] *= 3.0
    flipped.write_bytes(head + b"end_header\n" + rows.tobytes())
    with pytest.raises(ValueError, match="n.ply: normals must be unit vectors"):
        read_surfels(flipped)


def _rewritten(tmp_path, small, name, **changes):
    """A write_surfels .npz with some members replaced (None: removed)."""
    arrays = dict(np.load(write_surfels(tmp_path / "base.npz", small)))
    arrays.update(changes)
    path = tmp_path / name
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path


@pytest.mark.parametrize("version", ["1", 1.0, True, 1 + 1j, np.inf, np.array([1])])
def test_only_an_integer_format_version_is_read(tmp_path, small, version):
    path = _rewritten(tmp_path, small, "v.npz", format_version=np.array(version))
    with pytest.raises(ValueError, match="v.npz: .*no integer 'format_version'"):
        read_surfels(path)
    newer = _rewritten(tmp_path, small, "v2.npz", format_version=np.array(2))
    with pytest.raises(ValueError, match="v2.npz: surfel file format version 2"):
        read_surfels(newer)


def test_npz_members_are_checked_before_they_are_allocated(tmp_path, small):
    import zipfile

    # a member whose header claims 30 TB in a file of a few bytes
    path = write_surfels(tmp_path / "s.npz", dataclasses.replace(small, intensity=None))
    with zipfile.ZipFile(path, "a") as z:
        header = np.lib.format.header_data_from_array_1_0(small.radii)
        header["shape"] = (30_000_000_000_000,)
        buf = __import__("io").BytesIO()
        np.lib.format.write_array_header_1_0(buf, header)
        z.writestr("intensity.npy", buf.getvalue())
    with pytest.raises(ValueError, match="intensity declares 120000000000000 bytes"):
        read_surfels(path)
    # a raw (non-.npy) member of a known name, and members never read (a zip bomb's shape)
    raw = tmp_path / "raw.npz"
    with zipfile.ZipFile(raw, "w") as z:
        z.writestr("format", b"surfelcore.Surfels")
    with pytest.raises(ValueError, match="no 'format' marker"):
        read_surfels(raw)
    extra = _rewritten(tmp_path, small, "extra.npz", huge=np.zeros(10, np.uint8))
    _same(read_surfels(extra), small)


def test_files_get_the_permissions_open_gives(tmp_path, small):
    import os
    import stat

    umask = os.umask(0o022)
    try:
        path = write_surfels(tmp_path / "s.ply", small)
        assert stat.S_IMODE(path.stat().st_mode) == 0o644
        path.chmod(0o640)  # replacing a file keeps its permissions
        write_surfels(path, small)
        assert stat.S_IMODE(path.stat().st_mode) == 0o640
    finally:
        os.umask(umask)


def test_write_checks_arrays_edited_in_place_and_names_paths(tmp_path, small):
    edited = small.select(np.arange(len(small)))
    edited.radii[0] = 5.0  # the arrays are writeable; the file would be unreadable
    with pytest.raises(ValueError, match=r"radii must lie in \[0, 1\]"):
        write_surfels(tmp_path / "s.npz", edited)
    long_name = tmp_path / ("b" * 240 + ".npz")  # legal; a temporary name built on it was not
    _same(read_surfels(write_surfels(long_name, small)), small)
    with pytest.raises(TypeError, match="path must be a str or os.PathLike"):
        write_surfels(b"s.npz", small)
    with pytest.raises(TypeError, match="path must be a str or os.PathLike"):
        read_surfels(3)


def test_ply_header_lines_are_whole_lines(tmp_path, small):
    data = write_surfels(tmp_path / "s.ply", small).read_bytes()
    commented = tmp_path / "c.ply"
    commented.write_bytes(data.replace(b"ply\n", b"ply\ncomment xend_header\n", 1))
    _same(read_surfels(commented), small)
    no_format = tmp_path / "f.ply"
    no_format.write_bytes(data.replace(b"format binary_little_endian 1.0\n", b"", 1))
    with pytest.raises(ValueError, match="no 'format binary_little_endian 1.0' line"):
        read_surfels(no_format)
    crlf = tmp_path / "r.ply"
    head, _, body = data.partition(b"end_header\n")
    crlf.write_bytes(head.replace(b"\n", b"\r\n") + b"end_header\r\n" + body)
    with pytest.raises(ValueError, match="CRLF line endings"):
        read_surfels(crlf)


def test_is_surfel_file_reads_the_header_read_surfels_reads(tmp_path, small):
    """One PLY header parser for both. is_surfel_file cut the header at the first
    'end_header' bytes, so a surfel file read_surfels reads ('comment xend_header') was no
    surfel file to it (register then handed it to read_points, which refused it), and it saw
    no header at all in a file cut inside it (read as a scan, not refused naming the cut)."""
    from surfelcore.surfels._files import is_surfel_file

    data = write_surfels(tmp_path / "s.ply", small).read_bytes()
    commented = tmp_path / "c.ply"
    commented.write_bytes(data.replace(b"ply\n", b"ply\ncomment xend_header\n", 1))
    assert is_surfel_file(commented)
    _same(read_surfels(commented), small)
    cut = tmp_path / "cut.ply"
    cut.write_bytes(data[: data.index(b"end_header")])
    assert is_surfel_file(cut)
    with pytest.raises(ValueError, match=r"cut.ply: .*no 'ply' \.\.\. 'end_header' header"):
        read_surfels(cut)
    crlf = tmp_path / "r.ply"  # a surfel file still, refused naming its line ends
    head, _, body = data.partition(b"end_header\n")
    crlf.write_bytes(head.replace(b"\n", b"\r\n") + b"end_header\r\n" + body)
    assert is_surfel_file(crlf)
    # other programs' .ply files are no surfel files, whole or cut
    scan = tmp_path / "scan.ply"
    scan.write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1\n"
        + b"".join(b"property float %s\n" % n for n in (b"x", b"y", b"z", b"intensity"))
        + b"end_header\n"
        + np.zeros(4, "<f4").tobytes()
    )
    assert not is_surfel_file(scan)
    with pytest.raises(ValueError, match="scan.ply: .*no nx, ny, nz, radius, valid property"):
        read_surfels(scan)
    (tmp_path / "scan-cut.ply").write_bytes(scan.read_bytes()[:60])
    assert not is_surfel_file(tmp_path / "scan-cut.ply")
    assert is_surfel_file(tmp_path / "any.npz") and not is_surfel_file(tmp_path / "s.bin")


def test_a_surfel_ply_with_comments_naming_end_header_reads_everywhere(tmp_path, small):
    """read_points, is_surfel_file and read_surfels read one header (the one PLY header
    parser): a comment holding end_header as a word is a comment to all three."""
    from surfelcore.surfels._files import is_surfel_file

    data = write_surfels(tmp_path / "s.ply", small).read_bytes()
    commented = tmp_path / "c.ply"
    extra = b"comment end_header\ncomment the header ends at end_header\n"
    commented.write_bytes(data.replace(b"comment", extra + b"comment", 1))
    assert is_surfel_file(commented)
    _same(read_surfels(commented), small)
    points, intensity = surfelcore.read_points(commented)
    assert np.array_equal(points, small.positions) and np.array_equal(intensity, small.intensity)
    doubled = tmp_path / "d.ply"  # one format line (PCL and read_points refused a second)
    doubled.write_bytes(data.replace(b"comment", b"format binary_little_endian 1.0\ncomment", 1))
    with pytest.raises(ValueError, match=r"d.ply: .*format appears twice \(line 3\)"):
        read_surfels(doubled)
