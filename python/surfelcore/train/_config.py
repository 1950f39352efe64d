"""Training configuration: the one source of training defaults, loadable from a TOML/JSON file."""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

__all__ = ["PAIR_SOURCES", "TrainConfig", "load_config"]

PAIR_SOURCES: tuple[str, ...] = ("sim-kitti", "sim-mixed")
"""Values of :attr:`TrainConfig.pairs`."""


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
    val_every, checkpoint_every, log_every : int
        Step intervals.
    threads : int
        torch intra-op threads per process.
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
    kitti_root: str | None = None
    voxel_size: float = 0.3
    indoor_voxel_ratio: float = 1.0 / 3.0
    max_rotation_deg: float = 180.0
    max_translation: float = 2.0
    rotate_target: bool = True
    dropout: float = 0.1
    range_noise: float = 0.02
    crop_prob: float = 0.2
    val_every: int = 200
    checkpoint_every: int = 100
    log_every: int = 10
    threads: int = 2
    model: dict[str, Any] = field(default_factory=dict)
    init_weights: str | None = None

    def __post_init__(self) -> None:
        for name in (
            "steps",
            "batch_size",
            "train_pairs",
            "val_pairs",
            "val_every",
            "checkpoint_every",
            "log_every",
            "threads",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"TrainConfig.{name} must be a positive integer, got {value!r}")
        if self.pairs not in PAIR_SOURCES:
            raise ValueError(f"TrainConfig.pairs must be one of {PAIR_SOURCES}: {self.pairs!r}")
        if not 0.0 < self.indoor_voxel_ratio <= 1.0:
            raise ValueError("TrainConfig.indoor_voxel_ratio must lie in (0, 1]")
        for name in ("lr", "huber_delta", "voxel_size", "grad_clip"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TrainConfig.{name} must be positive")
        for name in ("dropout", "crop_prob"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"TrainConfig.{name} must lie in [0, 1)")
        if self.point_loss not in ("huber", "l1", "l2"):
            raise ValueError(f"TrainConfig.point_loss must be huber, l1 or l2: {self.point_loss!r}")
        if not 0.0 <= self.max_rotation_deg <= 180.0:
            raise ValueError("TrainConfig.max_rotation_deg must lie in [0, 180]")

    @property
    def correspondence_head(self) -> bool:
        """Whether ``model`` asks for the correspondence head, which trains with its own loop
        (``train._corr.train_correspondence``) rather than :func:`train`'s."""
        return (self.model or {}).get("head") == "correspondence"

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self)))

    def digest(self) -> str:
        """SHA-256 of the canonical JSON (out_dir excluded: moving a run keeps its identity)."""
        data = {k: v for k, v in self.to_dict().items() if k not in ("out_dir", "cache_dir")}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()

    def with_overrides(self, **overrides: Any) -> TrainConfig:
        known = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"unknown TrainConfig keys: {unknown}")
        return replace(self, **overrides)


def load_config(path: str | Path | None = None, **overrides: Any) -> TrainConfig:
    """Defaults, then the file (``.toml`` or ``.json``), then ``overrides`` (None skipped)."""
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"config: no such file {p}")
        text = p.read_text()
        data = tomllib.loads(text) if p.suffix == ".toml" else json.loads(text)
        if not isinstance(data, dict):
            raise ValueError(f"config: {p} must hold a table/object of TrainConfig fields")
    data.update({k: v for k, v in overrides.items() if v is not None})
    return TrainConfig().with_overrides(**data)
