"""Argument checks shared by the subcommands: argparse types and the values of settings files
(which ``surfelcore._settings_file.read_table`` reads).

Every check exists twice in effect: as an argparse ``type=`` (a string from the command line,
an error names the option) and as :meth:`Check.value` (a value from a settings file, an error
names the key and the file). Both refuse the same values.
"""

from __future__ import annotations

import argparse
import math
import reprlib
import sys
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any


class CliError(ValueError):
    """A user error the command reports in one line (exit code 2)."""


def is_number_list(token: str) -> bool:
    """Whether ``token`` is one number or a comma-separated list of them (``-1``, ``-1e3``,
    ``-1,2,0.5``)."""
    try:
        for item in token.split(","):
            float(item)
    except ValueError:
        return False
    return True


class Parser(argparse.ArgumentParser):
    """The command line's parser (its subcommands' parsers are of this class too, argparse's
    default ``parser_class``), with two changes to argparse's behaviour:

    * A failed write of ``--help`` is an error: argparse drops an OSError of its messages, so
      ``--help > /dev/full`` (unbuffered) and ``--help | head -c0`` ended with code 0 and the
      text lost. The OSError reaches ``main``, which ends as for ``--version``: one line and
      code 2 on a full disk, quietly with code 141 when the reader left.
    * An option that takes a value takes one that starts with ``-`` when the value is a list
      of numbers: argparse read ``--sensor-origins -1,2,0,0,0,0`` (and ``--rotation-deg
      -1e3``) as an option and failed with "expected one argument"; only ``-5`` or ``-.5``
      looked like a negative number to it. Such a pair is read as ``--OPTION=VALUE``.
    """

    def _long_options(self) -> dict[str, bool]:
        """Each long option of this parser (its argument groups' too) and whether it takes
        one value (store, append: ``nargs`` None)."""
        return {
            option: action.nargs is None
            for option, action in self._option_string_actions.items()
            if option.startswith("--")
        }

    def print_help(self, file: Any = None) -> None:
        # No stdout at all (`surfelcore --help >&-`, pythonw): stderr, as argparse does.
        file = (sys.stdout if file is None else file) or sys.stderr
        if file is not None:
            file.write(self.format_help())

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        args = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(self._join_number_values(args), namespace)

    def _option(self, token: str, options: dict[str, bool]) -> str | None:
        """The long option ``token`` names, exactly or (``allow_abbrev``) as its one prefix."""
        if token in options:
            return token
        if not self.allow_abbrev:
            return None
        matches = [option for option in options if option.startswith(token)]
        return matches[0] if len(matches) == 1 else None

    def _join_number_values(self, args: list[str]) -> list[str]:
        """``--OPTION -1,2,...`` -> ``--OPTION=-1,2,...`` for each option of this parser that
        takes one value; nothing after ``--``, and no other token, changes."""
        options = self._long_options()
        out: list[str] = []
        i = 0
        while i < len(args):
            token = args[i]
            if token == "--":
                return out + args[i:]
            plain = token.startswith("--") and "=" not in token
            option = self._option(token, options) if plain else None
            following = args[i + 1] if i + 1 < len(args) else ""
            if (
                option
                and options[option]
                and following.startswith("-")
                and is_number_list(following)
            ):
                out.append(f"{token}={following}")
                i += 2
                continue
            out.append(token)
            i += 1
        return out


class Check:
    """A typed, range-checked option value.

    Parameters
    ----------
    kind : {int, float, str, bool, list}
        What the value must be (``float`` accepts integers; ``list`` a list of strings or a
        comma-separated string).
    test : callable, optional
        ``test(value) -> bool``; False is an error saying ``must``.
    must : str
        What a valid value is, for the message ("be at least 1").
    """

    def __init__(
        self, kind: type, test: Callable[[Any], bool] | None = None, must: str = ""
    ) -> None:
        self.kind, self.test, self.must = kind, test, must
        self.__name__ = kind.__name__  # argparse names the type in its messages

    def _checked(self, value: Any) -> Any:
        if self.test is not None and not self.test(value):
            raise ValueError(f"must {self.must}, got {value!r}")
        return value

    def __call__(self, text: str) -> Any:
        """argparse ``type=``: parse the command-line string."""
        try:
            if self.kind is int:
                value: Any = int(text)
            elif self.kind is float:
                value = float(text)
            elif self.kind is list:
                value = split_list(text)
            else:
                value = text
        except ValueError as exc:
            what = {int: "an integer", float: "a number"}.get(self.kind)
            raise argparse.ArgumentTypeError(
                f"not {what}: {text!r}" if what else str(exc)
            ) from None
        try:
            return self._checked(value)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    def value(self, value: Any, where: str) -> Any:
        """A value from a settings file; ``where`` names it ("key 'x' of FILE")."""
        kind = self.kind
        if kind is list and isinstance(value, str):
            try:
                value = split_list(value)
            except ValueError as exc:  # "icp,,gicp": the message names the file and the key
                raise ValueError(f"{where} {exc}") from None
        ok = {
            int: isinstance(value, int) and not isinstance(value, bool),
            float: isinstance(value, int | float) and not isinstance(value, bool),
            bool: isinstance(value, bool),
            str: isinstance(value, str),
            list: isinstance(value, list) and all(isinstance(v, str) for v in value),
        }[kind]
        if not ok:
            names = {int: "an integer", float: "a number", bool: "true or false"}
            names.update({str: "a string", list: "a list of strings"})
            raise TypeError(f"{where} must be {names[kind]}, got {value!r}")
        if kind is float:
            try:
                value = float(value)
            except OverflowError:  # an int beyond any float
                raise ValueError(
                    f"{where} must be a finite number, got an integer of {len(str(value))} digits"
                ) from None
        try:
            return self._checked(value)
        except ValueError as exc:
            raise ValueError(f"{where} {exc}") from None


