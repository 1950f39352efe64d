"""Simulated splits: KITTI-like drives (scans ~1 m apart, pairs >= 10 m) and mixed pairs
(sensors, mounts, scene types, pair kinds drawn per pair), from disjoint scene seeds."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import overload

import numpy as np

from ..surfels._validation import choice, integer, positive_float
from ._index import item_index
from ._kitti import fcgf_pairs
from ._pair import Pair

_MAX_SCENES = 10_000
"""Most scenes a SimKittiPairs builds (each trajectory ~45 ms up front: 7.5 minutes)."""

SIM_SPLIT_SEEDS: dict[str, int] = {"train": 1_000_000, "val": 2_000_000, "test": 3_000_000}
"""First scene seed of each split; split ``s`` uses scenes ``SIM_SPLIT_SEEDS[s] + k``.

The blocks are a million seeds apart (disjoint for any practical ``num_scenes``) and above the
small seeds people pass to :func:`surfelcore.sim.make_pair`.
"""

SIM_SPLIT_SCENES: dict[str, int] = {"train": 200, "val": 20, "test": 40}
"""Default number of scenes per split."""


def _split_seed(split: str) -> int:
    # a list or a dict was Python's "unhashable type" from the membership test
    return SIM_SPLIT_SEEDS[choice(split, "split", tuple(sorted(SIM_SPLIT_SEEDS)))]


class SimKittiPairs(Sequence[Pair]):
    """Registration pairs from simulated drives, with the KITTI protocol of FCGF / PointDSC.

    Each scene's vehicle records a scan every 0.8-1.2 m (a ~10 m/s drive at 10 Hz; the spacing is
    drawn per scene); pairs are chosen from those frames by :func:`fcgf_pairs` (>= 10 m apart,
    non-overlapping). Scans are simulated on access, deterministically, and the pose is exact.

    Parameters
    ----------
    split : {"train", "val", "test"}
        Disjoint scene seeds (:data:`SIM_SPLIT_SEEDS`).
    num_scenes : int, optional
        Scenes to use (default :data:`SIM_SPLIT_SCENES`).
    pairs_per_scene : int, optional
        Keep this many pairs per scene, spread evenly along the drive (default: all).
    sensor : str or Sensor
        ``"hdl64"`` (default), a name of :data:`surfelcore.sim.SENSOR_NAMES` or a
        :class:`surfelcore.sim.Sensor`.
    min_distance : float
        Metres between the two sensors of a pair.
    """

    def __init__(
        self,
        split: str = "test",
        *,
        num_scenes: int | None = None,
        pairs_per_scene: int | None = None,
        sensor: object = "hdl64",
        min_distance: float = 10.0,
    ) -> None:
        from ..sim import get_sensor, make_trajectory

        base = _split_seed(split)
        # Integers, bounded: 1.9 scenes became 1, and 10**9 built trajectories for hours.
        n = (
            SIM_SPLIT_SCENES[split]
            if num_scenes is None
            else integer(num_scenes, "num_scenes", 1, _MAX_SCENES)
        )
        if pairs_per_scene is not None:
            pairs_per_scene = integer(pairs_per_scene, "pairs_per_scene", 1, 10**6)
        positive_float(min_distance, "min_distance")  # 0: every frame; NaN: no pair
        self.split = split
        self.sensor = get_sensor(sensor)  # type: ignore[arg-type]
        self.min_distance = float(min_distance)
        self.pairs: list[tuple[int, int, int, float, float]] = []
        """(scene seed, frame i, frame j, arc length i, arc length j) per pair."""
        for k in range(n):
            seed = base + k
            traj = make_trajectory(seed)
            rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF4A3E]))
            s = traj.frames(float(rng.uniform(0.8, 1.2)))
            pos = np.stack([traj.pose(float(v), self.sensor.mount_height)[:3, 3] for v in s])
            found = fcgf_pairs(pos, None, self.min_distance)
            if pairs_per_scene is not None and len(found) > pairs_per_scene:
                pick = np.linspace(0, len(found) - 1, int(pairs_per_scene)).round().astype(int)
                found = [found[p] for p in pick]
            self.pairs.extend((seed, i, j, float(s[i]), float(s[j])) for i, j in found)
        if not self.pairs:  # an evaluation of nothing otherwise (KittiPairs says the same)
            raise ValueError(
                f"no two scans of {n} simulated drives are min_distance ({self.min_distance} m) "
                "apart: no pair"
            )

    def __len__(self) -> int:
        return len(self.pairs)

    @overload
    def __getitem__(self, index: int) -> Pair: ...
    @overload
    def __getitem__(self, index: slice) -> list[Pair]: ...

    def __getitem__(self, index: int | slice) -> Pair | list[Pair]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        from ..sim import cached_scene, relative_pose, simulate_scan

        seed, i, j, si, sj = self.pairs[item_index(index, len(self))]  # True was pair 1
        scene = cached_scene(seed)
        h = self.sensor.mount_height
        Pi, Pj = scene.trajectory.pose(si, h), scene.trajectory.pose(sj, h)
        source = simulate_scan(scene, Pi, self.sensor, seed=seed * 10_000 + i)
        target = simulate_scan(scene, Pj, self.sensor, seed=seed * 10_000 + j)
        return Pair(
            f"sim-{self.split}-{seed}-{i:04d}-{j:04d}",
            source,
            target,
            relative_pose(Pi, Pj),
            meta={
                "dataset": "sim",
                "split": self.split,
                "scene_seed": seed,
                "frames": (i, j),
                "sensor": self.sensor.name,
                "pose": "exact",
            },
        )


class SimMixedPairs(Sequence[Pair]):
    """Mixed simulated pairs: sensor, mount, scene type and pair kind drawn per pair.

    Pair ``k`` of split ``s`` is :func:`surfelcore.sim.make_mixed_pair` of seed
    ``SIM_SPLIT_SEEDS[s] + first + k`` (its scene is scene ``seed`` of the drawn type), so the
    splits never share a scene and every pair is reproducible on its own. Pairs are simulated on
    access (~1-3 s each at full sensor resolution); the pose is exact (between mid-sweep poses
    when the pair is motion-distorted).

    Parameters
    ----------
    split : {"train", "val", "test"}
    num_pairs : int
    distribution : surfelcore.sim.MixedDistribution, optional
        Default :data:`surfelcore.sim.MIXED_DISTRIBUTION`.
    first : int
        Seed offset within the split's block (0: the default set; another distribution's pairs
        take their own range, e.g. ``TrainConfig.far_pairs``).
    """

    def __init__(
        self,
        split: str = "val",
        num_pairs: int = 32,
        *,
        distribution: object = None,
        first: int = 0,
    ):
        from ..sim import MIXED_DISTRIBUTION, MixedDistribution

        # Within the split's block of 1,000,000 seeds (the next split's begin there).
        self.base = _split_seed(split) + integer(first, "first", 0, 999_999)
        # bounded by what len() can return: 10**30 was built and len() overflowed
        num_pairs = integer(num_pairs, "num_pairs", 1, sys.maxsize)
        if distribution is None:
            distribution = MIXED_DISTRIBUTION
        if not isinstance(distribution, MixedDistribution):
            raise TypeError(
                f"distribution must be a MixedDistribution, got {type(distribution).__name__}"
            )
        self.split = split
        self.num_pairs = int(num_pairs)
        self.distribution = distribution

    def __len__(self) -> int:
        return self.num_pairs

    @overload
    def __getitem__(self, index: int) -> Pair: ...
    @overload
    def __getitem__(self, index: slice) -> list[Pair]: ...

    def __getitem__(self, index: int | slice) -> Pair | list[Pair]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        from ..sim import make_mixed_pair

        seed = self.base + item_index(index, self.num_pairs)  # 1.7 was pair 1
        p = make_mixed_pair(seed, self.distribution)
        o = p.meta["options"]
        return Pair(
            f"sim-mixed-{self.split}-{seed}-{o['scene']}-{o['sensor']}-{o['mount']}-{o['kind']}",
            p.source,
            p.target,
            p.T,
            meta={
                "dataset": "sim-mixed",
                "split": self.split,
                "scene_seed": seed,
                "pose": "exact",
                "overlap": p.overlap,
                **{k: v for k, v in p.meta.items() if k != "seed"},
            },
        )
