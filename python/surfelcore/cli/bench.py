"""``surfelcore bench``: run the preprocessing benchmark of a source checkout.

The harness (surfelcore against small_gicp, Open3D and PCL) needs the ``[bench]`` extra and is
not library code, so it lives in the repository, ``benchmarks/bench_preprocess.py``, not in the
wheel. This subcommand finds it (the current folder, then the checkout this package was
imported from) and hands it every argument after ``bench``.
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import os
import sys
from pathlib import Path

from ._args import CliError

HARNESS = Path("benchmarks") / "bench_preprocess.py"
HARNESS_ENV = "SURFELCORE_BENCH_HARNESS"

_log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="time preprocessing against small_gicp, Open3D and PCL (source checkout only)",
        description=f"Run {HARNESS} of a source checkout; every argument after `bench` goes to "
        "it (`surfelcore bench --help` shows its options).",
        add_help=False,  # --help belongs to the harness
    )
    p.set_defaults(func=run)


def find_harness() -> Path | None:
    """``$SURFELCORE_BENCH_HARNESS`` (a CliError when it names no file), else
    ``./benchmarks/...``, else the checkout's own."""
    env = os.environ.get(HARNESS_ENV)
    if env:
        # Named with its value: a missing file or a folder there was "not part of the
        # installed package ... or set $SURFELCORE_BENCH_HARNESS", which it was.
        if not Path(env).is_file():
            why = "is a folder" if Path(env).is_dir() else "names no file"
            raise CliError(
                f"the benchmark is not part of the installed package, and ${HARNESS_ENV}={env} "
                f"{why}: point it at {HARNESS} of a surfelcore source checkout"
            )
        return Path(env)
    # python/surfelcore/cli/bench.py -> the repository root, for an editable install or
    # PYTHONPATH=python; in an installed wheel this is site-packages' parent, which has none.
    for root in (Path.cwd(), Path(__file__).resolve().parents[3]):
        candidate = root / HARNESS
        if candidate.is_file():
            return candidate
    return None


def run(args: argparse.Namespace) -> int:
    harness = find_harness()
    if harness is None:
        raise CliError(
            f"the benchmark is not part of the installed package: run `surfelcore bench` from "
            f"the root of a surfelcore source checkout ({HARNESS}), or set ${HARNESS_ENV}"
        )
    _log.debug("running %s", harness)
    spec = importlib.util.spec_from_file_location("surfelcore_bench_preprocess", harness)
    if spec is None or spec.loader is None:
        raise CliError(f"cannot load {harness}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    # A harness that is not Python, or has no main(), was a traceback (exit code 1).
    try:
        spec.loader.exec_module(module)
    except SyntaxError as exc:
        line = f" (line {exc.lineno})" if exc.lineno else ""  # none for a null byte
        raise CliError(f"{harness}: not valid Python: {exc.msg}{line}") from exc
    main = getattr(module, "main", None)
    if not callable(main):
        raise CliError(f"{harness} has no main(argv, prog) function: not the benchmark harness")
    return int(main(list(args.pass_through), prog="surfelcore bench") or 0)
