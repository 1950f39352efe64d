"""Preprocessing benchmark: surfelcore vs small_gicp, Open3D and PCL in the same run.

The same as ``surfelcore bench`` (the engine lives in the package, so installed wheels have it);
run from the repository root so that ``../shared/data`` resolves:

    .venv/bin/python benchmarks/bench_preprocess.py            # full run, writes out/bench/
    .venv/bin/python benchmarks/bench_preprocess.py --quick    # smoke run
"""

from __future__ import annotations

import sys

from surfelcore._bench_cli import main

if __name__ == "__main__":
    sys.exit(main())
