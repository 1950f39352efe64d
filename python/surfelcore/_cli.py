"""The ``surfelcore`` command line: a thin shell over the public API.

Each subcommand lives in its own module exposing ``register(subparsers)``; heavy imports (torch,
matplotlib) happen inside the command, so ``--help`` and ``--version`` stay instant.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# One line per subcommand module.
COMMAND_MODULES = [
    "surfelcore._demo",
    "surfelcore._config_cli",
    "surfelcore.train._cli",
    "surfelcore._bench_cli",
    "surfelcore.eval._cli",
]


def _version_text() -> str:
    try:
        from . import build_info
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
    parser = argparse.ArgumentParser(prog="surfelcore", description=__doc__.splitlines()[0])
    parser.add_argument("--version", nargs=0, action=_Version, help="print version and build info")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
