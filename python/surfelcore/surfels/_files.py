"""Surfel files: ``.npz`` (lossless, for surfelcore) and binary ``.ply`` (for viewers and PCL).

A ``.ply`` holds one vertex element with ``x y z nx ny nz`` (what Open3D, CloudCompare and PCL
read as points with normals), then ``radius`` (eps in [0, 1]), ``intensity`` when the surfels
have one, and ``valid`` (uchar). Both formats read back as the same :class:`Surfels`, bit for bit
in every array; ``timings`` are not stored (they describe one call, not the surfels).
"""

from __future__ import annotations

import dataclasses
import os
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .._atomic import atomic_output
from ._surfels import Surfels
from ._validation import as_path

__all__ = ["SURFEL_SUFFIXES", "is_surfel_file", "read_surfels", "write_surfels"]

SURFEL_SUFFIXES = (".npz", ".ply")

# The .npz's marker: a file of another program's arrays is refused by name, not half-read.
_NPZ_FORMAT = "surfelcore.Surfels"
_NPZ_VERSION = 1

# Vertex properties of a surfel .ply, in the order they are written; intensity is optional.
_PLY_FLOATS = ("x", "y", "z", "nx", "ny", "nz", "radius", "intensity")
_PLY_REQUIRED = ("x", "y", "z", "nx", "ny", "nz", "radius", "valid")
# A header we write is ~300 bytes; the bound keeps a header-less file from being scanned whole.
_MAX_PLY_HEADER = 1 << 16


def _suffix(path: Path, what: str) -> str:
    suffix = path.suffix.lower()
    if suffix not in SURFEL_SUFFIXES:
        raise ValueError(
            f"{what}: {path}: the surfel file format comes from the suffix, one of "
            + ", ".join(SURFEL_SUFFIXES)
        )
    return suffix


def write_surfels(path: str | os.PathLike[str], surfels: Surfels) -> Path:
    """Write ``surfels`` to ``path``: ``.npz`` (NumPy, lossless) or ``.ply`` (binary).

    The file is written next to its final name and renamed into place, so an interrupted call
    never leaves half a file under ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        Ends in ``.npz`` or ``.ply``; an existing file is replaced.
    surfels : Surfels

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    TypeError
        ``surfels`` is not a :class:`Surfels`, or ``path`` not a str or path.
    ValueError
        Another suffix, or an array of ``surfels`` edited in place so that it fails the
        :class:`Surfels` checks (the file could not be read back).
    OSError
        ``path`` is a folder or cannot be written (the error names ``path``).

    Examples
    --------
    >>> import numpy as np, pathlib, tempfile, surfelcore
    >>> rng = np.random.default_rng(0)
    >>> s = surfelcore.make_surfels(rng.uniform(-5, 5, (2000, 3)), voxel_size=1.0)
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "scan.ply"
    >>> back = surfelcore.read_surfels(surfelcore.write_surfels(path, s))
    >>> bool(np.array_equal(back.radii, s.radii)) and len(back) == len(s)
    True
    """
    if not isinstance(surfels, Surfels):
        raise TypeError(f"surfels must be a surfelcore.Surfels, got {type(surfels).__name__}")
    path = as_path(path, "path")
    if path.is_dir():
        raise IsADirectoryError(21, "a folder, not a surfel file", str(path))
    suffix = _suffix(path, "write_surfels")
    if not path.parent.is_dir():  # atomic_output's error would name the file, not the folder
        raise FileNotFoundError(2, "no such folder", str(path.parent))
    # The arrays are writeable: one edited in place (a radius of 5, a NaN) would make a file
    # read_surfels refuses. The checks cost about a copy's time.
    surfels = dataclasses.replace(surfels)
    with atomic_output(path) as tmp, tmp.open("wb") as f:
        if suffix == ".npz":
            _write_npz(f, surfels)
        else:
            _write_ply(f, surfels)
    return path


def _write_npz(f: object, s: Surfels) -> None:
    arrays = {
        "format": np.array(_NPZ_FORMAT),
        "format_version": np.array(_NPZ_VERSION),
        "positions": s.positions,
        "normals": s.normals,
        "radii": s.radii,
        "valid": s.valid,
        "num_input": np.array(s.num_input, dtype=np.int64),
        "num_skipped": np.array(s.num_skipped, dtype=np.int64),
    }
    if s.intensity is not None:
        arrays["intensity"] = s.intensity
    np.savez(f, **arrays)


