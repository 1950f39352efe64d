"""SurfelRegNet: shared E2PN encoder, cross-attention and a pose head, for one surfel pair."""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from ..surfels._make import _SEARCH_COORDINATE as _MAX_COORDINATE  # knn_search's bound
from ..surfels._surfels import Surfels
from ..surfels._validation import boolean, integer, number_in
from ..surfels._validation import seed as _seed
from ._attention import CrossAttention, DescriptorCorrelation
from ._config import _FLOAT_RANGES, ModelConfig
from ._correspondence import (
    CorrespondenceHead,
    CorrespondenceOutput,
    InputSurfels,
    LevelFeatures,
    head_residual,
    head_window,
)
from ._decoder import FlattenHead, GroupCorrelationHead, PairFrame
from ._encoder import E2PNEncoder
from ._geometry import pose_matrix
from ._group import IcosahedralGroup, nearest_group_element
from ._layers import farthest_point_order
from ._precision import matmul_dtype

__all__ = [
    "Prediction",
    "RegistrationOutput",
    "SurfelBatch",
    "SurfelRegNet",
    "network_input",
    "pair_frame",
]

#: The dtypes the network runs in (see SurfelRegNet._check_precision).
_DTYPES = (torch.float32, torch.float64)
#: How far a normal's length may be from 1 (float16 batches round to ~1e-3).
_NORMAL_TOLERANCE = 1e-2


def network_input(
    surfels: Surfels, num_points: int, *, ordered: bool = False, seed: int | None = None
) -> Surfels:
    """The surfels the network sees: ``num_points`` of them in farthest-point order.

    More surfels than ``num_points``: the C++ farthest-point sampler picks them (what
    ``make_surfels(num_surfels=num_points)`` does), from the start point ``seed`` draws
    (default ``SurfelConfig.seed``; another seed, another sample). Fewer or equal: all of them
    (whatever valid ``seed``: it is checked either way), reordered by
    :func:`farthest_point_order` from the first one (about 20 ms for 1024), which keeps an order
    that already is a farthest-point order; ``ordered=True`` skips that for input known to be in
    farthest-point order (``make_surfels(num_surfels=...)``, ``farthest_point_sampling``).
    """
    if not isinstance(surfels, Surfels):
        raise TypeError(f"surfels must be a surfelcore.Surfels, got {type(surfels).__name__}")
    if len(surfels) == 0:
        raise ValueError("surfels is empty")
    num_points = integer(num_points, "num_points", 1, 2**63 - 1)  # NumPy ints too
    ordered = boolean(ordered, "ordered")  # "no" was taken as True
    # Checked whether or not it is used: seed="1" or -1 passed with a small cloud and failed
    # with a larger one.
    seed = None if seed is None else _seed(seed)
    if len(surfels) > num_points:
        from ..config import SURFEL_DEFAULTS
        from ..surfels._make import farthest_point_sampling

        # The sampler is sequential (one thread whatever num_threads says).
        start = SURFEL_DEFAULTS.seed if seed is None else seed
        index = farthest_point_sampling(surfels.positions, num_points, seed=start, num_threads=1)
        return surfels.select(index)
    if ordered:
        return surfels
    # Read-only positions (a PreparedTarget's) are copied: torch warned that it "does not
    # support non-writable tensors" on every call, though the order only reads them.
    positions = surfels.positions
    order = farthest_point_order(
        torch.from_numpy(positions if positions.flags.writeable else positions.copy())
    ).numpy()
    return surfels.select(order)


