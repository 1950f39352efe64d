"""The ablation rows that lean on the rotation search, on the simulated val split.

``surfelcore eval``'s ``surfelcore_untrained`` (an untrained network of the bundled
architecture, seeded, in the default pipeline) and ``surfelcore_nonet`` (no network: the search
around all 60 group cells) on the 112 val pairs of the selection scripts
(``select_weights.validation_sets``; never ../shared/data), under each ``search_prefilter``
given. Prints the pairs each registers (RE < 5 deg, TE < 60 cm), the median call and, per row,
the pairs gained and lost against the first value. Nothing is chosen by it: it says what a
search setting chosen for the trained network does to the rows that measure what training buys
(docs/results.md, "0.7.10").

    python benchmarks/val_ablation_search.py --prefilter 48 0
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from select_weights import validation_sets  # this script's folder is on sys.path
from surfelcore.config import REGISTER_DEFAULTS
from surfelcore.eval import is_success, make_method, registration_errors

ROWS = ("surfelcore_untrained", "surfelcore_nonet")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--prefilter", type=int, nargs="+", default=[48, 0])
    parser.add_argument("--pairs", type=int, default=112, help="the first N of the 112")
    args = parser.parse_args()
    pairs = [p for subset in validation_sets().values() for p in subset][: args.pairs]
    print("| row | search_prefilter | registered | gained / lost | ms med |")
    print("|---|---:|---:|---:|---:|")
    for name in ROWS:
        # The eval's own row (its seeded untrained network, or all 60 cells), prefilter swapped.
        method = make_method(name, num_threads=2)
        row_config = method.config or REGISTER_DEFAULTS
        first: list[bool] | None = None
        for prefilter in args.prefilter:
            method.config = dataclasses.replace(row_config, search_prefilter=prefilter)
            ok, walls = [], []
            for p in pairs:
                t0 = time.perf_counter()
                T = method(p.source, p.target)
                walls.append(time.perf_counter() - t0)
                ok.append(is_success(*registration_errors(T, p.T), 5.0, 0.6))
            first = first or ok
            gained = sum(b and not a for a, b in zip(first, ok, strict=True))
            lost = sum(a and not b for a, b in zip(first, ok, strict=True))
            print(
                f"| {name} | {prefilter} | {sum(ok)} / {len(ok)} | +{gained} / -{lost} | "
                f"{1000 * np.median(walls):.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
