"""Choose ``RegisterConfig.fallback_fitness`` on the simulated validation split.

The "fallback" search mode refines the network's own pose and runs the rotation search only when
the refined fitness is below a threshold. The threshold separates refinements that registered
from those that did not; both kinds are needed to place it, so the network's own poses (mostly
right) and an untrained network's (mostly wrong) are refined on the same validation pairs, each
with a seeded uniformly random rotation and a 2 m translation of the source. The printed
threshold maximises balanced accuracy (ties: the lowest, which searches least often). A table
then gives, for the trained network alone, the failures each threshold leaves unsearched and the
pairs it searches: balanced accuracy weighs both errors alike, but a missed failure costs a
registration and a needless search ~0.2 s, so ``RegisterConfig.fallback_fitness`` is set from
that table (0.3.0: 0.53, which leaves 2 of 9 val failures unsearched; the optimum 0.34 leaves 3).

    python benchmarks/choose_fallback.py --weights PATH [--pairs 24] [--kitti-pairs 8]

Only simulated *val* pairs are used (``surfelcore.data.SimMixedPairs("val")`` and the
KITTI-like ``SimKittiPairs("val")``); never the real pairs of ../shared/data.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import surfelcore

# the same seeded perturbations as the weights' selection (this script's folder is on sys.path)
from select_weights import perturbed
from surfelcore.config import RegisterConfig
from surfelcore.data import SimKittiPairs, SimMixedPairs
from surfelcore.eval import is_success, registration_errors


def refined_fitness(model, pairs, seed: int) -> list[tuple[float, bool]]:  # noqa: ANN001
    out = []
    for p in perturbed(pairs, seed):
        r = surfelcore.register(
            p.source, p.target, model=model, config=RegisterConfig(search="never"), num_threads=2
        )
        re, te = registration_errors(r.transformation, p.T)
        out.append((float(r.fitness), is_success(re, te, 5.0, 0.6)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", help="checkpoint (default: the bundled weights)")
    parser.add_argument("--pairs", type=int, default=24, help="mixed val pairs")
    parser.add_argument("--kitti-pairs", type=int, default=8, help="KITTI-like val pairs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="out/choose_fallback.json")
    args = parser.parse_args()

    trained = surfelcore.load_model(args.weights)
    untrained = surfelcore.nn.SurfelRegNet(trained.config).eval()
    kitti = SimKittiPairs("val", num_scenes=max(1, args.kitti_pairs // 2), pairs_per_scene=2)
    pairs = list(SimMixedPairs("val", args.pairs)) + list(kitti)[: args.kitti_pairs]
    rows = refined_fitness(trained, pairs, args.seed) + refined_fitness(untrained, pairs, args.seed)
    fit = np.array([f for f, _ in rows])
    ok = np.array([s for _, s in rows])
    best = (-1.0, 0.0)
    for t in np.round(np.arange(0.05, 0.951, 0.01), 2):
        tpr = float(np.mean(fit[ok] >= t)) if ok.any() else 0.0
        tnr = float(np.mean(fit[~ok] < t)) if (~ok).any() else 0.0
        score = 0.5 * (tpr + tnr)
        if score > best[0] + 1e-12:
            best = (score, float(t))
    n = len(pairs)
    print(
        f"{n} val pairs; trained: {int(ok[:n].sum())}/{n} registered by its refined pose, "
        f"untrained: {int(ok[n:].sum())}/{n}"
    )
    print(f"fitness of successes: min {fit[ok].min():.3f}, median {np.median(fit[ok]):.3f}")
    if (~ok).any():
        print(f"fitness of failures:  max {fit[~ok].max():.3f}, median {np.median(fit[~ok]):.3f}")
    print(f"fallback_fitness = {best[1]:.2f} (balanced accuracy {best[0]:.3f})")
    # What a threshold costs on the trained network alone: its failures left unsearched (each a
    # lost registration) against the pairs it searches (each ~0.2 s), for the choice by hand.
    trained_fit, trained_ok = fit[:n], ok[:n]
    print("| threshold | trained failures left unsearched | trained pairs searched |")
    print("|---:|---:|---:|")
    for t in (0.3, 0.34, 0.4, 0.45, 0.5, 0.53, 0.55, 0.6, 0.65):
        missed = int(((trained_fit >= t) & ~trained_ok).sum())
        failures, searched = int((~trained_ok).sum()), int((trained_fit < t).sum())
        print(f"| {t:.2f} | {missed}/{failures} | {searched}/{n} |")
    with open(args.out, "w") as f:
        json.dump({"fitness": fit.tolist(), "success": ok.tolist(), "threshold": best[1]}, f)


if __name__ == "__main__":
    main()