def _ply_dtype(names: list[str]) -> np.dtype:
    return np.dtype([(n, "u1" if n == "valid" else "<f4") for n in names])


def _write_ply(f: object, s: Surfels) -> None:
    from .. import __version__

    names = [n for n in _PLY_FLOATS if n != "intensity" or s.intensity is not None] + ["valid"]
    rows = np.empty(len(s), dtype=_ply_dtype(names))
    for i, axis in enumerate("xyz"):
        rows[axis] = s.positions[:, i]
        rows["n" + axis] = s.normals[:, i]
    rows["radius"] = s.radii
    if s.intensity is not None:
        rows["intensity"] = s.intensity
    rows["valid"] = s.valid
    header = [
        "ply",
        "format binary_little_endian 1.0",
        f"comment surfelcore {__version__} surfels: radius = eps in [0, 1] (weight 1 - radius), "
        "valid = 1 where a plane was fitted",
        f"comment num_input {s.num_input} num_skipped {s.num_skipped}",
        f"element vertex {len(s)}",
        *(f"property {'uchar' if n == 'valid' else 'float'} {n}" for n in names),
        "end_header",
    ]
    f.write(("\n".join(header) + "\n").encode("ascii"))
    f.write(rows.tobytes())


def read_surfels(path: str | os.PathLike[str]) -> Surfels:
    """Read surfels written by :func:`write_surfels` (``.npz`` or binary ``.ply``).

    Every array goes through the :class:`Surfels` checks (unit normals, radii in [0, 1],
    finite values), so an edited file is refused by what is wrong with it.

    Raises
    ------
    FileNotFoundError, IsADirectoryError
        ``path`` does not exist, or is a folder.
    ValueError
        Another suffix, or not a surfel file of that format (another program's arrays or PLY
        properties, a truncated body); the message names the file.
    """
    path = as_path(path, "path")
    if path.is_dir():
        raise IsADirectoryError(21, "a folder, not a surfel file", str(path))
    suffix = _suffix(path, "read_surfels")
    if not path.exists():
        raise FileNotFoundError(2, "no such surfel file", str(path))
    if not path.is_file():  # a FIFO would block for ever
        raise ValueError(f"{path}: not a regular file")
    return _read_npz(path) if suffix == ".npz" else _read_ply(path)


def is_surfel_file(path: Path) -> bool:
    """Whether ``path`` is meant as a surfel file rather than a scan: every ``.npz`` (a scan is
    never one), and a ``.ply`` whose header declares the ``radius`` and ``valid`` vertex
    properties that :func:`write_surfels` writes (a scanner's ``.ply`` has neither). Whether
    the file is a *well-formed* surfel file is :func:`read_surfels`' to say."""
    suffix = path.suffix.lower()
    if suffix != ".ply":
        return suffix == ".npz"
    try:
        with path.open("rb") as f:
            head = f.read(_MAX_PLY_HEADER)
    except OSError:  # unreadable: the reader the caller picks names the path and the cause
        return False
    header = _ply_header(head)  # a broken header too: read_surfels then names the fault
    properties = {
        words[-1]  # "property float radius", "property list uchar int vertex_indices"
        for _, words in header.lines
        if len(words) > 1 and words[0] == "property"
    }
    return {"radius", "valid"} <= properties


