"""Training configuration: the one source of training defaults, loadable from a TOML/JSON file."""

from __future__ import annotations

import argparse
import hashlib
import json
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["PAIR_SOURCES", "TrainConfig", "load_config"]

PAIR_SOURCES: tuple[str, ...] = ("sim-kitti", "sim-mixed")
"""Values of :attr:`TrainConfig.pairs`."""

# Inclusive integer ranges of TrainConfig's int fields ("threads": up to max_threads()).
_INT_RANGES: dict[str, tuple[int, int]] = {
    "steps": (1, 10**9),
    "batch_size": (1, 4096),
    "warmup_steps": (0, 10**9),
    "seed": (0, 2**63 - 1),
    "train_pairs": (1, 10**7),
    "val_pairs": (1, 10**6),
    "far_pairs": (0, 10**5),
    "val_every": (1, 10**9),
    "checkpoint_every": (1, 10**9),
    "log_every": (1, 10**9),
    "threads": (1, 256),
    "cache_workers": (0, 256),
}
# (low, high, low included) of the float fields; each must also be finite.
_FLOAT_RANGES: dict[str, tuple[float, float, bool]] = {
    "lr": (0.0, 10.0, False),
    "weight_decay": (0.0, 10.0, True),
    "grad_clip": (0.0, 1e6, False),
    "rotation_weight": (0.0, 1e6, True),
    "huber_delta": (0.0, 1e3, False),
    "residual_weight": (0.0, 1e6, True),
    "azimuth_step_deg": (0.0, 90.0, False),
    "voxel_size": (1e-3, 100.0, True),
    "indoor_voxel_ratio": (0.0, 1.0, False),
    "max_rotation_deg": (0.0, 180.0, True),
    "max_translation": (0.0, 1e4, True),
    "dropout": (0.0, 0.999, True),
    "range_noise": (0.0, 10.0, True),
    "crop_prob": (0.0, 0.999, True),
}
_STRS = ("out_dir", "sensor", "pairs", "point_loss", "device")
# Device types a run may name: torch's CPU and CUDA (other backends are not tested with the
# network's kernels).
DEVICE_TYPES: tuple[str, ...] = ("cpu", "cuda")
# Fields that do not change what a run computes, only where or how fast it runs and where it
# writes (not digested).
_PLACEMENT_FIELDS = ("out_dir", "cache_dir", "device", "cache_workers")
_OPTIONAL_STRS = ("cache_dir", "kitti_root", "init_weights")


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (saved in every checkpoint and the model card).

    Attributes
    ----------
    out_dir : str
        Run folder: checkpoints, metrics.jsonl, model card, exported weights.
    cache_dir : str or None
        Where training surfels are cached (default ``out_dir/cache``); share it between runs.
    steps : int
        Optimiser steps (each on ``batch_size`` pairs per process).
    batch_size : int
        Pairs per step and process (stacked into one forward pass).
    lr, weight_decay, warmup_steps : float, float, int
        Adam learning rate (cosine decay to 5% after a linear warm-up) and weight decay.
    grad_clip : float
        Gradient norm clip.
    rotation_weight : float
        Weight of the cross-entropy on the 60 rotation scores.
    huber_delta : float
        Huber threshold of the point loss (the paper's 0.6 m).
    point_loss : {"huber", "l1", "l2"}
        Penalty of the point loss (L1/L2: ablations).
    residual_weight : float
        Weight of the direct rotation term of ``surfelcore.nn.RegistrationLoss`` (0: the
        paper's loss, as v1 was trained).
    seed : int
        Seeds everything: pair order, augmentation, initial weights.
    pairs : {"sim-kitti", "sim-mixed"}
        Pair source of the train and val splits: "sim-kitti" (default) simulated KITTI-like
        drives of ``sensor`` (:class:`surfelcore.data.SimKittiPairs`); "sim-mixed" pairs whose
        sensor, mount, scene and pair kind are drawn per pair
        (:class:`surfelcore.data.SimMixedPairs`; ``sensor``/``azimuth_step_deg`` unused).
    sensor : str
        Simulated sensor of "sim-kitti" pairs ("hdl64" or "hdl32").
    azimuth_step_deg : float or None
        Override of the simulated azimuth resolution (None: the sensor's own).
    train_pairs, val_pairs : int
        Simulated pairs from the disjoint train/val scene seeds (cached on first use).
    far_pairs : int
        ``pairs="sim-mixed"`` only: this many more train pairs after the ``train_pairs``, mixed
        pairs of outdoor scenes only (parks 60 %, campuses and streets 20 % each), the sensors
        14-20 m apart: the simulated kind of the network alone's near misses
        (``benchmarks/val_far_scenes.py``), from seeds of their own in the train block. 0: none
        (every bundled weight).
    kitti_root : str or None
        Also train on real KITTI pairs (FCGF/PointDSC train split) from this folder.
    voxel_size : float
        Surfel voxel size for the training scans (outdoor scenes).
    indoor_voxel_ratio : float
        Indoor pairs (``pair.meta["indoor"]``: corridors, halls of "sim-mixed") use a voxel of
        ``voxel_size * indoor_voxel_ratio`` (default 1/3: 0.1 m for 0.3 m): rooms a few metres
        wide would keep too few surfels at the outdoor voxel.
    max_rotation_deg, max_translation : float
        Extra random rotation (random axis, uniform angle) and translation of the source.
    rotate_target : bool
        Also apply a uniformly random rotation to the target (both clouds move).
    dropout, range_noise, crop_prob : float
        Surfel dropout share, position noise (m) along the ray, probability of cutting a random
        90-degree azimuth sector out of one cloud.
    raw_scans : bool
        Cache the raw scans and make each step's surfels from the moved scans, as
        :func:`surfelcore.register` makes them from a caller's scan (voxelised in the moved
        frame, radii with the sensor displaced from the frame's origin by the translation, the
        radius model's ring on the scan's spin axis). False (the default, every bundled weight):
        surfels are made once in the sensor frame, cached, then moved.
    val_every, checkpoint_every, log_every : int
        Step intervals.
    threads : int
        torch intra-op threads per process.
    device : str
        torch device of the network, its batches and its optimiser: "cpu" (default), "cuda" or
        "cuda:N". Simulation, caching and validation's pose stay on the CPU. Not part of
        :meth:`digest` (a run's identity), though a GPU run does not reproduce a CPU run's bits.
        Data-parallel runs (torchrun, gloo) are CPU only.
    cache_workers : int
        0 (default): each pair's surfels are simulated and cached the first time a step draws
        it. N >= 1: before the first step, every train and val pair not yet in the cache is
        built in N processes of one thread each (:meth:`TrainingPairs.prefill`; the same files
        bit for bit), so a run's time limit is spent training. A sim-mixed pair takes
        0.5-0.9 s on one core (1,032 pairs: 633 s in two workers on the 2-core VM). Not part of
        :meth:`digest`.
    model : dict
        ``surfelcore.nn.ModelConfig`` fields that differ from its defaults.
    init_weights : str or None
        Fine-tune: start from these weights (a file written by ``surfelcore.save_model``, or
        "bundled" for the package's own) instead of a random initialisation. Their
        architecture must equal ``model``'s. Ignored when the run resumes from a checkpoint.
    """

    out_dir: str = "runs/train"
    cache_dir: str | None = None
    steps: int = 2000
    batch_size: int = 1
    lr: float = 1e-3
    weight_decay: float = 0.0
    warmup_steps: int = 50
    grad_clip: float = 5.0
    rotation_weight: float = 1.0
    huber_delta: float = 0.6
    point_loss: str = "huber"
    residual_weight: float = 0.0
    seed: int = 0
    pairs: str = "sim-kitti"
    sensor: str = "hdl64"
    azimuth_step_deg: float | None = None
    train_pairs: int = 200
    val_pairs: int = 16
    far_pairs: int = 0
    kitti_root: str | None = None
    voxel_size: float = 0.3
    indoor_voxel_ratio: float = 1.0 / 3.0
    max_rotation_deg: float = 180.0
    max_translation: float = 2.0
    rotate_target: bool = True
    dropout: float = 0.1
    range_noise: float = 0.02
    crop_prob: float = 0.2
    raw_scans: bool = False
    val_every: int = 200
    checkpoint_every: int = 100
    log_every: int = 10
    threads: int = 2
    device: str = "cpu"
    cache_workers: int = 0
    model: dict[str, Any] = field(default_factory=dict)
    init_weights: str | None = None

    def __post_init__(self) -> None:
        # A config comes from a file: every field is checked here, by its kind, and stored as
        # a plain Python value (NumPy scalars broke the JSON digest; NaN weight_decay, a
        # warmup of 0.5 steps or sensor="nope" were accepted and failed late or never).
        from ..surfels._validation import boolean, integer, max_threads, number_in

        for f in fields(self):
            name, value = f.name, getattr(self, f.name)
            where = f"TrainConfig.{name}"
            if name in _INT_RANGES:
                lo, hi = _INT_RANGES[name]
                hi = max_threads() if name == "threads" else hi  # the core's own bound
                object.__setattr__(self, name, integer(value, where, lo, hi))
            elif name in _FLOAT_RANGES:
                if value is None and name == "azimuth_step_deg":
                    continue
                lo, hi, low_included = _FLOAT_RANGES[name]
                value = number_in(value, where, lo, hi, low_included=low_included)
                object.__setattr__(self, name, value)
            elif name in _OPTIONAL_STRS or name in _STRS:
                if value is None and name in _OPTIONAL_STRS:
                    continue
                # An empty optional path is refused too: cache_dir = "" put the cache in the
                # working directory, and kitti_root / init_weights = "" read as unset.
                if not isinstance(value, str) or not value.strip():
                    none = " or None" if name in _OPTIONAL_STRS else ""
                    raise ValueError(f"{where} must be a non-empty string{none}, got {value!r}")
        device_type = self.device.split(":", 1)[0]
        index = self.device.split(":", 1)[1] if ":" in self.device else "0"
        numbered = index.isascii() and index.isdigit() and int(index) < 1024  # torch's int
        if device_type not in DEVICE_TYPES or not numbered:
            raise ValueError(
                f"TrainConfig.device must be 'cpu', 'cuda' or 'cuda:N', got {self.device!r}"
            )
        if device_type == "cpu" and ":" in self.device:
            raise ValueError(f"TrainConfig.device 'cpu' takes no index, got {self.device!r}")
        for name in ("rotate_target", "raw_scans"):
            object.__setattr__(self, name, boolean(getattr(self, name), f"TrainConfig.{name}"))
        if self.pairs not in PAIR_SOURCES:
            raise ValueError(f"TrainConfig.pairs must be one of {PAIR_SOURCES}: {self.pairs!r}")
        if self.far_pairs and (self.pairs != "sim-mixed" or self.kitti_root is not None):
            raise ValueError(
                "TrainConfig.far_pairs adds simulated mixed pairs: it needs pairs='sim-mixed' "
                "and no kitti_root"
            )
        if self.point_loss not in ("huber", "l1", "l2"):
            raise ValueError(f"TrainConfig.point_loss must be huber, l1 or l2: {self.point_loss!r}")
        from ..sim import get_sensor

        try:
            # Stored by its one name: "HDL-64E" and "hdl64" trained the same pairs under two
            # digests (two caches, and a resume refused across the spellings).
            object.__setattr__(self, "sensor", get_sensor(self.sensor).name)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"TrainConfig.sensor: {exc}") from None
        if not isinstance(self.model, dict):
            raise ValueError(
                f"TrainConfig.model must be a table of ModelConfig fields, got {self.model!r}"
            )
        from ..nn._config import ModelConfig

        try:
            ModelConfig.from_dict(self.model)  # checked now, not after the pairs are simulated
        except (TypeError, ValueError) as exc:
            raise ValueError(f"TrainConfig.model: {exc}") from None
        # Kept as given (the digest of a file's table must not change) but with NumPy scalars
        # as Python ones: they broke to_dict's JSON and so digest and every checkpoint.
        object.__setattr__(self, "model", _plain(self.model))

    @property
    def correspondence_head(self) -> bool:
        """Whether ``model`` asks for the correspondence head, which trains with its own loop
        (``train._corr.train_correspondence``) rather than :func:`train`'s."""
        return (self.model or {}).get("head") == "correspondence"

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self)))

    def digest(self) -> str:
        """SHA-256 of the canonical JSON (out_dir, cache_dir, device and cache_workers excluded:
        moving a run or building its cache faster keeps its identity)."""
        data = {k: v for k, v in self.to_dict().items() if k not in _PLACEMENT_FIELDS}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()

    def with_overrides(self, **overrides: Any) -> TrainConfig:
        known = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"unknown TrainConfig keys: {unknown}")
        return replace(self, **overrides)


