"""Choose ``RegisterConfig.visibility_weight`` (and the ``fallback_fitness`` it pairs with) on the
simulated validation split.

``register`` compares refined poses by fitness minus ``visibility_weight`` times their
free-space contradiction (``surfelcore.registration.PoseVerifier``). This scores every
(weight, fallback_fitness) of the grid with the bundled weights on the 112 val pairs every
selection script uses (``select_weights.validation_sets``: mixed sensors, mounts and places,
KITTI-like streets; seeded source perturbations), each pair's surfels made once and every
setting run on them in one loop, and prints the pairs each registers (RE < 5 deg, TE < 60 cm),
the pairs where it and the first row disagree, the searched share and the median time of a call.
The real pairs of ../shared/data are never used. A shorthand for ``val_register_grid.py --grid
visibility_weight=... fallback_fitness=...``.

    python benchmarks/choose_visibility.py [--weights 0 1 2 3 5] [--fallback 0.53 0.65]
"""

from __future__ import annotations

import argparse

from val_register_grid import score_grid


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", nargs="+", type=float, default=[0.0, 1.0, 2.0, 3.0, 5.0])
    parser.add_argument("--fallback", nargs="+", type=float, default=[0.53, 0.65])
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    score_grid({"visibility_weight": args.weights, "fallback_fitness": args.fallback}, args.threads)


if __name__ == "__main__":
    main()
