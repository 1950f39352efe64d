"""read_points on hostile and unusual files (issue 13, items 1, 2, 7, 8, 17).

Each file is written into tmp_path. Cases that used to kill the interpreter (a segfault or an
abort inside PCL) or to allocate gigabytes run in a subprocess, which must exit cleanly after a
Python exception naming the file.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

import surfelcore

PYTHON_DIR = str(Path(surfelcore.__file__).resolve().parent.parent)


def pcd_header(
    fields="x y z",
    size="4 4 4",
    type_="F F F",
    count=None,
    points=2,
    data="ascii",
    extra="",
):
    count = count if count is not None else " ".join("1" for _ in fields.split())
    return (
        f"# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {type_}\nCOUNT {count}\n"
        f"{extra}WIDTH {points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n"
    )


def ply_header(props, n=2, fmt="ascii", before=""):
    lines = "".join(f"property {p}\n" for p in props)
    return f"ply\nformat {fmt} 1.0\n{before}element vertex {n}\n{lines}end_header\n"


def lzf_literals(data: bytes) -> bytes:
    """A valid LZF stream of literal runs only (control byte = run length - 1, at most 32)."""
    out = bytearray()
    for i in range(0, len(data), 32):
        chunk = data[i : i + 32]
        out.append(len(chunk) - 1)
        out += chunk
    return bytes(out)


def run_isolated(code: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter that sees this checkout's surfelcore."""
    env = dict(os.environ, PYTHONPATH=PYTHON_DIR + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


# Caps the address space at what the process already maps (PCL loaded) plus CAP_MB, so that a
# reader allocating what a header declares fails instead of passing.
MEMORY_CAP = """
import resource
from surfelcore import _pcl
vm = [line for line in open("/proc/self/status") if line.startswith("VmSize")][0]
limit = int(vm.split()[1]) * 1024 + CAP_MB * 2**20
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
"""


def assert_refused_in_subprocess(path: Path, match: str, memory_cap_mb: int | None = None):
    """read_points(path) in a subprocess raises ValueError naming the file and ``match``."""
    cap = MEMORY_CAP.replace("CAP_MB", str(memory_cap_mb)) if memory_cap_mb else ""
    code = f"""
import sys
import surfelcore
{cap}
try:
    surfelcore.read_points({str(path)!r})
except ValueError as e:
    print("REFUSED", e)
    sys.exit(0)
print("READ")
sys.exit(3)
"""
    proc = run_isolated(code)
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr[-2000:])
    assert "REFUSED" in proc.stdout and str(path) in proc.stdout
    assert match in proc.stdout, proc.stdout


# --- item 1: unknown header keywords -------------------------------------------------------


@pytest.mark.parametrize("first", ["FOO 0.7", "VERSIPN 0.7", "VERSION0.7"])
def test_pcd_unknown_first_keyword_is_refused_not_segfault(tmp_path, first):
    path = tmp_path / "a.pcd"
    path.write_text(pcd_header().replace("# .PCD v0.7\nVERSION 0.7", first) + "1 2 3\n4 5 6\n")
    assert_refused_in_subprocess(path, "unknown header keyword")


def test_pcd_unknown_keyword_mid_header_is_refused(tmp_path):
    path = tmp_path / "a.pcd"
    path.write_text(pcd_header(extra="COLOUR 1\n") + "1 2 3\n4 5 6\n")
    with pytest.raises(ValueError, match=r"unknown header keyword 'COLOUR' on line 7") as e:
        surfelcore.read_points(path)
    assert str(path) in str(e.value)


def test_pcd_duplicate_and_out_of_order_keywords_are_refused(tmp_path):
    path = tmp_path / "a.pcd"
    path.write_text(pcd_header(extra="COUNT 1 1 1\n") + "1 2 3\n4 5 6\n")
    with pytest.raises(ValueError, match="COUNT appears twice"):
        surfelcore.read_points(path)
    text = pcd_header().replace("SIZE 4 4 4\nTYPE F F F\n", "TYPE F F F\nSIZE 4 4 4\n")
    path.write_text(text + "1 2 3\n4 5 6\n")
    with pytest.raises(ValueError, match="out of order"):
        surfelcore.read_points(path)


