"""The ``surfelcore`` command line: a thin shell over the public API.

Each subcommand lives in its own module of this package exposing ``register(subparsers)``; heavy
imports (torch, matplotlib) happen inside the command, so ``--help`` and ``--version`` stay
instant. User errors (a missing file, a bad value, a broken TOML file) end in one line on
stderr, ``surfelcore CMD: error: ...``, and exit code 2, as argparse does for its own errors;
``--debug`` (or ``SURFELCORE_DEBUG=1``) re-raises them with their traceback instead. Output
that stdout cannot take is one of them (``> /dev/full``), except a reader that left (``| head``):
that ends the command quietly, as it does ``cat``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Callable, Sequence

from ._args import CliError, Parser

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
    """The root parser: global options, then one subparser per module of COMMAND_MODULES (all
    of them :class:`~surfelcore.cli._args.Parser`)."""
    parser = Parser(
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


# The exit code when stdout's reader has left (`| head`): 128 + SIGPIPE, what a shell reports
# for `cat` killed by the signal, as 130 (128 + SIGINT) is for an interrupt.
EXIT_READER_LEFT = 141


def _flush_stdout() -> None:
    """Write out what stdout still buffers (nothing to do once closed, ``>&-``): a full disk
    or a closed pipe then fails inside main's error handling, as one line (or a quiet exit);
    at the interpreter's own flush it was "Exception ignored ... OSError", exit code 120."""
    if sys.stdout is not None:
        sys.stdout.flush()


def _drop_stdout() -> None:
    """Point stdout's file at /dev/null: what it still buffers, which cannot be written, is
    then not tried (and failed, "Exception ignored ...") again at exit. Nothing to do for a
    stdout without a file (a test's capture)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
    finally:
        os.close(devnull)


def _reader_left() -> bool:
    """Whether stdout is a pipe whose reader has gone (``| head``), so that a BrokenPipeError
    is stdout's, not that of a pipe of the command's own (a worker process): that one stays an
    error."""
    import select

    try:
        fd = sys.stdout.fileno()
        poller = select.poll()
    except (AttributeError, OSError, ValueError):  # no file (a test's capture), no poll()
        return False
    poller.register(fd, select.POLLOUT)
    return any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))


def _stdout_reader_left(exc: BaseException) -> bool:
    """Whether ``exc`` is a closed pipe on stdout (its reader left, ``| head``): the command
    then ends quietly, with EXIT_READER_LEFT, the way ``cat`` does (it was "error: Broken
    pipe", or a traceback from --version)."""
    if not (isinstance(exc, BrokenPipeError) and _reader_left()):
        return False
    _drop_stdout()
    return True


def _error(prefix: str, exc: BaseException) -> int:
    """Print ``exc`` as the one error line; returns its exit code, 2."""
    print(f"{prefix}: error: {_one_line(exc)}", file=sys.stderr)
    try:
        _flush_stdout()  # what the command printed before it failed, while it can
    except OSError:  # a full disk: not again at exit
        _drop_stdout()
    return 2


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
        0 on success, 2 on a user error (one line on stderr), 130 when interrupted, 141 when
        stdout's reader left (``| head``; no message).
    """
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    argv, rest = _split_pass_through(argv)
    try:
        try:
            args = parser.parse_args(argv)
            if not getattr(args, "func", None):
                parser.print_help()
                return 2
        finally:  # --version and --help print in parse_args, then exit there
            _flush_stdout()
    except OSError as exc:  # their output onto a full disk was a traceback (print's OSError)
        if _stdout_reader_left(exc):
            return EXIT_READER_LEFT
        if "--debug" in argv or _debug_env():
            raise
        return _error("surfelcore", exc)
    args.pass_through = rest
    debug = args.debug or _debug_env()
    undo_logging = _setup_logging(args)
    prefix = f"surfelcore {args.command}"
    try:
        code = int(args.func(args) or 0)
        _flush_stdout()  # here a closed pipe or a full disk is handled below, not at exit
        return code
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"{prefix}: interrupted", file=sys.stderr)
        return 130
    # ValueError covers tomllib.TOMLDecodeError and json.JSONDecodeError; ImportError: an
    # optional dependency (an extra) is missing.
    except (CliError, OSError, ValueError, TypeError, ImportError) as exc:
        if _stdout_reader_left(exc):
            return EXIT_READER_LEFT
        if debug:
            raise
        return _error(prefix, exc)
    finally:
        undo_logging()


if __name__ == "__main__":
    sys.exit(main())
