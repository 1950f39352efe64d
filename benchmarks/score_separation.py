"""Whether ``RegistrationResult.score`` tells a registered pair from a failure.

``register`` (bundled weights, defaults) on the simulated validation split (the 112 pairs of
``select_weights.validation_sets``) and, as a test split, on the real pairs of ../shared/data
perturbed as in Table 3 (``--seeds``: the same trials as ``registration_tables.py``). Per
split it prints how many poses register (RE < 5 deg, TE < 60 cm), the lowest scores of the
registered ones, the failures' scores, and for a few thresholds how many registered poses
score below it (false alarms) and how many failures (caught). Nothing is chosen here.

    python benchmarks/score_separation.py [--seeds 0 1] [--no-test] [--dump scores.json]
"""

from __future__ import annotations

import argparse
import json

import surfelcore
from select_weights import validation_sets
from surfelcore.eval import is_success, registration_errors
from surfelcore.eval._pairsets import pair_set

SHARED = "shared-kitti,hdl32,ouster_tilted,kitti07_sparse,eth_rotating_laser"
THRESHOLDS = (0.0, 0.1, 0.2, 0.3)


def scored(pairs, model, threads: int) -> list[tuple[str, bool, float]]:  # noqa: ANN001
    """(name, registered, score) of ``register`` on every pair."""
    rows = []
    for pair in pairs:
        r = surfelcore.register(pair.source, pair.target, model=model, num_threads=threads)
        ok = is_success(*registration_errors(r.transformation, pair.T), 5.0, 0.6)
        rows.append((getattr(pair, "name", ""), bool(ok), float(r.score)))
    return rows


def report(split: str, rows: list[tuple[str, bool, float]]) -> None:
    good = sorted(s for _, ok, s in rows if ok)
    bad = sorted(s for _, ok, s in rows if not ok)
    print(f"{split}: registered {len(good)}/{len(rows)}")
    print(f"  lowest registered scores: {', '.join(f'{s:.3f}' for s in good[:8])}")
    print(f"  failures' scores: {', '.join(f'{s:.3f}' for s in bad) or '-'}")
    for th in THRESHOLDS:
        below_good = sum(s < th for s in good)
        below_bad = sum(s < th for s in bad)
        print(f"  score < {th}: {below_good} registered (false alarms), {below_bad} failures")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--no-test", action="store_true", help="val only")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--dump", help="write every (split, name, registered, score) as JSON")
    args = parser.parse_args()
    model = surfelcore.load_model()

    splits = {"sim val (112 pairs)": [p for g in validation_sets().values() for p in g]}
    if not args.no_test:
        for seed in args.seeds:
            trials = pair_set("perturb", perturb_base=SHARED, seed=seed).pairs
            splits[f"test: real pairs perturbed, Table 3 seed {seed}"] = trials
    dump = []
    for split, pairs in splits.items():
        rows = scored(pairs, model, args.threads)
        report(split, rows)
        dump += [(split, *row) for row in rows]
    if args.dump:
        with open(args.dump, "w") as f:
            json.dump(dump, f, indent=1)


if __name__ == "__main__":
    main()