# --- item 2: declared counts capped by the file size --------------------------------------


def test_ply_vertex_count_2_to_32_is_refused_not_abort(tmp_path):
    path = tmp_path / "a.ply"
    header = ply_header(["float x", "float y", "float z"], n=2**32, fmt="binary_little_endian")
    path.write_bytes(header.encode() + struct.pack("<6f", 1, 2, 3, 4, 5, 6))
    assert_refused_in_subprocess(path, "larger than PCL can hold")


@pytest.mark.parametrize("count", [6, -5])
def test_ply_binary_vertex_list_property_is_refused_not_abort(tmp_path, count):
    """PCL 1.13 asserted (SIGABRT) on an int-counted vertex list of six or more entries, or a
    negative count; uchar-counted short lists were read. Vertex lists are refused in both
    formats now (the ASCII reader already refused them)."""
    path = tmp_path / "a.ply"
    header = ply_header(
        ["float x", "float y", "float z", "list int float extra"], n=2, fmt="binary_little_endian"
    )
    row = struct.pack("<3f", 1, 2, 3) + struct.pack("<i", count) + struct.pack("<6f", *[0] * 6)
    path.write_bytes(header.encode() + 2 * row)
    assert_refused_in_subprocess(path, "vertices with list properties are not supported")


def test_ply_vertex_count_beyond_file_size_is_refused(tmp_path):
    path = tmp_path / "a.ply"
    header = ply_header(["float x", "float y", "float z"], n=10**9, fmt="binary_little_endian")
    path.write_bytes(header.encode() + struct.pack("<6f", 1, 2, 3, 4, 5, 6))
    with pytest.raises(ValueError, match="need at least 12000000000 bytes") as e:
        surfelcore.read_points(path)
    assert str(path) in str(e.value)
    path.write_text(ply_header(["float x", "float y", "float z"], n=10**6) + "1 2 3\n")
    with pytest.raises(ValueError, match="bytes follow the header"):
        surfelcore.read_points(path)


def test_small_pcd_declaring_2e8_points_is_refused_before_allocating(tmp_path):
    path = tmp_path / "a.pcd"
    path.write_bytes(pcd_header(points=200_000_000, data="binary").encode() + b"\0" * 24)
    assert os.path.getsize(path) < 400
    assert_refused_in_subprocess(path, "declares 200000000 points", memory_cap_mb=1024)
    path.write_bytes(pcd_header(points=200_000_000).encode() + b"1 2 3\n")
    with pytest.raises(ValueError, match="declares 200000000 points"):
        surfelcore.read_points(path)


@pytest.mark.parametrize(
    ("compressed", "uncompressed", "match"),
    [
        (0xFFFFFFF0, 24, "compressed size 4294967280 does not fit"),
        (16, 0xFFFFFFF0, "uncompressed size 4294967280 is not"),
    ],
)
def test_binary_compressed_sizes_are_checked(tmp_path, compressed, uncompressed, match):
    path = tmp_path / "a.pcd"
    body = struct.pack("<II", compressed, uncompressed) + b"\0" * 16
    path.write_bytes(pcd_header(data="binary_compressed").encode() + body)
    assert_refused_in_subprocess(path, match, memory_cap_mb=1024)


def test_binary_compressed_expansion_beyond_lzf_is_refused(tmp_path):
    n = 100_000
    path = tmp_path / "a.pcd"
    body = struct.pack("<II", 16, n * 12) + b"\0" * 16
    path.write_bytes(pcd_header(points=n, data="binary_compressed").encode() + body)
    with pytest.raises(ValueError, match="cannot expand"):
        surfelcore.read_points(path)


def test_valid_binary_compressed_pcd_reads(tmp_path):
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(50, 3)).astype("<f4")
    inten = rng.uniform(0, 1, 50).astype("<f4")
    # binary_compressed stores the fields one after the other (all x, then all y, ...).
    raw = b"".join(np.ascontiguousarray(c).tobytes() for c in [*pts.T, inten])
    packed = lzf_literals(raw)
    path = tmp_path / "a.pcd"
    header = pcd_header(
        "x y z intensity", "4 4 4 4", "F F F F", points=50, data="binary_compressed"
    )
    path.write_bytes(header.encode() + struct.pack("<II", len(packed), len(raw)) + packed)
    p, i = surfelcore.read_points(path)
    np.testing.assert_array_equal(p, pts)
    np.testing.assert_array_equal(i, inten)