class SurfelBatch(NamedTuple):
    """A batch of surfel clouds as tensors (the network's input).

    Attributes
    ----------
    positions : (B, N, 3) Tensor
        Metres, in farthest-point order (the encoder subsamples by taking prefixes).
    normals : (B, N, 3) Tensor
        Unit normals.
    weights : (B, N) Tensor
        Confidence ``1 - eps`` in [0, 1].
    """

    positions: Tensor
    normals: Tensor
    weights: Tensor

    @classmethod
    def from_surfels(
        cls,
        surfels: Surfels | Sequence[Surfels],
        *,
        num_points: int = ModelConfig.num_points,
        ordered: bool = False,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
        seed: int | None = None,
    ) -> SurfelBatch:
        """Stack one or more :class:`~surfelcore.Surfels` (see :func:`network_input`, which
        ``seed`` goes to).

        The weights are the confidences ``1 - radii``, and 0 for invalid surfels.

        Raises
        ------
        ValueError
            When the clouds end up with different counts (fewer surfels than ``num_points``),
            or a position lies beyond ``dtype``'s range (float16: 65504 m).
        """
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):  # int64 truncated
            raise TypeError(f"dtype must be a floating torch.dtype, got {dtype!r}")
        if dtype.itemsize < 2:  # float8: torch's "isfinite not implemented for Float8_e4m3fn"
            raise TypeError(
                f"dtype must be float16, bfloat16, float32 or float64, got {dtype!r} (float8 "
                "has no arithmetic here)"
            )
        if device is not None:  # "cuda" on a CPU build was torch's AssertionError
            from ._checkpoint import _device

            device = _device(device, "device")
        if isinstance(surfels, Surfels):
            items = [surfels]
        elif isinstance(surfels, Sequence) and all(isinstance(s, Surfels) for s in surfels):
            items = list(surfels)
        else:
            raise TypeError("surfels must be a Surfels or a sequence of Surfels")
        if not items:
            raise ValueError("surfels is an empty sequence")
        picked = [network_input(s, num_points, ordered=ordered, seed=seed) for s in items]
        if len({len(s) for s in picked}) != 1:
            raise ValueError(
                f"surfels have different counts {[len(s) for s in picked]} after sampling to "
                f"{num_points}; batch clouds of equal size"
            )

        def stack(arrays: list[np.ndarray], name: str) -> Tensor:
            values = np.stack(arrays)
            out = torch.as_tensor(values, dtype=dtype, device=device)
            # Surfels are finite, so a non-finite entry is the cast's: 1e5 m came out of
            # dtype=float16 as Inf silently (3.4e38 m of bfloat16 too). Checked on torch's own
            # cast rather than with surfels' ``narrowed``, which knows NumPy dtypes only (no
            # bfloat16); the bits are those torch gave before.
            if torch.finfo(dtype).bits < 8 * values.itemsize and not bool(out.isfinite().all()):
                top = torch.finfo(dtype).max
                raise ValueError(
                    f"surfels.{name}: values beyond the range of dtype={dtype} (|{name}| > "
                    f"{top:.2g}) would come out as Inf; pick a wider dtype or subtract an origin "
                    "near the data first"
                )
            return out

        # Invalid surfels (no plane fitted) carry a fallback normal: give them no weight.
        weights = [s.valid_weights for s in picked]
        return cls(
            stack([s.positions for s in picked], "positions"),
            stack([s.normals for s in picked], "normals"),
            stack(weights, "weights"),
        )

    def check(self, name: str) -> None:
        """Raise ``ValueError``/``TypeError`` naming ``name`` unless the shapes are consistent,
        every value is finite and the weights are confidences in [0, 1].

        Every entry of the network (``forward``, ``correspond``, ``predict``) checks its
        batches so: a NaN position gave a NaN pose, negative weights a pose from nothing."""
        for part in ("positions", "normals", "weights"):
            if not isinstance(getattr(self, part), Tensor):
                raise TypeError(f"{name}.{part} must be a torch.Tensor")
        pos, nrm, w = self
        # B = 0 too: it reached torch.quantile's "input tensor must be non-empty".
        if pos.dim() != 3 or pos.shape[-1] != 3 or 0 in pos.shape[:2]:
            raise ValueError(
                f"{name}.positions must have shape (B, N, 3) with B, N >= 1, got {tuple(pos.shape)}"
            )
        if nrm.shape != pos.shape:
            raise ValueError(
                f"{name}.normals must have shape {tuple(pos.shape)}, got {tuple(nrm.shape)}"
            )
        if w.shape != pos.shape[:2]:
            raise ValueError(
                f"{name}.weights must have shape {tuple(pos.shape[:2])}, got {tuple(w.shape)}"
            )
        if not (pos.is_floating_point() and nrm.dtype == pos.dtype and w.dtype == pos.dtype):
            raise TypeError(f"{name} tensors must share one floating dtype")
        with torch.no_grad():
            if not all(bool(torch.isfinite(t).all()) for t in self):
                raise ValueError(f"{name} must be finite (positions, normals, weights)")
            if bool((pos.abs() > _MAX_COORDINATE).any()):
                # 1e19 m gave a NaN pose: squared distances overflow float32 beyond ~1.8e19
                raise ValueError(
                    f"{name}.positions must lie within {_MAX_COORDINATE:g} m of the origin "
                    "(subtract an origin near the data first)"
                )
            if bool((w < 0).any()) or bool((w > 1).any()):
                raise ValueError(f"{name}.weights must lie in [0, 1] (confidences)")
            # A zero or unscaled normal (a batch built by hand) fed the normal branch features
            # the network never saw, silently; a weightless surfel's normal is not used.
            length = torch.linalg.vector_norm(nrm.double(), dim=-1)
            if bool(((length - 1.0).abs() > _NORMAL_TOLERANCE)[w > 0].any()):
                raise ValueError(
                    f"{name}.normals must be unit vectors where the weight is > 0 (lengths "
                    f"{float(length[w > 0].min()):.3g} to {float(length[w > 0].max()):.3g})"
                )