class OptionalCheck(Check):
    """A Check that also lets None through (JSON null, ``--set NAME=none``, for a field whose
    annotation admits None)."""

    def __init__(self, inner: Check) -> None:
        super().__init__(inner.kind, inner.test, inner.must)

    def value(self, value: Any, where: str) -> Any:
        return None if value is None else super().value(value, where)


def field_checks(cls: type) -> dict[str, Check | None]:
    """A type check per dataclass field, from its annotation (ranges: the class's own); an
    :class:`OptionalCheck` where the annotation admits None, None for tables and tuples."""
    from dataclasses import fields

    hints = typing.get_type_hints(cls)
    checks: dict[str, Check | None] = {}
    for f in fields(cls):
        hint = hints[f.name]
        optional = False
        if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
            args = [a for a in typing.get_args(hint) if a is not type(None)]
            optional = len(args) < len(typing.get_args(hint))
            hint = args[0] if len(args) == 1 else None
        base = typing.get_origin(hint) or hint
        if base in (int, float, str, bool):
            check = Check(base)
            checks[f.name] = OptionalCheck(check) if optional else check
        else:
            checks[f.name] = None  # tables and tuples: checked by the class itself
    return checks


def split_list(text: str) -> list[str]:
    """``"a, b,c"`` -> ``["a", "b", "c"]``; an empty item is an error."""
    items = [item.strip() for item in text.split(",")]
    if not items or any(not item for item in items):
        raise ValueError(f"must be a comma-separated list without empty items, got {text!r}")
    return items


def _finite(x: float) -> bool:
    return math.isfinite(x)


positive_int = Check(int, lambda x: x >= 1, "be at least 1")
non_negative_int = Check(int, lambda x: x >= 0, "be at least 0")
# make_surfels' k: a plane needs three points (1 and 2 passed here and failed in the library,
# as "k must be at least 3", naming no option).
neighbour_count = Check(int, lambda x: x >= 3, "be at least 3 (a normal needs three points)")
seed_int = Check(int, lambda x: 0 <= x < 2**63, "lie in [0, 2**63)")


def _thread_count(x: int) -> bool:
    # The library's own bound (max(256, cores)): a count the CLI accepts is one the call takes.
    from ..surfels._validation import max_threads

    return 1 <= x <= max_threads()


threads_int = Check(int, _thread_count, "lie in [1, max(256, cores)]")
positive_float = Check(float, lambda x: _finite(x) and x > 0, "be a positive finite number")
non_negative_float = Check(float, lambda x: _finite(x) and x >= 0, "be a finite number >= 0")
finite_float = Check(float, _finite, "be a finite number")
text = Check(str, lambda s: bool(s.strip()), "not be empty")
path = Check(str, lambda s: bool(s.strip()), "not be empty (a path)")


def path_type(value: str) -> Path:
    """argparse ``type=`` of a path option read as a ``Path``: :data:`path`'s check first, since
    ``Path("")`` is ``.``, the current folder (``train --export ""``, an unset variable, exported
    the weights there without a word)."""
    return Path(path(value))


flag = Check(bool)
# A file's `methods = []` passed the type check and failed after the pairs were made, naming
# neither the file nor the key (a command-line list is never empty: split_list refuses it).
names = Check(list, bool, "name at least one item")


# Below a millimetre the voxel keys of a LiDAR scan's coordinates overflow and every point is
# dropped ("no valid point" would then blame the scan): say what is wrong instead.
voxel_size = Check(
    float, lambda x: 1e-3 <= x <= 1e3, "lie in [0.001, 1000] m (a positive finite voxel edge)"
)


def add_voxel_size(parser: argparse.ArgumentParser) -> None:
    """``--voxel-size`` (default None: ``SURFEL_DEFAULTS.voxel_size``), as every command that
    makes surfels takes it."""
    parser.add_argument(
        "--voxel-size",
        type=voxel_size,
        default=None,
        help="voxel edge in metres (default: surfelcore.config.SURFEL_DEFAULTS.voxel_size)",
    )