def test_truncated_binary_pcd_is_refused(tmp_path):
    path = tmp_path / "a.pcd"
    path.write_bytes(pcd_header(points=3, data="binary").encode() + b"\0" * 35)
    with pytest.raises(ValueError, match=r"3 points of 12 bytes \(36 bytes\) but 35 bytes"):
        surfelcore.read_points(path)


def test_pcl_exceptions_name_the_file(tmp_path):
    """The binding itself (no header pre-check): PCL's bad_alloc becomes a Python error."""
    path = tmp_path / "a.pcd"
    path.write_bytes(pcd_header(points=200_000_000, data="binary").encode() + b"\0" * 24)
    code = f"""
import sys
{MEMORY_CAP.replace("CAP_MB", "512")}
try:
    _pcl.read_pcd({str(path)!r})
except (ValueError, MemoryError) as e:
    print(type(e).__name__, e)
    sys.exit(0)
sys.exit(3)
"""
    proc = run_isolated(code)
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr[-2000:])
    assert str(path) in proc.stdout


# --- item 7: field types -------------------------------------------------------------------


def double_cloud():
    return np.array([[1.5, -2.25, 3.125], [4.0e6, 5.0e6 + 0.001, -6.0]]), np.array([7, 8])


def test_pcd_double_xyz_binary_and_ascii_read_as_float64(tmp_path):
    pts, inten = double_cloud()
    header = pcd_header("x y z intensity", "8 8 8 1", "F F F U", data="binary")
    body = b"".join(struct.pack("<dddB", *r, int(i)) for r, i in zip(pts, inten, strict=True))
    (tmp_path / "b.pcd").write_bytes(header.encode() + body)
    header = pcd_header("x y z intensity", "8 8 8 1", "F F F U")
    rows = "".join(
        f"{float(r[0])!r} {float(r[1])!r} {float(r[2])!r} {i}\n"
        for r, i in zip(pts, inten, strict=True)
    )
    (tmp_path / "a.pcd").write_text(header + rows)
    for name in ("a.pcd", "b.pcd"):
        p, i = surfelcore.read_points(tmp_path / name)
        assert p.dtype == np.float64 and i.dtype == np.float32
        np.testing.assert_array_equal(p, pts)
        np.testing.assert_array_equal(i, inten)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_double_xyz_reads_as_float64(tmp_path, fmt):
    pts, inten = double_cloud()
    header = ply_header(["double x", "double y", "double z", "uchar intensity"], fmt=fmt)
    if fmt == "ascii":
        body = "".join(
            f"{float(r[0])!r} {float(r[1])!r} {float(r[2])!r} {i}\n"
            for r, i in zip(pts, inten, strict=True)
        )
        data = body.encode()
    else:
        e = "<" if fmt == "binary_little_endian" else ">"
        data = b"".join(struct.pack(e + "dddB", *r, i) for r, i in zip(pts, inten, strict=True))
    path = tmp_path / "a.ply"
    path.write_bytes(header.encode() + data)
    p, i = surfelcore.read_points(path)
    assert p.dtype == np.float64
    np.testing.assert_array_equal(p, pts)
    np.testing.assert_array_equal(i, inten)


def test_pcd_with_extra_multi_value_fields_reads(tmp_path):
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(4, 3)).astype(np.float32)
    extra = rng.normal(size=(4, 3)).astype(np.float32)
    header = pcd_header("normal x y z pad", "4 4 4 4 1", "F F F F U", "3 1 1 1 2", points=4)
    rows = "".join(
        " ".join(repr(float(v)) for v in [*e, *p]) + " 0 9\n"
        for e, p in zip(extra, pts, strict=True)
    )
    (tmp_path / "a.pcd").write_text(header + rows)
    body = b"".join(e.tobytes() + p.tobytes() + b"\0\x09" for e, p in zip(extra, pts, strict=True))
    (tmp_path / "b.pcd").write_bytes(header.replace("ascii", "binary").encode() + body)
    for name in ("a.pcd", "b.pcd"):
        p, i = surfelcore.read_points(tmp_path / name)
        assert i is None
        np.testing.assert_array_equal(p, pts)


