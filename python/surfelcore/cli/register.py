"""``surfelcore register``: the pose of one scan in another's frame, with the bundled network.

The pose goes to stdout (and ``--output``) as a 4x4 text matrix that ``numpy.loadtxt`` reads,
``p_target = T @ p_source``, after one ``#`` line; ``--json`` writes the whole result.
``RegisterConfig`` fields come from, in this order of precedence: ``--set NAME=VALUE``,
``--config FILE.toml`` (one table of fields), the defaults. TOML has no null: a field that may
be None (``correlation_plane_angle_deg``) gets it from ``--set NAME=none`` or from ``null`` in a
``.json`` settings file.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import reprlib
from pathlib import Path
from typing import Any

from .._settings_file import read_table
from ._args import (
    CliError,
    OptionalCheck,
    add_num_threads,
    check_not_an_input,
    check_output,
    check_scan,
    check_settings,
    field_checks,
    text,
)

_log = logging.getLogger(__name__)

POSE_SUFFIXES = (".txt",)

# RegisterConfig fields that register(refine=False) reads: the surfels' virtual cameras, the
# network's precision and samples, and the local frame (registration/_frames.py). top_k only
# sets how many hypotheses the result lists, which this command does not write. Every other
# field is the refinement's and the search's.
NETWORK_FIELDS = (
    "cameras",
    "network_precision",
    "network_samples",
    "network_matches",
    "network_residual",
    "network_window",
    "local_frame_distance",
)

# |sensor origin| in metres: any frame on Earth (UTM northings stay below 1e7 m, ECEF
# coordinates below 6.4e6 m plus the altitude). The library's only bound is make_surfels'
# (1e17 m, where float32 squared distances overflow): an origin of 1e17 m gave a pose 1e8 m
# off without a word, 1e308 a NumPy overflow warning and an error blaming the source's points.
MAX_SENSOR_ORIGIN = 1e7


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "register",
        help="register two scans (or surfel files) and print the 4x4 pose",
        description="Register SOURCE onto TARGET with surfelcore.register (the bundled network, "
        "then the surfel refinement) and print T (p_target = T @ p_source) as a 4x4 text "
        "matrix. Each input is a .bin/.npy/.pcd/.ply scan or a .npz/.ply written by "
        "`surfelcore surfels`. RegisterConfig fields: --set, then --config, then the defaults.",
    )
    p.add_argument(
        "source", type=Path, help="the scan to move: .bin/.npy/.pcd/.ply, or .npz/.ply surfels"
    )
    p.add_argument("target", type=Path, help="the scan it is moved onto (same formats)")
    p.add_argument("--output", "-o", type=Path, help="also write the pose to this .txt file")
    p.add_argument("--json", type=Path, help="write the whole result (poses, timings) as JSON")
    p.add_argument(
        "--figure", type=Path, help="a before/after view from above (.png/.pdf/.svg/.jpg)"
    )
    p.add_argument(
        "--network-only",
        action="store_true",
        help="the network's own pose, without the refinement (register(refine=False))",
    )
    p.add_argument(
        "--weights",
        # "" failed after the settings were read, as "PosixPath('.') has an empty name"
        type=text,
        default=None,
        help="a bundled version (v1, v2, v3) or a checkpoint .pt (default: the bundled weights)",
    )
    p.add_argument(
        "--untrained",
        action="store_true",
        help="an untrained network of the weights' architecture (seeded): what training buys",
    )
    p.add_argument(
        "--config",
        type=Path,
        help="a .toml/.json table of RegisterConfig fields (None: null in a .json file; TOML "
        "has no null: use --set NAME=none)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a RegisterConfig field, VALUE read as TOML (a bare word is a string; none, any "
        "case, unquoted, is None for a field that may be None, such as "
        "correlation_plane_angle_deg); repeatable, once per field; overrides the --config "
        "file's value",
    )
    p.add_argument(
        "--sensor-origins",
        type=_origins,
        default=None,
        metavar="SX,SY,SZ,TX,TY,TZ",
        help="where each scan's sensor was in its own frame (scans in a map frame), in "
        "metres, e.g. --sensor-origins -1,0,1.7,0,0,1.7",
    )
    add_num_threads(p)
    p.set_defaults(func=run)


def _origins(text: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(
            f"must be six finite numbers SX,SY,SZ,TX,TY,TZ (metres), got {text!r}"
        )
    if max(abs(v) for v in values) > MAX_SENSOR_ORIGIN:
        raise argparse.ArgumentTypeError(
            f"each coordinate must lie within {MAX_SENSOR_ORIGIN:g} m of its frame's origin, "
            f"got {text!r}"
        )
    return tuple(values[:3]), tuple(values[3:])


NONE_WORD = "none"
"""``--set NAME=none`` (any case, unquoted) is None, which TOML cannot spell."""


def _set_value(name: str, text: str) -> Any:
    """``--set``'s VALUE: ``none`` (any case) -> None for a field that may be None (an error
    naming the field for one that may not; an unknown name is left to check_settings), else
    :func:`_toml_value`."""
    if text.lower() != NONE_WORD:
        return _toml_value(name, text)
    from surfelcore.config import RegisterConfig

    field = name.replace("-", "_")
    checks = field_checks(RegisterConfig)
    if field in checks and not isinstance(checks[field], OptionalCheck):  # a type without None
        optional = ", ".join(n for n, c in checks.items() if isinstance(c, OptionalCheck))
        kind = getattr(checks[field], "__name__", "a table")
        raise CliError(
            f"--set: key {name!r} cannot be {text}: RegisterConfig.{field} is {kind}, "
            f"never None (only {optional} may be None)"
        )
    return None


def _toml_value(name: str, text: str) -> Any:
    """``0`` -> 0, ``0.5`` -> 0.5, ``true`` -> True, ``"x"`` or a bare ``x`` -> "x"
    (``--set``'s ``none`` is :func:`_set_value`'s); ``name`` is the key, for messages."""
    import tomllib

    try:
        table = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        table = None
    except ValueError as exc:
        # Not a TOMLDecodeError: tomllib's int() past Python's digit limit, unwrapped. The
        # message named neither --set nor the key, and told the user to call
        # sys.set_int_max_str_digits().
        digits = sum(c.isdigit() for c in text)
        why = (
            f"VALUE is an integer of {digits} digits, more than Python reads (and than any "
            "setting takes)"
            if "digits" in str(exc)
            else f"cannot read VALUE {reprlib.repr(text)} ({exc})"
        )
        raise CliError(f"--set: key {name!r}: {why}") from None
    if table is None or len(table) != 1:  # "3\ny = 4" parsed as two keys
        if "\n" in text or "\r" in text:
            raise CliError(f"--set: a VALUE is one line, got {text!r}")
        return text
    return table["v"]


def _config(args: argparse.Namespace) -> tuple[Any, list[str]]:
    """``RegisterConfig`` from ``--config`` then ``--set``, and the fields they gave; keys are
    checked as every settings table of the CLI is (``check_settings``: ``-`` read as ``_``, an
    unknown key listed)."""
    from surfelcore.config import RegisterConfig

    # None: every value is taken as is and checked by RegisterConfig, which names the field.
    fields = dict.fromkeys(f.name for f in dataclasses.fields(RegisterConfig))
    table: dict[str, Any] = {}
    if args.config is not None:
        table.update(check_settings(read_table(args.config), fields, str(args.config)))
    # Pairs, not a dict: a name given twice (top_k=1, then top_k=2) is refused, not last-wins.
    sets: list[tuple[str, Any]] = []
    for entry in args.set:
        name, sep, value = entry.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise CliError(f"--set wants NAME=VALUE, got {entry!r}")
        sets.append((name.strip(), _set_value(name.strip(), value.strip())))
    # After the file's fields: --set overrides them, as the help says.
    table.update(check_settings(sets, fields, "--set"))
    try:
        config = RegisterConfig(**table)  # which checks every value and names the field
    except (TypeError, ValueError) as exc:
        raise CliError(f"{_settings_source(args)}: {exc}") from None
    return config, list(table)


def _settings_source(args: argparse.Namespace) -> str:
    """Where the RegisterConfig fields came from, for messages: "FILE", "--set" or both."""
    given = ((str(args.config), args.config), ("--set", args.set))
    return " / ".join(where for where, value in given if value)


def _warn_ignored(given: list[str], args: argparse.Namespace) -> None:
    """--network-only with refinement fields from --config / --set: say they are ignored.

    A warning rather than an error: one settings file for both modes is a fair use (a tuned
    RegisterConfig table, then a look at the network alone), and the result is still what was
    asked for; only the silence was wrong."""
    ignored = [name for name in given if name not in NETWORK_FIELDS]
    if ignored:
        _log.warning(
            "--network-only: ignoring RegisterConfig field(s) %s from %s (only the refinement "
            "uses them; the network alone reads %s)",
            ", ".join(ignored),
            _settings_source(args),
            ", ".join(NETWORK_FIELDS),
        )


def _warn_cameras_unused(
    given: list[str], source: Any, target: Any, args: argparse.Namespace
) -> None:
    """RegisterConfig.cameras from --config / --set with two surfel files: say it is ignored.

    It picks the virtual cameras of the surfels register makes of raw points; surfel files
    keep the radii they were made with (``surfelcore surfels --cameras``), so the field
    changed nothing, without a word (as _warn_ignored, a warning: the pose is what was asked)."""
    from surfelcore import Surfels

    if "cameras" in given and isinstance(source, Surfels) and isinstance(target, Surfels):
        _log.warning(
            "ignoring RegisterConfig field cameras from %s: both inputs are surfel files, "
            "whose radii were made with theirs (surfelcore surfels --cameras); it applies to "
            "raw scans only",
            _settings_source(args),
        )


def _load(option: str, path: Path) -> Any:
    """Surfels from a surfel file (``.npz``, or a ``.ply`` with surfel properties, as
    ``surfelcore surfels`` writes them), else raw points with intensity as a 4th column."""
    import numpy as np

    from surfelcore import read_points, read_surfels
    from surfelcore.surfels._files import is_surfel_file

    check_scan(option, path)
    if is_surfel_file(path):  # a surfel .ply read as a scan would get new surfels, new radii
        return read_surfels(path)
    points, intensity = read_points(path)
    if intensity is None:
        return points
    return np.column_stack([points, intensity.astype(points.dtype)])


def _model(weights: str | None, untrained: bool) -> Any:
    from surfelcore import load_model
    from surfelcore.nn import BUNDLED_VERSIONS

    if weights is None and not untrained:
        return None  # register's own cached bundled model
    if weights is None or weights in BUNDLED_VERSIONS:
        model = load_model(version=weights)
    elif Path(weights).is_file():
        model = load_model(weights)
    else:
        raise CliError(
            f"--weights {weights}: neither a bundled version ({', '.join(BUNDLED_VERSIONS)}) "
            "nor a checkpoint file"
        )
    if untrained:
        import torch

        from surfelcore.nn import SurfelRegNet

        # The seed of `surfelcore eval`'s untrained rows: the same network in both.
        torch.manual_seed(0)
        model = SurfelRegNet(model.config).eval()
    return model


def pose_text(T: Any, comment: str) -> str:
    """A 4x4 pose as ``numpy.loadtxt`` reads it: one ``#`` line, then rows of ``%.17g``
    (round-trips float64 exactly)."""
    rows = [" ".join(f"{v:.17g}" for v in row) for row in T]
    return f"# {comment}\n" + "\n".join(rows) + "\n"


def _xyz(cloud: Any) -> Any:
    """The points of a scan array or a Surfels (its positions)."""
    return cloud.positions if hasattr(cloud, "positions") else cloud[:, :3]


def _number(value: Any) -> float | None:
    return None if value is None else float(value)


def run(args: argparse.Namespace) -> int:
    from surfelcore import __version__, register

    from .demo import FIGURE_SUFFIXES

    outputs = (
        ("--output", args.output, POSE_SUFFIXES),
        ("--json", args.json, (".json",)),
        ("--figure", args.figure, FIGURE_SUFFIXES),
    )
    # Every output is checked before any work and nothing is written before the last one is
    # made (_write_all): a refused or failed output leaves none of the others behind.
    inputs = _inputs(args)
    for option, path, suffixes in outputs:
        if path is not None:
            check_output(option, path, suffixes)
            check_not_an_input(option, path, inputs)
    config, given = _config(args)  # a bad setting fails before the scans are read
    if args.network_only:
        _warn_ignored(given, args)
    model = _model(args.weights, args.untrained)
    source = _load("source", args.source)
    target = _load("target", args.target)
    _warn_cameras_unused(given, source, target, args)
    result = register(
        source,
        target,
        model=model,
        refine=not args.network_only,
        config=config,
        sensor_origins=args.sensor_origins,
        num_threads=args.num_threads,
    )
    weights = args.weights or "bundled"
    if args.untrained:
        weights = f"untrained ({weights} architecture, seed 0)"
    what = "network only" if args.network_only else f"searched: {result.searched}"
    comment = (
        f"p_target = T @ p_source; surfelcore {__version__} register, weights {weights}, "
        f"{what}, {result.timings['total']:.3f} s"
    )
    text = pose_text(result.transformation, comment)
    writers: list[tuple[str, Path, Any]] = []
    if args.output is not None:
        writers.append(
            ("--output", args.output, lambda part: part.write_text(text, encoding="utf-8"))
        )
    if args.figure is not None:
        from surfelcore.eval import plot_registration

        def figure(part: Path) -> None:
            plot_registration(
                _xyz(source),
                _xyz(target),
                result.transformation,
                part,
                title=f"{args.source.name} -> {args.target.name}",
                method="network" if args.network_only else "register",
            )

        writers.append(("--figure", args.figure, figure))
    if args.json is not None:
        doc = {
            "surfelcore": __version__,
            "source": str(args.source),
            "target": str(args.target),
            "weights": weights,
            "refine": not args.network_only,
            "transformation": result.transformation.tolist(),
            "network_transformation": result.network_transformation.tolist(),
            "searched": result.searched,
            "score": _number(result.score),
            "fitness": _number(result.fitness),
            "rmse": _number(result.rmse),
            "hypothesis": None if result.hypothesis is None else int(result.hypothesis),
            "timings": {k: float(v) for k, v in result.timings.items()},
            "config": dataclasses.asdict(config),
        }
        writers.append(
            ("--json", args.json, lambda part: part.write_text(json.dumps(doc, indent=2) + "\n"))
        )
    _write_all(writers)
    # After the files: printed first, a closed stdout (`| true`) failed the command before any
    # was written ("error: Broken pipe"); main ends it quietly now, the files in place.
    print(text, end="")
    return 0


def _inputs(args: argparse.Namespace) -> list[tuple[str, Path | None]]:
    """The files this call reads, for check_not_an_input: the scans, the settings file, and a
    checkpoint with the ``.json`` beside it that load_model checks it against (``--json`` onto
    it left a checkpoint that no longer loads)."""
    inputs: list[tuple[str, Path | None]] = [
        ("source", args.source),
        ("target", args.target),
        ("--config file", args.config),
    ]
    if args.weights is not None:
        from surfelcore.nn import BUNDLED_VERSIONS
        from surfelcore.nn._checkpoint import metadata_path

        if args.weights not in BUNDLED_VERSIONS:  # as _model reads it: a file, not a version
            weights = Path(args.weights)
            inputs += [
                ("--weights file", weights),
                ("--weights file's .json", metadata_path(weights)),
            ]
    return inputs


def _write_all(writers: list[tuple[str, Path, Any]]) -> None:
    """Each ``write(part)`` into a hidden file beside its output, then every one renamed into
    place: when a write fails (a full disk, a figure error) none of the outputs is written.
    The renames at the end (the last output first) are not one step: should one of them fail,
    the outputs renamed before it stay written.

    The hidden files get short names of their own (``atomic_output``): ``.NAME.part.SUFFIX``
    was 7 characters longer than a legal output name of up to 255, which then failed after the
    work naming a file the user never gave. A write error names the option and its path."""
    import contextlib

    from surfelcore._atomic import atomic_output

    def cannot_write(option: str, path: Path, exc: OSError) -> CliError:
        return CliError(f"{option} {path}: cannot write it: {exc.strerror or exc}")

    # A symlinked output is written through, as before.
    outputs = [
        (option, path, path.resolve() if path.is_symlink() else path, write)
        for option, path, write in writers
    ]
    # Leaving the stack renames each part into place (the last first); an error before that,
    # in any write, removes every part.
    try:
        with contextlib.ExitStack() as parts:
            for option, path, real, write in outputs:
                try:
                    write(parts.enter_context(atomic_output(real)))
                except OSError as exc:
                    raise cannot_write(option, path, exc) from exc
    except OSError as exc:
        # a failure at the end (the sync or rename of a part), which atomic_output names by its
        # output: named by the option too, as a write error is
        named = [(option, path) for option, path, real, _ in outputs if exc.filename == str(real)]
        if not named:
            raise
        raise cannot_write(*named[0], exc) from exc
    for _, path, _ in writers:
        _log.info("wrote %s", path)