def _group_indices(value: object) -> Tensor:
    """``rotation_index`` as int64 cells in [0, 60), or TypeError / ValueError naming it: -1
    decoded as cell 59 silently, 60 was an IndexError, 2.7 was truncated to 2."""
    if not isinstance(value, Tensor):
        raise TypeError(f"rotation_index must be an int64 Tensor, got {type(value).__name__}")
    if value.is_floating_point() or value.is_complex() or value.dtype == torch.bool:
        raise TypeError(f"rotation_index must be an integer Tensor, got {value.dtype}")
    if value.numel() and (bool((value < 0).any()) or bool((value >= 60).any())):
        raise ValueError("rotation_index must hold group cells in [0, 60) (the icosahedral group)")
    return value.long()


class RegistrationOutput(NamedTuple):
    """Network output for a batch of pairs, hypotheses best first.

    Attributes
    ----------
    rotation : (B, K, 3, 3) Tensor
    translation : (B, K, 3) Tensor
        Metres; ``p_target = R p_source + t``.
    rotation_index : (B, K) int64 Tensor
        Group rotation each hypothesis starts from.
    rotation_scores : (B, 60) Tensor
        Logits of the 60 icosahedral rotations.
    attention : (B, 12, 12) Tensor
        The source x target anchor attention map.
    """

    rotation: Tensor
    translation: Tensor
    rotation_index: Tensor
    rotation_scores: Tensor
    attention: Tensor

    @property
    def transformation(self) -> Tensor:
        """(B, K, 4, 4) homogeneous poses."""
        return pose_matrix(self.rotation, self.translation)


@dataclass
class Prediction:
    """One pair's prediction as NumPy (see :meth:`SurfelRegNet.predict`).

    Attributes
    ----------
    transformation : (4, 4) float64
        Best hypothesis, ``p_target = T @ p_source``, metres.
    hypotheses : (K, 4, 4) float64
        All hypotheses, best first (K = 1 for the flatten head).
    hypothesis_index : (K,) int64
        Group rotation each hypothesis starts from.
    rotation_scores : (60,) float64
    timings : dict
        Seconds for "encoder", "attention", "decoder".
    """

    transformation: np.ndarray
    hypotheses: np.ndarray
    hypothesis_index: np.ndarray
    rotation_scores: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)


def _as_batch(value: object, name: str) -> SurfelBatch:
    """``value`` (a SurfelBatch, or a plain triple of tensors) as a SurfelBatch, or TypeError
    naming ``name``: None or Surfels were "SurfelBatch() argument after * must be an
    iterable", a pair of tensors "missing 1 required positional argument: 'weights'"."""
    if not (
        isinstance(value, tuple) and len(value) == 3 and all(isinstance(t, Tensor) for t in value)
    ):
        raise TypeError(
            f"{name} must be a SurfelBatch (positions, normals, weights tensors; "
            f"SurfelBatch.from_surfels for Surfels), got {type(value).__name__}"
        )
    return SurfelBatch(*value)


def pair_frame(source: SurfelBatch, target: SurfelBatch, quantile: float = 0.9) -> PairFrame:
    """Confidence-weighted centroids and the common, rotation-invariant scale of each pair.

    ``s = max(q_src, q_tgt)`` where q is the ``quantile`` of the distance to the centroid. All-zero
    confidence falls back to the plain mean; a degenerate cloud gets ``s = 1e-6``.
    """
    # ModelConfig.scale_quantile's range: 1.5 or NaN was torch's unnamed quantile() error, and
    # 0 scaled by the nearest point.
    quantile = number_in(quantile, "quantile", *_FLOAT_RANGES["scale_quantile"], low_included=False)
    # None was an AttributeError ("'NoneType' object has no attribute 'weights'"); the values
    # are the caller's to check (SurfelBatch.check): this runs on every forward
    source, target = _as_batch(source, "source"), _as_batch(target, "target")

    def centroid(batch: SurfelBatch) -> Tensor:
        w = batch.weights.clamp_min(0.0) + 1e-6
        return (w.unsqueeze(-1) * batch.positions).sum(1) / w.sum(1, keepdim=True)

    c_src, c_tgt = centroid(source), centroid(target)
    q_src = torch.quantile((source.positions - c_src[:, None]).norm(dim=-1), quantile, dim=1)
    q_tgt = torch.quantile((target.positions - c_tgt[:, None]).norm(dim=-1), quantile, dim=1)
    return PairFrame(c_src, c_tgt, torch.maximum(q_src, q_tgt).clamp_min(1e-6))