@pytest.mark.parametrize(
    ("fields", "size", "type_", "count", "match"),
    [
        ("x y z", "1 4 4", "U F F", None, "field x has type uint8"),
        ("x y z", "4 4 3", "F F F", None, "field z has TYPE F with SIZE 3"),
        ("x y z", "4 4 4", "F F F", "2 1 1", "field x has 2 values per point"),
        ("x y z intensity", "4 4 4 4", "F F F F", "1 1 1 2", "field intensity has 2 values"),
        ("x y z intensity", "4 4 4 1", "F F F B", None, "field intensity has type bool"),
        ("x y z x", "4 4 4 4", "F F F F", None, "field x appears twice"),
        ("x y", "4 4", "F F", None, "no x, y, z fields"),
    ],
)
@pytest.mark.parametrize("data", ["ascii", "binary"])
def test_pcd_fields_that_cannot_be_read_are_refused(
    tmp_path, fields, size, type_, count, match, data
):
    path = tmp_path / "a.pcd"
    header = pcd_header(fields, size, type_, count, points=1, data=data)
    path.write_bytes(header.encode() + (b"1 2 3 4 5 6\n" if data == "ascii" else b"\0" * 64))
    with pytest.raises(ValueError, match=match) as e:
        surfelcore.read_points(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("where", ["SIZE", "COUNT", "POINTS"])
def test_header_integers_of_thousands_of_digits_name_the_file(tmp_path, where):
    """int() of a 5,000-digit header word was Python's "Exceeds the limit (4300 digits) for
    integer string conversion", naming neither the file nor the field."""
    huge = "0" * 4999 + "4"
    header = pcd_header(points=1)
    if where == "SIZE":
        header = header.replace("SIZE 4 4 4", f"SIZE 4 4 {huge}")
    elif where == "COUNT":
        header = header.replace("COUNT 1 1 1", f"COUNT 1 1 {huge}")
    else:
        header = header.replace("POINTS 1", f"POINTS {huge}")
    path = tmp_path / "huge.pcd"
    path.write_text(header + "1 2 3\n")
    with pytest.raises(ValueError, match=r"cannot read PCD file .*\(5000 characters\)") as e:
        surfelcore.read_points(path)
    assert str(path) in str(e.value) and len(str(e.value)) < 400


def test_a_path_too_long_for_the_file_system_is_named():
    """Path.is_dir raised a bare OSError (ENAMETOOLONG)."""
    with pytest.raises(ValueError, match="path: cannot open .* File name too long"):
        surfelcore.read_points("x" * 5000 + ".pcd")


def test_binding_refuses_integer_coordinates_itself(tmp_path):
    """_pcl's own check (behind the Python one): a uint8 x is refused, not read as zeros."""
    from surfelcore import _pcl

    path = tmp_path / "a.pcd"
    header = pcd_header("x y z", "1 4 4", "U F F", points=1, data="binary")
    path.write_bytes(header.encode() + b"\x01" + struct.pack("<ff", 2, 3))
    with pytest.raises(ValueError, match="field x has type uint8") as e:
        _pcl.read_pcd(str(path))
    assert str(path) in str(e.value)


@pytest.mark.parametrize(
    ("props", "match"),
    [
        (["uchar x", "float y", "float z"], "property x has type uint8"),
        (["float x", "float y", "list uchar float z"], "property z has 0 values"),
        (["float x", "float y"], "no x, y, z properties"),
    ],
)
def test_ply_properties_that_cannot_be_read_are_refused(tmp_path, props, match):
    path = tmp_path / "a.ply"
    for fmt, body in (("ascii", b"1 2 3\n1 2 3\n"), ("binary_little_endian", b"\1" * 64)):
        path.write_bytes(ply_header(props, fmt=fmt).encode() + body)
        with pytest.raises(ValueError, match=match) as e:
            surfelcore.read_points(path)
        assert str(path) in str(e.value)


def test_ply_integer_intensity_reads_its_values(tmp_path):
    path = tmp_path / "a.ply"
    header = ply_header(
        ["float x", "float y", "float z", "ushort intensity"], fmt="binary_little_endian"
    )
    path.write_bytes(header.encode() + struct.pack("<fffHfffH", 1, 2, 3, 65535, 4, 5, 6, 0))
    p, i = surfelcore.read_points(path)
    assert p.dtype == np.float32
    np.testing.assert_array_equal(p, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(i, [65535, 0])


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        ("1 2 abc\n4 5 6\n", "field z on data line 1: 'abc' is not a number"),
        ("1.0 2.0\n4 5 6\n", "data line 1 has 2 values, the header declares 3"),
        ("1 2 3 4\n4 5 6\n", "data line 1 has 4 values"),
        ("10.0 20.0 30.0\n", "the data has 1 lines, the header declares 2"),
        ("1 2 3\n4 5 6\n7 8 9\n", "the data has 3 lines"),
        ("1 2 3\n4 5 1e39\n", "field z on data line 2: 1e\\+39 overflows float32"),
    ],
)
def test_pcd_ascii_values_that_cannot_be_read_are_refused(tmp_path, rows, match):
    path = tmp_path / "a.pcd"
    path.write_text(pcd_header() + rows)
    with pytest.raises(ValueError, match=match) as e:
        surfelcore.read_points(path)
    assert str(path) in str(e.value)


