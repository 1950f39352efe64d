"""Settings of the network's pose compared on simulated val pairs no setting was chosen on.

The 112 val pairs of the selection scripts (``select_weights.validation_sets``, and the first
112 of ``SimMixedPairs("val")`` in ``val_rotated_inputs.py``) have chosen ``register``'s
settings since 0.1.0, so its count on them favours the settings it has: a change that moves
the network's pose also moves ``register`` off poses it was tuned to land. This script scores
``RegisterConfig`` arms on later pairs of the same val split: ``SimMixedPairs("val")`` pairs
112 to 112 + N - 1 and ``SimKittiPairs("val")`` pairs 16 to 16 + K - 1, each source rotated
uniformly and moved 2 m (``select_weights.perturbed``, seed 2). Never ../shared/data.

    python benchmarks/val_fresh_pairs.py --arm network_matches=level \\
        --arm network_matches=upsampled
    python benchmarks/val_fresh_pairs.py --fresh-set 5 --arm search=auto --weights v3 \\
        --weights runs/corr-candidate-0.7.7-crop/surfelregnet-corr.pt

``--weights`` (repeatable; ``v1``/``v2``/``v3`` name bundled weights, anything else is a
checkpoint path, as in ``select_weights.py``; default the bundled default) runs every arm under
every set of weights.

Each set of fresh pairs chooses one setting; the next choice takes the next set
(``--fresh-set N``: the N-th 112 mixed and 16 KITTI-like pairs from those above on, seed
1 + N). Set 1 chose ``network_matches`` (0.7.5), set 2 ``network_residual`` and set 3
``network_window`` (0.7.6), set 4 checked ``search_prefilter`` (0.7.10); the next choice takes
set 5.
"""

from __future__ import annotations

import argparse
import time

import surfelcore
from select_weights import perturbed  # this script's folder is on sys.path
from surfelcore.data import SimKittiPairs, SimMixedPairs
from surfelcore.eval import is_success, registration_errors
from val_register_grid import weighted_arms

FIRST_MIXED = 112  # after the pairs of val_rotated_inputs.py (0-111) and validation_sets (0-95)
FIRST_KITTI = 16  # after validation_sets' 16 KITTI-like pairs


def fresh_pairs(mixed: int, kitti: int, fresh_set: int = 1) -> list:
    """Set ``fresh_set`` (1, 2, ...) of ``mixed`` mixed and ``kitti`` KITTI-like val pairs after
    those the other val scripts score, each set after the one before and seeded ``1 + set``."""
    first_mixed = FIRST_MIXED + (fresh_set - 1) * mixed
    first_kitti = FIRST_KITTI + (fresh_set - 1) * kitti
    scenes = (first_kitti + kitti + 3) // 4
    kitti_pairs = list(SimKittiPairs("val", num_scenes=scenes, pairs_per_scene=4))
    pairs = SimMixedPairs("val", first_mixed + mixed)[first_mixed:]
    seed = 1 + fresh_set
    return perturbed(pairs, seed) + perturbed(kitti_pairs[first_kitti : first_kitti + kitti], seed)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arm", action="append", required=True, metavar="NAME=VALUE[,...]")
    parser.add_argument("--mixed", type=int, default=112)
    parser.add_argument("--kitti", type=int, default=16)
    parser.add_argument("--fresh-set", type=int, default=1, help="1-4: used; 5: next")
    parser.add_argument("--weights", action="append", default=None, help="default: bundled")
    args = parser.parse_args()
    if args.fresh_set < 1:
        parser.error(f"--fresh-set counts from 1, got {args.fresh_set}")
    arms = weighted_arms(args.arm, args.weights)
    t0 = time.perf_counter()
    pairs = fresh_pairs(args.mixed, args.kitti, args.fresh_set)
    print(f"{len(pairs)} fresh sim val pairs in {time.perf_counter() - t0:.0f} s", flush=True)
    ok = {(a, r): [] for a in arms for r in (False, True)}
    for i, p in enumerate(pairs):
        row = []
        for a, (model, config) in arms.items():
            for refine in (False, True):
                res = surfelcore.register(
                    p.source, p.target, model=model, refine=refine, config=config, num_threads=2
                )
                ok[a, refine].append(
                    is_success(*registration_errors(res.transformation, p.T), 5.0, 0.6)
                )
                row.append(ok[a, refine][-1])
        if len(set(row[0::2])) > 1 or len(set(row[1::2])) > 1:
            print(f"pair {i}: alone {row[0::2]}, register {row[1::2]}", flush=True)
    print("| arm | network alone | register |")
    print("|---|---:|---:|")
    for a in arms:
        print(f"| {a} | {sum(ok[a, False])} / {len(pairs)} | {sum(ok[a, True])} / {len(pairs)} |")


if __name__ == "__main__":
    main()
