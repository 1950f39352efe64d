"""The correspondence head: local equivariant features -> matches -> rotation votes -> Procrustes.

Pipeline (``docs: equivariant-correspondences.md`` section 6), for one level of the encoder:

1. **Per-surfel quotient features** ``F (M, 12, C)``: the level's block output fused with the
   deeper blocks' outputs, interpolated back to the level's points (distance weights are
   rotation invariant, so the fusion keeps the anchor permutation), then a per-anchor MLP.
2. **Invariant descriptor** ``d``: mean and max over the 12 anchors, a small MLP, L2 norm.
3. **Matching**: dual-softmax of the descriptor similarity, mutual maxima first, top K,
   weights ``P_ij * w_i * w_j``.
4. **Rotation per correspondence**: ``score[g] = sum_a <F_src[i, a], F_tgt[j, perm[g, a]]>``
   (cosine over the flattened 12 x C features), softmax over the 60 cells, plus a per-anchor
   residual ``omega = sum_a alpha_a v_{perm[g*, a]}`` (bounded), ``R_ij = exp(omega) G_{g*}``.
5. **Votes and hypotheses**: confidence-weighted votes over the 60 cells; one hypothesis per
   correspondence (``R_ij``, ``t = q_j - R_ij p_i``) and one weighted Kabsch per occupied cell;
   every hypothesis is scored on every correspondence (position within ``tau`` and normals
   within 30 degrees), then the winner is refined by reweighted, differentiable weighted
   Procrustes (``tau`` shrinking from ``2 tau`` to ``tau / 2``: the true matches of two
   independent farthest-point samples lie within about half the spacing).

Everything is exactly equivariant for the 60 group rotations of either cloud: rotating the
source by ``G_h`` gives ``(R G_h^T, t)``, rotating the target gives ``(G_h R, G_h t)``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..config import NETWORK_RESIDUALS as HEAD_RESIDUALS
from ..config import NETWORK_WINDOWS as HEAD_WINDOWS
from ..surfels._validation import boolean, choice, integer, number_in
from ._config import _FLOAT_RANGES, _INT_RANGES, widths
from ._config import leaky_slope as _leaky_slope
from ._context import GeometricContext
from ._decoder import rotation_scores
from ._geometry import bound_rotation_vector, so3_exp
from ._group import IcosahedralGroup
from ._layers import gather_points
from ._levels import interpolate_features, point_spacing, stack_levels
from ._matching import dual_softmax_log_weight, dual_softmax_maxima
from ._solvers import point_to_plane_step, symmetric_normals, weighted_procrustes

__all__ = [
    "CorrespondenceHead",
    "CorrespondenceOutput",
    "InputSurfels",
    "LevelFeatures",
    "anchor_pool",
    "correspondences",
    "head_residual",
    "head_window",
    "joined_matches",
]

_NORMAL_COS = math.cos(math.radians(30.0))
"""Surfel check: a correspondence agrees with a pose when its normals are within 30 degrees."""


class LevelFeatures(NamedTuple):
    """One cloud's per-surfel equivariant features at the matching level.

    Attributes
    ----------
    positions : (B, M, 3) Tensor
        Metres (the first M surfels of the input's farthest-point order).
    normals : (B, M, 3) Tensor
    weights : (B, M) Tensor
        Confidence.
    features : (B, M, 12, C) Tensor
        Quotient features, anchors before channels (rotation by ``g`` permutes the anchor axis).
    descriptors : (B, M, D) Tensor
        Rotation-invariant, unit-norm descriptors.
    inputs : InputSurfels or None
        The cloud's input surfels, whose matches the head's last rounds add
        (:meth:`CorrespondenceHead.upsampled_matches`); None: the matching level's only.
    """

    positions: Tensor
    normals: Tensor
    weights: Tensor
    features: Tensor
    descriptors: Tensor
    inputs: InputSurfels | None = None


class InputSurfels(NamedTuple):
    """A cloud's surfels as the network took them (the matching level is their first M).

    Attributes
    ----------
    positions, normals : (B, N, 3) Tensor
        Metres.
    weights : (B, N) Tensor
    """

    positions: Tensor
    normals: Tensor
    weights: Tensor


class CorrespondenceOutput(NamedTuple):
    """Everything the correspondence head computed for a batch of pairs.

    Attributes
    ----------
    rotation : (B, 3, 3) Tensor
        The network's pose (refined weighted Procrustes), ``p_target = R p_source + t``.
    translation : (B, 3) Tensor
        Metres.
    hypothesis_rotation : (B, H, 3, 3) Tensor
        All hypotheses (K one-point, then 60 per-cell), unrefined.
    hypothesis_translation : (B, H, 3) Tensor
    hypothesis_score : (B, H) Tensor
        Verification score (``-inf`` for cells with fewer than 3 correspondences).
    best : (B,) int64 Tensor
        The hypothesis that was refined.
    votes : (B, 60) Tensor
        ``sum_k w_k p_k(g)``: how strongly the correspondences vote for each cell.
    source_index, target_index : (B, K) int64 Tensor
        The K correspondences, as indices into the level's points.
    match_weight : (B, K) Tensor
        ``P_ij * w_i * w_j`` (differentiable).
    rotation_logits : (B, K, 60) Tensor
        Per-correspondence cell logits.
    correspondence_rotation : (B, K, 3, 3) Tensor
        ``exp(omega) G_{g*}`` per correspondence.
    match_logits : (B, M, N) Tensor
        Scaled descriptor similarity (input of the dual-softmax).
    inlier_threshold : (B,) Tensor
        ``tau`` in metres.
    source, target : LevelFeatures
    procrustes_rotation, procrustes_translation : (B, 3, 3), (B, 3) Tensor
        The pose after the Procrustes rounds, before the point-to-plane rounds (the pose
        loss trains this one: a Gauss-Newton step on early, wrong matches is not a useful
        gradient path).
    upsampled_matches : tuple of Tensor or None
        With both clouds' input surfels: their correspondences ``(p, q, n_p, n_q, weight)``
        (:meth:`CorrespondenceHead.upsampled_matches`), which ``rotation`` was refined on too.
    """

    rotation: Tensor
    translation: Tensor
    hypothesis_rotation: Tensor
    hypothesis_translation: Tensor
    hypothesis_score: Tensor
    best: Tensor
    votes: Tensor
    source_index: Tensor
    target_index: Tensor
    match_weight: Tensor
    rotation_logits: Tensor
    correspondence_rotation: Tensor
    match_logits: Tensor
    inlier_threshold: Tensor
    source: LevelFeatures
    target: LevelFeatures
    procrustes_rotation: Tensor
    procrustes_translation: Tensor
    upsampled_matches: tuple[Tensor, Tensor, Tensor, Tensor, Tensor] | None = None


def head_residual(residual: object, name: str = "residual") -> str:
    """``residual`` checked against ``HEAD_RESIDUALS``, the residuals of the head's
    Gauss-Newton rounds (:meth:`CorrespondenceHead.refine`): a ValueError naming ``name``."""
    return str(choice(residual, name, HEAD_RESIDUALS))


def head_window(window: object, name: str = "window") -> str:
    """``window`` checked against ``HEAD_WINDOWS``, the inlier windows of the head's upsampled
    rounds (:meth:`CorrespondenceHead.forward`): a ValueError naming ``name``."""
    return str(choice(window, name, HEAD_WINDOWS))


def anchor_pool(features: Tensor) -> Tensor:
    """Mean and max over the 12 anchors of ``(..., 12, C)`` features: ``(..., 2C)``, invariant
    to the anchor order (the descriptor MLP's input)."""
    return torch.cat([features.mean(-2), features.amax(-2)], dim=-1)


class CorrespondenceHead(nn.Module):
    """Equivariant matching, per-correspondence rotations, voting and weighted Procrustes.

    Parameters
    ----------
    level_channels : sequence of int
        Channels of the encoder's blocks, from the matching level down to the deepest.
    channels : int
        Width C of the fused per-anchor features.
    descriptor : int
        Width D of the invariant descriptor.
    top_k : int
        Correspondences kept.
    hidden : int
        Hidden width of the per-anchor residual MLP.
    max_angle : float
        Bound on the residual rotation (radians).
    inlier_ratio : float
        ``tau = inlier_ratio * spacing`` (metres) of the source level.
    refine_iterations : int
        Rounds of reweighted Procrustes.
    seed_rounds : int
        Reweighted Procrustes rounds applied to every hypothesis before verification
        (0: verify the raw one-point and per-cell hypotheses).
    plane_iterations : int
        Then rounds of point-to-plane Gauss-Newton on the same correspondences (target
        normals): two scans' farthest-point samples of a surface are offset along it by up to
        half the spacing, which biases point-to-point Procrustes but not the plane distance.
    residual : bool
        Learn the in-cell residual (False: ``R_ij = G_{g*}``).
    leaky_slope : float
    context_layers : int
        Blocks of :class:`~surfelcore.nn.GeometricContext` between the two clouds'
        descriptors before matching (0: none, the v2 architecture).
    context_heads : int
    context_keys : int
        Keys per cloud of the context's attention (0: every surfel).
    """

    def __init__(
        self,
        level_channels: tuple[int, ...],
        channels: int = 64,
        descriptor: int = 64,
        top_k: int = 256,
        hidden: int = 64,
        max_angle: float = 0.8,
        inlier_ratio: float = 1.0,
        refine_iterations: int = 3,
        residual: bool = True,
        plane_iterations: int = 0,
        seed_rounds: int = 0,
        leaky_slope: float = 0.2,
        context_layers: int = 0,
        context_heads: int = 4,
        context_keys: int = 0,
    ) -> None:
        super().__init__()
        # ModelConfig's checks for a head built directly: 0 channels or top_k failed inside
        # torch, a NaN angle or ratio gave NaN poses, 10**12 rounds hung (the round counts keep
        # ModelConfig's bounds).
        level_channels = widths(level_channels, "level_channels", min_count=1)
        channels = integer(channels, "channels", 1)
        descriptor = integer(descriptor, "descriptor", 1)
        hidden = integer(hidden, "hidden", 1)
        residual = boolean(residual, "residual")
        context_layers = integer(context_layers, "context_layers", 0, 16)
        context_heads = integer(context_heads, "context_heads", 1)
        context_keys = integer(context_keys, "context_keys", 0)
        self.group = IcosahedralGroup()
        self.top_k = integer(top_k, "top_k", 1)
        self.max_angle = number_in(
            max_angle, "max_angle", *_FLOAT_RANGES["max_residual_angle"], low_included=False
        )
        self.inlier_ratio = number_in(inlier_ratio, "inlier_ratio", 0.0, low_included=False)
        self.refine_iterations = integer(
            refine_iterations, "refine_iterations", *_INT_RANGES["corr_refine_iterations"]
        )
        self.plane_iterations = integer(
            plane_iterations, "plane_iterations", *_INT_RANGES["corr_plane_iterations"]
        )
        self.seed_rounds = integer(seed_rounds, "seed_rounds", *_INT_RANGES["corr_seed_rounds"])
        self.leaky_slope = _leaky_slope(leaky_slope)
        # Per-anchor (1x1) maps: shared by the 12 anchors, so they commute with the permutation.
        self.fuse = nn.Linear(sum(level_channels), channels)
        self.fuse2 = nn.Linear(channels, channels)
        self.rotation_map = nn.Linear(channels, channels, bias=False)
        self.describe = nn.Linear(2 * channels, descriptor)
        self.describe2 = nn.Linear(descriptor, descriptor)
        # Learnt inverse temperatures of the two softmaxes (log scale, positive by construction).
        self.match_log_scale = nn.Parameter(torch.tensor(math.log(10.0)))
        self.rotation_log_scale = nn.Parameter(torch.tensor(math.log(10.0)))
        self.context = (
            GeometricContext(descriptor, context_layers, context_heads, keys=context_keys or None)
            if context_layers
            else None
        )
        self.residual = None
        if residual:
            # No bias: a constant alpha_a gives omega = alpha sum_a v_a = 0 (the vertices sum
            # to zero), so it could never learn anything.
            out = nn.Linear(hidden, 1, bias=False)
            nn.init.zeros_(out.weight)  # start exactly at the cell rotation
            self.residual = nn.Sequential(
                nn.Linear(2 * channels, hidden), nn.LeakyReLU(leaky_slope), out
            )

    # -- features --------------------------------------------------------------------------

    def level_features(
        self,
        levels: list[tuple[Tensor, Tensor, Tensor, Tensor]],
        metres: Tensor,
        normals: Tensor,
        weights: Tensor,
    ) -> LevelFeatures:
        """Fuse the encoder's levels at the first one's points.

        Parameters
        ----------
        levels : list of (positions, normals, weights, features (B, M_l, C_l, 12))
            :meth:`E2PNEncoder.levels` from the matching level on (normalised positions).
        metres, normals, weights : (B, M, 3), (B, M, 3), (B, M) Tensor
            The matching level's points in metres, their normals and confidences.
        """
        x = stack_levels(levels)  # (B, M, 12, sum C)
        # The product, then the bias: what the fusion computed on the transposed (strided) stack
        # of 0.5.1, so both forms of stack_levels give the same bits (on a contiguous input
        # F.linear would fold the bias into the product and round differently).
        x = F.leaky_relu(x @ self.fuse.weight.T + self.fuse.bias, self.leaky_slope)
        x = F.leaky_relu(self.fuse2(x), self.leaky_slope)  # (B, M, 12, C)
        return LevelFeatures(metres, normals, weights, x, self.describe_pooled(anchor_pool(x)))

    def describe_pooled(self, pooled: Tensor) -> Tensor:
        """Unit invariant descriptors ``(..., D)`` from :func:`anchor_pool` output ``(..., 2C)``."""
        d = self.describe2(F.leaky_relu(self.describe(pooled), self.leaky_slope))
        return F.normalize(d, dim=-1)

    def match_logits(self, source: Tensor, target: Tensor) -> Tensor:
        """Scaled similarity ``(B, M, N)`` of unit descriptors (the dual-softmax input)."""
        # The scale on the source's (M, D) descriptors rather than on the (M, N) product: one
        # (M, N) array less (fresh pages of one cost ~2 ms at 1,024 x 1,024).
        return (source * self.match_log_scale.exp()) @ target.transpose(1, 2)

    def with_context(
        self, source: LevelFeatures, target: LevelFeatures, source_spacing: Tensor | None = None
    ) -> tuple[LevelFeatures, LevelFeatures]:
        """Both clouds' features with their descriptors passed through the context."""
        if self.context is None:
            return source, target
        if source_spacing is None:
            source_spacing = point_spacing(source.positions, source.weights)
        ds, dt = self.context(
            (source.positions, source.normals, source.weights, source.descriptors),
            (target.positions, target.normals, target.weights, target.descriptors),
            source_spacing,
            point_spacing(target.positions, target.weights),
        )
        return source._replace(descriptors=ds), target._replace(descriptors=dt)

    # -- rotation per correspondence -------------------------------------------------------

    def pair_logits(self, source: Tensor, target: Tensor) -> Tensor:
        """Cell logits of feature pairs: ``scale * cos(F_src, P_g F_tgt)`` over the 60 g.

        ``score[g] = sum_a <F_src[a], F_tgt[perm[g, a]]>``: for ``F_tgt = F_src`` rotated by
        ``G_h`` it peaks at ``g = h``.

        Parameters
        ----------
        source, target : (..., 12, C) Tensor

        Returns
        -------
        (..., 60) Tensor
        """
        fs = self.rotation_map(source)
        ft = self.rotation_map(target)
        fs = fs / (fs.flatten(-2).norm(dim=-1)[..., None, None] + 1e-9)
        ft = ft / (ft.flatten(-2).norm(dim=-1)[..., None, None] + 1e-9)
        gram = fs @ ft.transpose(-1, -2)  # (..., 12, 12)
        lead = gram.shape[:-2]
        scores = rotation_scores(gram.reshape(-1, 12, 12), self.group.perm).view(*lead, 60)
        return scores * self.rotation_log_scale.exp()

    def pair_rotation(self, source: Tensor, target: Tensor, cell: Tensor) -> Tensor:
        """``exp(omega) G_cell`` with ``omega = sum_a alpha_a v_{perm[cell, a]}`` (bounded).

        Parameters
        ----------
        source, target : (..., 12, C) Tensor
        cell : (...) int64 Tensor

        Returns
        -------
        (..., 3, 3) Tensor
        """
        group = self.group.rotations.to(source.dtype)[cell]
        if self.residual is None:
            return group
        perm = self.group.perm[cell]  # (..., 12): target anchor of each source anchor
        # target[..., perm[..., a], :] for each anchor a, as one flat row gather: each pair's
        # 12 anchor rows are a block of the flattened target.
        anchors = target.shape[-2]
        block = torch.arange(perm[..., 0].numel(), device=perm.device).view(*perm.shape[:-1], 1)
        aligned = gather_points(
            target.reshape(1, -1, target.shape[-1]), (block * anchors + perm).reshape(1, -1)
        ).view_as(target)
        alpha = self.residual(torch.cat([source, aligned], dim=-1))  # (..., 12, 1)
        directions = self.group.vertices.to(source.dtype)[perm]  # (..., 12, 3)
        omega = bound_rotation_vector((alpha * directions).sum(-2), self.max_angle)
        return so3_exp(omega) @ group

    # -- the pipeline ----------------------------------------------------------------------

    def forward(
        self,
        source: LevelFeatures,
        target: LevelFeatures,
        timings: dict | None = None,
        residual: str = "point_to_plane",
        window: str = "level",
    ) -> CorrespondenceOutput:
        """Match, vote, verify and solve the pose.

        Parameters
        ----------
        source, target : LevelFeatures
        timings : dict, optional
            Receives seconds for "context" (with a context), "matching", "rotation",
            "hypotheses", "procrustes".
        residual : {"point_to_plane", "symmetric"}
            Of the point-to-plane rounds (:meth:`refine`). Training uses "point_to_plane".
        window : {"level", "inputs"}
            The inlier threshold of the upsampled rounds (with ``inputs``): the matching
            level's, or ``inlier_ratio`` times the input surfels' own spacing (:meth:`window`).

        Returns
        -------
        CorrespondenceOutput
        """
        residual, window = head_residual(residual), head_window(window)
        if window == "inputs" and (source.inputs is None or target.inputs is None):
            raise ValueError(
                'window="inputs" needs the input surfels (InputSurfels) of both clouds'
            )
        clock = [time.perf_counter()]

        def tick(name: str) -> None:
            clock.append(time.perf_counter())
            if timings is not None:
                timings[name] = timings.get(name, 0.0) + clock[-1] - clock[-2]

        spacing = point_spacing(source.positions, source.weights)  # (B,)
        if self.context is not None:
            source, target = self.with_context(source, target, spacing)
            tick("context")
        b = source.descriptors.shape[0]
        rows = torch.arange(b, device=source.positions.device)[:, None]
        # 3. matching: dual-softmax, mutual maxima first, top K.
        logits, src_idx, tgt_idx, weight = self._match(
            source.descriptors, target.descriptors, source.weights, target.weights
        )
        k = src_idx.shape[1]
        tick("matching")

        # 4. rotation per correspondence.
        # A flat row gather (index_select) rather than advanced indexing: the same values,
        # ~4x faster for these (K, 12, C) blocks.
        fs = gather_points(source.features, src_idx)  # (B, K, 12, C)
        ft = gather_points(target.features, tgt_idx)
        rot_logits = self.pair_logits(fs, ft)  # (B, K, 60)
        cell = rot_logits.argmax(dim=-1)  # (B, K)
        corr_rot = self.pair_rotation(fs, ft, cell)  # (B, K, 3, 3)
        votes = (weight.unsqueeze(-1) * torch.softmax(rot_logits, dim=-1)).sum(1)  # (B, 60)
        tick("rotation")

        # 5. hypotheses: one per correspondence, one weighted Kabsch per occupied cell.
        p = gather_points(source.positions, src_idx)  # (B, K, 3) metres
        q = gather_points(target.positions, tgt_idx)
        n_p = gather_points(source.normals, src_idx)
        n_q = gather_points(target.normals, tgt_idx)
        one_t = q - (corr_rot @ p.unsqueeze(-1)).squeeze(-1)
        members = F.one_hot(cell, 60).transpose(1, 2).to(weight.dtype)  # (B, 60, K)
        cell_w = members * weight.detach().unsqueeze(1)
        cell_r, cell_t = weighted_procrustes(
            p.unsqueeze(1).expand(b, 60, k, 3), q.unsqueeze(1).expand(b, 60, k, 3), cell_w
        )
        hyp_r = torch.cat([corr_rot, cell_r], dim=1)  # (B, H, 3, 3)
        hyp_t = torch.cat([one_t, cell_t], dim=1)
        tau = self.inlier_ratio * spacing
        with torch.no_grad():
            # Local-to-global seeds: every hypothesis gets reweighted Procrustes rounds on the
            # matches it explains (window 2^r tau shrinking to tau), so a seed whose feature
            # rotation is off by a few degrees (arbitrary, off-group rotations) still lands.
            for r in reversed(range(self.seed_rounds)):
                agree = self._agreement(hyp_r, hyp_t, p, q, n_p, n_q, tau * 2.0**r)
                seeded = weighted_procrustes(
                    p.unsqueeze(1).expand(b, len(agree[0]), k, 3),
                    q.unsqueeze(1).expand(b, len(agree[0]), k, 3),
                    agree * weight.detach().unsqueeze(1),
                )
                # A hypothesis that explains fewer than 3 matches keeps its own pose.
                enough = ((agree > 0).sum(-1) >= 3)[..., None]
                hyp_r = torch.where(enough[..., None], seeded[0], hyp_r)
                hyp_t = torch.where(enough, seeded[1], hyp_t)
            score = self._support(hyp_r, hyp_t, p, q, n_p, n_q, weight, tau)  # (B, H)
            score[:, k:] = torch.where(members.sum(-1) >= 3, score[:, k:], -math.inf)
            best = score.argmax(dim=1)
        tick("hypotheses")

        rot, trans, procrustes = self.refine(
            hyp_r[rows[:, 0], best], hyp_t[rows[:, 0], best], p, q, n_p, n_q, weight, tau, residual
        )
        tick("procrustes")
        upsampled = None
        if source.inputs is not None and target.inputs is not None:
            # The rounds again from that pose, on these matches and those of the input
            # surfels: the matching level's surfels of two scans are two independent samples
            # about a spacing apart, and the fixed point of the rounds on them is off by as
            # much as their offsets average to; the input holds twice the surfels of the
            # same surfaces (descriptors interpolated: no encoder, fusion or context again).
            upsampled = self.upsampled_matches(source, target)
            both = joined_matches([(p, q, n_p, n_q, weight), upsampled])
            up_tau = tau if window == "level" else self.window(source, window)
            rot, trans, _ = self.refine(rot, trans, *both, up_tau, residual)
            tick("upsampled")
        return CorrespondenceOutput(
            rot,
            trans,
            hyp_r,
            hyp_t,
            score,
            best,
            votes,
            src_idx,
            tgt_idx,
            weight,
            rot_logits,
            corr_rot,
            logits,
            tau,
            source,
            target,
            *procrustes,
            upsampled,
        )

    def _match(
        self, source: Tensor, target: Tensor, source_weights: Tensor, target_weights: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Dual-softmax matching of descriptors (B, M, D) and (B, N, D), mutual maxima first,
        the top K: the logits (B, M, N), the source and target indices (B, K) and the weights
        ``P_ij w_i w_j`` (B, K)."""
        rows = torch.arange(source.shape[0], device=source.device)[:, None]
        m = source.shape[1]
        logits = self.match_logits(source, target)
        # P (B, M, N) is never built: its maxima and chosen entries follow from the two
        # softmaxes' normalisers (surfelcore.nn._matching).
        row_lse, col_lse, best_j, back = dual_softmax_maxima(logits)
        with torch.no_grad():
            arange = torch.arange(m, device=best_j.device)
            best_p = dual_softmax_log_weight(
                logits, row_lse, col_lse, arange.expand_as(best_j), best_j
            ).exp()
            mutual = torch.gather(back, 1, best_j) == arange
            key = best_p + mutual.to(best_p.dtype) * 2.0  # mutual ones outrank the rest
            k = min(self.top_k, m)
            src_idx = key.topk(k, dim=1).indices  # (B, K)
            tgt_idx = torch.gather(best_j, 1, src_idx)
        weight = (
            dual_softmax_log_weight(logits, row_lse, col_lse, src_idx, tgt_idx).exp()
            * source_weights[rows, src_idx].clamp_min(0)
            * target_weights[rows, tgt_idx].clamp_min(0)
        )
        return logits, src_idx, tgt_idx, weight

    def upsampled_matches(
        self, source: LevelFeatures, target: LevelFeatures
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Putative correspondences of the two clouds' input surfels (``inputs``), each with
        its level's descriptors (as given: after the context in :meth:`forward`) interpolated
        to it (:func:`interpolate_features`: inverse distances of the 3 nearest level
        surfels, so invariant as they are) and renormalised, matched as :meth:`forward`
        matches the level: ``(p, q, n_p, n_q, weight)``, (B, K, 3) and (B, K)."""
        if source.inputs is None or target.inputs is None:
            raise ValueError("upsampled_matches needs both clouds' inputs (InputSurfels)")
        ins = (source.inputs, target.inputs)
        ds, dt = (
            F.normalize(
                interpolate_features(i.positions, level.positions, level.descriptors), dim=-1
            )
            for i, level in zip(ins, (source, target), strict=True)
        )
        _, src_idx, tgt_idx, weight = self._match(ds, dt, ins[0].weights, ins[1].weights)
        rows = torch.arange(len(src_idx), device=src_idx.device)[:, None]
        return (
            ins[0].positions[rows, src_idx],
            ins[1].positions[rows, tgt_idx],
            ins[0].normals[rows, src_idx],
            ins[1].normals[rows, tgt_idx],
            weight,
        )

    def window(self, source: LevelFeatures, window: str = "level") -> Tensor:
        """The inlier threshold (B,) of rounds on the source's matches: ``inlier_ratio`` times
        the median spacing of its matching level (``"level"``) or of its input surfels
        (``"inputs"``, twice as dense: their own matches lie closer to the truth, and the
        level's window lets near misses of the finer sample pull the fit)."""
        if head_window(window) == "inputs":
            if source.inputs is None:
                raise ValueError('window="inputs" needs the input surfels (InputSurfels)')
            return self.inlier_ratio * point_spacing(source.inputs.positions, source.inputs.weights)
        return self.inlier_ratio * point_spacing(source.positions, source.weights)

    def refine(
        self,
        rot: Tensor,
        trans: Tensor,
        p: Tensor,
        q: Tensor,
        n_p: Tensor,
        n_q: Tensor,
        weight: Tensor,
        tau: Tensor,
        residual: str = "point_to_plane",
    ) -> tuple[Tensor, Tensor, tuple[Tensor, Tensor]]:
        """The winning hypothesis ``(rot, trans)`` (B, 3, 3), (B, 3) refined on the
        correspondences ``p -> q`` (B, K, 3) with normals ``n_p``, ``n_q`` and ``weight`` (B, K).

        Reweighted weighted Procrustes on the inliers, the window shrinking from ``2 tau`` to
        ``tau / 2`` (RoReg and GeoTransformer shrink to ``tau``; at ``tau`` the near-miss
        neighbours a dense sample matches to still bias the fit by about a degree, measured on
        a rigid copy), then the point-to-plane rounds: on the target normals
        (``residual="point_to_plane"``, what the weights were trained with) or on their
        bisectors with the moved source normals (``"symmetric"``, :func:`symmetric_normals`).
        Differentiable in the pose (the inlier weights and the bisectors are not).

        Returns
        -------
        rotation, translation, (the pose after the Procrustes rounds)
        """
        for it in range(self.refine_iterations):
            frac = it / max(1, self.refine_iterations - 1)
            t_it = tau * (2.0 - 1.5 * frac)
            with torch.no_grad():
                inl = self._inlier_weight(rot, trans, p, q, n_p, n_q, t_it)  # (B, K)
            rot, trans = weighted_procrustes(p, q, weight * inl)
        procrustes = (rot, trans)
        symmetric = head_residual(residual) == "symmetric"
        for _ in range(self.plane_iterations):
            with torch.no_grad():
                inl = self._inlier_weight(rot, trans, p, q, n_p, n_q, 0.5 * tau)
            planes = symmetric_normals(rot, n_p, n_q) if symmetric else n_q
            rot, trans = point_to_plane_step(
                rot, trans, p, q, planes, weight * inl, max_shift=0.5 * tau
            )
        return rot, trans, procrustes

    def pool(
        self,
        outputs: Sequence[CorrespondenceOutput],
        residual: str = "point_to_plane",
        window: str = "level",
    ) -> tuple[Tensor, Tensor]:
        """The first output's pose refined (:meth:`refine`, with ``residual``) on the
        correspondences of every output: other farthest-point samples of the same two clouds,
        whose matches are other surfels of the same surfaces (twice the matches at the trained
        density), and their upsampled matches where they have them. The window is the widest
        of their ``tau``, or with ``window="inputs"`` (which needs upsampled matches in every
        output, as :meth:`forward` does) the widest of their input surfels' windows
        (:meth:`window`). Returns rotation (B, 3, 3), translation (B, 3)."""
        if not outputs:
            raise ValueError("outputs must hold at least one CorrespondenceOutput")
        window = head_window(window)
        if window == "inputs" and any(o.upsampled_matches is None for o in outputs):
            # The level's window instead would be a setting the caller did not ask for.
            raise ValueError(
                'window="inputs" needs upsampled matches in every output '
                "(correspond(..., upsample=True))"
            )
        each = [correspondences(o) for o in outputs]
        each += [o.upsampled_matches for o in outputs if o.upsampled_matches is not None]
        p, q, n_p, n_q, weight = joined_matches(each)
        if window == "inputs":
            tau = torch.stack([self.window(o.source, window) for o in outputs]).amax(dim=0)
        else:
            tau = torch.stack([o.inlier_threshold for o in outputs]).amax(dim=0)
        first = outputs[0]
        rotation, translation, _ = self.refine(
            first.rotation, first.translation, p, q, n_p, n_q, weight, tau, residual
        )
        return rotation, translation

    @staticmethod
    def _inlier_weight(
        rot: Tensor, trans: Tensor, p: Tensor, q: Tensor, n_p: Tensor, n_q: Tensor, tau: Tensor
    ) -> Tensor:
        """``(1 - r^2 / tau^2)_+`` times the normal check, for poses (..., 3, 3) vs (B, K)."""
        moved = (rot.unsqueeze(-3) @ p.unsqueeze(-1)).squeeze(-1) + trans.unsqueeze(-2)
        r2 = (moved - q).square().sum(-1)
        shape = (-1,) + (1,) * (r2.dim() - 1)
        soft = (1.0 - r2 / tau.view(shape).square()).clamp_min(0.0)
        n_moved = (rot.unsqueeze(-3) @ n_p.unsqueeze(-1)).squeeze(-1)
        agree = ((n_moved * n_q).sum(-1).abs() >= _NORMAL_COS).to(soft.dtype)  # unoriented
        return soft * agree

    def _support(
        self,
        hyp_r: Tensor,
        hyp_t: Tensor,
        p: Tensor,
        q: Tensor,
        n_p: Tensor,
        n_q: Tensor,
        weight: Tensor,
        tau: Tensor,
    ) -> Tensor:
        """Verification of every hypothesis on every correspondence: (B, H)."""
        return (self._agreement(hyp_r, hyp_t, p, q, n_p, n_q, tau) * weight.unsqueeze(1)).sum(-1)

    @staticmethod
    def _agreement(
        hyp_r: Tensor, hyp_t: Tensor, p: Tensor, q: Tensor, n_p: Tensor, n_q: Tensor, tau: Tensor
    ) -> Tensor:
        """``(1 - r^2 / tau^2)_+`` times the normal check, every hypothesis: (B, H, K)."""
        b = hyp_r.shape[0]
        moved = torch.einsum("bhij,bkj->bhki", hyp_r, p) + hyp_t.unsqueeze(2)
        r2 = (moved - q.unsqueeze(1)).square().sum(-1)  # (B, H, K)
        soft = (1.0 - r2 / tau.view(b, 1, 1).square()).clamp_min(0.0)
        n_moved = torch.einsum("bhij,bkj->bhki", hyp_r, n_p)
        agree = (n_moved * n_q.unsqueeze(1)).sum(-1).abs() >= _NORMAL_COS
        return soft * agree.to(soft.dtype)


def joined_matches(
    sets: Sequence[tuple[Tensor, Tensor, Tensor, Tensor, Tensor]],
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Sets of correspondences ``(p, q, n_p, n_q, weight)`` as one, in the order given (each
    tensor concatenated along the matches)."""
    p, q, n_p, n_q, weight = (torch.cat([m[k] for m in sets], dim=1) for k in range(5))
    return p, q, n_p, n_q, weight


def correspondences(out: CorrespondenceOutput) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The head's putative correspondences: source and target positions (metres) and normals,
    (B, K, 3) each, and their weights (B, K)."""
    rows = torch.arange(out.rotation.shape[0], device=out.rotation.device)[:, None]
    src, tgt = out.source, out.target
    return (
        src.positions[rows, out.source_index],
        tgt.positions[rows, out.target_index],
        src.normals[rows, out.source_index],
        tgt.normals[rows, out.target_index],
        out.match_weight,
    )