def test_ascii_intensity_must_fit_its_integer_type(tmp_path):
    path = tmp_path / "a.pcd"
    path.write_text(pcd_header("x y z intensity", "4 4 4 1", "F F F U") + "1 2 3 1.5\n4 5 6 7\n")
    with pytest.raises(ValueError, match="field intensity on data line 1: 1.5 is not a uint8"):
        surfelcore.read_points(path)
    path.write_text(pcd_header("x y z intensity", "4 4 4 1", "F F F U") + "1 2 3 256\n4 5 6 7\n")
    with pytest.raises(ValueError, match="256.0 is not a uint8"):
        surfelcore.read_points(path)


def test_ply_ascii_non_numeric_is_refused(tmp_path):
    path = tmp_path / "a.ply"
    path.write_text(ply_header(["float x", "float y", "float z"]) + "1 2 3\n4 5 nope\n")
    with pytest.raises(ValueError, match="field z on data line 2: 'nope' is not a number"):
        surfelcore.read_points(path)


def test_ply_ascii_skips_elements_before_the_vertices(tmp_path):
    path = tmp_path / "a.ply"
    before = "element camera 1\nproperty float fov\n"
    text = ply_header(["float x", "float y", "float z"], before=before) + "60\n1 2 3\n4 5 6\n"
    path.write_text(text)
    p, i = surfelcore.read_points(path)
    assert i is None
    np.testing.assert_array_equal(p, [[1, 2, 3], [4, 5, 6]])


def test_ply_unknown_header_keyword_is_refused(tmp_path):
    path = tmp_path / "a.ply"
    path.write_text(
        ply_header(["float x", "float y", "float z"]).replace("end_header", "bogus 1\nend_header")
        + "1 2 3\n4 5 6\n"
    )
    with pytest.raises(ValueError, match="unknown header keyword 'bogus'"):
        surfelcore.read_points(path)


XYZ = ["float x", "float y", "float z"]


def xyz_body(fmt):
    if fmt == "ascii":
        return b"1 2 3\n4 5 6\n"
    return struct.pack("<6f" if fmt == "binary_little_endian" else ">6f", 1, 2, 3, 4, 5, 6)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("line_end", ["\n", "\r\n"])
