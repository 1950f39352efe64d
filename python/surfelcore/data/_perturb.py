"""Perturbation pairs: a known extra rotation and translation applied to the source scan."""

from __future__ import annotations

from collections.abc import Sequence
from typing import overload

import numpy as np

from ..geometry import axis_angle_matrix, check_pose, invert_pose, transform_points
from ..surfels._validation import _real, number_in
from ..surfels._validation import angle_deg as checked_angle
from ._index import integer_value, item_index
from ._pair import Pair

PERTURBATION_LEVELS: tuple[tuple[float, float], ...] = (
    (5.0, 0.10),
    (25.0, 0.50),
    (50.0, 1.00),
    (75.0, 1.50),
    (100.0, 2.00),
    (125.0, 2.50),
    (150.0, 3.00),
    (180.0, 3.60),
)
"""(rotation in degrees, translation in metres) per level: the paper's five levels, then
continued at 2 cm per degree up to a half turn."""

MAX_PERTURBATION_M = 1e5
"""Largest perturbation translation (m): beyond, a moved scan's float32 coordinates lose more
than a centimetre (and 1e300 m failed later, in the transform, naming ``points``)."""


def random_perturbation(
    angle_deg: float, translation_m: float, rng: np.random.Generator
) -> np.ndarray:
    """A (4, 4) pose rotating exactly ``angle_deg`` about a uniformly random axis and moving
    exactly ``translation_m`` metres in a uniformly random direction."""
    if not isinstance(rng, np.random.Generator):  # AttributeError: 'standard_normal'
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    angle_deg = checked_angle(angle_deg, "angle_deg", 180)  # a number in [0, 180], NaN refused
    translation_m = number_in(translation_m, "translation_m", 0.0, MAX_PERTURBATION_M)
    axis = rng.standard_normal(3)
    direction = rng.standard_normal(3)
    P = np.eye(4)
    P[:3, :3] = axis_angle_matrix(axis, angle_deg)
    P[:3, 3] = translation_m * direction / np.linalg.norm(direction)
    return P


def perturb_pair(pair: Pair, P: np.ndarray, **meta: object) -> Pair:
    """Move the source by ``P`` (about its own sensor origin): ``source' = P @ source`` and
    ``T' = T @ inv(P)``, so ``T' @ source' == T @ source``.

    ``meta["perturbation"]`` is the pose that moved the unperturbed source to ``source'``:
    ``P``, or ``P @ pair.meta["perturbation"]`` for a pair that was perturbed already."""
    if not isinstance(pair, Pair):  # None was "'NoneType' object has no attribute 'source'"
        raise TypeError(f"pair must be a surfelcore.data.Pair, got {type(pair).__name__}")
    # Named here: a scale was "T must be a rigid pose" and "x" NumPy's float conversion error.
    # check_pose's default tolerance is invert_pose's, which P already had to pass below.
    P = check_pose(P, "P")
    total = P
    prior = pair.meta.get("perturbation")
    if prior is not None:
        # Composed: the pair's own perturbation was replaced by P, so SurfelPairDataset put the
        # sensor of a twice-perturbed source (PerturbedPairs of a PerturbedPairs) where P alone
        # moves it, metres from where the scan was taken.
        total = P @ check_pose(prior, 'pair.meta["perturbation"]')
    return Pair(
        pair.name,
        transform_points(P, pair.source),
        pair.target,
        pair.T @ invert_pose(P),
        pair.scale,
        {**pair.meta, **meta, "perturbation": total},
    )


