"""What the network alone's misses on the simulated val split look like.

``register(refine=False)`` with the bundled weights on the 112 val pairs every selection script
scores (``select_weights.validation_sets``; ../shared/data is never used). Each miss (not RE <
5 deg and TE < 60 cm) is listed with its pair's kind (sequential or loop closure), the distance
between the two sensors, the overlap and the errors, and classed as a *flip* (RE > 150 deg: the
scene seen the other way round, a street or corridor), a *near miss* (RE < 5 deg, TE < 2 m:
the right cell, a translation off) or *wrong* (any other hypothesis). Counts per distance band
follow. Nothing is chosen by it.

    python benchmarks/val_alone_misses.py [--weights v3|PATH]

``--weights``: bundled weights by name or a checkpoint path (``select_weights.load_weights``;
default the bundled default). Each miss names its pair (scene, sensor, mount, kind), so two
runs' lists compare pair by pair.
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

import surfelcore
from select_weights import load_weights, validation_sets
from surfelcore.eval import is_success, registration_errors

BANDS = ((0.0, 5.0), (5.0, 10.0), (10.0, 15.0), (15.0, np.inf))


def miss_class(re_deg: float, te_m: float) -> str:
    """``flip``, ``near`` or ``wrong`` for a missed pose's errors (see the module doc)."""
    if re_deg > 150.0:
        return "flip"
    if re_deg < 5.0 and te_m < 2.0:
        return "near"
    return "wrong"


def band(distance: float | None) -> str:
    if distance is None:
        return "unknown"
    lo, hi = next((lo, hi) for lo, hi in BANDS if lo <= distance < hi)
    return f"{lo:g}-{hi:g} m" if np.isfinite(hi) else f">= {lo:g} m"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default=None, help="default: bundled")
    args = parser.parse_args()
    model = surfelcore.load_model() if args.weights is None else load_weights(args.weights)
    per_band: dict[str, list[bool]] = collections.defaultdict(list)
    classes: collections.Counter[str] = collections.Counter()
    print("set | pair | kind | distance m | overlap | RE deg | TE m | class")
    for name, pairs in validation_sets().items():
        for pair in pairs:
            result = surfelcore.register(
                pair.source, pair.target, model=model, refine=False, num_threads=2
            )
            re_deg, te_m = registration_errors(result.transformation, pair.T)
            meta = pair.meta or {}
            distance = meta.get("distance")
            ok = is_success(re_deg, te_m, 5.0, 0.6)
            per_band[band(distance)].append(ok)
            if not ok:
                kind = miss_class(re_deg, te_m)
                classes[kind] += 1
                shown = "-" if distance is None else f"{distance:.1f}"
                overlap = meta.get("overlap")
                shown_overlap = "-" if overlap is None else f"{overlap:.2f}"
                print(
                    f"{name} | {pair.name} | {meta.get('kind', '-')} | {shown} | {shown_overlap} | "
                    f"{re_deg:.1f} | {te_m:.2f} | {kind}"
                )
    total = sum(len(v) for v in per_band.values())
    registered = sum(sum(v) for v in per_band.values())
    print(f"\nregistered {registered} / {total}; misses: {dict(classes)}")
    for name in [band(lo) for lo, _ in BANDS] + ["unknown"]:  # nearest first
        if name in per_band:
            oks = per_band[name]
            print(f"  sensors {name} apart: {sum(oks)} / {len(oks)}")


if __name__ == "__main__":
    main()