def test_ply_comment_lines_naming_end_header_are_comments(tmp_path, fmt, line_end):
    """A comment holding end_header (as the surfel files' parser, PCL's rule: the line's first
    word ends the header), on either line ending."""
    before = "comment end_header\ncomment written before end_header\nobj_info end_header\n"
    header = ply_header(XYZ, fmt=fmt, before=before).replace("\n", line_end)
    path = tmp_path / "a.ply"
    path.write_bytes(header.encode() + xyz_body(fmt))
    p, i = surfelcore.read_points(path)
    assert i is None and p.dtype == np.float32
    np.testing.assert_array_equal(p, [[1, 2, 3], [4, 5, 6]])


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
@pytest.mark.parametrize(
    "cut", ["property float y\n", "property flo", "end_hea", "end_header", "end_header \r"]
)
def test_ply_header_cut_short_is_refused_naming_the_file(tmp_path, fmt, cut):
    """A file that ends inside its header. Cut just before the end line's line end it was read
    as a header (read_points then blamed the vertex count on the bytes after it); the header's
    end is a whole line, as for the surfel files."""
    whole = ply_header(XYZ, fmt=fmt)
    stem = cut.rstrip(" \r")  # in the header; what follows it (" \r") ends the cut file
    text = whole[: whole.index(stem) + len(stem)] + cut[len(stem) :]
    path = tmp_path / "a.ply"
    path.write_bytes(text.encode())
    with pytest.raises(ValueError, match="cannot read PLY file .*: no end_header line") as e:
        surfelcore.read_points(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (("format ascii 1.0", "format binary_middle_endian 1.0"), "unknown format line"),
        (("format ascii 1.0", "format ascii 2.0"), "unknown format line 'format ascii 2.0'"),
        (
            ("element vertex", "format ascii 1.0\nelement vertex"),
            r"format appears twice \(line 3\)",
        ),
        (("vertex 2", "vertex 2x"), "element vertex must be one non-negative integer, got '2x'"),
        (
            ("vertex 2", "vertex " + "0" * 50 + "2"),  # int() refuses more than 4,300 digits
            r"element vertex count '0{20}'\.\.\. \(51 characters\) has more than 20 digits",
        ),
        (("float z", "flot z"), "line 6: malformed property 'flot z'"),
        (("ply\n", "ply\ncomment first\n"), "not a PLY header"),  # format is the second line
    ],
)
def test_ply_malformed_headers_are_refused_naming_the_file_and_the_fault(tmp_path, change, match):
    path = tmp_path / "a.ply"
    path.write_bytes(ply_header(XYZ).replace(*change, 1).encode() + xyz_body("ascii"))
    with pytest.raises(ValueError, match=match) as e:
        surfelcore.read_points(path)
    assert str(path) in str(e.value)


def test_read_points_and_the_surfel_files_share_one_ply_header_parser():
    """read_points had a PLY header parser of its own beside the surfel files' one."""
    from surfelcore import io
    from surfelcore.surfels import _files

    assert io._ply_header is _files._ply_header and io._ply_layout is _files._ply_layout
    assert not hasattr(io, "_PLY_TYPES")  # one type table: _files._PLY_TYPES


# --- item 8: long headers ------------------------------------------------------------------


@pytest.mark.parametrize("data", ["ascii", "binary"])
def test_pcd_with_many_header_comment_lines_reads(tmp_path, data):
    comments = "".join(f"# comment line {k}\n" for k in range(200))
    header = comments + pcd_header(data=data)
    body = b"1 2 3\n4 5 6\n" if data == "ascii" else struct.pack("<6f", 1, 2, 3, 4, 5, 6)
    path = tmp_path / "a.pcd"
    path.write_bytes(header.encode() + body)
    p, i = surfelcore.read_points(path)
    assert i is None
    np.testing.assert_array_equal(p, [[1, 2, 3], [4, 5, 6]])


def test_header_without_end_is_refused(tmp_path):
    path = tmp_path / "a.pcd"
    path.write_bytes(b"# x\n" * 10 + os.urandom(2000).replace(b"\n", b" "))
    with pytest.raises(ValueError, match="no DATA line"):
        surfelcore.read_points(path)


# --- item 17: malformed .npy ---------------------------------------------------------------


