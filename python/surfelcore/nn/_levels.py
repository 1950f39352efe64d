"""A level's points and features between levels: the median spacing of a farthest-point
sample, and coarse features carried to finer points by inverse-distance interpolation (the
correspondence head's fusion of the encoder's levels and its upsampled matches).

Only distances enter, so every function here commutes with rotations of the cloud (and with
the anchor permutation of equivariant features).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..surfels._validation import integer
from ._layers import flat_index, gather_points, in_core, k_nearest

__all__ = ["interpolate_features", "point_spacing", "stack_levels"]


@torch.no_grad()
def point_spacing(positions: Tensor, weights: Tensor | None = None) -> Tensor:
    """Median nearest-neighbour distance of each cloud (rotation and translation invariant).

    The matching level is a farthest-point sample, so two scans' samples of one surface are
    about this far apart: it sets the inlier threshold and the training positives (a voxel-size
    rule would not follow the subsampling).

    Parameters
    ----------
    positions : (B, M, 3) Tensor
    weights : (B, M) Tensor, optional
        Surfels with zero weight are left out (when any are left).

    Returns
    -------
    (B,) Tensor
    """
    # Each point's two nearest, itself first (or, for a duplicate, its twin: the same 0), with
    # distances from coordinate differences: cdist's |x|^2 + |y|^2 - 2 x.y form loses ~1e-8
    # relative, which would make the threshold (and so the pose) differ between rotated copies.
    if positions.shape[1] < 2 or len(positions) == 0:  # no batch: an empty result, not stack's
        return positions.new_ones(len(positions))
    _, d2 = k_nearest(positions, positions, 2)
    nn_dist = d2[..., 1].to(positions.device).sqrt()  # inf without a finite neighbour
    out = []
    for b in range(len(positions)):
        keep = torch.isfinite(nn_dist[b])
        if weights is not None and (weights[b] > 0).sum() >= 2:
            keep &= weights[b] > 0
        vals = nn_dist[b][keep]
        out.append(vals.median() if len(vals) else nn_dist.new_tensor(1.0))
    return torch.stack(out).clamp_min(1e-6).to(positions.dtype)


@torch.no_grad()
def _interpolation(fine: Tensor, coarse: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """Indices of the k nearest coarse points and normalised inverse-distance weights."""
    # Exact squared distances from differences (cdist's rounding is ~1e-8 at a coincident
    # point, which would break exact equivariance), and a floor well above rounding.
    index, d2 = k_nearest(fine, coarse, min(k, coarse.shape[1]))
    index, d2 = index.to(fine.device), d2.to(fine.device)
    w = 1.0 / (d2 + 1e-4)
    return index, (w / w.sum(-1, keepdim=True)).to(fine.dtype)


def interpolate_features(fine: Tensor, coarse: Tensor, features: Tensor, k: int = 3) -> Tensor:
    """Carry coarse features to finer points by inverse-distance weights of the k nearest.

    Only distances enter, so a rotation of the cloud leaves the weights alone and the anchor
    permutation of the features carries over.

    Parameters
    ----------
    fine : (B, M, 3) Tensor
    coarse : (B, L, 3) Tensor
    features : (B, L, ...) Tensor
    k : int

    Returns
    -------
    (B, M, ...) Tensor
    """
    k = integer(k, "k", 1)  # before _interpolation's clip to L: min(10.5, L) passed as L
    index, w = _interpolation(fine, coarse, k)
    if in_core(features, w):
        rows = features.detach().reshape(*features.shape[:2], 1, -1)
        out = _interpolate_in_core(rows, index, w)
        return out.view(*index.shape[:2], *features.shape[2:])
    picked = gather_points(features, index)  # (B, M, k, ...)
    return (w.view(*w.shape, *([1] * (picked.dim() - 3))) * picked).sum(2)


def _interpolate_in_core(
    rows: Tensor, index: Tensor, w: Tensor, out: Tensor | None = None
) -> Tensor:
    """:func:`interpolate_features` at inference: ``rows`` (B, L, S, C) at ``index`` (B, M, k)
    summed with weights ``w`` (B, M, k) by ``_core.interpolate_rows`` into ``out`` (B * M, S, C;
    last axis contiguous, e.g. a slice of a wider tensor; new when None), which it returns.

    The core sums in torch's order and rounding (bitwise the gathered product) without its
    (B, M, k, S, C) gather and product, whose fresh pages cost more than the sums (three
    interpolations took ~12 ms a cloud, the sums ~1.5).
    """
    from .. import _core

    b, n = rows.shape[:2]
    result = _core.interpolate_rows(
        rows.reshape(b * n, *rows.shape[2:]).contiguous().numpy(),
        flat_index(index, n).reshape(-1, index.shape[-1]).numpy(),
        w.reshape(-1, w.shape[-1]).contiguous().numpy(),
        1,  # the network's one thread (see surfelcore.register)
        None if out is None else out.numpy(),
    )
    return torch.from_numpy(result) if out is None else out


def stack_levels(levels: list[tuple[Tensor, Tensor, Tensor, Tensor]], k: int = 3) -> Tensor:
    """The first level's features and every coarser level's interpolated to its points
    (:func:`interpolate_features`), channels concatenated with anchors first: ``(B, M, 12,
    sum C)``, the fusion's input.

    At inference in the core (:func:`in_core`) each level is written straight into its place
    of one contiguous tensor, the same values as torch's concatenation and transpose (training)
    without their two copies of the whole stack (~9 ms a cloud with the fusion's copy).

    Parameters
    ----------
    levels : list of (positions, normals, weights, features (B, M_l, C_l, 12))
        :meth:`E2PNEncoder.levels` from the first level on.
    k : int
        Coarse neighbours of each fine point.
    """
    fine, first = levels[0][0], levels[0][3]
    if not in_core(first, fine, *(feat for *_, feat in levels[1:])):
        parts = [first]
        for pos, _, _, feat in levels[1:]:
            parts.append(interpolate_features(fine, pos, feat, k))
        return torch.cat(parts, dim=2).transpose(2, 3)
    b, m, c, na = first.shape
    total = sum(level[3].shape[2] for level in levels)
    x = first.new_empty(b, m, na, total)
    x[..., :c].copy_(first.transpose(2, 3))
    flat = x.view(b * m, na, total)
    start = c
    found: dict[tuple, tuple[Tensor, Tensor]] = {}
    for pos, _, _, feat in levels[1:]:
        # A stride-1 block keeps its input's points: one neighbour search for both levels.
        key = (pos.data_ptr(), pos.shape, pos.stride())
        if key not in found:
            found[key] = _interpolation(fine, pos, k)
        index, w = found[key]
        width = feat.shape[2]
        rows = feat.detach().transpose(2, 3)  # (B, L, 12, C): anchors first, as in x
        _interpolate_in_core(rows, index, w, flat[..., start : start + width])
        start += width
    return x
