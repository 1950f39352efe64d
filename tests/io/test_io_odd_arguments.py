"""read_points on odd but legal files that PCL's binary readers misread without a word.

PCL (1.13) reads the binary PLY and PCD bodies. Three layouts came back wrong: vertex colours in
an order its PLY reader does not expect (x read from colour bytes, intensity 0, or an abort on an
assertion), '_' padding fields in a binary_compressed PCD (values from the wrong offsets), and a
PLY camera element whose viewport is smaller than the vertices (points dropped). Each is refused
now, naming the file; the layouts PCL reads right still read, bit for bit.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import surfelcore

PYTHON_DIR = str(Path(surfelcore.__file__).resolve().parent.parent)

N = 5
XYZ = np.arange(3 * N, dtype="<f4").reshape(N, 3) * 1.5 - 7.0
INTENSITY = np.linspace(10.0, 50.0, N, dtype="<f4")
TYPES = {"float": "<f4", "uchar": "u1", "int": "<i4"}


def binary_ply(path: Path, props: list[tuple[str, str]], after: str = "", tail: bytes = b""):
    """A binary little-endian PLY of N vertices: x, y, z and intensity take XYZ and INTENSITY,
    every other property its row index; ``after`` (header lines) and ``tail`` (their data)
    follow the vertex element."""
    rows = np.zeros(N, dtype=[(name, TYPES[kind]) for kind, name in props])
    for _, name in props:
        rows[name] = {"x": XYZ[:, 0], "y": XYZ[:, 1], "z": XYZ[:, 2]}.get(
            name, INTENSITY if name == "intensity" else np.arange(N)
        )
    header = "".join(f"property {kind} {name}\n" for kind, name in props)
    path.write_bytes(
        f"ply\nformat binary_little_endian 1.0\nelement vertex {N}\n{header}{after}"
        "end_header\n".encode()
        + rows.tobytes()
        + tail
    )
    return path


XYZI = [("float", "x"), ("float", "y"), ("float", "z"), ("float", "intensity")]


def colours(*names: str) -> list[tuple[str, str]]:
    return [("uchar", n) for n in names]


# Layouts PCL misreads (what came back), and layouts it reads right (which must still read).
MISPLACED = {
    "red-first": colours("red") + XYZI,  # x read from the colour bytes
    "red-only": XYZI[:3] + colours("red") + XYZI[3:],  # intensity read as 0
    "no-blue": XYZI[:3] + colours("red", "green") + XYZI[3:],
    "bgr": XYZI[:3] + colours("blue", "green", "red") + XYZI[3:],  # x came back 0
    "red-apart-from-blue": XYZI[:3] + colours("red", "green") + XYZI[3:] + colours("blue"),
}
READ_RIGHT = {
    "rgb-first": colours("red", "green", "blue") + XYZI,
    "rgba": XYZI[:3] + colours("red", "green", "blue", "alpha") + XYZI[3:],
    "rbg": XYZI[:3] + colours("red", "blue", "green") + XYZI[3:],
    "green-alpha": XYZI + colours("green", "alpha"),  # no red: PCL skips them
    "float-colours": XYZI[:3] + [("float", "red"), ("float", "blue")] + XYZI[3:],
}


def test_binary_ply_colours_are_refused_only_where_pcl_misplaces_them(tmp_path):
    for name, props in MISPLACED.items():
        path = binary_ply(tmp_path / f"{name}.ply", props)
        with pytest.raises(ValueError, match="PCL misreads binary vertex colours") as e:
            surfelcore.read_points(path)
        assert str(path) in str(e.value)
        # The same properties as ASCII are parsed here, by name: they read.
        header = "".join(f"property {kind} {n}\n" for kind, n in props)
        values = {"x": XYZ[:, 0], "y": XYZ[:, 1], "z": XYZ[:, 2], "intensity": INTENSITY}
        lines = "".join(
            " ".join(repr(float(values[n][i])) if n in values else str(i) for _, n in props) + "\n"
            for i in range(N)
        )
        ascii_path = tmp_path / f"{name}_ascii.ply"
        ascii_path.write_text(
            f"ply\nformat ascii 1.0\nelement vertex {N}\n{header}end_header\n{lines}"
        )
        points, intensity = surfelcore.read_points(ascii_path)
        np.testing.assert_array_equal(points, XYZ)
        np.testing.assert_array_equal(intensity, INTENSITY)
    for name, props in READ_RIGHT.items():
        points, intensity = surfelcore.read_points(binary_ply(tmp_path / f"{name}.ply", props))
        np.testing.assert_array_equal(points, XYZ, err_msg=name)
        np.testing.assert_array_equal(intensity, INTENSITY, err_msg=name)


def test_a_binary_ply_blue_before_any_red_is_refused_not_an_abort(tmp_path):
    """PCL wrote the colour past the end of the point and aborted the interpreter (SIGABRT on
    an assertion in ply_io.cpp): run in a fresh interpreter."""
    path = binary_ply(tmp_path / "a.ply", XYZI[:3] + colours("blue") + XYZI[3:])
    code = f"""
        import sys, surfelcore
        try:
            surfelcore.read_points({str(path)!r})
        except ValueError as e:
            print("REFUSED", e)
            sys.exit(0)
        sys.exit(3)
    """
    env = dict(os.environ, PYTHONPATH=PYTHON_DIR + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr[-2000:])
    assert "comes before any red" in proc.stdout and str(path) in proc.stdout


def lzf_literals(data: bytes) -> bytes:
    """A valid LZF stream of literal runs only (control byte = run length - 1, at most 32)."""
    out = bytearray()
    for i in range(0, len(data), 32):
        out.append(len(data[i : i + 32]) - 1)
        out += data[i : i + 32]
    return bytes(out)


def test_binary_compressed_pcd_with_padding_fields_is_refused(tmp_path):
    """PCL unpacks a binary_compressed body with rows of the non-padding fields' size at the
    declared offsets: with a '_' field every point after the first came back from the wrong
    bytes. The same layout as binary still reads."""
    fields = [("x", 1), ("y", 1), ("z", 1), ("_", 4), ("intensity", 1)]
    columns = {"x": XYZ[:, 0], "y": XYZ[:, 1], "z": XYZ[:, 2], "intensity": INTENSITY}

    def header(data: str) -> str:
        return (
            "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z _ intensity\nSIZE 4 4 4 1 4\n"
            f"TYPE F F F U F\nCOUNT 1 1 1 4 1\nWIDTH {N}\nHEIGHT 1\n"
            f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {N}\nDATA {data}\n"
        )

    planes = b"".join(
        np.zeros(N * c, "u1").tobytes() if n == "_" else columns[n].tobytes() for n, c in fields
    )
    packed = lzf_literals(planes)
    path = tmp_path / "a.pcd"
    path.write_bytes(
        header("binary_compressed").encode() + struct.pack("<II", len(packed), len(planes)) + packed
    )
    with pytest.raises(ValueError, match="'_' padding fields") as e:
        surfelcore.read_points(path)
    assert str(path) in str(e.value)

    rows = np.zeros(
        N, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("_", "u1", 4), ("i", "<f4")]
    )
    rows["x"], rows["y"], rows["z"], rows["i"] = XYZ[:, 0], XYZ[:, 1], XYZ[:, 2], INTENSITY
    path.write_bytes(header("binary").encode() + rows.tobytes())
    points, intensity = surfelcore.read_points(path)
    np.testing.assert_array_equal(points, XYZ)
    np.testing.assert_array_equal(intensity, INTENSITY)


def camera(viewport: tuple[int, int]) -> tuple[str, bytes]:
    """A camera element as PCL writes it (view point, axes, viewport), its header and data."""
    floats = ["view_px", "view_py", "view_pz"] + [f"{a}_axis{b}" for a in "xyz" for b in "xyz"]
    head = "element camera 1\n" + "".join(f"property float {n}\n" for n in floats)
    head += "property int viewportx\nproperty int viewporty\n"
    return head, struct.pack(f"<{len(floats)}f2i", *[0.0] * len(floats), *viewport)


def test_a_ply_camera_viewport_smaller_than_the_vertices_is_refused(tmp_path):
    """PCL sizes the cloud by the camera's viewportx x viewporty: 3 x 1 for 5 vertices returned
    3 points, the other 2 dropped without a word. An organised PCL file (a range_grid of 2 x 2
    cells, one of them empty) still reads as its grid, the empty cell NaN."""
    head, data = camera((3, 1))
    path = binary_ply(tmp_path / "a.ply", XYZI, after=head, tail=data)
    with pytest.raises(ValueError, match="PCL read 3 points, the header declares 5") as e:
        surfelcore.read_points(path)
    assert str(path) in str(e.value)

    head, data = camera((2, 2))
    grid = [[0], [1], [], [2]]
    head += f"element range_grid {len(grid)}\nproperty list uchar int vertex_indices\n"
    data += b"".join(struct.pack(f"<B{len(g)}i", len(g), *g) for g in grid)
    rows = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    rows["x"], rows["y"], rows["z"] = XYZ[:3].T
    path.write_bytes(
        "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
        f"property float y\nproperty float z\n{head}end_header\n".encode()
        + rows.tobytes()
        + data
    )
    points, intensity = surfelcore.read_points(path)
    assert intensity is None
    np.testing.assert_array_equal(points[[0, 1, 3]], XYZ[:3])
    assert np.isnan(points[2]).all()
