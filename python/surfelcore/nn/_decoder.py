"""Pose heads: the equivariant group-correlation head and the paper's flatten-MLP head."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..surfels._validation import integer, number_in
from ._attention import AttentionOutput
from ._config import _FLOAT_RANGES, widths
from ._config import leaky_slope as _leaky_slope
from ._geometry import bound_rotation_vector, quaternion_to_matrix, so3_exp
from ._group import IcosahedralGroup

__all__ = [
    "FlattenHead",
    "GroupCorrelationHead",
    "HeadOutput",
    "PairFrame",
    "rotation_scores",
]


class PairFrame(NamedTuple):
    """Where the network's normalised coordinates sit in metres.

    Attributes
    ----------
    source_centroid, target_centroid : (B, 3) Tensor
        Confidence-weighted centroids (metres).
    scale : (B,) Tensor
        Common scale ``s`` of the pair (metres per normalised unit).
    """

    source_centroid: Tensor
    target_centroid: Tensor
    scale: Tensor


class HeadOutput(NamedTuple):
    """Pose hypotheses, best first.

    Attributes
    ----------
    rotation : (B, K, 3, 3) Tensor
    translation : (B, K, 3) Tensor
        Metres; ``p_target = R p_source + t``.
    rotation_index : (B, K) int64 Tensor
        Group element each hypothesis starts from.
    rotation_scores : (B, 60) Tensor
        Logits of the 60 group rotations.
    """

    rotation: Tensor
    translation: Tensor
    rotation_index: Tensor
    rotation_scores: Tensor


def rotation_scores(scores: Tensor, perm: Tensor) -> Tensor:
    """Score of each group rotation: the attention map summed along its permutation matrix.

    ``score[r] = sum_a S[a, perm[r, a]]``. For ``target = G_r source`` it peaks at r; rotating
    the source by h moves the peak to ``r h^-1``, rotating the target moves it to ``h r``.

    Parameters
    ----------
    scores : (B, 12, 12) Tensor
    perm : (60, 12) int64 Tensor

    Returns
    -------
    (B, 60) Tensor
    """
    # S[a, perm[r, a]] as a flat gather of the 144 entries (index_select: the same values as
    # advanced indexing, ~5x faster for a batch of a few hundred), summed over a in order.
    anchors = perm.shape[1]
    flat = (torch.arange(anchors, device=perm.device) * anchors + perm).reshape(-1)
    picked = scores.reshape(len(scores), -1).index_select(1, flat)
    return picked.view(len(scores), *perm.shape).sum(-1)


def _hypotheses(scores: Tensor, top_k: int, rotation_index: Tensor | None) -> Tensor:
    if rotation_index is not None:
        # The shape as given: (B,) was reported as the (B, 1) it became; K = 0 decoded no
        # hypothesis and returned empty poses silently.
        given = tuple(rotation_index.shape)
        if rotation_index.dim() == 1:
            rotation_index = rotation_index.unsqueeze(1)
        if (
            rotation_index.dim() != 2
            or rotation_index.shape[0] != scores.shape[0]
            or rotation_index.shape[1] == 0
        ):
            raise ValueError(
                f"rotation_index must have shape (B,) or (B, K) with B = {scores.shape[0]} and "
                f"K >= 1, got {given}"
            )
        return rotation_index.to(device=scores.device, dtype=torch.long)
    if not 1 <= top_k <= scores.shape[1]:
        raise ValueError(f"top_k must be in [1, {scores.shape[1]}], got {top_k}")
    return scores.topk(top_k, dim=1).indices


def _centroid_translation(rotation: Tensor, frame: PairFrame, residual: Tensor) -> Tensor:
    # t = c_tgt - R c_src + s * residual: rigid motion of the centroids plus a learnt offset.
    moved = (rotation @ frame.source_centroid[:, None, :, None]).squeeze(-1)
    return frame.target_centroid[:, None] - moved + frame.scale[:, None, None] * residual


class GroupCorrelationHead(nn.Module):
    """Equivariant head: group hypotheses from the attention map, per-anchor residuals.

    For hypothesis r, a shared MLP reads every aligned triple
    ``(f_src[a], f_tgt[perm[r, a]], attended[a])`` and gives two scalars ``alpha_a, beta_a``;
    ``omega = sum_a alpha_a v_{perm[r, a]}`` (bounded), ``R = exp(omega) G_r`` and
    ``t = c_tgt - R c_src + s sum_a beta_a v_{perm[r, a]}``. Rotating the source by a group
    element h gives ``(R h^-1, t)``; rotating the target gives ``(h R, h t)``.

    Parameters
    ----------
    channels : int
        Descriptor (and attention value) width C.
    hidden : int
        Hidden width of the per-anchor MLP.
    max_angle : float
        Bound on the residual rotation (radians).
    leaky_slope : float
    """

    def __init__(
        self, channels: int, hidden: int = 64, max_angle: float = 0.8, leaky_slope: float = 0.2
    ) -> None:
        super().__init__()
        channels = integer(channels, "channels", 1)
        hidden = integer(hidden, "hidden", 1)
        self.group = IcosahedralGroup()
        # ModelConfig's range: a NaN or zero bound gave NaN rotations (tanh(x / 0)).
        self.max_angle = number_in(
            max_angle, "max_angle", *_FLOAT_RANGES["max_residual_angle"], low_included=False
        )
        self.leaky_slope = _leaky_slope(leaky_slope)
        self.hidden = nn.Linear(3 * channels, hidden)
        self.out = nn.Linear(hidden, 2)
        # Start exactly at the group hypothesis (no residual) and learn away from it.
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(
        self,
        attention: AttentionOutput,
        source: Tensor,
        target: Tensor,
        frame: PairFrame,
        top_k: int = 1,
        rotation_index: Tensor | None = None,
    ) -> HeadOutput:
        """Pose hypotheses.

        Parameters
        ----------
        attention : AttentionOutput
        source, target : (B, 12, C) Tensor
            Anchor descriptors.
        frame : PairFrame
        top_k : int
            Hypotheses from the best-scoring group rotations.
        rotation_index : (B,) or (B, K) int64 Tensor, optional
            Use these group rotations instead (e.g. the ground-truth label during training).

        Returns
        -------
        HeadOutput
        """
        scores = rotation_scores(attention.scores, self.group.perm)
        index = _hypotheses(scores, top_k, rotation_index)  # (B, K)
        b, k = index.shape
        c = source.shape[-1]
        perm = self.group.perm[index]  # (B, K, 12): target anchor of each source anchor
        aligned = torch.gather(
            target.unsqueeze(1).expand(b, k, 12, c), 2, perm.unsqueeze(-1).expand(b, k, 12, c)
        )
        pair = torch.cat(
            [
                source.unsqueeze(1).expand(b, k, 12, c),
                aligned,
                attention.attended.unsqueeze(1).expand(b, k, 12, attention.attended.shape[-1]),
            ],
            dim=-1,
        )
        ab = self.out(F.leaky_relu(self.hidden(pair), self.leaky_slope))  # (B, K, 12, 2)
        directions = self.group.vertices.to(source.dtype)[perm]  # (B, K, 12, 3)
        omega = bound_rotation_vector((ab[..., :1] * directions).sum(2), self.max_angle)
        rotation = so3_exp(omega) @ self.group.rotations.to(source.dtype)[index]
        translation = _centroid_translation(rotation, frame, (ab[..., 1:] * directions).sum(2))
        return HeadOutput(rotation, translation, index, scores)


class FlattenHead(nn.Module):
    """The paper's head: flatten the anchor descriptors into an MLP -> quaternion, translation.

    Not equivariant (the anchor order is not canonical); kept for comparison. Gives a single
    hypothesis; its ``rotation_index`` is the best group score, reported for information.

    Parameters
    ----------
    channels : int
    hidden : tuple of int
    leaky_slope : float
    """

    def __init__(
        self, channels: int, hidden: tuple[int, ...] = (96, 64), leaky_slope: float = 0.2
    ) -> None:
        super().__init__()
        width = 2 * 12 * integer(channels, "channels", 1)
        hidden = widths(hidden, "hidden")  # a bare int was "'int' object is not iterable"
        leaky_slope = _leaky_slope(leaky_slope)
        self.group = IcosahedralGroup()
        layers: list[nn.Module] = []
        for h in hidden:
            layers += [nn.Linear(width, h), nn.LeakyReLU(leaky_slope)]
            width = h
        final = nn.Linear(width, 7)
        nn.init.zeros_(final.weight)
        with torch.no_grad():  # identity quaternion, zero translation residual
            final.bias.copy_(torch.tensor([1.0, 0, 0, 0, 0, 0, 0]))
        self.mlp = nn.Sequential(*layers, final)

    def forward(
        self,
        attention: AttentionOutput,
        source: Tensor,
        target: Tensor,
        frame: PairFrame,
        top_k: int = 1,
        rotation_index: Tensor | None = None,
    ) -> HeadOutput:
        """One pose hypothesis (``top_k`` and ``rotation_index`` only pick the reported index).

        Parameters and returns as :meth:`GroupCorrelationHead.forward`, with K = 1.
        """
        scores = rotation_scores(attention.scores, self.group.perm)
        index = _hypotheses(scores, top_k, rotation_index)[:, :1]
        out = self.mlp(torch.cat([source, attention.attended], dim=-1).flatten(1))  # (B, 7)
        rotation = quaternion_to_matrix(out[:, None, :4])
        translation = _centroid_translation(rotation, frame, out[:, None, 4:])
        return HeadOutput(rotation, translation, index, scores)