def _normalised(
    source: SurfelBatch, target: SurfelBatch, frame: PairFrame
) -> tuple[Tensor, Tensor]:
    """Both clouds' positions centred on their own centroid and divided by the common scale."""
    xs = (source.positions - frame.source_centroid[:, None]) / frame.scale[:, None, None]
    xt = (target.positions - frame.target_centroid[:, None]) / frame.scale[:, None, None]
    return xs, xt


class SurfelRegNet(nn.Module):
    """SE(3)-equivariant surfel registration network (random weights until loaded).

    ``surfelcore.nn.SurfelRegNet()`` builds the default (small) architecture of e2pn.md
    section 5: an E2PN encoder shared by source and target (1024 surfels -> 12 x 128 anchor
    descriptors), a 12 x 12 cross-attention and the group-correlation head.
    ``ModelConfig(head="correspondence")`` replaces the global path by local matching
    (:class:`~surfelcore.nn.CorrespondenceHead`, see :meth:`correspond`): per-surfel
    equivariant features, matches, rotation votes and a weighted Procrustes pose.

    Parameters
    ----------
    config : ModelConfig, optional
        Architecture; defaults to ``ModelConfig()``. Stored as ``self.config`` and saved with
        the weights.

    Examples
    --------
    >>> import torch
    >>> from surfelcore.nn import SurfelBatch, SurfelRegNet, ModelConfig, LayerConfig
    >>> _ = torch.manual_seed(0)
    >>> cfg = ModelConfig(num_points=64, layers=(LayerConfig(8, 2, 0.4, 16),),
    ...                   descriptor_channels=16, attention_channels=16, head_hidden=8)
    >>> net = SurfelRegNet(cfg).eval()
    >>> x = torch.randn(1, 64, 3)
    >>> n = torch.nn.functional.normalize(torch.randn(1, 64, 3), dim=-1)
    >>> batch = SurfelBatch(x, n, torch.ones(1, 64))
    >>> out = net(batch, batch, top_k=3)
    >>> tuple(out.transformation.shape), tuple(out.rotation_scores.shape)
    ((1, 3, 4, 4), (1, 60))
    """

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        if config is not None and not isinstance(config, ModelConfig):
            raise TypeError(f"config must be a ModelConfig, got {type(config).__name__}")
        self.config = config or ModelConfig()
        c = self.config
        self.group = IcosahedralGroup()
        self.encoder = E2PNEncoder(c)
        if c.head == "correspondence":
            # Local matching replaces the global path: no anchor attention, no pooled head.
            channels = tuple(layer.channels for layer in c.layers[c.corr_level :])
            self.head = CorrespondenceHead(
                channels,
                channels=c.corr_channels,
                descriptor=c.corr_descriptor,
                top_k=c.corr_top_k,
                hidden=c.head_hidden,
                max_angle=c.max_residual_angle,
                inlier_ratio=c.corr_inlier_ratio,
                refine_iterations=c.corr_refine_iterations,
                plane_iterations=c.corr_plane_iterations,
                seed_rounds=c.corr_seed_rounds,
                residual=c.corr_residual,
                leaky_slope=c.leaky_slope,
                context_layers=c.corr_context_layers,
                context_heads=c.corr_context_heads,
                context_keys=c.corr_context_keys,
            )
            return
        self.attention: nn.Module = (
            CrossAttention(c.descriptor_channels, c.attention_channels)
            if c.attention
            else DescriptorCorrelation()
        )
        if c.head == "group":
            if c.attention_channels != c.descriptor_channels:
                raise ValueError("the group head needs attention_channels == descriptor_channels")
            self.head: nn.Module = GroupCorrelationHead(
                c.descriptor_channels, c.head_hidden, c.max_residual_angle, c.leaky_slope
            )
        else:
            if c.attention_channels != c.descriptor_channels:
                raise ValueError("the flatten head needs attention_channels == descriptor_channels")
            self.head = FlattenHead(c.descriptor_channels, c.flatten_hidden, c.leaky_slope)

    def frame(self, source: SurfelBatch, target: SurfelBatch) -> PairFrame:
        """:func:`pair_frame` with the configured quantile."""
        return pair_frame(source, target, self.config.scale_quantile)

    def encode(
        self,
        source: SurfelBatch,
        target: SurfelBatch,
        frame: PairFrame,
        precision: str = "float32",
    ) -> tuple[Tensor, Tensor]:
        """Anchor descriptors of both clouds, each ``(B, 12, C)``.

        Both clouds are centred on their own centroid, divided by the common scale, and run
        through the shared encoder as one batch when their sizes match. ``precision``: see
        :meth:`level_features`.
        """
        dtype = matmul_dtype(precision)
        xs, xt = _normalised(source, target, frame)
        if xs.shape == xt.shape:
            both = self.encoder(
                torch.cat([xs, xt]),
                torch.cat([source.normals, target.normals]),
                torch.cat([source.weights, target.weights]),
                dtype,
            )
            return both[: len(xs)], both[len(xs) :]
        return (
            self.encoder(xs, source.normals, source.weights, dtype),
            self.encoder(xt, target.normals, target.weights, dtype),
        )

    def level_features(
        self,
        source: SurfelBatch,
        target: SurfelBatch,
        frame: PairFrame,
        workers: int = 1,
        precision: str = "float32",
        upsample: bool = False,
    ) -> tuple[LevelFeatures, LevelFeatures]:
        """Per-surfel equivariant features of both clouds at ``config.corr_level``.

        Both clouds are normalised as in :meth:`encode` (the shared frame and scale) and run
        through :meth:`E2PNEncoder.levels`; positions come back in metres. Each cloud is its
        own encoder pass (one batch of two takes as long as two of one: the time is in matrix
        products), so ``workers=2`` runs the two passes on two Python threads, each with the
        caller's torch thread count: the same operations on the same shapes, so the features
        are bitwise those of ``workers=1``.

        ``precision`` ("float32", "bfloat16" or "auto": bfloat16 where the CPU multiplies it on
        AMX tiles, :func:`native_bfloat16`) is the dtype of the anchor convolutions' products
        at inference for float32 input; everything else stays float32. bfloat16 keeps 8 bits
        of mantissa: the features move by ~1e-2 relative and the pose by a few hundredths of
        a degree, in exchange for ~40 % of the encoder's time on such a CPU.

        ``upsample`` attaches each cloud's input surfels (metres) as its result's ``inputs``,
        which the head then also matches (:meth:`CorrespondenceHead.upsampled_matches`).
        """
        workers = integer(workers, "workers", 1, 2)
        upsample = boolean(upsample, "upsample")
        dtype = matmul_dtype(precision)
        level = self.config.corr_level
        clouds = tuple(zip(_normalised(source, target, frame), (source, target), strict=True))

        def features(x: Tensor, batch: SurfelBatch) -> LevelFeatures:
            levels = self.encoder.levels(x, batch.normals, batch.weights, dtype)[level:]
            m = levels[0][0].shape[1]
            out = self.head.level_features(
                levels, batch.positions[:, :m], batch.normals[:, :m], batch.weights[:, :m]
            )
            if not upsample:
                return out
            return out._replace(inputs=InputSurfels(batch.positions, batch.normals, batch.weights))

        if workers <= 1:
            src, tgt = (features(*cloud) for cloud in clouds)
            return src, tgt
        # Torch's thread count and grad mode are per thread: hand the caller's to the workers.
        threads, grad = torch.get_num_threads(), torch.is_grad_enabled()

        def in_worker(cloud: tuple[Tensor, SurfelBatch]) -> LevelFeatures:
            torch.set_num_threads(threads)
            with torch.set_grad_enabled(grad):
                return features(*cloud)

        with ThreadPoolExecutor(max_workers=2) as pool:
            src, tgt = pool.map(in_worker, clouds)
        return src, tgt

    def correspond(
        self,
        source: SurfelBatch,
        target: SurfelBatch,
        timings: dict | None = None,
        workers: int = 1,
        precision: str = "float32",
        upsample: bool = False,
        residual: str = "point_to_plane",
        window: str = "level",
    ) -> CorrespondenceOutput:
        """The correspondence head's full output (``head="correspondence"`` only).

        Parameters
        ----------
        source, target : SurfelBatch
        timings : dict, optional
            Receives seconds per stage: "encoder" (levels and fusion), "matching",
            "rotation", "hypotheses", "procrustes".
        workers : int
            Python threads for the two clouds' encoder passes (see :meth:`level_features`).
        precision : {"float32", "bfloat16", "auto"}
            Of the encoder's convolution products (see :meth:`level_features`).
        upsample : bool
            Refine the pose on the matches of the input surfels too (:meth:`level_features`,
            :meth:`CorrespondenceHead.forward`); timed as "upsampled".
        residual : {"point_to_plane", "symmetric"}
            Of the head's Gauss-Newton rounds (:meth:`CorrespondenceHead.refine`).
        window : {"level", "inputs"}
            Inlier threshold of the upsampled rounds (:meth:`CorrespondenceHead.window`).

        Returns
        -------
        CorrespondenceOutput
        """
        if self.config.head != "correspondence":
            raise ValueError(
                f"correspond needs ModelConfig(head='correspondence'), not {self.config.head!r}"
            )
        if timings is not None and not isinstance(timings, dict):  # list: "no attribute 'get'"
            raise TypeError(f"timings must be a dict or None, got {type(timings).__name__}")
        source, target = self._checked_pair(source, target)
        t0 = time.perf_counter()
        frame = self.frame(source, target)
        f_src, f_tgt = self.level_features(source, target, frame, workers, precision, upsample)
        if timings is not None:
            timings["encoder"] = timings.get("encoder", 0.0) + time.perf_counter() - t0
        return self.head(f_src, f_tgt, timings, residual, window)

    def _correspondence_output(self, out: CorrespondenceOutput, top_k: int) -> RegistrationOutput:
        """The head's pose first, then the best-verified other hypotheses, as RegistrationOutput."""
        k = min(top_k, out.hypothesis_score.shape[1] + 1)  # top_k: checked by both callers
        rest = out.hypothesis_score.topk(k - 1, dim=1).indices if k > 1 else None
        rows = torch.arange(len(rest) if rest is not None else 0, device=out.rotation.device)
        rows = rows[:, None]
        rotation, translation = out.rotation.unsqueeze(1), out.translation.unsqueeze(1)
        if rest is not None:
            rotation = torch.cat([rotation, out.hypothesis_rotation[rows, rest]], dim=1)
            translation = torch.cat([translation, out.hypothesis_translation[rows, rest]], dim=1)
        index = nearest_group_element(rotation, self.group.rotations)
        # Log votes as the 60 scores: the cells the correspondences agree on.
        scores = out.votes.clamp_min(1e-12).log()
        attention = out.votes.new_zeros(len(out.votes), 12, 12)
        return RegistrationOutput(rotation, translation, index, scores, attention)

    def _check_precision(self) -> None:
        """``TypeError`` unless every floating parameter and buffer is float32 or float64.

        ``model.half()`` (or bfloat16) crashed inside torch.quantile (no half kernel), and past
        it float16 gave a NaN pose: the geometry (squared distances, Procrustes, the group
        head's exponential map) needs float32's range and mantissa."""
        for tensor in itertools.chain(self.parameters(), self.buffers()):
            if tensor.is_floating_point() and tensor.dtype not in _DTYPES:
                raise TypeError(
                    f"SurfelRegNet runs in float32 or float64, but its weights are {tensor.dtype} "
                    "(model.half() or .to(torch.bfloat16)): convert back with model.float(); "
                    "for bfloat16 products use predict(..., precision='bfloat16')"
                )

    def _checked_pair(
        self, source: SurfelBatch, target: SurfelBatch
    ) -> tuple[SurfelBatch, SurfelBatch]:
        """Both batches checked (named), of one batch size, with the configured weights."""
        self._check_precision()
        source, target = _as_batch(source, "source"), _as_batch(target, "target")
        source.check("source")
        target.check("target")
        weights = next(self.parameters()).dtype
        for name, batch in (("source", source), ("target", target)):
            if batch.positions.dtype not in _DTYPES:  # a torch.quantile crash, as for the model
                raise TypeError(
                    f"{name} must be float32 or float64 like the model's weights, got "
                    f"{batch.positions.dtype}"
                )
            if batch.positions.dtype != weights:  # torch's "expected scalar type Float ..."
                raise TypeError(
                    f"{name} must be {weights} like the model's weights, got "
                    f"{batch.positions.dtype} (convert the batch, or the model with "
                    "model.to(dtype))"
                )
        source, target = self._weighted(source), self._weighted(target)
        if source.positions.shape[0] != target.positions.shape[0]:
            raise ValueError("source and target must have the same batch size")
        return source, target

    def _weighted(self, batch: SurfelBatch) -> SurfelBatch:
        """The batch with the weights the configuration asks for."""
        if self.config.confidence_weighting:
            return batch
        return batch._replace(weights=(batch.weights > 0).to(batch.weights.dtype))

    def forward(
        self,
        source: SurfelBatch,
        target: SurfelBatch,
        *,
        top_k: int = 1,
        rotation_index: Tensor | None = None,
    ) -> RegistrationOutput:
        """Pose hypotheses for a batch of pairs.

        Parameters
        ----------
        source, target : SurfelBatch
            Same batch size B; point counts may differ.
        top_k : int
            Hypotheses from the best-scoring group rotations (group head).
        rotation_index : (B,) or (B, K) int64 Tensor, optional
            Decode these group rotations instead (e.g. ground-truth labels while training);
            group and flatten heads only (``head="correspondence"``: ``ValueError``).

        Returns
        -------
        RegistrationOutput
        """
        # predict's check: 0 became 1 and 3.9 became 3 here, 2.5 a torch error from topk
        top_k = integer(top_k, "top_k", 1, 2**63 - 1)
        if self.config.head == "correspondence":
            # rotation_index (forced group cells) has no meaning for local matching: it was
            # ignored, and the net's own pose came back as the forced cells' decoding.
            if rotation_index is not None:
                raise ValueError(
                    "rotation_index forces group cells, which head='correspondence' does not "
                    "decode (it matches surfels); pass it to a group-head model"
                )
            return self._correspondence_output(self.correspond(source, target), top_k)
        if rotation_index is not None:
            rotation_index = _group_indices(rotation_index)
        source, target = self._checked_pair(source, target)
        frame = self.frame(source, target)
        f_src, f_tgt = self.encode(source, target, frame)
        attention = self.attention(f_src, f_tgt)
        head = self.head(attention, f_src, f_tgt, frame, top_k, rotation_index)
        return RegistrationOutput(*head, attention.scores)

    def _prediction_batch(self, name: str, value: object, param: Tensor) -> SurfelBatch:
        """One cloud of :meth:`predict` as a checked B = 1 batch in the weights' dtype."""
        if isinstance(value, Surfels):
            value = SurfelBatch.from_surfels(
                value, num_points=self.config.num_points, dtype=param.dtype, device=param.device
            )
        elif isinstance(value, tuple) and len(value) == 3:
            value = SurfelBatch(*value)
            value.check(name)
            if value.positions.shape[0] != 1:
                raise ValueError(f"{name} must hold one cloud (B = 1) for predict")
            if any(t.dtype != param.dtype for t in value):
                raise TypeError(
                    f"{name} must be {param.dtype} like the model's weights, got "
                    f"{value.positions.dtype}"
                )
        else:
            raise TypeError(f"{name} must be Surfels or a SurfelBatch, got {type(value).__name__}")
        usable = int((value.weights > 0).sum())
        if usable < 3:  # a pose from one or two points is no pose (it came back finite)
            raise ValueError(
                f"{name} has {usable} surfels with a positive weight: the network needs at least 3"
            )
        if self.config.head == "correspondence":
            # The head matches the surfels of its level (a prefix of the farthest-point order),
            # one match per source surfel: 3 to 5 surfels left 1 or 2 there, and a pose from
            # them came back without error.
            m = value.positions.shape[1]
            for layer in self.config.layers[: self.config.corr_level + 1]:
                m = max(1, m // layer.stride)  # what each block keeps (E2PNBlock)
            matched = int((value.weights[:, :m] > 0).sum())
            if matched < 3:
                raise ValueError(
                    f"{name} has {matched} surfels with a positive weight at the matching level "
                    f"(the first {m} of {value.positions.shape[1]}, corr_level="
                    f"{self.config.corr_level}): the correspondence head needs at least 3 "
                    "matches for a pose"
                )
        return value

    @torch.inference_mode()
    def predict(
        self,
        source: Surfels | SurfelBatch,
        target: Surfels | SurfelBatch,
        *,
        top_k: int = 3,
        workers: int = 1,
        precision: str = "float32",
        samples: Sequence[tuple[Surfels | SurfelBatch, Surfels | SurfelBatch]] = (),
        upsample: bool = False,
        residual: str = "point_to_plane",
        window: str = "level",
    ) -> Prediction:
        """Pose of one pair as float64 NumPy, with per-stage timings.

        Parameters
        ----------
        source, target : Surfels or SurfelBatch (B = 1)
            Surfels are sampled to ``config.num_points`` (:func:`network_input`).
        top_k : int
            Number of rotation hypotheses (clipped to 60; 1 for the flatten head).
        workers : int
            1 or 2: encode the two clouds one after the other or on two Python threads
            (correspondence head; the result is bitwise the same).
        precision : {"float32", "bfloat16", "auto"}
            Of the encoder's convolution products (see :meth:`level_features`).
        samples : sequence of (source, target), optional
            Other samples of the same two clouds (e.g. ``SurfelBatch.from_surfels(s, seed=1)``;
            correspondence head): each is matched too, and the pose is the head's rounds on the
            matches of all of them (:meth:`CorrespondenceHead.pool`), started from the first
            pair's pose. The hypotheses stay the first pair's.
        upsample : bool
            Correspondence head: the pose is refined on the matches of the input surfels too,
            with the matching level's descriptors interpolated to them (:meth:`correspond`).
        residual : {"point_to_plane", "symmetric"}
            Correspondence head: of its Gauss-Newton rounds (:meth:`CorrespondenceHead.refine`);
            "point_to_plane" is what training runs.
        window : {"level", "inputs"}
            Correspondence head with ``upsample``: the inlier threshold of the upsampled rounds,
            the matching level's or the input surfels' (:meth:`CorrespondenceHead.window`).

        Returns
        -------
        Prediction
        """
        matmul_dtype(precision)  # a bad value fails before any work
        self._check_precision()  # before the surfels are cast to the weights' dtype
        param = next(self.parameters())
        batches = [
            self._prediction_batch(n, v, param) for n, v in (("source", source), ("target", target))
        ]
        if not isinstance(samples, Sequence) or isinstance(samples, str):  # None, a generator
            raise TypeError(
                "samples must be a sequence of (source, target) pairs, got "
                f"{type(samples).__name__}"
            )
        extra = []
        for i, pair in enumerate(samples):
            if not (isinstance(pair, tuple | list) and len(pair) == 2):
                raise TypeError(
                    f"samples[{i}] must be a (source, target) pair, got {type(pair).__name__}"
                )
            extra.append(
                tuple(
                    self._prediction_batch(f"samples[{i}] {side}", value, param)
                    for side, value in zip(("source", "target"), pair, strict=True)
                )
            )
        upsample = boolean(upsample, "upsample")
        if extra and self.config.head != "correspondence":
            raise ValueError("samples pools correspondences: it needs head='correspondence'")
        if upsample and self.config.head != "correspondence":
            raise ValueError("upsample refines on correspondences: it needs head='correspondence'")
        residual, window = head_residual(residual), head_window(window)
        if residual != "point_to_plane" and self.config.head != "correspondence":
            raise ValueError(
                "residual is the correspondence head's: it needs head='correspondence'"
            )
        if window != "level" and not upsample:
            raise ValueError(
                'window="inputs" is the upsampled rounds\' window: it needs upsample=True'
            )
        top_k = min(integer(top_k, "top_k", 1, 2**63 - 1), 60)  # 0 became 1; above 60: clipped
        workers = integer(workers, "workers", 1, 2)
        timings: dict[str, float] = {}
        if self.config.head == "correspondence":
            how = (timings, workers, precision, upsample, residual, window)
            out = self.correspond(batches[0], batches[1], *how)
            if extra:
                outs = [out, *(self.correspond(*pair, *how) for pair in extra)]
                t0 = time.perf_counter()
                rotation, translation = self.head.pool(outs, residual, window)
                timings["pooling"] = time.perf_counter() - t0
                out = out._replace(rotation=rotation, translation=translation)
            reg = self._correspondence_output(out, top_k)
            poses = reg.transformation[0].double().cpu().numpy()
            return Prediction(
                transformation=poses[0].copy(),
                hypotheses=poses,
                hypothesis_index=reg.rotation_index[0].cpu().numpy(),
                rotation_scores=reg.rotation_scores[0].double().cpu().numpy(),
                timings=timings,
            )
        src, tgt = (self._weighted(b) for b in batches)
        t0 = time.perf_counter()
        frame = self.frame(src, tgt)
        f_src, f_tgt = self.encode(src, tgt, frame, precision)
        t1 = time.perf_counter()
        attention = self.attention(f_src, f_tgt)
        t2 = time.perf_counter()
        head = self.head(attention, f_src, f_tgt, frame, top_k, None)
        t3 = time.perf_counter()
        timings.update(encoder=t1 - t0, attention=t2 - t1, decoder=t3 - t2)
        poses = pose_matrix(head.rotation, head.translation)[0].double().cpu().numpy()
        return Prediction(
            transformation=poses[0].copy(),
            hypotheses=poses,
            hypothesis_index=head.rotation_index[0].cpu().numpy(),
            rotation_scores=head.rotation_scores[0].double().cpu().numpy(),
            timings=timings,
        )

    def extra_repr(self) -> str:
        return f"head={self.config.head!r}, num_points={self.config.num_points}"
