"""Cross-attention between the 12 source and the 12 target anchor descriptors."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor, nn

from ..surfels._validation import integer

__all__ = ["AttentionOutput", "CrossAttention", "DescriptorCorrelation", "cross_attention"]


class AttentionOutput(NamedTuple):
    """Result of :func:`cross_attention`.

    Attributes
    ----------
    scores : (B, 12, 12) Tensor
        ``S[a, b] = <q(f_src[a]), k(f_tgt[b])> / sqrt(C)``; rows and columns permute with the
        anchors of source and target.
    attended : (B, 12, C) Tensor
        ``sum_b softmax_b(S)[a, b] v(f_tgt[b])``: follows the source anchors and is invariant to
        a rotation of the target.
    """

    scores: Tensor
    attended: Tensor


def cross_attention(query: Tensor, key: Tensor, value: Tensor) -> AttentionOutput:
    """Single-head scaled dot-product attention of source queries over target keys.

    Parameters
    ----------
    query : (B, 12, C) Tensor
    key, value : (B, 12, C) Tensor

    Returns
    -------
    AttentionOutput
    """
    scores = query @ key.transpose(1, 2) / math.sqrt(query.shape[-1])
    return AttentionOutput(scores, torch.softmax(scores, dim=-1) @ value)


class CrossAttention(nn.Module):
    """Q/K/V linear maps (shared by all anchors) and :func:`cross_attention`.

    Parameters
    ----------
    in_channels : int
    channels : int
        Width of the query, key and value.
    """

    def __init__(self, in_channels: int, channels: int) -> None:
        super().__init__()
        # nn.Linear takes 0 (an empty map, NaN-free but meaningless) and fails on -1 obscurely.
        in_channels = integer(in_channels, "in_channels", 1)
        channels = integer(channels, "channels", 1)
        self.query = nn.Linear(in_channels, channels)
        self.key = nn.Linear(in_channels, channels)
        self.value = nn.Linear(in_channels, channels)

    def forward(self, source: Tensor, target: Tensor) -> AttentionOutput:
        """Attend from source to target.

        Parameters
        ----------
        source, target : (B, 12, C_in) Tensor
            Anchor descriptors from the encoder.

        Returns
        -------
        AttentionOutput
        """
        return cross_attention(self.query(source), self.key(target), self.value(target))


class DescriptorCorrelation(nn.Module):
    """No attention (the ablation of the paper's Table 2): the plain anchor correlation.

    ``S[a, b] = <f_src[a], f_tgt[b]> / sqrt(C)`` with no learnt maps, which the group head still
    needs to score the 60 rotations, and no attended context (zeros: the head's per-anchor MLP
    then sees only the aligned descriptor pair). Equivariant like :class:`CrossAttention`.
    """

    def forward(self, source: Tensor, target: Tensor) -> AttentionOutput:
        """Parameters and returns as :meth:`CrossAttention.forward`."""
        scores = source @ target.transpose(1, 2) / math.sqrt(source.shape[-1])
        return AttentionOutput(scores, torch.zeros_like(source))
