"""Training pairs: scans simulated (or read from KITTI) once, surfels cached, augmented per step."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .._atomic import atomic_output
from ..geometry import random_rotation
from ..surfels._surfels import Surfels
from ..surfels._validation import as_path, integer
from ._config import TrainConfig

__all__ = ["TrainingPairs", "cache_root", "prefill", "random_rotation"]

PAIRS_PER_SCENE = 4

FAR_FIRST_SEED = 500_000
"""Where ``TrainConfig.far_pairs`` begin in the train split's seed block (its mixed pairs take
the first ``train_pairs``)."""


def _far_distribution():  # noqa: ANN202 (a MixedDistribution; sim is imported lazily)
    from ..sim import MixedDistribution

    # Outdoor scenes only, mostly vegetation, the two sensors 14-20 m apart: where the network
    # alone misses by a translation on simulated val (benchmarks/val_far_scenes.py, 0.7.10).
    # Sensors, mounts, motion and noise as the default mix.
    return MixedDistribution(
        scenes={"park": 0.6, "campus": 0.2, "street": 0.2}, distance_outdoor=(14.0, 18.0)
    )


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _pair_source(config: TrainConfig, split: str):  # noqa: ANN202 (a Sequence[Pair])
    from ..data import KittiPairs, SimKittiPairs, SimMixedPairs
    from ..sim import get_sensor

    if config.pairs == "sim-mixed" and not (config.kitti_root is not None and split == "train"):
        return SimMixedPairs(split, config.train_pairs if split == "train" else config.val_pairs)
    sensor = get_sensor(config.sensor)
    if config.azimuth_step_deg is not None:
        sensor = sensor.replace(azimuth_step_deg=config.azimuth_step_deg)
    wanted = config.train_pairs if split == "train" else config.val_pairs
    if config.kitti_root is not None and split == "train":
        return KittiPairs(config.kitti_root, split="train")
    scenes = max(1, math.ceil(wanted / PAIRS_PER_SCENE))
    return SimKittiPairs(split, num_scenes=scenes, pairs_per_scene=PAIRS_PER_SCENE, sensor=sensor)


def _save_atomic(path: Path, **arrays: object) -> None:
    """``np.savez`` through a temporary name of its own, renamed into place (``atomic_output``):
    a killed run never leaves half a cache file, and a prefill worker and a lazy run may build
    the same pair at once."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as tmp:
        np.savez(tmp, **arrays)


def cache_root(config: TrainConfig, out_dir: str | Path) -> Path:
    """Where a run keeps its surfel cache: ``config.cache_dir``, else ``out_dir/cache``."""
    return Path(config.cache_dir) if config.cache_dir else Path(out_dir) / "cache"


def prefill(pairs: list[TrainingPairs], config: TrainConfig, progress: bool = False) -> None:
    """:meth:`TrainingPairs.prefill` of each of ``pairs`` with ``config.cache_workers``
    processes (nothing with 0: the trainers then build pairs as steps draw them)."""
    if config.cache_workers > 0:
        for p in pairs:
            p.prefill(config.cache_workers, progress)


