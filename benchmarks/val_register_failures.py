"""Why ``register`` misses the simulated val pairs it misses: the score or the search.

For every one of the 112 val pairs (``select_weights.validation_sets``; ../shared/data is never
used) that ``register`` does not register (RE < 5 deg, TE < 60 cm), the true pose is refined the
way the network's pose is (the first pass on ~2,000 surfels with the wide gate, then every
surfel) and scored by the same ``PoseVerifier``. A refined truth that scores above the kept
pose is a *search miss* (the search never reached it); one that scores below is a *score miss*
(no search could have kept it). Also printed: how far off the network's own pose was, and
whether the kept pose is a turn of about 180 degrees (a corridor or street seen the other way).

    python benchmarks/val_register_failures.py
"""

from __future__ import annotations

import dataclasses

import surfelcore
from select_weights import validation_sets
from surfelcore.config import REGISTER_DEFAULTS
from surfelcore.eval import is_success, registration_errors
from surfelcore.registration import PoseVerifier, PreparedTarget
from surfelcore.registration._register import _coarse_subset, _refine_network_pose


def main() -> None:
    config = dataclasses.replace(REGISTER_DEFAULTS, network_precision="float32")
    model = surfelcore.load_model()
    sets = validation_sets()
    rows = [(name, pair) for name, group in sets.items() for pair in group]
    print(
        "| pair | set | kept RE ° | kept TE m | kept score | truth's score | miss | network RE ° |"
    )
    print("|---:|---|---:|---:|---:|---:|---|---:|")
    misses = {"score": 0, "search": 0}
    turns = 0
    for i, (name, pair) in enumerate(rows):
        src = surfelcore.make_surfels(pair.source, num_threads=2)
        tgt = surfelcore.make_surfels(pair.target, num_threads=2)
        r = surfelcore.register(src, tgt, model=model, config=config, num_threads=2)
        re, te = registration_errors(r.transformation, pair.T)
        if is_success(re, te, 5.0, 0.6):
            continue
        verifier = PoseVerifier(src, tgt, config)
        subset = _coarse_subset(src, config)
        truth = _refine_network_pose(src, subset, PreparedTarget(tgt), pair.T, config, 2, {})
        kept_score = verifier.score(r.fitness, r.transformation)
        truth_score = verifier.score(truth.fitness, truth.transformation)
        miss = "search" if truth_score > kept_score else "score"
        misses[miss] += 1
        turns += re > 150.0
        net_re, _ = registration_errors(r.network_transformation, pair.T)
        print(
            f"| {i} | {name} | {re:.1f} | {te:.2f} | {kept_score:.3f} | {truth_score:.3f} "
            f"| {miss} | {net_re:.1f} |",
            flush=True,
        )
    total = sum(misses.values())
    print(
        f"\n{total} of {len(rows)} missed: {misses['score']} score misses, {misses['search']} "
        f"search misses; {turns} kept a turn of more than 150 degrees"
    )


if __name__ == "__main__":
    main()