class PerturbedPairs(Sequence[Pair]):
    """Every base pair at every perturbation level (base-major order), seeded.

    Item ``b * len(levels) + k`` is base pair ``b`` perturbed at level ``k`` with a random axis
    and direction drawn from ``(seed, b, k)``; ``meta`` records ``level``, ``rotation_deg``,
    ``translation_m`` and the base ``T``.

    Parameters
    ----------
    base : sequence of Pair
        E.g. a :class:`SimKittiPairs`, :class:`KittiPairs` or a list of shared pairs.
    levels : sequence of (degrees, metres)
        Default :data:`PERTURBATION_LEVELS`.
    seed : int
        Non-negative; a NumPy integer or a 0-d integer array or tensor is taken as its int.
    """

    def __init__(
        self,
        base: Sequence[Pair],
        levels: Sequence[tuple[float, float]] = PERTURBATION_LEVELS,
        seed: int = 0,
    ) -> None:
        # None or 5 was accepted here and failed in len(). SurfelPairDataset's test (len() and
        # indexing); the pairs themselves are checked when read (a lazy base loads on access).
        if isinstance(base, str | bytes) or not (
            hasattr(base, "__getitem__") and hasattr(base, "__len__")
        ):
            raise TypeError(f"base must be a sequence of Pair, got {type(base).__name__}")
        self.base = base
        self.levels = _checked_levels(levels)
        if not self.levels:
            raise ValueError("levels must not be empty")
        for a, t in self.levels:
            # inf metres passed here and failed only in __getitem__
            if not (0 <= a <= 180 and 0 <= t <= MAX_PERTURBATION_M):
                raise ValueError(
                    f"levels: ({a}, {t}) must be an angle in [0, 180] and a distance in "
                    f"[0, {MAX_PERTURBATION_M:g}] m"
                )
        # The indices' integer rule: 0-d integer arrays and tensors (torch.tensor(3)) too, which
        # were refused; bools, floats (1.9 became 1) and arrays of one or more dimensions not.
        seed = integer_value(seed, "seed")
        if seed < 0:  # NumPy's "expected non-negative integer", in __getitem__
            raise ValueError(f"seed must be non-negative, got {seed}")
        self.seed = seed
        self._cached: tuple[int, Pair] | None = None

    def __len__(self) -> int:
        return len(self.base) * len(self.levels)

    def perturbation(self, index: int) -> np.ndarray:
        """The (4, 4) extra pose applied to the source of item ``index`` (``self[index]``'s
        ``meta["perturbation"]`` when the base pairs are not perturbed themselves; a negative
        index counts from the end, as there)."""
        # The rules of self[index]: -1 (the last item there) and 8 of 8 were ValueErrors here.
        index = item_index(index, len(self), "an integer")
        b, k = divmod(index, len(self.levels))
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, b, k, 0x9E27]))
        return random_perturbation(*self.levels[k], rng)

    @overload
    def __getitem__(self, index: int) -> Pair: ...
    @overload
    def __getitem__(self, index: slice) -> list[Pair]: ...

    def __getitem__(self, index: int | slice) -> Pair | list[Pair]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        index = item_index(index, len(self))  # 1.5 and '1' got Python's own errors
        b, k = divmod(index, len(self.levels))
        if self._cached is None or self._cached[0] != b:
            base = self.base[b]
            if not isinstance(base, Pair):  # "'str' object has no attribute 'T'"
                raise TypeError(f"base must hold surfelcore.data.Pair, got {type(base).__name__}")
            self._cached = (b, base)
        pair = self._cached[1]
        angle, dist = self.levels[k]
        out = perturb_pair(
            pair,
            self.perturbation(index),
            level=k,
            rotation_deg=angle,
            translation_m=dist,
            base_T=pair.T,
        )
        out.name = f"{pair.name}@{angle:g}deg-{dist:g}m"
        return out


def _checked_levels(levels: object) -> tuple[tuple[float, float], ...]:
    """``levels`` as (degrees, metres) floats, or ``TypeError`` naming it (ranges are checked
    by the caller)."""
    shape = TypeError("levels must be a sequence of (degrees, metres) pairs")
    if isinstance(levels, str | bytes):
        raise shape
    try:
        items = list(levels)  # type: ignore[call-overload]
    except TypeError:
        raise shape from None
    out = []
    for k, level in enumerate(items):
        if isinstance(level, str | bytes):  # "51" unpacked as the level (5, 1)
            raise shape
        try:
            a, t = level
        except (TypeError, ValueError):  # (5,) or 5: "not enough values to unpack"
            raise shape from None
        # numbers, not what float() takes: ("5", "0.1") was parsed and (True, False) read 1, 0
        out.append((_real(a, f"levels[{k}] degrees"), _real(t, f"levels[{k}] metres")))
    return tuple(out)