def _read_npz(path: Path) -> Surfels:
    def fail(why: str) -> ValueError:
        return ValueError(f"{path}: not a surfel file written by surfelcore.write_surfels: {why}")

    with path.open("rb") as f:  # OSErrors (permissions) stay OSErrors
        magic = f.read(4)
    if magic != b"PK\x03\x04":  # a .npy renamed .npz, or no zip at all
        raise fail("not a .npz (zip) file")
    try:
        with zipfile.ZipFile(path) as z:
            arrays = {name: _npz_member(z, name, fail) for name in _NPZ_MEMBERS}
    except (zipfile.BadZipFile, EOFError, zlib.error, *_DECOMPRESS_ERRORS) as exc:
        # A truncated or corrupt zip, or a corrupt LZMA member.
        raise fail(f"a broken zip ({exc})") from None
    except (NotImplementedError, RuntimeError) as exc:
        # zipfile's errors for a compression method it lacks and for an encrypted member: they
        # escaped as tracebacks (surfelcore register SOURCE.npz, CLI exit code 1).
        raise fail(f"a zip member it cannot read ({exc})") from None
    except OSError as exc:
        if exc.filename is not None:  # the file itself (permissions): stays an OSError
            raise
        # bz2's "Invalid data stream" for a corrupt BZIP2 member, naming no file.
        raise fail(f"a broken zip ({exc})") from None
    fmt, version = arrays["format"], arrays["format_version"]
    if fmt is None or fmt.shape != () or fmt.dtype.kind != "U" or str(fmt) != _NPZ_FORMAT:
        raise fail("no 'format' marker")
    if version is None or version.shape != () or version.dtype.kind not in "iu":
        raise fail("no integer 'format_version'")
    if int(version) != _NPZ_VERSION:
        raise ValueError(
            f"{path}: surfel file format version {int(version)}, this surfelcore reads "
            f"{_NPZ_VERSION}"
        )
    missing = [n for n in ("positions", "normals", "radii", "valid") if arrays[n] is None]
    if missing:
        raise fail(f"no {', '.join(missing)} array")
    counts = {}
    for name in ("num_input", "num_skipped"):
        value = arrays[name] if arrays[name] is not None else np.array(0)
        if value.shape != () or value.dtype.kind not in "iu":
            raise fail(f"{name} must be one integer")
        counts[name] = int(value)
    try:
        return Surfels(
            arrays["positions"],
            arrays["normals"],
            arrays["radii"],
            arrays["intensity"],
            arrays["valid"],
            **counts,
        )
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {exc}") from None


# What a corrupt member's decompressor raises besides zlib.error (bz2 raises OSError, caught
# apart); lzma is optional in a Python build, and zipfile then refuses LZMA members itself.
try:
    import lzma

    _DECOMPRESS_ERRORS: tuple[type[Exception], ...] = (lzma.LZMAError,)
except ImportError:  # pragma: no cover - a Python built without lzma
    _DECOMPRESS_ERRORS = ()

# The members read (any other is never decompressed: a small file could expand to gigabytes).
_NPZ_MEMBERS = (
    "format",
    "format_version",
    "positions",
    "normals",
    "radii",
    "intensity",
    "valid",
    "num_input",
    "num_skipped",
)


def _npz_member(
    z: zipfile.ZipFile, name: str, fail: Callable[[str], ValueError]
) -> np.ndarray | None:
    """Member ``name.npy`` of the zip (None when absent), its header checked against the
    member's size before anything is allocated."""
    try:
        info = z.getinfo(f"{name}.npy")
    except KeyError:
        return None
    with z.open(info) as f:
        try:
            version = np.lib.format.read_magic(f)
            read = {(1, 0): np.lib.format.read_array_header_1_0}.get(
                version, np.lib.format.read_array_header_2_0
            )
            shape, fortran, dtype = read(f)
        except ValueError as exc:
            raise fail(f"{name} is not a .npy array ({exc})") from None
        if dtype.hasobject:
            raise fail(f"{name} holds Python objects")
        if any(d < 0 for d in shape):
            raise fail(f"{name} has the shape {shape}")
        need = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if need > info.file_size:
            raise fail(f"{name} declares {need} bytes, its member holds {info.file_size}")
        data = bytearray(f.read(need))  # a bytearray: the array stays writeable, as np.load's
    if len(data) != need:
        raise fail(f"{name} is truncated")
    try:
        return np.frombuffer(data, dtype=dtype).reshape(shape, order="F" if fortran else "C")
    except ValueError as exc:
        # A zero-size dtype ("|V0"), a subarray dtype, a dimension beyond NumPy's ((0, 10**20)):
        # NumPy's message named neither the file nor the member.
        raise fail(f"{name} cannot be read as its header declares it ({exc})") from None


# PLY's scalar types (both spellings) as NumPy type codes; the byte order is the format's.
# read_points takes them all, a surfel file float (f4) and uchar (u1).
_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_PLY_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")


