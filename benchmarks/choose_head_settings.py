"""Choose the correspondence head's inference settings on the simulated validation split.

``corr_top_k`` (correspondences kept), ``corr_inlier_ratio`` (the verification window and the
start of the Procrustes rounds, in units of the matching level's point spacing) and
``corr_seed_rounds`` change no weight: they can be chosen after training. Every combination
of the grid runs the head on the same cached encoder features of the validation pairs (each
source rotated uniformly on SO(3) and moved 2 m, seeded like ``select_weights.py``), and the
network's own pose is scored (RR: RE < 5 deg and TE < 60 cm).

    python benchmarks/choose_head_settings.py [--weights PATH] [--mixed 32] [--kitti 16]
        [--mixed-extra 64]

Two validation sets: the 32 mixed + 16 KITTI-like pairs of the weights' selection (seed 0),
and ``--mixed-extra`` further mixed val pairs (pairs 32, 33, ... of the split, seed 1). Only
simulated *val* pairs are used, never ../shared/data.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
import torch

import surfelcore

# the same seeded val pairs as the weights' selection (this script's folder is on sys.path)
from select_weights import validation_sets
from surfelcore.eval import is_success, registration_errors
from surfelcore.nn import SurfelBatch

GRID = {
    "top_k": (256, 384, 512),
    "inlier_ratio": (1.0, 1.5, 2.0, 2.5),
    "seed_rounds": (0, 1, 2),
}
"""Head attributes (``ModelConfig.corr_*``) and the values tried."""


def cached_features(net, pairs) -> list[tuple[object, object, np.ndarray]]:  # noqa: ANN001
    """The matching level's features of every pair (the encoder runs once per pair)."""
    out = []
    for p in pairs:
        batches = [
            SurfelBatch.from_surfels(surfelcore.make_surfels(x), num_points=net.config.num_points)
            for x in (p.source, p.target)
        ]
        src, tgt = (net._weighted(b) for b in batches)
        with torch.no_grad():
            fs, ft = net.level_features(src, tgt, net.frame(src, tgt))
        out.append((fs, ft, p.T))
    return out


def network_rr(head, cache) -> int:  # noqa: ANN001
    ok = 0
    for fs, ft, T_true in cache:
        with torch.no_grad():
            out = head(fs, ft)
        T = np.eye(4)
        T[:3, :3] = out.rotation[0].double().numpy()
        T[:3, 3] = out.translation[0].double().numpy()
        ok += is_success(*registration_errors(T, T_true), 5.0, 0.6)
    return ok


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", help="checkpoint (default: the bundled weights)")
    parser.add_argument("--mixed", type=int, default=32)
    parser.add_argument("--kitti", type=int, default=16)
    parser.add_argument("--mixed-extra", type=int, default=64)
    args = parser.parse_args()
    torch.set_num_threads(1)
    net = surfelcore.load_model(args.weights)
    sets = validation_sets(args.mixed, args.kitti, args.mixed_extra)
    caches = {name: cached_features(net, pairs) for name, pairs in sets.items()}
    bundled = {k: getattr(net.head, k) for k in GRID}
    print("| " + " | ".join(GRID) + " | " + " | ".join(sets) + " | all |")
    print("|" + "---:|" * (len(GRID) + len(sets) + 1))
    best = None
    for values in itertools.product(*GRID.values()):
        for key, value in zip(GRID, values, strict=True):
            setattr(net.head, key, value)
        counts = [network_rr(net.head, cache) for cache in caches.values()]
        total = sum(counts)
        mark = " (bundled)" if dict(zip(GRID, values, strict=True)) == bundled else ""
        cells = " | ".join(map(str, (*values[:-1], f"{values[-1]}{mark}", *counts, total)))
        print(f"| {cells} |")
        # ties: the first in grid order (smaller top_k, window, fewer rounds: less work)
        if best is None or total > best[0]:
            best = (total, values)
    n = sum(len(c) for c in caches.values())
    print(f"best: {dict(zip(GRID, best[1], strict=True))}, {best[0]}/{n} registered")


if __name__ == "__main__":
    main()
