"""The named pair sets of ``surfelcore eval``: sim-test, kitti-test, shared, perturb."""

from __future__ import annotations

import math
import numbers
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


def _once(names: list[Any], what: str) -> list[Any]:
    """``names``, refused when one shared pair is named twice (:func:`repeated_pairs`), naming
    the option ``what``: it was loaded and scored twice, one group of two."""
    from ..data._shared import repeated_pairs

    twice = repeated_pairs(names)
    if twice:
        raise ValueError(f"{what}: pair {twice[0]!r} is named twice; each pair runs once")
    return names


def _spread(n_total: int, n: int | None) -> list[int]:
    if n is None or n >= n_total:
        return list(range(n_total))
    return sorted(set(np.linspace(0, n_total - 1, n).round().astype(int).tolist()))


def _level_label(pair: Any) -> str:
    return _label_of(pair.meta["rotation_deg"], pair.meta["translation_m"])


def _label_of(degrees: float, metres: float) -> str:
    return f"{degrees:g}deg/{metres * 100:g}cm"


def _distinct_levels(levels: Sequence[tuple[float, float]]) -> None:
    """Refuse two levels with one table label: 5:0.1 given twice (or 5 and 5.0000001) ran
    twice the trials under one row, and their pairs shared a name in the records."""
    labels = [_label_of(d, m) for d, m in levels]
    for k, label in enumerate(labels):
        if label in labels[:k]:
            raise ValueError(
                f"levels: levels {labels.index(label)} and {k} are both {label}; each level is "
                "one row of the table (more trials: another seed)"
            )


def sim_test_pairs(
    num_pairs: int = 20, *, sensor: Any = "hdl64", pairs_per_scene: int = 2
) -> Sequence[Any]:
    """``num_pairs`` pairs of the simulated test split, ``pairs_per_scene`` per scene."""
    from ..data import SimKittiPairs
    from ..data._sim import _MAX_SCENES

    # integers by name: inf was an OverflowError, pairs_per_scene=0 a ZeroDivisionError
    num_pairs = integer(num_pairs, "num_pairs", 1, 10**6)
    pairs_per_scene = integer(pairs_per_scene, "pairs_per_scene", 1, 10**6)
    # SimKittiPairs makes at most _MAX_SCENES drives: num_pairs=30000 was refused as
    # "num_scenes must be at most 10000, got 15000", an argument the caller never gave.
    most = _MAX_SCENES * pairs_per_scene
    if num_pairs > most:
        raise ValueError(
            f"num_pairs must be at most {most} ({_MAX_SCENES} simulated test scenes of "
            f"{pairs_per_scene} pairs), got {num_pairs}"
        )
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
        perturb: sim-test base pairs (default 4). The shared pairs are chosen by name
        (``shared_names``, ``perturb_base``): a count for them is a ValueError.
    sensor : str or Sensor
        Simulated sensor (sim-test and a simulated perturbation base).
    kitti_root : path
        KITTI odometry root, required for kitti-test.
    shared_names : sequence of str, or one name
        Which pairs of the "shared" set (default all); another set refuses them.
    perturb_base : {"sim-test", "shared", "shared-NAME[,NAME...]"}
        Base pairs of the perturbation study.
    levels : sequence of (deg, m)
        Perturbation levels (default :data:`surfelcore.data.PERTURBATION_LEVELS`).
    seed : int
        Seed of the perturbations.

    ``perturb_base``, ``levels`` and ``seed`` are the perturbation study's: another set
    refuses any but their defaults (``ValueError``), as it would ignore them.
    """
    from ..data import PERTURBATION_LEVELS, SHARED_PAIRS, KittiPairs, PerturbedPairs, shared_pairs

    if num_pairs is not None:
        num_pairs = integer(num_pairs, "num_pairs", 1, 10**6)
    if isinstance(shared_names, str):  # one name, as shared_pairs takes it ("h", "d", ...)
        shared_names = [shared_names]
    for value, what in ((shared_names, "shared_names"), (levels, "levels")):
        if value is not None and len(value) == 0:  # fell back to every pair / level, silently
            raise ValueError(f"{what} must not be empty (None: the default)")
    # Options of one pair set given to another were dropped without a word: --num-pairs 3 of
    # the shared pairs ran every one, --perturb-base shared --shared hdl32 all six.
    if shared_names is not None and name in PAIR_SETS and name != "shared":
        raise ValueError(
            f"shared_names (--shared) picks the pairs of the 'shared' set only, not of {name!r}"
            " (the perturbation study's: perturb_base='shared-NAME,...', --perturb-base)"
        )
    # The perturbation study's settings given to another set were dropped the same way:
    # pair_set("sim-test", seed=5) gave seed 0's pairs, levels= on the shared pairs nothing.
    if name in PAIR_SETS and name != "perturb":
        zero_seed = isinstance(seed, numbers.Integral) and not isinstance(seed, bool) and seed == 0
        for what, given in (
            (
                "perturb_base (--perturb-base)",
                not (isinstance(perturb_base, str) and perturb_base == "sim-test"),
            ),
            ("levels (--levels)", levels is not None),
            ("seed (--seed)", not zero_seed),
        ):
            if given:
                raise ValueError(
                    f"{what} applies to the 'perturb' set only, not to {name!r}, which would "
                    "ignore it"
                )
    no_count = (
        "num_pairs (--num-pairs) does not apply to the shared pairs, which are chosen by name: "
        "shared_names (--shared) or perturb_base='shared-NAME,...' (--perturb-base)"
    )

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
        if num_pairs is not None:
            raise ValueError(no_count)
        names = list(shared_names or SHARED_PAIRS)
        return PairSet(
            shared_pairs(_once(names, "shared_names (--shared)")),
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
            if num_pairs is not None:
                raise ValueError(no_count)
            names = perturb_base.split("-", 1)[1:]
            # Spaces around a name dropped, as --shared's list drops them.
            which = [n.strip() for n in names[0].split(",")] if names else list(SHARED_PAIRS)
            base = shared_pairs(_once(which, "perturb_base (--perturb-base)"))
        else:
            raise ValueError(
                f"perturb_base must be 'sim-test' or 'shared[-NAME]', got {perturb_base!r}"
            )
        # `is None`: an array of levels has no truth value ("ambiguous")
        lv = tuple(PERTURBATION_LEVELS if levels is None else levels)
        pairs = PerturbedPairs(base, lv, seed=seed)
        _distinct_levels(pairs.levels)
        return PairSet(
            pairs,
            _level_label,
            f"perturbation study: {len(base)} {perturb_base} pairs x {len(lv)} levels, seed {seed}",
        )
    raise ValueError(f"name must be one of {PAIR_SETS}, got {name!r}")