@dataclasses.dataclass(frozen=True)
class _PlyProperty:
    """One ``property`` line: ``type`` is the value's type word (a list's entries'),
    ``count_type`` a list's count type word (None: a scalar)."""

    name: str
    type: str
    count_type: str | None = None

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(_PLY_TYPES[self.type])

    @property
    def count_dtype(self) -> np.dtype | None:
        return None if self.count_type is None else np.dtype(_PLY_TYPES[self.count_type])

    def __str__(self) -> str:  # as in the header: "float x", "list uchar int vertex_indices"
        kind = self.type if self.count_type is None else f"list {self.count_type} {self.type}"
        return f"{kind} {self.name}"


@dataclasses.dataclass(frozen=True)
class _PlyElement:
    """One ``element`` line and the ``property`` lines that follow it."""

    name: str
    count: int
    properties: list[_PlyProperty]


@dataclasses.dataclass(frozen=True)
class _PlyHeader:
    """A ``.ply`` header as :func:`_ply_header` reads it from a file's first bytes."""

    lines: list[tuple[int, list[str]]]
    """(line number, words) of each non-blank line, from the first (``ply`` in a PLY file) to
    the ``end_header`` line, or to the end of the bytes read when they hold none."""
    offset: int | None
    """Where the body starts, just past the ``end_header`` line (None: no such line)."""


def _ply_header(head: bytes) -> _PlyHeader:
    """The header of a ``.ply`` from its first bytes: the one PLY header parser, of
    :func:`is_surfel_file`, :func:`read_surfels` and ``read_points`` (with
    :func:`_ply_layout`, which reads its format, elements and properties).

    The header ends at the first line whose first word is ``end_header`` (PCL's rule; a comment
    ending in it, "comment xend_header", is a comment), on either line ending, and that line
    must end: cut inside it or before, the header has no end (``offset`` None) and gives the
    lines it has, so that a cut surfel file is still known as one and refused naming the cut,
    rather than read as a scan.
    """
    pieces = head.split(b"\n")
    lines: list[tuple[int, list[str]]] = []
    offset = 0
    for number, raw in enumerate(pieces, 1):
        offset += len(raw) + 1
        words = raw.decode("ascii", errors="replace").split()
        if not words:
            continue
        lines.append((number, words))
        # The line's own first word, and a whole line: the last piece has no line end.
        if words[0] == "end_header" and number < len(pieces):
            return _PlyHeader(lines, offset)
    return _PlyHeader(lines, None)


def _is_count(word: str) -> bool:
    """A header count: ASCII digits, at most 20 of them (every count a file can hold, and PCL;
    ``int()`` refuses more than 4,300 digits with a message naming neither file nor field).
    The PLY parsers here and the PCD parser of :mod:`surfelcore.io` share it."""
    return word.isascii() and word.isdigit() and len(word) <= 20


def _shown(word: str) -> str:
    """``word`` for a message: quoted, and cut when long (a header word can be megabytes)."""
    return repr(word) if len(word) <= 40 else f"{word[:20]!r}... ({len(word)} characters)"


def _ply_layout(
    header: _PlyHeader, fail: Callable[[str], ValueError]
) -> tuple[list[str] | None, list[_PlyElement], list[list[str]]]:
    """What the lines between a header's first (``ply``, the caller's to check) and its
    ``end_header`` line declare: the format line's words after ``format`` (None: no format
    line), the elements in order with their properties, and the words of each ``comment`` line.

    A header without an end, or a line the PLY grammar does not have, is refused with ``fail``
    naming the line; what a reader takes of the rest (formats, elements, property types) is the
    reader's to check.
    """
    if header.offset is None:
        raise fail("no end_header line")
    fmt: list[str] | None = None
    elements: list[_PlyElement] = []
    comments: list[list[str]] = []
    for lineno, words in header.lines[1:-1]:
        key = words[0]
        if key == "comment":
            comments.append(words)
        elif key == "obj_info":
            continue
        elif key == "format":
            if fmt is not None:
                raise fail(f"format appears twice (line {lineno})")
            if len(words) != 3 or words[1] not in _PLY_FORMATS or words[2] != "1.0":
                raise fail(f"unknown format line {' '.join(words)!r}")
            fmt = words[1:]
        elif key == "element":
            if len(words) != 3:
                raise fail(f"line {lineno}: element needs a name and a count")
            name, count = words[1], words[2]
            if any(e.name == name for e in elements):
                raise fail(f"element {name} appears twice")
            if not (count.isascii() and count.isdigit()):
                raise fail(f"element {name} must be one non-negative integer, got {_shown(count)}")
            if not _is_count(count):
                raise fail(f"element {name} count {_shown(count)} has more than 20 digits")
            elements.append(_PlyElement(name, int(count), []))
        elif key == "property":
            if not elements:
                raise fail(f"line {lineno}: property before any element")
            if len(words) == 3 and words[1] in _PLY_TYPES:
                elements[-1].properties.append(_PlyProperty(words[2], words[1]))
            elif (
                len(words) == 5
                and words[1] == "list"
                and words[2] in _PLY_TYPES
                and words[3] in _PLY_TYPES
                and np.dtype(_PLY_TYPES[words[2]]).kind in "iu"
            ):
                elements[-1].properties.append(_PlyProperty(words[4], words[3], words[2]))
            else:
                raise fail(f"line {lineno}: malformed property {' '.join(words[1:])!r}")
        else:
            raise fail(f"unknown header keyword {key!r} on line {lineno}")
    return fmt, elements, comments


