"""The ``surfelcore`` command line: a thin shell over the public API.

Each subcommand lives in its own module of this package exposing ``register(subparsers)``; heavy
imports (torch, matplotlib) happen inside the command, so ``--help`` and ``--version`` stay
instant. User errors (a missing file, a bad value, a broken TOML file) end in one line on
stderr, ``surfelcore CMD: error: ...``, and exit code 2, as argparse does for its own errors;
``--debug`` (or ``SURFELCORE_DEBUG=1``) re-raises them with their traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Callable, Sequence

from ._args import CliError

__all__ = ["CliError", "build_parser", "main"]

# One line per subcommand module.
COMMAND_MODULES = [
    "surfelcore.cli.demo",
    "surfelcore.cli.surfels",
    "surfelcore.cli.register",
    "surfelcore.cli.config",
    "surfelcore.cli.train",
    "surfelcore.cli.bench",
    "surfelcore.cli.eval",
]

# Subcommands whose arguments go, untouched, to another program (the benchmark harness).
PASS_THROUGH = {"bench"}

DEBUG_ENV = "SURFELCORE_DEBUG"
# Values of DEBUG_ENV that leave debugging off (case and surrounding blanks ignored).
_DEBUG_OFF = ("", "0", "false", "no", "off")

# Optional dependencies -> the extra that brings them (pyproject.toml), for the one-line error
# when an import fails deep inside a command.
_EXTRAS = {
    "torch": "nn",
    "scipy": "nn",
    "tqdm": "nn",
    "trimesh": "sim",
    "embreex": "sim",
    "matplotlib": "eval",
    "open3d": "bench",
    "small_gicp": "bench",
    "kiss_matcher": "bench",
}

_log = logging.getLogger(__name__)


def _version_text() -> str:
    try:
        from surfelcore import build_info
    except ImportError as exc:  # the compiled core is missing or broken
        return f"surfelcore: compiled core not importable ({exc}); reinstall with `pip install .`"
    info = build_info()
    openmp = f"on (OpenMP {info['openmp']})" if info["openmp"] else "off"
    return (
        f"surfelcore {info['version']}\n"
        f"  OpenMP: {openmp}, threads: {info['max_threads']}\n"
        f"  build: {info['build_type']}, compiler: {info['compiler']}"
    )


class _Version(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):  # noqa: ANN001
        print(_version_text())
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    """The root parser: global options, then one subparser per module of COMMAND_MODULES."""
    parser = argparse.ArgumentParser(
        prog="surfelcore",
        description="The surfelcore command line: surfels, registration, evaluation, training.",
    )
    parser.add_argument("--version", nargs=0, action=_Version, help="print version and build info")
    noise = parser.add_mutually_exclusive_group()
    noise.add_argument(
        "-v", "--verbose", action="store_true", help="log debug messages (default: progress)"
    )
    noise.add_argument(
        "-q", "--quiet", action="store_true", help="log warnings only, no progress bars"
    )
    parser.add_argument(
        "--debug",
        action="store_true",
        help=f"show the traceback of an error instead of one line (also ${DEBUG_ENV}=1)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def _setup_logging(args: argparse.Namespace) -> Callable[[], None]:
    """A handler on the ``surfelcore`` logger for this call; returns what undoes it."""
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logger = logging.getLogger("surfelcore")
    # sys.stderr as of this call: a test's capture (or a redirect) sees the messages.
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    old_level = logger.level
    logger.addHandler(handler)
    logger.setLevel(level)

    def undo() -> None:  # main() may run many times in one process (tests, notebooks)
        logger.removeHandler(handler)
        logger.setLevel(old_level)

    return undo


def _split_pass_through(argv: list[str]) -> tuple[list[str], list[str]]:
    """``[global options] bench ARGS...`` -> (``[global options] bench``, ``ARGS``)."""
    for i, token in enumerate(argv):
        if not token.startswith("-"):
            if token in PASS_THROUGH:
                return argv[: i + 1], argv[i + 1 :]
            break
    return argv, []


def _one_line(exc: BaseException) -> str:
    """The error as one line: what went wrong and, for OS errors, the file."""
    if isinstance(exc, ModuleNotFoundError) and exc.name:
        top = exc.name.split(".")[0]
        extra = _EXTRAS.get(top)
        return f"{top} is not installed" + (f"; pip install 'surfelcore[{extra}]'" if extra else "")
    if isinstance(exc, OSError) and exc.strerror and exc.filename is not None:
        text = f"{exc.strerror}: {exc.filename}"
    else:
        text = str(exc) or type(exc).__name__
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    return "; ".join(lines) if len(lines) <= 3 else "; ".join(lines[:3]) + " ..."


def _debug_env() -> bool:
    """Whether ``$SURFELCORE_DEBUG`` asks for tracebacks: anything but unset, "", "0",
    "false", "no" or "off" (any case); "false" used to turn them on."""
    return os.environ.get(DEBUG_ENV, "").strip().lower() not in _DEBUG_OFF


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (argparse's own errors raise SystemExit(2)).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success, 2 on a user error (one line on stderr), 130 when interrupted.
    """
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    argv, rest = _split_pass_through(argv)
    args = parser.parse_args(argv)
    args.pass_through = rest
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    debug = args.debug or _debug_env()
    undo_logging = _setup_logging(args)
    prefix = f"surfelcore {args.command}"
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"{prefix}: interrupted", file=sys.stderr)
        return 130
    # ValueError covers tomllib.TOMLDecodeError and json.JSONDecodeError; ImportError: an
    # optional dependency (an extra) is missing.
    except (CliError, OSError, ValueError, TypeError, ImportError) as exc:
        if debug:
            raise
        print(f"{prefix}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    finally:
        undo_logging()


if __name__ == "__main__":
    sys.exit(main())
