"""The named pair sets of ``surfelcore eval``: sim-test, kitti-test, shared, perturb."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..surfels._validation import integer

PAIR_SETS = ("sim-test", "kitti-test", "shared", "perturb")


@dataclass
class PairSet:
    """Pairs to evaluate, how to group them in the table, and a one-line description."""

    pairs: Sequence[Any]
    group: Callable[[Any], str] | None
    description: str


class _Subset(Sequence[Any]):
    def __init__(self, base: Sequence[Any], index: Sequence[int]) -> None:
        self.base, self.index = base, list(index)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> Any:  # type: ignore[override]
        return self.base[self.index[i]]


def _spread(n_total: int, n: int | None) -> list[int]:
    if n is None or n >= n_total:
        return list(range(n_total))
    return sorted(set(np.linspace(0, n_total - 1, n).round().astype(int).tolist()))


def _level_label(pair: Any) -> str:
    return f"{pair.meta['rotation_deg']:g}deg/{pair.meta['translation_m'] * 100:g}cm"


def sim_test_pairs(
    num_pairs: int = 20, *, sensor: Any = "hdl64", pairs_per_scene: int = 2
) -> Sequence[Any]:
    """``num_pairs`` pairs of the simulated test split, ``pairs_per_scene`` per scene."""
    from ..data import SimKittiPairs

    # integers by name: inf was an OverflowError, pairs_per_scene=0 a ZeroDivisionError
    num_pairs = integer(num_pairs, "num_pairs", 1, 10**6)
    pairs_per_scene = integer(pairs_per_scene, "pairs_per_scene", 1, 10**6)
    scenes = math.ceil(num_pairs / pairs_per_scene)
    pairs = SimKittiPairs("test", num_scenes=scenes, pairs_per_scene=pairs_per_scene, sensor=sensor)
    while len(pairs) < num_pairs:  # a short drive may hold fewer pairs
        scenes += 1
        pairs = SimKittiPairs(
            "test", num_scenes=scenes, pairs_per_scene=pairs_per_scene, sensor=sensor
        )
    return _Subset(pairs, range(num_pairs))


def pair_set(
    name: str,
    *,
    num_pairs: int | None = None,
    sensor: Any = "hdl64",
    kitti_root: str | os.PathLike[str] | None = None,
    shared_names: Sequence[str] | None = None,
    perturb_base: str = "sim-test",
    levels: Sequence[tuple[float, float]] | None = None,
    seed: int = 0,
) -> PairSet:
    """Build one of :data:`PAIR_SETS`.

    Parameters
    ----------
    name : {"sim-test", "kitti-test", "shared", "perturb"}
    num_pairs : int, optional
        sim-test: pairs (default 20); kitti-test: an evenly spread subset (default all);
        perturb: base pairs (default 4 for sim-test; shared: all three).
    sensor : str or Sensor
        Simulated sensor (sim-test and a simulated perturbation base).
    kitti_root : path
        KITTI odometry root, required for kitti-test.
    shared_names : sequence of str
        Which shared pairs (default all).
    perturb_base : {"sim-test", "shared", "shared-NAME[,NAME...]"}
        Base pairs of the perturbation study.
    levels : sequence of (deg, m)
        Perturbation levels (default :data:`surfelcore.data.PERTURBATION_LEVELS`).
    seed : int
        Seed of the perturbations.
    """
    from ..data import PERTURBATION_LEVELS, SHARED_PAIRS, KittiPairs, PerturbedPairs, shared_pairs

    if num_pairs is not None:
        num_pairs = integer(num_pairs, "num_pairs", 1, 10**6)
    for value, what in ((shared_names, "shared_names"), (levels, "levels")):
        if value is not None and len(value) == 0:  # fell back to every pair / level, silently
            raise ValueError(f"{what} must not be empty (None: the default)")

    if name == "sim-test":
        n = 20 if num_pairs is None else num_pairs
        return PairSet(
            sim_test_pairs(n, sensor=sensor),
            None,
            f"simulated test split: {n} pairs (2 per scene, >= 10 m, exact poses)",
        )
    if name == "kitti-test":
        if kitti_root is None:
            raise ValueError(
                "kitti_root: kitti-test needs the KITTI odometry folder (--kitti-root)"
            )
        pairs = KittiPairs(kitti_root, "test")
        sub = _Subset(pairs, _spread(len(pairs), num_pairs))
        return PairSet(
            sub, None, f"KITTI test (08-10): {len(sub)} of {len(pairs)} pairs, ICP-refined poses"
        )
    if name == "shared":
        names = list(shared_names or SHARED_PAIRS)
        return PairSet(
            shared_pairs(names),
            lambda p: p.name,
            f"shared real pairs {names} (reference poses are estimates)",
        )
    if name == "perturb":
        if perturb_base == "sim-test":
            base: Sequence[Any] = sim_test_pairs(
                4 if num_pairs is None else num_pairs, sensor=sensor
            )
        elif isinstance(perturb_base, str) and (
            perturb_base == "shared" or perturb_base.startswith("shared-")
        ):
            # "shared" (every pair) or "shared-NAME[,NAME...]" ("shared:bogus" gave every pair)
            names = perturb_base.split("-", 1)[1:]
            which = names[0].split(",") if names else list(SHARED_PAIRS)
            base = shared_pairs(which)
        else:
            raise ValueError(
                f"perturb_base must be 'sim-test' or 'shared[-NAME]', got {perturb_base!r}"
            )
        lv = tuple(levels or PERTURBATION_LEVELS)
        pairs = PerturbedPairs(base, lv, seed=seed)
        return PairSet(
            pairs,
            _level_label,
            f"perturbation study: {len(base)} {perturb_base} pairs x {len(lv)} levels, seed {seed}",
        )
    raise ValueError(f"name must be one of {PAIR_SETS}, got {name!r}")
