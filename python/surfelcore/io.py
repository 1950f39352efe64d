"""Point cloud readers: KITTI .bin, .npy, and .pcd/.ply.

PCD and PLY headers are parsed and checked here before PCL sees the file (PLY's by the package's
one PLY header parser, which the surfel files share: surfels._files): PCL's readers crash the
process on some malformed headers (an unknown first keyword segfaults PCL 1.13, a PLY vertex count
of 2**32 trips an assertion) and allocate whatever a header declares. ASCII bodies are parsed here
too, since PCL reads a value it cannot parse as 0 or NaN without a word; binary bodies are read by
PCL (surfelcore._pcl, loaded on first use), which converts each field by its stored type.
"""

from __future__ import annotations

import os
import struct
import tokenize
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .surfels._files import _is_count, _ply_header, _ply_layout, _PlyProperty, _shown
from .surfels._validation import as_path

# A real header is a few hundred bytes; long comment blocks make it longer, but not megabytes.
# The bound keeps a header-less binary file from being scanned to its end.
_MAX_HEADER_BYTES = 1 << 20
# PCL stores counts as 32-bit integers (a PLY vertex count >= 2**32 aborts PCL 1.13).
_MAX_COUNT = 2**31 - 1
# LZF writes at most 264 bytes for a 3-byte back-reference, so no valid binary_compressed body
# expands more than 88 times.
_LZF_MAX_RATIO = 88

_PCD_KEYWORDS = (
    "VERSION",
    "FIELDS",
    "SIZE",
    "TYPE",
    "COUNT",
    "WIDTH",
    "HEIGHT",
    "VIEWPOINT",
    "POINTS",
    "DATA",
)
# The first bytes of the other formats a scan comes in, which no scanner's KITTI .bin starts
# with: as float32 x, b"\x93NUM" is 2.2e8 m and b"PK\x03\x04" 1.5e-36 m; the longer magics
# make y absurd as well.
_OTHER_FORMATS = (
    (b"\x93NUMPY", ".npy"),
    (b"PK\x03\x04", "zip (.npz)"),
    (b"ply\nformat ", ".ply"),
    (b"ply\r\nformat ", ".ply"),
    (b"# .PCD", ".pcd"),
    (b"VERSION 0.", ".pcd"),
)

# (TYPE, SIZE) -> dtype, the combinations PCL 1.13 knows (pcl::getFieldType).
_PCD_TYPES = {
    ("F", 4): "<f4",
    ("F", 8): "<f8",
    ("U", 1): "<u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("U", 8): "<u8",
    ("I", 1): "<i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
    ("I", 8): "<i8",
    ("B", 1): "?",
}


def _read_kitti_bin(path: Path) -> np.ndarray:
    """The (N, 4) little-endian float32 rows (x, y, z, intensity) of a KITTI ``.bin`` file:
    what ``data.KittiPairs`` and the shared pairs read. A FIFO (size 0) would block
    ``np.fromfile`` forever: only regular files are read."""
    return _kitti_rows(_regular_file(path, "a KITTI .bin file"))


def _kitti_rows(path: Path) -> np.ndarray:
    """:func:`_read_kitti_bin` of a path already known to be a regular file. Its size is
    checked in bytes: ``np.fromfile`` drops a trailing partial float, so 35 bytes read as two
    whole rows."""
    size = path.stat().st_size
    if size == 0:  # as an empty PCD or PLY: a scan of nothing is a broken file, not a cloud
        raise _no_points(path)
    with open(path, "rb") as f:
        head = f.read(16)
    for magic, kind in _OTHER_FORMATS:
        if head.startswith(magic):
            # A .npy of (N, 4) float32 is always a whole number of rows (its header is padded
            # to 64 bytes): read as one, its header's bytes were points of 1e22-1e38 m, and the
            # error blamed the scan's coordinates ("subtract an origin near the data").
            raise ValueError(
                f"path: {path} is not a KITTI .bin file: it starts as a {kind} file does "
                "(give it that suffix)"
            )
    if size % 16:
        raise ValueError(
            f"path: {path} is not a KITTI .bin file (size is not a multiple of 16 bytes: {size} "
            "bytes is not a whole number of (x, y, z, i) float32 rows)"
        )
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


