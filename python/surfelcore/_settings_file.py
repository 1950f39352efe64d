"""Settings files (TOML or JSON): the one reader of the CLI's ``--config`` and
:func:`surfelcore.train.load_config`, so both refuse the same files with the same messages."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

SUFFIXES = (".toml", ".json")
"""What a settings file's name may end in (any case): its format."""


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object as a dict, refusing a key given twice (TOML refuses it itself; json kept
    the last one silently)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {key!r}")
        out[key] = value
    return out


def read_table(file: str | Path) -> dict[str, Any]:
    """The top-level table of a ``.toml`` (or ``.json``) settings file.

    Raises
    ------
    TypeError
        ``file`` is not a str or os.PathLike path (bytes included).
    FileNotFoundError, IsADirectoryError
        The file does not exist, or is a folder.
    ValueError
        An empty path, a suffix other than ``.toml`` or ``.json`` (any case), not a regular
        file (a FIFO, a device), not valid TOML/JSON, or not a table; the message names the
        file.
    """
    # pathlib's own errors named nothing ("argument should be a str or an os.PathLike object
    # ..., not <class 'bytes'>"), and Path("") is ".": load_config("") (an unset variable) was
    # refused as "a folder, not a settings file: '.'".
    if not isinstance(file, str | os.PathLike) or isinstance(os.fspath(file), bytes):
        raise TypeError(
            f"a settings file must be a str or os.PathLike path, got {type(file).__name__}"
        )
    if not os.fspath(file):
        raise ValueError("a settings file path must not be empty")
    p = Path(file)
    if p.is_dir():
        raise IsADirectoryError(21, "a folder, not a settings file", str(p))
    if not p.exists():
        raise FileNotFoundError(2, "no such settings file", str(p))
    # The suffix says the format: any other file was read as TOML, so a YAML file failed as
    # "not valid TOML" (or, when it happened to parse as TOML, was taken).
    suffix = p.suffix.lower()
    if suffix not in SUFFIXES:
        got = f"suffix {p.suffix!r}" if p.suffix else "no suffix"
        raise ValueError(
            f"{p}: a settings file must end in {' or '.join(SUFFIXES)} (any case), got {got}"
        )
    if not p.is_file():  # a FIFO or a device: reading it could block for ever
        raise ValueError(f"{p}: not a regular file (a settings file must be one)")
    raw = p.read_bytes()
    # Imported here: `surfelcore --version` must not need tomli on Python 3.10.
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    try:
        # utf-8-sig: a byte-order mark (what some Windows editors write first) is no setting;
        # kept, it failed as "not valid TOML (at line 1, column 1)" or "Unexpected UTF-8 BOM".
        text = raw.decode("utf-8-sig")
        if suffix == ".json":
            data = json.loads(text, object_pairs_hook=_unique_keys)
        else:
            data = tomllib.loads(text)
    except UnicodeDecodeError as exc:
        # Named as UTF-16 where it is one (PowerShell 5's `>` writes it, with its byte-order
        # mark): "not a text file" sent the user looking for binary data.
        if _utf16_text(raw):
            raise ValueError(
                f"{p}: UTF-16 text; settings files are UTF-8 (save it as UTF-8)"
            ) from None
        raise ValueError(f"{p}: not a text file ({exc})") from None
    except RecursionError:  # thousands of nested arrays or tables
        raise ValueError(f"{p}: nested too deeply to be a settings file") from None
    except ValueError as exc:  # TOMLDecodeError, JSONDecodeError
        kind = "JSON" if suffix == ".json" else "TOML"
        raise ValueError(f"{p}: not valid {kind}: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{p}: must hold a table of settings, got {type(data).__name__}")
    return data


def _utf16_text(raw: bytes) -> bool:
    """Whether ``raw`` is text in UTF-16 with its byte-order mark: it decodes, to printable
    characters that are mostly ASCII, as settings are (binary data behind the same two bytes
    decodes to CJK code points, if at all)."""
    if raw[:2] not in (b"\xff\xfe", b"\xfe\xff"):
        return False
    try:
        text = raw.decode("utf-16")
    except UnicodeDecodeError:
        return False
    printable = all(c.isprintable() or c in "\t\r\n" for c in text)
    return printable and sum(c.isascii() for c in text) >= 0.9 * len(text)