def npy_with_header(header: bytes, body: bytes = b"") -> bytes:
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + body


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("npz", "is a .npz archive"),
        (npy_with_header(b"{'descr': '<f4', 'fortran_order': Fa\n"), "malformed header"),
        (npy_with_header(b"\xff" * 15 + b"\n"), "malformed header"),
        (b"\x93NUMPY\x01", "malformed header"),
        (b"hello world, no array here", "not a .npy file"),
        (b"", "not a .npy file"),
        ("pickle", "Python objects"),
        ("huge", "malformed header or data"),
        ("shape5", r"must hold an \(N, 3\) or \(N, 4\) array, got \(4, 5\)"),
        ("shape1d", r"got \(12,\)"),
        ("complex", "dtype complex128 is not a real number type"),
        ("strings", "is not a real number type"),
    ],
)
def test_malformed_npy_is_refused_naming_the_file(tmp_path, content, match):
    path = tmp_path / "a.npy"
    if content == "npz":
        np.savez(tmp_path / "b.npz", a=np.zeros((4, 3)))
        os.replace(tmp_path / "b.npz", path)
    elif content == "pickle":
        np.save(path, np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
    elif content == "huge":
        header = b"{'descr': '<f4', 'fortran_order': False, 'shape': (100000000000, 3), }"
        path.write_bytes(npy_with_header(header.ljust(117) + b"\n", b"\0" * 24))
    elif content == "shape5":
        np.save(path, np.zeros((4, 5)))
    elif content == "shape1d":
        np.save(path, np.zeros(12))
    elif content == "complex":
        np.save(path, np.zeros((4, 3), complex))
    elif content == "strings":
        np.save(path, np.full((4, 3), "a"))
    else:
        path.write_bytes(content)
    with pytest.raises(ValueError, match=match) as e:
        surfelcore.read_points(path)
    assert str(path) in str(e.value)


def test_npy_dtypes_are_converted_without_loss(tmp_path):
    pts = np.array([[1.0, 2.0, 3.0], [1e10 + 0.5, -2.0, 0.25]])
    np.save(tmp_path / "be.npy", pts.astype(">f8"))
    p, i = surfelcore.read_points(tmp_path / "be.npy")
    assert i is None and p.dtype == np.float64 and p.dtype.isnative
    np.testing.assert_array_equal(p, pts)
    np.save(tmp_path / "int.npy", np.array([[1, 2, 3, 200], [4, 5, 6, 100]], np.int32))
    p, i = surfelcore.read_points(tmp_path / "int.npy")
    assert p.dtype == np.float64 and i.dtype == np.float64
    np.testing.assert_array_equal(p, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(i, [200, 100])
    np.save(tmp_path / "f4.npy", pts.astype("<f4"))
    p, _ = surfelcore.read_points(tmp_path / "f4.npy")
    assert p.dtype == np.float32 and not isinstance(p, np.memmap)


# --- paths ---------------------------------------------------------------------------------


def test_directory_missing_file_and_bad_path_type(tmp_path):
    (tmp_path / "scan.pcd").mkdir()
    with pytest.raises(IsADirectoryError, match="is a directory") as e:
        surfelcore.read_points(tmp_path / "scan.pcd")
    assert str(tmp_path / "scan.pcd") in str(e.value)
    with pytest.raises(FileNotFoundError, match="no such file") as e:
        surfelcore.read_points(tmp_path / "nope.pcd")
    assert str(tmp_path / "nope.pcd") in str(e.value)
    with pytest.raises(TypeError, match="path must be a str or os.PathLike, got int"):
        surfelcore.read_points(3)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_fifo_is_refused_instead_of_blocking(tmp_path):
    os.mkfifo(tmp_path / "scan.bin")
    with pytest.raises(ValueError, match="is not a regular file"):
        surfelcore.read_points(tmp_path / "scan.bin")


def test_byte_flipped_headers_never_crash(tmp_path):
    """Random byte changes in valid binary PCD, binary_compressed PCD and PLY files: each one
    reads or raises ValueError naming the file, and the interpreter survives them all."""
    rng = np.random.default_rng(13)
    pts = np.arange(40, dtype="<f4").reshape(10, 4)
    soa = b"".join(np.ascontiguousarray(c).tobytes() for c in pts.T)
    packed = lzf_literals(soa)
    fields = ("x y z intensity", "4 4 4 4", "F F F F")
    bases = {
        ".pcd": pcd_header(*fields, points=10, data="binary").encode() + pts.tobytes(),
        ".ply": ply_header(
            ["float x", "float y", "float z"], n=10, fmt="binary_little_endian"
        ).encode()
        + pts[:, :3].tobytes(),
        "c.pcd": pcd_header(*fields, points=10, data="binary_compressed").encode()
        + struct.pack("<II", len(packed), len(soa))
        + packed,
    }
    alphabet = b"0123456789 \n-FUIxyz"
    paths = []
    for k in range(60):
        suffix = list(bases)[k % 3]
        data = bytearray(bases[suffix])
        header_end = data.index(b"DATA") + 20 if b"DATA" in data else data.index(b"end_header")
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(0, header_end))
            data[i] = alphabet[int(rng.integers(0, len(alphabet)))]
        path = tmp_path / f"{k}{suffix}"
        path.write_bytes(bytes(data))
        paths.append(str(path))
    code = f"""
import sys, surfelcore
for p in {paths!r}:
    try:
        surfelcore.read_points(p)
    except ValueError as e:
        assert p in str(e), (p, str(e))
print("SURVIVED")
"""
    proc = run_isolated(code)
    assert proc.returncode == 0 and "SURVIVED" in proc.stdout, (
        proc.returncode,
        proc.stderr[-2000:],
    )


@pytest.mark.parametrize("kind", ["npy", "npz", "ply", "ply-crlf", "pcd", "pcd-no-comment"])
def test_another_format_named_bin_is_refused_by_its_format(tmp_path, kind):
    """A .npy of (N, 4) float32 is always a whole number of 16-byte rows: renamed .bin it was
    read as a KITTI scan whose header bytes were points of 1e22-1e38 m, and the error blamed the
    coordinates ("subtract an origin near the data"); a .ply or .pcd of the right size too."""
    pts = np.arange(40, dtype="<f4").reshape(10, 4)
    path = tmp_path / "scan.bin"
    if kind == "npy":
        np.save(tmp_path / "scan.npy", pts)
        data = (tmp_path / "scan.npy").read_bytes()
        assert len(data) % 16 == 0
    elif kind == "npz":
        np.savez(tmp_path / "scan.npz", points=pts)
        data = (tmp_path / "scan.npz").read_bytes()
    elif kind.startswith("ply"):
        header = ply_header(["float x", "float y", "float z", "float intensity"], n=10)
        header = header.replace("ascii", "binary_little_endian")
        if kind == "ply-crlf":
            header = header.replace("\n", "\r\n")
        data = header.encode() + pts.tobytes()
    else:
        header = pcd_header("x y z intensity", "4 4 4 4", "F F F F", points=10, data="binary")
        if kind == "pcd-no-comment":
            header = header.split("\n", 1)[1]  # starts at VERSION
        data = header.encode() + pts.tobytes()
    data += b"\0" * (-len(data) % 16)  # a whole number of rows, as a KITTI file
    path.write_bytes(data)
    suffix = {"npz": "zip (.npz)"}.get(kind, "." + kind.split("-")[0])
    with pytest.raises(ValueError) as e:
        surfelcore.read_points(path)
    assert f"{path} is not a KITTI .bin file: it starts as a {suffix} file does" in str(e.value)
    # a real scan's first row is no such magic: the same rows as a .bin read as before
    pts.tofile(path)
    points, intensity = surfelcore.read_points(path)
    assert np.array_equal(points, pts[:, :3]) and np.array_equal(intensity, pts[:, 3])


@pytest.mark.parametrize("suffix", ["pcd", "ply"])
def test_binary_data_beyond_the_declared_points_is_named(tmp_path, suffix):
    """A header whose count fell short of its binary body (a writer that updated the data, not
    the count) gave its first points and lost the rest without a word."""
    body = np.arange(12, dtype="<f4").tobytes()  # four points
    if suffix == "pcd":
        header = pcd_header(points=2, data="binary")
    else:
        header = ply_header(["float x", "float y", "float z"], n=2, fmt="binary_little_endian")
    path = tmp_path / f"short.{suffix}"
    path.write_bytes(header.encode() + body)
    word = "points" if suffix == "pcd" else "vertices"
    with pytest.warns(UserWarning, match=rf"24 bytes, as many as 2 more {word}, follow the 2 "):
        points, _ = surfelcore.read_points(path)
    assert len(points) == 2
    # Less than a point's worth (a trailing newline), an exact body and zero padding (PCL
    # before 1.9 padded each binary PCD to a page beyond its data): no warning.
    for tail in (b"\n", b"", bytes(4072)):
        path.write_bytes(header.encode() + body[:24] + tail)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert len(surfelcore.read_points(path)[0]) == 2