def add_num_threads(parser: argparse.ArgumentParser) -> None:
    """``--num-threads`` (default None: every core)."""
    parser.add_argument(
        "--num-threads", type=threads_int, default=None, help="OpenMP threads (default: all)"
    )


def check_scan(option: str, path: Path) -> None:
    """Refuse a folder or a missing scan before any work, naming the argument."""
    if path.is_dir():
        raise CliError(f"{option} {path} is a folder, not a scan file")
    if not path.exists():
        raise CliError(f"{option} {path}: no such file")


def check_not_special(option: str, path: Path) -> None:
    """Refuse an existing output that is not a regular file (a FIFO, a device, a socket),
    naming the option: writing to a FIFO blocked until a reader came (the command hung after
    its work), and matplotlib failed on it with "File or stream is not seekable"."""
    if path.exists() and not path.is_dir() and not path.is_file():
        raise CliError(
            f"{option} {path} exists and is not a regular file (a FIFO, device or socket); "
            "give the name of a file to write"
        )


def check_output(
    option: str, path: Path, suffixes: tuple[str, ...], *, makes_folders: bool = False
) -> None:
    """Refuse an output that cannot be written before any work, naming the option.

    ``makes_folders``: the command makes the missing folders of ``path`` itself (``demo``,
    whose default ``out/`` a fresh clone lacks); only a file in their place is refused.
    """
    if path.is_dir():
        example = path / f"x{suffixes[0]}"
        raise CliError(f"{option} {path} is a folder; give a file name such as {example}")
    check_not_special(option, path)
    if path.suffix.lower() not in suffixes:
        raise CliError(
            f"{option} {path}: the format comes from the suffix, one of " + ", ".join(suffixes)
        )
    if not makes_folders:
        if not path.parent.is_dir():
            raise CliError(f"{option} {path}: no folder {path.parent}")
        return
    blocker = file_in_the_way(path.parent)
    if blocker is not None:
        raise CliError(f"{option} {path}: {blocker} is a file, not a folder")


def file_in_the_way(folder: Path) -> Path | None:
    """The file that stands where ``folder``, or a folder above it, would be made: the nearest
    of them that exists ('.' or '/' at the latest) when it is not a folder, else None. A
    command that makes its output folder after the work (``mkdir(parents=True)``) failed on
    it only then."""
    existing = next(p for p in (folder, *folder.parents) if p.exists())
    return None if existing.is_dir() else existing


def check_not_an_input(option: str, path: Path, inputs: Iterable[tuple[str, Path | None]]) -> None:
    """Refuse an output that is one of the command's input files, naming both: it was replaced
    without a word (``surfels scan.ply -o scan.ply`` left the surfels and lost the scan;
    ``register --config r.json --json r.json`` its settings file). ``inputs``: (what it is,
    its path, None when not given); the same file under another name (a link) is found too."""
    if not path.is_file():
        return  # a new file replaces nothing
    for what, source in inputs:
        # unreadable: False, and the reader of that input says why
        if source is not None and source.is_file() and same_file(path, source):
            raise CliError(
                f"{option} {path} is the {what} ({source}); writing it would replace that "
                "input: give another file name"
            )


def same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` name one file: one path (``out/a.png`` and ``./out/a.png``) or,
    when both exist, one file under two names (a link). False where that cannot be told (an
    unreadable path)."""
    import os

    if a.resolve() == b.resolve():
        return True
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def check_settings(
    data: Mapping[str, Any] | Iterable[tuple[str, Any]],
    checks: Mapping[str, Check | None],
    source: str,
) -> dict[str, Any]:
    """Keys (``-`` read as ``_``) and values of a settings table, checked.

    ``data`` is a table (a settings file) or its ``(key, value)`` pairs in the order given
    (repeated ``--set NAME=VALUE`` options, where one key can come twice). ``checks`` maps each
    known key to its :class:`Check` (None: taken as is, checked later by the library). An
    unknown key is an error that names it and lists the known ones, and so is one setting given
    twice, under one spelling or both (``top-k`` and ``top_k``).
    """
    out: dict[str, Any] = {}
    given: dict[str, tuple[object, Any]] = {}  # each name's key as spelled, and its value
    for key, value in data.items() if isinstance(data, Mapping) else data:
        name = str(key).replace("-", "_")
        if name not in checks:
            raise ValueError(f"{source}: unknown key {key!r}; known keys: {', '.join(checks)}")
        if name in given:  # the later one silently won
            first, before = given[name]
            raise ValueError(
                f"{source}: keys {first!r} ({reprlib.repr(before)}) and {key!r} "
                f"({reprlib.repr(value)}) are the same setting; keep one"
            )
        given[name] = (key, value)
        check = checks[name]
        out[name] = value if check is None else check.value(value, f"{source}: key {key!r}")
    return out