class TrainingPairs:
    """Surfel pairs of one split, built on first use and cached as ``.npz`` under ``cache_dir``.

    Parameters
    ----------
    config : TrainConfig
    split : {"train", "val"}
    cache_dir : path
        Where the per-pair surfels are kept (a run folder's ``cache/``); reused across resumes.
    """

    def __init__(self, config: TrainConfig, split: str, cache_dir: str | Path) -> None:
        if not isinstance(config, TrainConfig):
            raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
        if split not in ("train", "val"):  # None: "unsupported operand ... 'PosixPath'"
            raise ValueError(f"split must be 'train' or 'val', got {split!r}")
        self.config = config
        self.split = split
        self._root = as_path(cache_dir, "cache_dir")  # None: pathlib's unnamed TypeError
        self._build_lock = threading.Lock()
        self.cache_dir = self._root / split
        self._pairs = _pair_source(config, split)
        wanted = config.train_pairs if split == "train" else config.val_pairs
        self._count = min(wanted, len(self._pairs))
        if self._count == 0:
            raise ValueError(f"no {split} pairs available")
        self._far = None  # config.far_pairs: train pairs after the first _count
        if split == "train" and config.far_pairs:
            from ..data import SimMixedPairs

            self._far = SimMixedPairs(
                "train", config.far_pairs, distribution=_far_distribution(), first=FAR_FIRST_SEED
            )

    def __len__(self) -> int:
        return self._count + (0 if self._far is None else len(self._far))

    def _pair(self, index: int):  # noqa: ANN202 (a Pair)
        """Pair ``index`` (checked by :meth:`_cache_file`): a far pair past the first ones."""
        return self._pairs[index] if index < self._count else self._far[index - self._count]

    def cache_tag(self) -> str:
        """What the cached surfels depend on: pair source and its settings, voxel sizes, and
        how many ``far_pairs`` follow (a tag for the whole set, e.g. of the context trainer's
        feature cache).

        Pair ``index`` of two sources (or of one source with other settings) is another scan
        pair, so the tag is part of every cache file name and caches never collide.
        """
        tag = self._source_tag()
        return tag if self._far is None else f"{tag}-far{len(self._far)}"

    def _source_tag(self) -> str:
        """:meth:`cache_tag` of the pair source (the first pairs' file names)."""
        c = self.config
        if c.raw_scans:  # the scans themselves: no voxel in the tag
            kind = "kitti" if c.kitti_root is not None and self.split == "train" else c.pairs
            return f"raw-{kind}-{c.sensor}-{c.azimuth_step_deg}"
        if c.kitti_root is not None and self.split == "train":
            return f"kitti-{c.voxel_size}"
        if c.pairs == "sim-mixed":
            # Only the default MixedDistribution, and far_pairs' (their own files), are
            # reachable from TrainConfig.
            return f"sim-mixed-{c.voxel_size}-indoor{self.voxel_size({'indoor': True}):.4g}"
        # "sim-kitti": the name older caches used (kept, so they stay valid).
        return f"{c.sensor}-{c.azimuth_step_deg}-{c.voxel_size}-{c.kitti_root is not None}"

    def voxel_size(self, meta: dict) -> float:
        """Surfel voxel of a pair: ``voxel_size`` outdoors, times ``indoor_voxel_ratio`` indoors."""
        c = self.config
        return c.voxel_size * c.indoor_voxel_ratio if meta.get("indoor") else c.voxel_size

    def _cache_file(self, index: int) -> Path:
        # Every pair's way in (scans, surfels, augmented, cached): -1 built the pair source's
        # last pair (beyond this split's count) and cached it as "...--0001.npz", an index
        # past the count built a pair outside the split, 1.0 was "Unknown format code 'd'".
        index = integer(index, "index", 0, len(self) - 1)
        if index >= self._count:  # far_pairs: a file name of their own, raw or surfels
            kind = "raw-sim-far" if self.config.raw_scans else f"sim-far-{self.config.voxel_size}"
            return self.cache_dir / f"{kind}-{index - self._count:05d}.npz"
        # The first pairs keep the files of a run without far pairs.
        return self.cache_dir / f"{self._source_tag()}-{index:05d}.npz"

    def missing(self) -> list[int]:
        """Indices of the pairs not in the cache yet."""
        return [i for i in range(len(self)) if not self._cache_file(i).is_file()]

    def prefill(self, workers: int, progress: bool = False) -> int:
        """Build every missing cache file now, in ``workers`` processes of one thread each.

        The files are those :meth:`surfels` would write on first use, bit for bit (a pair is
        simulated from its own seed; surfel extraction does not depend on the thread count).
        The workers are fresh interpreters (``python -m surfelcore.train._prefill_worker``),
        each given every ``workers``-th missing pair: not
        ``multiprocessing``, whose "spawn" re-runs the caller's script in every worker unless it
        has a ``__main__`` guard, and whose "fork" copies whatever OpenMP, torch and Embree
        thread pools the caller had started. ``workers`` 1 builds in this process.

        Returns
        -------
        int
            How many pairs were built.

        Raises
        ------
        RuntimeError
            A worker failed (its last error lines are in the message); the others are stopped,
            and the files already written stay valid.
        """
        workers = integer(workers, "workers", 1, 1024)
        todo = self.missing()
        shown = [0]  # pairs last reported: about every tenth of them, and the end

        def report(count: int) -> None:
            if (
                progress
                and count > shown[0]
                and (count == len(todo) or count >= shown[0] + max(1, len(todo) // 10))
            ):
                shown[0] = count
                print(f"{self.split} cache: {count}/{len(todo)} pairs built", flush=True)

        if workers == 1 or len(todo) <= 1:
            for count, index in enumerate(todo, 1):
                self.cached(index)
                report(count)
            return len(todo)
        _run_workers(self, [todo[k::workers] for k in range(min(workers, len(todo)))], report)
        return len(todo)

    def cached(self, index: int, num_threads: int | None = None) -> tuple:
        """Pair ``index``'s cache entry, built first when missing: :meth:`scans` with
        ``raw_scans``, else :meth:`surfels`."""
        return self.scans(index) if self.config.raw_scans else self.surfels(index, num_threads)

    def scans(self, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Raw scans (N, 4) float32 of pair ``index``, its pose and voxel size (``raw_scans``).

        The cache keeps whether the pair is indoors, not its voxel: the voxel follows this
        config's ``voxel_size`` and ``indoor_voxel_ratio`` (the scans do not depend on them)."""
        path = self._cache_file(index)
        if not path.is_file():
            with self._build_lock:  # as surfels(): one build at a time in a process
                if not path.is_file():
                    pair = self._pair(index)
                    indoor = bool(pair.meta.get("indoor", False))
                    _save_atomic(path, source=pair.source, target=pair.target, T=pair.T,
                                 indoor=indoor)  # fmt: skip
        z = np.load(path)
        voxel = self.voxel_size({"indoor": bool(z["indoor"])})
        return z["source"], z["target"], z["T"], voxel

    def surfels(
        self, index: int, num_threads: int | None = None
    ) -> tuple[Surfels, Surfels, np.ndarray]:
        """Full-resolution surfels of pair ``index`` and its pose (computed once, then cached;
        ``num_threads``: surfel extraction's, which the result does not depend on)."""
        path = self._cache_file(index)
        if path.is_file():
            return self._load(path)
        # One build at a time in a process (batches may be built in several threads): the
        # simulator's scenes are shared and not made for concurrent use.
        with self._build_lock:
            if path.is_file():  # another thread built it meanwhile
                return self._load(path)
            return self._build(index, path, num_threads)

    @staticmethod
    def _load(path: Path) -> tuple[Surfels, Surfels, np.ndarray]:
        z = np.load(path)
        src = Surfels(z["src_positions"], z["src_normals"], z["src_radii"])
        tgt = Surfels(z["tgt_positions"], z["tgt_normals"], z["tgt_radii"])
        return src, tgt, z["T"]

    def _build(
        self, index: int, path: Path, num_threads: int | None
    ) -> tuple[Surfels, Surfels, np.ndarray]:
        from .. import make_surfels

        pair = self._pair(index)
        voxel = self.voxel_size(pair.meta)
        src = make_surfels(pair.source, voxel_size=voxel, num_threads=num_threads)
        tgt = make_surfels(pair.target, voxel_size=voxel, num_threads=num_threads)
        _save_atomic(
            path,
            src_positions=src.positions,
            src_normals=src.normals,
            src_radii=src.radii,
            tgt_positions=tgt.positions,
            tgt_normals=tgt.normals,
            tgt_radii=tgt.radii,
            T=pair.T,
        )
        return src, tgt, pair.T

    def augmented(
        self, index: int, rng: np.random.Generator, num_points: int, augment: bool = True
    ) -> tuple[Surfels, Surfels, np.ndarray]:
        """Pair ``index`` with the configured augmentation, sampled to ``num_points`` each.

        The returned pose is updated so that ``p_target = T @ p_source`` still holds exactly.
        """
        c = self.config
        if c.raw_scans:
            return self._from_raw(index, rng, num_points, augment)
        src, tgt, T = self.surfels(index)
        if augment:
            src, tgt = self._degrade(src, rng), self._degrade(tgt, rng)
        A, B = self._draw_poses(rng)
        src, tgt = src.transform(A), tgt.transform(B)
        T = B @ T @ np.linalg.inv(A)
        return self._sampled(src, tgt, T, rng, num_points)

    def _from_raw(
        self, index: int, rng: np.random.Generator, num_points: int, augment: bool
    ) -> tuple[Surfels, Surfels, np.ndarray]:
        """``raw_scans``: the scans moved first, then made into surfels as register makes them."""
        from .. import make_surfels
        from ..geometry import transform_points

        source, target, T, voxel = self.scans(index)
        A, B = self._draw_poses(rng)
        clouds = []
        for scan, pose in ((source, A), (target, B)):
            moved = transform_points(pose, scan)  # as perturb_pair moves a test's raw source
            s = make_surfels(moved, voxel_size=voxel, cameras="scan", num_threads=1)
            clouds.append(self._degrade(s, rng) if augment else s)
        return self._sampled(*clouds, B @ T @ np.linalg.inv(A), rng, num_points)

    def _draw_poses(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The augmentation's source pose A (rotation, translation) and target rotation B."""
        c = self.config
        shift = rng.uniform(-1, 1, 3) * c.max_translation
        A = _pose(random_rotation(rng, c.max_rotation_deg), shift)
        B = _pose(random_rotation(rng, 180.0), np.zeros(3)) if c.rotate_target else np.eye(4)
        return A, B

    @staticmethod
    def _sampled(
        src: Surfels, tgt: Surfels, T: np.ndarray, rng: np.random.Generator, num_points: int
    ) -> tuple[Surfels, Surfels, np.ndarray]:
        from .. import farthest_point_sampling

        seed = int(rng.integers(2**31))
        picked = []
        for s in (src, tgt):
            idx = farthest_point_sampling(s.positions, num_points, seed=seed, num_threads=1)
            picked.append(s.select(idx))
        return picked[0], picked[1], T

    def _degrade(self, s: Surfels, rng: np.random.Generator) -> Surfels:
        c = self.config
        keep = rng.random(len(s)) >= c.dropout
        if rng.random() < c.crop_prob:  # cut a 90-degree azimuth sector (occlusion, partial view)
            az = np.arctan2(s.positions[:, 1], s.positions[:, 0])
            start = rng.uniform(-np.pi, np.pi)
            keep &= np.mod(az - start, 2 * np.pi) > np.pi / 2
        s = s.select(keep)
        if c.range_noise > 0:
            dist = np.linalg.norm(s.positions, axis=1, keepdims=True)
            rays = s.positions / np.maximum(dist, 1e-6)
            noise = rng.normal(0.0, c.range_noise, (len(s), 1)).astype(np.float32)
            s = Surfels(s.positions + rays * noise, s.normals, s.radii, None, s.valid)
        return s


def _run_workers(
    pairs: TrainingPairs, shares: list[list[int]], report: Callable[[int], None]
) -> None:
    """Build ``shares`` (a list of pair indices per worker) of ``pairs`` in worker processes."""
    import surfelcore

    job = {"config": pairs.config.to_dict(), "split": pairs.split, "root": str(pairs._root)}
    env = dict(os.environ)
    # The workers import the surfelcore this process runs, wherever it came from.
    package_parent = str(Path(surfelcore.__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (package_parent, env.get("PYTHONPATH")) if p)
    todo = [i for share in shares for i in share]
    with tempfile.TemporaryDirectory(prefix="surfelcore-prefill-") as tmp:
        procs = []
        try:
            for k, share in enumerate(shares):
                spec = Path(tmp) / f"job-{k}.json"
                spec.write_text(json.dumps({**job, "indices": share}))
                log = (Path(tmp) / f"worker-{k}.log").open("w")
                command = [sys.executable, "-m", "surfelcore.train._prefill_worker", str(spec)]
                procs.append((subprocess.Popen(command, env=env, stderr=log), log))
            while True:
                codes = [p.poll() for p, _ in procs]
                failed = [k for k, c in enumerate(codes) if c not in (None, 0)]
                if failed:
                    k = failed[0]
                    procs[k][1].close()
                    tail = (Path(tmp) / f"worker-{k}.log").read_text().strip().splitlines()[-5:]
                    raise RuntimeError(
                        f"building the {pairs.split} surfel cache failed in a worker (exit "
                        f"status {codes[k]}): " + " | ".join(tail)
                    )
                report(sum(pairs._cache_file(i).is_file() for i in todo))
                if all(c == 0 for c in codes):
                    return
                time.sleep(0.5)
        finally:
            for p, log in procs:
                if p.poll() is None:
                    p.kill()
                p.wait()
                log.close()