def _no_points(path: Path) -> ValueError:
    return ValueError(f"path: {path} holds no points")


def read_points(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a point cloud file.

    Supported: KITTI ``.bin`` (little-endian float32 x, y, z, intensity), ``.npy`` ((N, 3) or
    (N, 4), any real or integer dtype), ``.pcd`` and ``.ply`` (an ``intensity`` field is used
    when present). In PCD/PLY files x, y and z must be float32 or float64 scalars; intensity may
    be any numeric scalar type.

    Parameters
    ----------
    path : str or os.PathLike
        The file; its suffix selects the reader.

    Returns
    -------
    points : (N, 3) float32 or float64
        float64 when the file stores float64 coordinates (a ``.npy`` of float64, integers or
        long doubles; a PCD/PLY whose x, y or z is double), else float32.
    intensity : (N,) float32 or float64, or None
        None when the file has no intensity.

    Raises
    ------
    TypeError
        ``path`` is not a str or os.PathLike.
    FileNotFoundError, IsADirectoryError
        ``path`` does not exist, or is a directory.
    ValueError
        The file is malformed, holds no points, or holds what cannot be read as points (the
        message names the file and, where one is at fault, the field).
    """
    p = _regular_file(path)
    suffix = p.suffix.lower()
    if suffix == ".bin":
        raw = _kitti_rows(p)
        return np.ascontiguousarray(raw[:, :3]), np.ascontiguousarray(raw[:, 3])
    if suffix == ".npy":
        return _read_npy(p)
    if suffix == ".pcd":
        pcd = _pcd_header(p)
        _warn_if_unread(p, pcd.binary_end, pcd.point_size, pcd.points, "points")
        if pcd.data == "ascii":
            return _read_ascii(p, "PCD", pcd.offset, 0, pcd.points, pcd.fields, pcd.points)
        from . import _pcl  # pulls in PCL, VTK and Boost: only when such a file is read

        return _pcl.read_pcd(str(p))
    if suffix == ".ply":
        ply = _ply_points(p)
        _warn_if_unread(p, ply.binary_end, ply.vertex_size, ply.count, "vertices")
        if ply.fmt == "ascii":
            return _read_ascii(p, "PLY", ply.offset, ply.skip, ply.count, ply.fields, ply.total)
        from . import _pcl

        points, intensity = _pcl.read_ply(str(p))
        if len(points) != ply.points:
            # PCL sizes the cloud by a camera element's viewportx x viewporty: smaller than the
            # vertices (or a range_grid's cells), the points beyond were dropped without a word.
            raise ValueError(
                f"path: cannot read PLY file {p}: PCL read {len(points)} points, the header "
                f"declares {ply.points} (its vertices, or a range_grid's cells): does a camera "
                "element's viewportx x viewporty disagree with them?"
            )
        return points, intensity
    raise ValueError(f"path: unsupported file type {suffix!r} (use .bin, .npy, .pcd or .ply)")


def _check_for_pcl(path: str, kind: str) -> None:
    """What ``surfelcore._pcl.read_pcd`` / ``read_ply`` run before PCL opens ``path``: a
    regular file whose header this module's parser accepts (PCL segfaulted on garbage, hung
    on a folder and on a header declaring more points than the file holds)."""
    p = _regular_file(path)
    if kind == "PCD":
        _pcd_header(p)
    else:
        _ply_points(p)


def _regular_file(path: object, what: str = "a point cloud file") -> Path:
    """``path`` as a Path to an existing regular file (``what`` it should be, for the
    messages), or the error naming ``path``."""
    p = as_path(path, "path")
    try:
        is_dir, exists, is_file = p.is_dir(), p.exists(), p.is_file()
    except OSError as exc:  # a name too long for the file system (ENAMETOOLONG)
        raise ValueError(f"path: cannot open {_shown(str(p))}: {exc.strerror}") from None
    if is_dir:
        raise IsADirectoryError(f"path: {p} is a directory, not {what}")
    if not exists:
        raise FileNotFoundError(f"path: no such file: {p}")
    if not is_file:
        # A FIFO or a device would block or never end.
        raise ValueError(f"path: {p} is not a regular file")
    return p


def _read_npy(p: Path) -> tuple[np.ndarray, np.ndarray | None]:
    def fail(why: str) -> ValueError:
        return ValueError(f"path: cannot read .npy file {p}: {why}")

    with open(p, "rb") as f:
        magic = f.read(6)
    if magic[:4] == b"PK\x03\x04":
        raise fail("it is a .npz archive, not a .npy array (use numpy.load to pick an array)")
    if magic != b"\x93NUMPY":
        raise fail("not a .npy file (no NPY magic string)")
    try:
        # mmap_mode checks the declared shape against the file size before anything is
        # allocated, and refuses object arrays (allow_pickle=False refuses them as well).
        arr = np.load(p, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError, EOFError, SyntaxError, tokenize.TokenError) as e:
        # numpy's header parser raises any of these for a garbled header.
        if "Python objects" in str(e) or "pickled" in str(e):
            raise fail("it holds Python objects (a pickle), which are never loaded") from e
        raise fail(f"malformed header or data ({e})") from e
    if not isinstance(arr, np.ndarray):  # pragma: no cover - the magic check catches .npz
        raise fail("not a single array")
    dtype = arr.dtype
    if dtype.kind == "f" and dtype.itemsize in (4, 8):
        out_dtype = np.dtype(np.float32 if dtype.itemsize == 4 else np.float64)
    elif dtype.kind == "f" and dtype.itemsize == 2:
        out_dtype = np.dtype(np.float32)
    elif dtype.kind in "iuf":  # integers and long doubles: float64, not a lossy float32
        out_dtype = np.dtype(np.float64)
    else:
        raise fail(f"dtype {dtype} is not a real number type")
    if arr.ndim != 2 or arr.shape[1] not in (3, 4):
        raise ValueError(f"path: {p} must hold an (N, 3) or (N, 4) array, got {arr.shape}")
    if arr.shape[0] == 0:
        raise _no_points(p)
    # A copy in native byte order: the memory map (and its open file) is released with `arr`.
    data = np.array(arr, dtype=out_dtype, order="C")
    del arr
    if data.shape[1] == 4:
        return np.ascontiguousarray(data[:, :3]), np.ascontiguousarray(data[:, 3])
    return data, None


def _header_lines(
    path: Path, end_keyword: str, kind: str, comment: str | None
) -> tuple[list[tuple[int, list[str]]], int]:
    """Header lines up to and including the one starting with ``end_keyword``.

    Returns (line number, words) for each non-blank, non-comment line, and the byte offset just
    past the end line (where the data starts).
    """
    lines: list[tuple[int, list[str]]] = []
    offset = 0
    with open(path, "rb") as f:
        lineno = 0
        while offset < _MAX_HEADER_BYTES:
            raw = f.readline(_MAX_HEADER_BYTES - offset)
            if not raw:
                break
            lineno += 1
            offset += len(raw)
            words = raw.decode("ascii", errors="replace").split()
            if not words or (comment is not None and words[0].startswith(comment)):
                continue
            lines.append((lineno, words))
            if words[0] == end_keyword:
                return lines, offset
    raise ValueError(f"path: cannot read {kind} file {path}: no {end_keyword} line")


def _nonnegative_int(words: list[str], what: str, fail: Callable[[str], ValueError]) -> int:
    if len(words) != 1 or not (words[0].isascii() and words[0].isdigit()):
        raise fail(f"{what} must be one non-negative integer, got {_shown(' '.join(words))}")
    if not _is_count(words[0]):  # more digits than any count PCL holds
        raise fail(f"{what} {_shown(words[0])} is larger than PCL can hold ({_MAX_COUNT})")
    value = int(words[0])
    if value > _MAX_COUNT:
        raise fail(f"{what} {value} is larger than PCL can hold ({_MAX_COUNT})")
    return value


@dataclass
class _Field:
    name: str
    dtype: np.dtype
    count: int


def _check_point_fields(fields: list[_Field], kind: str, path: Path) -> None:
    """The fields read_points uses: x, y, z float scalars; intensity a numeric scalar."""
    word = "field" if kind == "PCD" else "property"
    for name in ("x", "y", "z", "intensity"):
        found = [f for f in fields if f.name == name]
        if not found:
            if name != "intensity":
                plural = "fields" if kind == "PCD" else "properties"
                raise ValueError(f"path: cannot read {kind} file {path}: no x, y, z {plural}")
            continue
        if len(found) > 1:
            raise ValueError(f"path: cannot read {kind} file {path}: {word} {name} appears twice")
        f = found[0]
        if f.count != 1:
            raise ValueError(
                f"path: cannot read {kind} file {path}: {word} {name} has {f.count} values "
                "per point (need 1)"
            )
        ok = f.dtype.kind in "iuf" if name == "intensity" else f.dtype.kind == "f"
        if not ok:
            need = "a number" if name == "intensity" else "float32 or float64"
            raise ValueError(
                f"path: cannot read {kind} file {path}: {word} {name} has type "
                f"{f.dtype.name} (need {need})"
            )


@dataclass
class _PcdHeader:
    fields: list[_Field]
    points: int
    data: str
    offset: int

    @property
    def point_size(self) -> int:
        """Bytes of one point of a binary body."""
        return sum(f.dtype.itemsize * f.count for f in self.fields)

    @property
    def binary_end(self) -> int | None:
        """Where a binary body ends (its size is exact), else None."""
        return self.offset + self.points * self.point_size if self.data == "binary" else None


def _pcd_header(path: Path) -> _PcdHeader:
    def fail(why: str) -> ValueError:
        return ValueError(f"path: cannot read PCD file {path}: {why}")

    lines, offset = _header_lines(path, "DATA", "PCD", comment="#")
    values: dict[str, list[str]] = {}
    last = -1
    for lineno, words in lines:
        key = words[0]
        # PCL matches keywords by prefix and segfaults on some it does not know: only the
        # exact keywords of the PCD format pass, in the format's order.
        if key not in _PCD_KEYWORDS:
            raise fail(f"unknown header keyword {key!r} on line {lineno}")
        if key in values:
            raise fail(f"{key} appears twice in the header (line {lineno})")
        if _PCD_KEYWORDS.index(key) < last:
            raise fail(
                f"{key} on line {lineno} is out of order (the order is {' '.join(_PCD_KEYWORDS)})"
            )
        last = _PCD_KEYWORDS.index(key)
        values[key] = words[1:]
    missing = [k for k in ("FIELDS", "SIZE", "TYPE", "WIDTH", "POINTS") if not values.get(k)]
    if missing:
        raise fail(f"header lacks {', '.join(missing)}")
    names = values["FIELDS"]
    n = len(names)
    counts_words = values.get("COUNT", ["1"] * n)
    for key, words in (("SIZE", values["SIZE"]), ("TYPE", values["TYPE"]), ("COUNT", counts_words)):
        if len(words) != n:
            raise fail(f"FIELDS/{key} disagree ({n} fields, {len(words)} {key} values)")
    fields = []
    for name, size, typ, count in zip(
        names, values["SIZE"], values["TYPE"], counts_words, strict=True
    ):
        if not _is_count(size):
            raise fail(f"field {name} has SIZE {_shown(size)}")
        dtype = _PCD_TYPES.get((typ.upper(), int(size)))
        if dtype is None:
            raise fail(f"field {name} has TYPE {typ} with SIZE {size}, which is no PCD type")
        if not _is_count(count) or not 0 < int(count) <= 1 << 20:
            raise fail(f"field {name} has COUNT {_shown(count)}")
        fields.append(_Field(name, np.dtype(dtype), int(count)))
    _check_point_fields(fields, "PCD", path)
    width = _nonnegative_int(values["WIDTH"], "WIDTH", fail)
    height = _nonnegative_int(values.get("HEIGHT", ["1"]), "HEIGHT", fail)
    points = _nonnegative_int(values["POINTS"], "POINTS", fail)
    if points == 0:
        raise fail("no points")
    if width * height != points:
        raise fail(f"WIDTH {width} x HEIGHT {height} is not POINTS {points}")
    if "VIEWPOINT" in values:
        try:
            vp = [float(w) for w in values["VIEWPOINT"]]
        except ValueError:
            vp = []
        if len(vp) != 7 or not np.all(np.isfinite(vp)):
            raise fail("VIEWPOINT must be 7 numbers (tx ty tz qw qx qy qz)")
    data = values["DATA"]
    if len(data) != 1 or data[0] not in ("ascii", "binary", "binary_compressed"):
        raise fail(f"DATA must be ascii, binary or binary_compressed, got {' '.join(data)!r}")
    header = _PcdHeader(fields, points, data[0], offset)
    _check_pcd_size(path, header, fail)
    return header


_PADDING_PROBE = 1 << 20
"""Bytes after a binary body :func:`_warn_if_unread` reads to tell padding from data."""


def _warn_if_unread(path: Path, end: int | None, item_size: int, count: int, noun: str) -> None:
    """Warn when the file holds an item's worth of bytes or more past ``end``, where the binary
    body of the ``count`` ``noun`` its header declares ends (None: a body of no exact size, or
    not binary): only those are read, so a header whose count fell short (a writer that updated
    the data, not the count) lost points without a word. Less than an item (a trailing newline)
    says nothing, and so do zero bytes: PCL before 1.9 padded every binary PCD it wrote to a
    page beyond its data."""
    if end is None:
        return
    extra = path.stat().st_size - end
    if item_size <= 0 or extra < item_size:
        return
    with open(path, "rb") as f:
        f.seek(end)
        tail = f.read(min(extra, _PADDING_PROBE))
    if not tail.strip(b"\0"):
        return
    warnings.warn(
        f"read_points: {path}: {extra} bytes, as many as {extra // item_size} more {noun}, "
        f"follow the {count} {noun} its header declares and are not read: is the header's "
        "count short?",
        stacklevel=3,  # read_points' caller
    )


def _check_pcd_size(path: Path, h: _PcdHeader, fail: Callable[[str], ValueError]) -> None:
    """Refuse a declared size the file cannot hold, before PCL allocates it."""
    available = path.stat().st_size - h.offset
    step = h.point_size
    declared = f"the header declares {h.points} points"
    if h.data == "binary":
        if h.points * step > available:
            raise fail(
                f"{declared} of {step} bytes ({h.points * step} bytes) but "
                f"{available} bytes follow the header"
            )
    elif h.data == "binary_compressed":
        if any(f.name == "_" for f in h.fields):
            # PCL 1.13 unpacks such a body with rows of the other fields' size but the declared
            # offsets: every value after the first row was read from the wrong place, silently.
            # (PCL's own writer leaves padding out of binary_compressed headers.)
            raise fail(
                "binary_compressed data with '_' padding fields, which PCL reads at the wrong "
                "offsets (save it as binary, or without the padding)"
            )
        # The body starts with two little-endian uint32: the compressed and uncompressed sizes.
        if available < 8:
            raise fail("the binary_compressed data lacks its two size words")
        with open(path, "rb") as f:
            f.seek(h.offset)
            compressed, uncompressed = struct.unpack("<II", f.read(8))
        if compressed == 0 or compressed > available - 8:
            raise fail(
                f"the compressed size {compressed} does not fit the {available - 8} bytes "
                "that follow the header"
            )
        if uncompressed != h.points * step:
            raise fail(
                f"the uncompressed size {uncompressed} is not {declared} x {step} bytes "
                f"({h.points * step})"
            )
        if uncompressed > compressed * _LZF_MAX_RATIO:
            raise fail(
                f"{compressed} compressed bytes cannot expand to {uncompressed} bytes "
                f"(LZF expands at most {_LZF_MAX_RATIO} times)"
            )
    else:  # ascii: each value takes a character and a separator at least
        values = sum(f.count for f in h.fields)
        if h.points * 2 * values - 1 > available:
            raise fail(f"{declared} but only {available} bytes of ASCII data follow the header")


@dataclass
class _PlyPoints:
    """What read_points takes from a PLY header."""

    fmt: str
    fields: list[_Field]  # the vertex element's scalar properties (list properties: count 0)
    skip: int  # items of the elements before the vertex element
    count: int  # vertices
    total: int | None  # items of all elements when the vertex element is last, else None
    offset: int
    points: int  # the points PCL gives: the vertices, or a range_grid's cells (organised)
    binary_end: int | None  # where a binary body of exact size (no list properties) ends
    vertex_size: int  # bytes of one binary vertex


def _ply_points(path: Path) -> _PlyPoints:
    """The header of a PLY scan, read by the package's one PLY header parser (that of the
    surfel files, surfels._files), and checked as read_points and PCL need it."""

    def fail(why: str) -> ValueError:
        return ValueError(f"path: cannot read PLY file {path}: {why}")

    with open(path, "rb") as f:
        header = _ply_header(f.read(_MAX_HEADER_BYTES))
    if header.offset is None:
        raise fail("no end_header line")
    offset = header.offset
    lines = header.lines
    if lines[0] != (1, ["ply"]) or len(lines) < 2 or lines[1][1][0] != "format":
        raise fail("not a PLY header")
    _, elements, _ = _ply_layout(header, fail)
    fmt = lines[1][1][1]  # the format line's, which _ply_layout checked
    for e in elements:
        if e.count > _MAX_COUNT:
            raise fail(f"element {e.name} {e.count} is larger than PCL can hold ({_MAX_COUNT})")
    index = [i for i, e in enumerate(elements) if e.name == "vertex"]
    if not index or elements[index[0]].count == 0:
        raise fail("no vertices")
    vi = index[0]
    vertex_props = elements[vi].properties
    fields = [_Field(p.name, p.dtype, 1 if p.count_type is None else 0) for p in vertex_props]
    _check_point_fields(fields, "PLY", path)

    # Refuse counts the file cannot hold, before PCL allocates them: each item takes at least
    # its scalars and list lengths (binary), or a character and a separator per value (ASCII).
    available = path.stat().st_size - offset
    least = 0
    for e in elements:
        if fmt == "ascii":
            per_item = 2 * len(e.properties)
        else:
            per_item = sum(
                (p.dtype if p.count_dtype is None else p.count_dtype).itemsize for p in e.properties
            )
        least += e.count * per_item
    if fmt == "ascii":
        least -= 1
    if least > available:
        raise fail(
            f"the header declares {', '.join(f'{e.count} {e.name}' for e in elements)} items, "
            f"which need at least {least} bytes, but {available} bytes follow the header"
        )
    if any(p.count_type is not None for p in vertex_props):
        # PCL 1.13 asserts (aborting the process) on a binary vertex list with an int count
        # and six or more entries, or a negative count; point clouds have no use for them.
        raise fail("vertices with list properties are not supported")
    if fmt != "ascii":  # an ASCII body is parsed here, by name
        fault = _pcl_colour_fault(vertex_props)
        if fault:
            raise fail(
                f"PCL misreads binary vertex colours {fault}: it reads the points right only "
                "when each uchar red is followed by its blue, with nothing but green or alpha "
                "between (write red, green, blue in that order, or an ASCII PLY)"
            )
    skip = sum(e.count for e in elements[:vi])
    total = skip + elements[vi].count if vi == len(elements) - 1 else None
    # PCL rebuilds an organised cloud from a range_grid element: one point per cell.
    grid = [e.count for e in elements if e.name == "range_grid"]
    points = grid[0] if grid and grid[0] else elements[vi].count
    # Without list properties a binary body's size is exact: what follows it is never read.
    exact = fmt != "ascii" and not any(
        p.count_type is not None for e in elements for p in e.properties
    )
    end = offset + least if exact else None
    item = sum(p.dtype.itemsize for p in vertex_props)
    return _PlyPoints(fmt, fields, skip, elements[vi].count, total, offset, points, end, item)


# PCL's binary PLY reader (1.13) packs uchar red/green/blue into one 4-byte rgb field: "red"
# reserves it, "blue" stores it and only then moves on. Any other order put the following
# properties at the wrong offsets (x read from the colour bytes, intensity 0), and a blue
# before any red aborted the process on an assertion.
_PCL_COLOURS = {
    "red": "red",
    "diffuse_red": "red",
    "green": "green",
    "diffuse_green": "green",
    "blue": "blue",
    "diffuse_blue": "blue",
    "alpha": "alpha",  # ORed into the rgb field in place: no offset of its own
}


def _pcl_colour_fault(props: list[_PlyProperty]) -> str | None:
    """Why PCL's binary reader would misplace the vertex properties ``props`` because of their
    uchar colours (None: it reads them right), as a phrase for the message."""
    red: str | None = None  # a red whose blue has not come yet
    for prop in props:
        kind = _PCL_COLOURS.get(prop.name) if prop.type in ("uchar", "uint8") else None
        if kind == "red":
            if red is not None:
                return f"(property {prop.name} follows {red} before any blue)"
            red = prop.name
        elif kind == "blue":
            if red is None:
                return f"(property {prop.name} comes before any red)"
            red = None
        elif kind is None and red is not None:
            return f"(property {prop.name} lies between {red} and its blue)"
    return None if red is None else f"(property {red} has no blue after it)"


def _read_ascii(
    path: Path,
    kind: str,
    offset: int,
    skip: int,
    count: int,
    fields: list[_Field],
    total: int | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Parse ASCII rows ``skip:skip + count`` (one item per non-blank line) of the data.

    PCL reads a token it cannot parse as 0 (PCD) or NaN (PLY) and fills short lines with zeros,
    silently; here every value must parse and every line must have one value per column.
    """

    def fail(why: str) -> ValueError:
        return ValueError(f"path: cannot read {kind} file {path}: {why}")

    with open(path, "rb") as f:
        f.seek(offset)
        body = f.read()
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError as e:
        raise fail(f"the ASCII data holds a non-ASCII byte at offset {offset + e.start}") from e
    lines = [line for line in text.splitlines() if line.strip()]
    if len(lines) < skip + count or (total is not None and len(lines) > total):
        expected = skip + count if total is not None else f"at least {skip + count}"
        raise fail(f"the data has {len(lines)} lines, the header declares {expected}")
    rows = lines[skip : skip + count]
    # Column of each field's first value; COUNT > 1 fields take several columns.
    columns: dict[str, tuple[int, _Field]] = {}
    col = 0
    for fld in fields:
        columns.setdefault(fld.name, (col, fld))
        col += fld.count
    try:
        table = np.loadtxt(rows, dtype=np.float64, comments=None, ndmin=2)
    except ValueError:
        table = None
    if table is None or table.shape != (count, col):
        raise fail(_ascii_fault(rows, skip, col, columns))

    def column(name: str) -> np.ndarray:
        c, fld = columns[name]
        values = table[:, c]
        if fld.dtype.kind in "iu":
            info = np.iinfo(fld.dtype)
            bad = (values != np.round(values)) | (values < info.min) | (values > info.max)
            if bad.any():
                i = int(np.argmax(bad))
                raise fail(
                    f"field {name} on data line {skip + i + 1}: {float(values[i])!r} is not "
                    f"a {fld.dtype.name}"
                )
        elif fld.dtype.itemsize == 4:
            with np.errstate(over="ignore"):
                narrowed = values.astype(np.float32)
            bad = np.isfinite(values) & ~np.isfinite(narrowed)
            if bad.any():
                i = int(np.argmax(bad))
                raise fail(
                    f"field {name} on data line {skip + i + 1}: {float(values[i])!r} "
                    "overflows float32"
                )
            return narrowed
        return values if fld.dtype.kind == "f" else values.astype(np.float32)

    xyz = [column(n) for n in ("x", "y", "z")]
    dtype = np.float64 if any(c.dtype == np.float64 for c in xyz) else np.float32
    points = np.column_stack(xyz).astype(dtype, copy=False)
    if "intensity" not in columns:
        return np.ascontiguousarray(points), None
    return np.ascontiguousarray(points), np.ascontiguousarray(column("intensity"))


def _ascii_fault(
    rows: list[str], skip: int, width: int, columns: dict[str, tuple[int, _Field]]
) -> str:
    """Why np.loadtxt refused ``rows``: the first line with a wrong column count or a bad token."""
    names = {c: name for name, (c, _) in columns.items()}
    for i, row in enumerate(rows):
        tokens = row.split()
        if len(tokens) != width:
            return f"data line {skip + i + 1} has {len(tokens)} values, the header declares {width}"
        for c, tok in enumerate(tokens):
            try:
                float(tok)
            except ValueError:
                where = f"field {names[c]}" if c in names else f"column {c + 1}"
                return f"{where} on data line {skip + i + 1}: {tok!r} is not a number"
    return "the ASCII data does not parse as numbers"
