"""read_surfels on .npz files that are zips of another kind or broken below the zip layer:
each one is a ValueError naming the file (what the CLI prints in one line), never an escaped
zipfile/NumPy exception (a traceback from ``surfelcore register SOURCE.npz``, exit code 1)."""

from __future__ import annotations

import io
import struct
import zipfile

import numpy as np
import pytest

import surfelcore
from surfelcore import read_surfels, write_surfels
from surfelcore.cli import main


@pytest.fixture(scope="module")
def members(tmp_path_factory) -> dict[str, bytes]:
    """The members of a write_surfels .npz."""
    rng = np.random.default_rng(0)
    s = surfelcore.make_surfels(rng.uniform(-5, 5, (3000, 3)), voxel_size=1.0)
    path = write_surfels(tmp_path_factory.mktemp("npz") / "s.npz", s)
    with zipfile.ZipFile(path) as z:
        return {name: z.read(name) for name in z.namelist()}


def _zip(path, members, compression=zipfile.ZIP_STORED):
    with zipfile.ZipFile(path, "w", compression=compression) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def _patch_headers(path, local_offset, central_offset, patch):
    """``patch(bytearray, i)`` at every local (PK\\3\\4) and central (PK\\1\\2) file header."""
    data = bytearray(path.read_bytes())
    for magic, offset in ((b"PK\x03\x04", local_offset), (b"PK\x01\x02", central_offset)):
        i = data.find(magic)
        while i >= 0:
            patch(data, i + offset)
            i = data.find(magic, i + 4)
    path.write_bytes(bytes(data))


def _method_99(data, i):  # a compression method zipfile does not know (AES is 99)
    data[i : i + 2] = struct.pack("<H", 99)


def _encrypted(data, i):  # the general-purpose flag's "encrypted" bit
    data[i] |= 1


def _corrupt_member(path, name):
    """Flip bytes inside member ``name``'s compressed data (its headers stay valid)."""
    with zipfile.ZipFile(path) as z:
        info = z.getinfo(name)
    data = bytearray(path.read_bytes())
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    for k in range(start + 40, start + min(400, info.compress_size - 10)):
        data[k] ^= 0x5A
    path.write_bytes(bytes(data))
    return path


def _header(descr, shape) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": descr, "fortran_order": False, "shape": shape}
    )
    return buf.getvalue()


def _hostile(tmp_path, members, case):
    path = tmp_path / f"{case}.npz"
    if case == "unknown method":  # NotImplementedError escaped
        _zip(path, members)
        _patch_headers(path, 8, 10, _method_99)
    elif case == "encrypted":  # RuntimeError escaped
        _zip(path, members)
        _patch_headers(path, 6, 8, _encrypted)
    elif case == "corrupt lzma":  # lzma.LZMAError escaped
        _corrupt_member(_zip(path, members, zipfile.ZIP_LZMA), "positions.npy")
    elif case == "corrupt bzip2":  # an OSError naming no file: "Invalid data stream"
        _corrupt_member(_zip(path, members, zipfile.ZIP_BZIP2), "positions.npy")
    else:  # NumPy's ValueError named neither the file nor the member
        descr, shape = {
            "zero-size dtype": ("|V0", (10, 3)),
            "dimension beyond numpy": ("<f4", (0, 10**20)),
        }[case]
        _zip(path, {**members, "positions.npy": _header(descr, shape)})
    return path


CASES = [
    ("unknown method", "a zip member it cannot read (That compression method is not supported)"),
    ("encrypted", "a zip member it cannot read (File <ZipInfo filename="),
    ("corrupt lzma", "a broken zip ("),
    ("corrupt bzip2", "a broken zip (Invalid data stream)"),
    ("zero-size dtype", "positions cannot be read as its header declares it (itemsize"),
    ("dimension beyond numpy", "positions cannot be read as its header declares it (Maximum"),
]


@pytest.mark.parametrize(("case", "match"), CASES, ids=[c for c, _ in CASES])
def test_broken_npz_is_a_value_error_naming_the_file(tmp_path, members, case, match):
    path = _hostile(tmp_path, members, case)
    with pytest.raises(ValueError) as e:
        read_surfels(path)
    message = str(e.value)
    assert message.startswith(f"{path}: not a surfel file written by surfelcore.write_surfels")
    assert match in message, message


@pytest.mark.parametrize("case", ["unknown method", "encrypted"])
def test_register_prints_one_line_for_a_zip_it_cannot_read(tmp_path, members, capsys, case):
    path = _hostile(tmp_path, members, case)
    assert main(["register", str(path), str(path)]) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if not line.startswith("INFO ")]
    assert len(lines) == 1 and lines[0].startswith("surfelcore register: error: "), err
    assert f"{path}: not a surfel file" in lines[0]


def test_other_compressions_of_a_whole_file_still_read(tmp_path, members):
    want = read_surfels(_zip(tmp_path / "stored.npz", members))
    for compression in (zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA):
        got = read_surfels(_zip(tmp_path / f"{compression}.npz", members, compression))
        assert np.array_equal(got.positions, want.positions)
