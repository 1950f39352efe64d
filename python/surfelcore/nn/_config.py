"""The architecture configuration: the one source of the network's defaults.

A :class:`ModelConfig` is frozen, JSON round-trippable and saved beside every checkpoint, so a set
of weights always rebuilds the architecture it was trained with.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, fields
from typing import Any

__all__ = ["LayerConfig", "ModelConfig"]


@dataclass(frozen=True)
class LayerConfig:
    """One E2PN block.

    Attributes
    ----------
    channels : int
        Output channels, split evenly between the position and the normal kernel branch
        (all to the position branch when the normal branch is off).
    stride : int
        Points kept: the first ``N // stride`` of the farthest-point order.
    radius : float
        Ball radius as a fraction of the common scale ``s`` of the pair.
    neighbours : int
        At most this many nearest points inside the ball.
    """

    channels: int
    stride: int
    radius: float
    neighbours: int

    def __post_init__(self) -> None:
        for name in ("channels", "stride", "neighbours"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"LayerConfig.{name} must be a positive integer, got {value!r}")
        if not self.radius > 0:
            raise ValueError(f"LayerConfig.radius must be positive, got {self.radius!r}")


def _small_layers() -> tuple[LayerConfig, ...]:
    # e2pn.md section 5: 1024 -> 512 -> 256 -> 256 -> 128 points, 0.57 M parameters.
    return (
        LayerConfig(32, 2, 0.20, 32),
        LayerConfig(64, 2, 0.30, 32),
        LayerConfig(64, 1, 0.40, 24),
        LayerConfig(128, 2, 0.55, 32),
    )


_ADDED_LATER: dict[str, Any] = {
    "confidence_weighting": True,
    "attention": True,
    "corr_level": 0,
    "corr_channels": 64,
    "corr_descriptor": 64,
    "corr_top_k": 256,
    "corr_inlier_ratio": 1.0,
    "corr_refine_iterations": 3,
    "corr_residual": True,
    "corr_plane_iterations": 3,
    "corr_seed_rounds": 0,
}
"""ModelConfig fields newer than the v1 weights, with the default that reproduces v1."""


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of :class:`surfelcore.nn.SurfelRegNet` (defaults: the small configuration).

    Attributes
    ----------
    num_points : int
        Surfels per cloud fed to the encoder (farthest-point order).
    layers : tuple of LayerConfig
        The E2PN blocks.
    descriptor_channels : int
        Channels of each of the 12 per-anchor descriptors after pooling.
    kernel_ratio : float
        Position kernel points sit at ``kernel_ratio * radius`` along the 12 vertices (plus one at
        the centre).
    sigma_ratio : float
        Position correlation width ``sigma = sigma_ratio * radius**2``.
    normal_sigma : float
        Normal correlation width (squared chord between unit vectors).
    normal_branch : bool
        Add the normal-kernel branch to every block.
    confidence_weighting : bool
        Weight every surfel by its confidence ``1 - eps`` (False: by validity only, 1 or 0;
        the ablation "without the confidence weighting").
    oriented_normals : bool
        False: a normal and its negative are treated alike (sensor-facing orientation flips
        between scans on thin structures).
    pool_xyz : bool
        Give the pooling layer the stabiliser-invariant coordinate ``v_a . x`` per anchor.
    attention : bool
        Cross-attention between the two clouds' anchors (False: the plain descriptor
        correlation, :class:`~surfelcore.nn.DescriptorCorrelation`; the ablation "without
        attention", group head only).
    attention_channels : int
        Width of the query/key/value maps.
    head : {"group", "flatten", "correspondence"}
        "group": the equivariant group-correlation head (default); "flatten": the paper's
        flatten-over-anchors MLP, not equivariant, kept for comparison; "correspondence":
        local equivariant features, matches, rotation votes and weighted Procrustes
        (:class:`~surfelcore.nn.CorrespondenceHead`; ``attention`` is then unused).
    head_hidden : int
        Hidden width of the per-anchor residual MLP of the group head.
    flatten_hidden : tuple of int
        Hidden widths of the flatten head's MLP.
    max_residual_angle : float
        Bound on the residual rotation (radians); the covering radius of I is 44 degrees.
    scale_quantile : float
        Common scale ``s``: the larger of the two clouds' quantile of the distance to the
        confidence-weighted centroid.
    leaky_slope : float
        Negative slope of the leaky ReLUs.
    conv_mode : {"dense", "orbit"}
        Implementation of the anchor convolution (same result; "dense" is faster on CPU here).
    corr_level : int
        Correspondence head: the block whose points are matched (0: the first block's,
        ``num_points // stride``); deeper blocks are interpolated back to them.
    corr_channels : int
        Width of the fused per-anchor features of the correspondence head.
    corr_descriptor : int
        Width of its rotation-invariant descriptor.
    corr_top_k : int
        Correspondences kept (mutual dual-softmax maxima first).
    corr_inlier_ratio : float
        Inlier threshold ``tau`` in units of the source level's median point spacing.
    corr_refine_iterations : int
        Rounds of reweighted weighted Procrustes after verification.
    corr_residual : bool
        Learn the in-cell residual rotation of each correspondence.
    corr_plane_iterations : int
        Point-to-plane Gauss-Newton rounds after the Procrustes rounds (no parameters; 3
        chosen on the simulated validation split: median TE 32 -> 9 cm).
    corr_seed_rounds : int
        Reweighted Procrustes rounds on every hypothesis before verification (no parameters).
    """

    num_points: int = 1024
    layers: tuple[LayerConfig, ...] = field(default_factory=_small_layers)
    descriptor_channels: int = 128
    kernel_ratio: float = 0.7
    sigma_ratio: float = 0.5
    normal_sigma: float = 0.7
    normal_branch: bool = True
    confidence_weighting: bool = True
    oriented_normals: bool = False
    pool_xyz: bool = True
    attention: bool = True
    attention_channels: int = 128
    head: str = "group"
    head_hidden: int = 64
    flatten_hidden: tuple[int, ...] = (96, 64)
    max_residual_angle: float = 0.8
    scale_quantile: float = 0.9
    leaky_slope: float = 0.2
    conv_mode: str = "dense"
    corr_level: int = 0
    corr_channels: int = 64
    corr_descriptor: int = 64
    corr_top_k: int = 256
    corr_inlier_ratio: float = 1.0
    corr_refine_iterations: int = 3
    corr_residual: bool = True
    corr_plane_iterations: int = 3
    corr_seed_rounds: int = 0

    def __post_init__(self) -> None:
        layers = tuple(
            layer if isinstance(layer, LayerConfig) else LayerConfig(**layer)
            for layer in self.layers
        )
        object.__setattr__(self, "layers", layers)
        object.__setattr__(self, "flatten_hidden", tuple(int(h) for h in self.flatten_hidden))
        if not layers:
            raise ValueError("ModelConfig.layers must hold at least one LayerConfig")
        if self.normal_branch and any(layer.channels % 2 for layer in layers):
            raise ValueError("with normal_branch, every LayerConfig.channels must be even")
        if self.head not in ("group", "flatten", "correspondence"):
            raise ValueError(
                "ModelConfig.head must be 'group', 'flatten' or 'correspondence', "
                f"got {self.head!r}"
            )
        if self.head == "correspondence":
            self._check_correspondence()
        if not self.attention and self.head == "flatten":
            raise ValueError(
                "ModelConfig.attention=False needs head='group' (the flatten head sees the "
                "target only through the attention)"
            )
        if self.conv_mode not in ("dense", "orbit"):
            raise ValueError(
                f"ModelConfig.conv_mode must be 'dense' or 'orbit', got {self.conv_mode!r}"
            )
        if self.num_points < 1:
            raise ValueError(f"ModelConfig.num_points must be positive, got {self.num_points}")
        if not 0.0 < self.scale_quantile <= 1.0:
            raise ValueError(
                f"ModelConfig.scale_quantile must be in (0, 1], got {self.scale_quantile}"
            )

    def _check_correspondence(self) -> None:
        if not 0 <= self.corr_level < len(self.layers):
            raise ValueError(
                f"ModelConfig.corr_level must be in [0, {len(self.layers) - 1}], "
                f"got {self.corr_level!r}"
            )
        for name in ("corr_channels", "corr_descriptor", "corr_top_k", "corr_refine_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ModelConfig.{name} must be a positive integer, got {value!r}")
        for name in ("corr_plane_iterations", "corr_seed_rounds"):
            p = getattr(self, name)
            if isinstance(p, bool) or not isinstance(p, int) or p < 0:
                raise ValueError(f"ModelConfig.{name} must be an integer >= 0, got {p!r}")
        if not self.corr_inlier_ratio > 0:
            raise ValueError(
                f"ModelConfig.corr_inlier_ratio must be positive, got {self.corr_inlier_ratio!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types only (tuples become lists)."""
        return json.loads(json.dumps(asdict(self)))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        if not isinstance(data, dict):
            raise TypeError(f"config must be a dict, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown ModelConfig keys: {unknown}")
        return cls(**data)

    def digest(self) -> str:
        """SHA-256 of the canonical JSON: identifies the architecture a checkpoint needs.

        Fields added after weights were shipped count only when they differ from their default,
        so the bundled weights keep the digest their model card records."""
        data = self.to_dict()
        for name, default in _ADDED_LATER.items():
            if data[name] == default:
                del data[name]
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()
