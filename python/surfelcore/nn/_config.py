"""The architecture configuration: the one source of the network's defaults.

A :class:`ModelConfig` is frozen, JSON round-trippable and saved beside every checkpoint, so a set
of weights always rebuilds the architecture it was trained with.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from ..surfels._validation import boolean, integer, number_in

__all__ = ["LayerConfig", "ModelConfig"]

# Sane ranges of every field (inclusive): a config comes from a checkpoint's file, and an
# absurd one (attention_channels=60000) made building the network allocate 14 GB before the
# weights were compared. Each is far beyond any architecture this package trains (the small
# configuration's largest width is 128).
_INT_RANGES: dict[str, tuple[int, int]] = {
    "channels": (1, 1024),
    "stride": (1, 64),
    "neighbours": (1, 512),
    "num_points": (1, 65536),
    "descriptor_channels": (1, 1024),
    "attention_channels": (1, 1024),
    "head_hidden": (1, 1024),
    "flatten_hidden": (1, 4096),
    # The correspondence head's: a checkpoint's corr_refine_iterations = 10**12 hung predict,
    # corr_channels = 10**6 meant 2e12 parameters (the defaults: 64, 64, 256, 3, 3, 0).
    "corr_channels": (1, 1024),
    "corr_descriptor": (1, 1024),
    "corr_top_k": (1, 65536),
    "corr_refine_iterations": (1, 64),
    "corr_plane_iterations": (0, 64),
    "corr_seed_rounds": (0, 16),
}
_FLOAT_RANGES: dict[str, tuple[float, float]] = {  # (low, high]: low excluded
    "radius": (0.0, 100.0),
    "kernel_ratio": (0.0, 10.0),
    "sigma_ratio": (0.0, 10.0),
    "normal_sigma": (0.0, 4.0),
    "max_residual_angle": (0.0, 3.141592653589793),
    "scale_quantile": (0.0, 1.0),
}
_MAX_LAYERS = 16
_MAX_FLATTEN_LAYERS = 8


def _check_int(owner: str, name: str, value: object, bounds: tuple[int, int]) -> int:
    """``value`` as a Python int (a NumPy integer would pass and then break the JSON of
    to_dict, digest and save_model): the package's :func:`integer` check, naming
    ``owner.name``."""
    return integer(value, f"{owner}.{name}", *bounds)


def _check_float(owner: str, name: str, value: object, bounds: tuple[float, float]) -> float:
    """``value`` as a Python float in ``(low, high]`` (see :func:`_check_int`)."""
    return number_in(value, f"{owner}.{name}", *bounds, low_included=False)


def leaky_slope(value: object, name: str = "leaky_slope") -> float:
    """A leaky ReLU slope in [0, 1), ModelConfig's range: the layers' and heads' check (a NaN
    slope gave NaN features silently)."""
    return number_in(value, name, 0.0, 1.0, high_included=False)


def widths(value: object, name: str, *, min_count: int = 0) -> tuple[int, ...]:
    """A sequence of at least ``min_count`` positive integer widths, as a tuple of ints (a
    zero width built an empty layer; a string or a float had ``sum`` or ``nn.Linear`` fail)."""
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        raise TypeError(f"{name} must be a tuple of integers, got {type(value).__name__}")
    if len(value) < min_count:
        raise ValueError(f"{name} must hold at least {min_count} widths, got {len(value)}")
    return tuple(integer(w, f"{name}[{i}]", 1) for i, w in enumerate(value))


def _set(config: object, name: str, value: object) -> None:
    object.__setattr__(config, name, value)  # frozen dataclasses: normalised in __post_init__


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
            _set(
                self, name, _check_int("LayerConfig", name, getattr(self, name), _INT_RANGES[name])
            )
        _set(
            self,
            "radius",
            _check_float("LayerConfig", "radius", self.radius, _FLOAT_RANGES["radius"]),
        )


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
    "corr_context_layers": 0,
    "corr_context_heads": 4,
    "corr_context_keys": 0,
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
    corr_context_layers : int
        Blocks of invariant self- and cross-attention over the two clouds' descriptors before
        matching (:class:`~surfelcore.nn.GeometricContext`; 0: none, as in v2).
    corr_context_heads : int
        Attention heads of those blocks (a divisor of ``corr_descriptor``).
    corr_context_keys : int
        Each surfel attends to this many of each cloud's first (farthest-point) surfels
        (0: to all of them).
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
    corr_context_layers: int = 0
    corr_context_heads: int = 4
    corr_context_keys: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.layers, (list, tuple)) or not 1 <= len(self.layers) <= _MAX_LAYERS:
            raise ValueError(
                f"ModelConfig.layers must hold 1 to {_MAX_LAYERS} LayerConfigs, got "
                f"{self.layers!r:.80}"
            )
        for layer in self.layers:
            if not isinstance(layer, (LayerConfig, dict)):
                raise ValueError(f"ModelConfig.layers entries must be LayerConfigs, got {layer!r}")
        try:
            layers = tuple(
                layer if isinstance(layer, LayerConfig) else LayerConfig(**layer)
                for layer in self.layers
            )
        except TypeError as exc:  # unknown or missing LayerConfig keys
            raise ValueError(f"ModelConfig.layers: {exc}") from None
        object.__setattr__(self, "layers", layers)
        hidden = self.flatten_hidden
        if not isinstance(hidden, (list, tuple)) or len(hidden) > _MAX_FLATTEN_LAYERS:
            raise ValueError(
                f"ModelConfig.flatten_hidden must be at most {_MAX_FLATTEN_LAYERS} widths, got "
                f"{hidden!r:.80}"
            )
        widths = [
            _check_int("ModelConfig", "flatten_hidden", h, _INT_RANGES["flatten_hidden"])
            for h in hidden
        ]
        _set(self, "flatten_hidden", tuple(widths))
        for name in ("num_points", "descriptor_channels", "attention_channels", "head_hidden"):
            _set(
                self, name, _check_int("ModelConfig", name, getattr(self, name), _INT_RANGES[name])
            )
        for name in (
            "kernel_ratio",
            "sigma_ratio",
            "normal_sigma",
            "max_residual_angle",
            "scale_quantile",
        ):
            _set(
                self,
                name,
                _check_float("ModelConfig", name, getattr(self, name), _FLOAT_RANGES[name]),
            )
        _set(self, "leaky_slope", leaky_slope(self.leaky_slope, "ModelConfig.leaky_slope"))
        for name in (
            "normal_branch",
            "confidence_weighting",
            "oriented_normals",
            "pool_xyz",
            "attention",
            "corr_residual",
        ):
            _set(self, name, boolean(getattr(self, name), f"ModelConfig.{name}"))
        if self.normal_branch and any(layer.channels % 2 for layer in layers):
            raise ValueError("with normal_branch, every LayerConfig.channels must be even")
        for name in ("head", "conv_mode"):
            # A str, stored as one: np.array("group") compared equal and passed, and to_dict,
            # digest and save_model then failed ("ndarray is not JSON serializable").
            value = getattr(self, name)
            if not isinstance(value, str):
                raise TypeError(f"ModelConfig.{name} must be a str, got {type(value).__name__}")
            _set(self, name, str(value))
        if self.head not in ("group", "flatten", "correspondence"):
            raise ValueError(
                "ModelConfig.head must be 'group', 'flatten' or 'correspondence', "
                f"got {self.head!r}"
            )
        # Checked whatever the head: the fields are part of every config's JSON and digest.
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

    def _check_correspondence(self) -> None:
        _set(
            self,
            "corr_level",
            _check_int("ModelConfig", "corr_level", self.corr_level, (0, len(self.layers) - 1)),
        )
        # Bounded: a checkpoint's config is untrusted; each block is a module to build, each
        # round a pass over the correspondences.
        for name in (
            "corr_channels",
            "corr_descriptor",
            "corr_top_k",
            "corr_refine_iterations",
            "corr_plane_iterations",
            "corr_seed_rounds",
        ):
            _set(
                self, name, _check_int("ModelConfig", name, getattr(self, name), _INT_RANGES[name])
            )
        for name, bounds in (
            ("corr_context_layers", (0, 16)),
            ("corr_context_heads", (1, 64)),
            ("corr_context_keys", (0, 65536)),
        ):
            _set(self, name, _check_int("ModelConfig", name, getattr(self, name), bounds))
        if self.corr_descriptor % self.corr_context_heads:
            raise ValueError(
                f"ModelConfig.corr_context_heads ({self.corr_context_heads}) must divide "
                f"corr_descriptor ({self.corr_descriptor})"
            )
        _set(
            self,
            "corr_inlier_ratio",
            _check_float("ModelConfig", "corr_inlier_ratio", self.corr_inlier_ratio, (0.0, 100.0)),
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