def _plain(value: Any) -> Any:
    """``value`` with every NumPy scalar inside (dicts, lists, tuples) as a Python one."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_plain(v) for v in value)
    return value.item() if isinstance(value, np.generic) else value


def load_config(path: str | Path | None = None, **overrides: Any) -> TrainConfig:
    """Defaults, then the file (``.toml`` or ``.json``; another suffix is refused), then
    ``overrides`` (None skipped)."""
    from .._settings_file import read_table  # the CLI's reader: the same files refused alike

    data: dict[str, Any] = {} if path is None else read_table(path)
    data.update({k: v for k, v in overrides.items() if v is not None})
    return TrainConfig().with_overrides(**data)


# The options of the module trainers (python -m surfelcore.train._corr / ._context) that
# override their config file: where a run writes and runs.
_RUN_OPTIONS = {
    "--out-dir": "out_dir",
    "--cache-dir": "cache_dir",
    "--device": "device",
    "--cache-workers": "cache_workers",
}


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The config file argument and the options that override its placement fields."""
    parser.add_argument("config", help=".toml/.json TrainConfig (its [model] table: ModelConfig)")
    for option, name in _RUN_OPTIONS.items():
        kind = int if name == "cache_workers" else str
        parser.add_argument(option, type=kind, default=None, help=f"override TrainConfig.{name}")


def config_from_arguments(args: argparse.Namespace) -> TrainConfig:
    """The TrainConfig :func:`add_run_arguments`' options describe."""
    return load_config(args.config, **{name: getattr(args, name) for name in _RUN_OPTIONS.values()})