def _read_ply(path: Path) -> Surfels:
    def fail(why: str) -> ValueError:
        return ValueError(f"{path}: not a surfel .ply written by surfelcore.write_surfels: {why}")

    with path.open("rb") as f:
        head = f.read(_MAX_PLY_HEADER)
    header = _ply_header(head)
    # The header as a whole: what write_surfels writes ("ply", LF line ends, ASCII).
    if head.startswith(b"ply\r\n"):
        raise fail("CRLF line endings (write_surfels writes LF)")
    if not head.startswith(b"ply\n") or header.offset is None:
        raise fail(f"no 'ply' ... 'end_header' header in its first {_MAX_PLY_HEADER} bytes")
    if not head[: header.offset].isascii():
        raise fail("the header is not ASCII")
    fmt, elements, comments = _ply_layout(header, fail)
    counts = {"num_input": 0, "num_skipped": 0}
    for words in comments:
        if len(words) == 5 and words[1] == "num_input" and words[3] == "num_skipped":
            if not (words[2].isdigit() and words[4].isdigit()):
                raise fail(f"bad counts in {' '.join(words)!r}")
            counts = {"num_input": int(words[2]), "num_skipped": int(words[4])}
    if fmt is None:
        raise fail("no 'format binary_little_endian 1.0' line")
    if fmt != ["binary_little_endian", "1.0"]:
        raise fail(f"format {' '.join(fmt)!r} (binary_little_endian 1.0 only)")
    if not elements:
        raise fail("no vertex element")
    if len(elements) > 1 or elements[0].name != "vertex":
        other = elements[0] if elements[0].name != "vertex" else elements[1]
        raise fail(f"'element {other.name} {other.count}' (one vertex element only)")
    count = elements[0].count
    names: list[str] = []
    for prop in elements[0].properties:
        want = "u1" if prop.name == "valid" else "f4"
        if (
            prop.count_type is not None
            or prop.name not in (*_PLY_FLOATS, "valid")
            or _PLY_TYPES[prop.type] != want
        ):
            raise fail(f"property {prop}")
        if prop.name in names:
            raise fail(f"property {prop.name} twice")
        names.append(prop.name)
    missing = [n for n in _PLY_REQUIRED if n not in names]
    if missing:
        raise fail(f"no {', '.join(missing)} property")
    offset = header.offset
    dtype = _ply_dtype(names)
    size = path.stat().st_size
    if size != offset + count * dtype.itemsize:
        raise fail(
            f"{count} vertices of {dtype.itemsize} bytes need {offset + count * dtype.itemsize} "
            f"bytes, the file has {size}"
        )
    rows = np.fromfile(path, dtype=dtype, count=count, offset=offset)
    valid = rows["valid"]
    if np.any(valid > 1):
        raise fail("valid must be 0 or 1")
    try:
        return Surfels(
            np.stack([rows[a] for a in "xyz"], axis=1),
            np.stack([rows["n" + a] for a in "xyz"], axis=1),
            rows["radius"],
            rows["intensity"] if "intensity" in names else None,
            valid.astype(bool),
            **counts,
        )
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {exc}") from None
