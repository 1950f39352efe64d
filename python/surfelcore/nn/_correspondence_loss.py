"""Training losses of the correspondence head: descriptor dual-softmax NLL on simulated
correspondences, the per-correspondence rotation cross-entropy and residual, and the pose
Huber loss (the paper's delta, 0.6 m) through the head's weighted Procrustes.
"""

from __future__ import annotations

import math
import numbers
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..surfels._validation import number_in
from ._correspondence import CorrespondenceHead, CorrespondenceOutput
from ._geometry import ground_truth_poses
from ._group import IcosahedralGroup
from ._levels import point_spacing

__all__ = [
    "CorrespondenceLoss",
    "CorrespondenceLossOutput",
    "correspondence_labels",
    "descriptor_targets",
    "dual_softmax_nll",
    "soft_rotation_targets",
]


def soft_rotation_targets(rotation: Tensor, group_rotations: Tensor, sigma: float) -> Tensor:
    """Soft cell labels ``q_g ~ exp(-theta(G_g, R)^2 / sigma^2)`` (the nearest cell can be 44
    degrees away and two cells can nearly tie, so a one-hot label is too sharp).

    Parameters
    ----------
    rotation : (..., 3, 3) Tensor
    group_rotations : (60, 3, 3) Tensor
    sigma : float
        Radians.

    Returns
    -------
    (..., 60) Tensor, rows summing to 1
    """
    if isinstance(sigma, bool) or not isinstance(sigma, numbers.Real) or not sigma > 0:
        raise ValueError(f"sigma must be a positive number of radians, got {sigma!r}")  # 0: NaN
    tr = torch.einsum("gij,...ij->...g", group_rotations.to(rotation.dtype), rotation)
    theta = torch.arccos(((tr - 1.0) / 2.0).clamp(-1.0, 1.0))
    return torch.softmax(-(theta / sigma).square(), dim=-1)


@torch.no_grad()
def correspondence_labels(
    source: Tensor,
    target: Tensor,
    transformation: Tensor,
    positive_radius: Tensor,
    negative_radius: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:
    """Ground-truth matches between two levels' points under the true pose.

    Parameters
    ----------
    source : (B, M, 3) Tensor
    target : (B, N, 3) Tensor
    transformation : (B, 4, 4) Tensor
        ``p_target = T p_source``.
    positive_radius, negative_radius : (B,) Tensor
        Metres: a positive is the mutual nearest target within ``positive_radius``; other
        targets within ``negative_radius`` are neither positive nor negative (neighbours on a
        smooth surface must not be punished).

    Returns
    -------
    match : (B, M) int64 Tensor
        Target index of each source point's nearest neighbour under T.
    positive : (B, M) bool Tensor
    ignore : (B, M, N) bool Tensor
        Near misses to leave out of the descriptor loss' denominators.
    """
    # A batch of 1 was broadcast against 2: every input must have source's batch B.
    if source.dim() != 3 or target.dim() != 3:
        raise ValueError(
            f"correspondence_labels: source and target must be (B, M, 3) and (B, N, 3), got "
            f"{tuple(source.shape)} and {tuple(target.shape)}"
        )
    b, m, n = source.shape[0], source.shape[1], target.shape[1]
    wanted = {
        "source": (source, (b, m, 3)),
        "target": (target, (b, n, 3)),
        "transformation": (transformation, (b, 4, 4)),
        "positive_radius": (positive_radius, (b,)),
        "negative_radius": (negative_radius, (b,)),
    }
    for name, (value, shape) in wanted.items():
        if tuple(value.shape) != shape:
            raise ValueError(
                f"correspondence_labels: {name} must have shape {shape} (B = source's batch), "
                f"got {tuple(value.shape)}"
            )
    T = transformation.to(source.dtype)
    moved = source @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]
    d = torch.cdist(moved.double(), target.double())
    dist, match = d.min(dim=-1)
    back = d.argmin(dim=1)  # (B, N): nearest source of every target
    mutual = torch.gather(back, 1, match) == torch.arange(source.shape[1], device=source.device)
    positive = mutual & (dist < positive_radius.double()[:, None])
    ignore = d < negative_radius.double()[:, None, None]
    ignore.scatter_(2, match.unsqueeze(-1), False)
    return match, positive, ignore


def descriptor_targets(
    source: Tensor,
    target: Tensor,
    target_weights: Tensor,
    transformation: Tensor,
    positive_ratio: float,
    negative_ratio: float,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The descriptor loss' positives: :func:`correspondence_labels` with radii in units of
    the target level's point spacing.

    Returns
    -------
    bi, si, ti : (P,) int64 Tensor
        Batch, source and target index of each positive.
    ignore : (B, M, N) bool Tensor
    """
    spacing = point_spacing(target, target_weights)
    match, positive, ignore = correspondence_labels(
        source, target, transformation, positive_ratio * spacing, negative_ratio * spacing
    )
    bi, si = positive.nonzero(as_tuple=True)
    return bi, si, match[bi, si], ignore


def dual_softmax_nll(logits: Tensor, ignore: Tensor, bi: Tensor, si: Tensor, ti: Tensor) -> Tensor:
    """``-(log row-softmax + log column-softmax)`` at the positives, the near misses in
    ``ignore`` left out of the denominators; mean over the positives (at least one)."""
    masked = logits.masked_fill(ignore, -math.inf)
    row = torch.log_softmax(masked, dim=2)[bi, si, ti]
    col = torch.log_softmax(masked, dim=1)[bi, si, ti]
    return -(row + col).mean()


class CorrespondenceLossOutput(NamedTuple):
    """Scalar loss terms of :class:`CorrespondenceLoss` (and how many positives there were).

    Attributes
    ----------
    total, descriptor, rotation, residual, pose : () Tensor
    positives : int
    """

    total: Tensor
    descriptor: Tensor
    rotation: Tensor
    residual: Tensor
    pose: Tensor
    positives: int


class CorrespondenceLoss(nn.Module):
    """Descriptor dual-softmax NLL + rotation soft cross-entropy + chordal residual + pose Huber.

    Positives: mutual nearest level points under the true pose within
    ``positive_ratio * spacing``; targets within ``negative_ratio * spacing`` of a positive's
    true location are left out of its denominators.

    Parameters
    ----------
    descriptor_weight, rotation_weight, residual_weight, pose_weight : float
    positive_ratio, negative_ratio : float
        In units of the target level's point spacing.
    rotation_sigma : float
        Width (radians) of the soft cell labels.
    delta : float
        Huber threshold of the pose loss (the paper's 0.6 m).
    """

    def __init__(
        self,
        descriptor_weight: float = 1.0,
        rotation_weight: float = 1.0,
        residual_weight: float = 1.0,
        pose_weight: float = 1.0,
        positive_ratio: float = 0.5,
        negative_ratio: float = 1.5,
        rotation_sigma: float = 0.35,
        delta: float = 0.6,
    ) -> None:
        super().__init__()
        # Checked here, not in forward: a NaN or infinite weight gave a NaN total (inf * 0 for a
        # zero term), a zero positive_ratio no positives at all, and a bad sigma or delta failed
        # only in forward (delta in torch's huber_loss); an infinite delta is no Huber loss.
        self.weights = tuple(
            number_in(value, name, 0.0)
            for name, value in (
                ("descriptor_weight", descriptor_weight),
                ("rotation_weight", rotation_weight),
                ("residual_weight", residual_weight),
                ("pose_weight", pose_weight),
            )
        )
        self.positive_ratio = number_in(positive_ratio, "positive_ratio", 0.0, low_included=False)
        self.negative_ratio = number_in(negative_ratio, "negative_ratio", 0.0)
        self.rotation_sigma = number_in(rotation_sigma, "rotation_sigma", 0.0, low_included=False)
        self.delta = number_in(delta, "delta", 0.0, low_included=False)
        self.group = IcosahedralGroup()

    def forward(
        self, head: CorrespondenceHead, output: CorrespondenceOutput, transformation: Tensor
    ) -> CorrespondenceLossOutput:
        """Mean loss over the batch.

        Parameters
        ----------
        head : CorrespondenceHead or SurfelRegNet
            The head that produced ``output`` (its rotation maps score the true matches), or
            the network that holds it (``net.head`` is taken).
        output : CorrespondenceOutput
        transformation : (B, 4, 4) Tensor
            Ground truth ``p_target = T p_source``.
        """
        if not isinstance(head, CorrespondenceHead):
            # the whole network was an AttributeError ("no attribute 'pair_logits'") after
            # the targets were built; another head's, the same
            inner = getattr(head, "head", None)
            if not isinstance(inner, CorrespondenceHead):
                raise TypeError(
                    "head must be the CorrespondenceHead that produced output (net.head of a "
                    f"correspondence network) or that network, got {type(head).__name__}"
                    + (f" with a {type(inner).__name__}" if inner is not None else "")
                )
            head = inner
        src, tgt = output.source, output.target
        dtype = src.positions.dtype
        T = ground_truth_poses(transformation, len(src.positions)).to(dtype)
        bi, si, ti, ignore = descriptor_targets(
            src.positions, tgt.positions, tgt.weights, T, self.positive_ratio, self.negative_ratio
        )
        zero = src.positions.new_zeros(())
        count = len(bi)
        if count:
            descriptor = dual_softmax_nll(output.match_logits, ignore, bi, si, ti)
            fs, ft = src.features[bi, si], tgt.features[bi, ti]
            rot_logits = head.pair_logits(fs, ft)
            targets = soft_rotation_targets(
                T[bi, :3, :3], self.group.rotations, self.rotation_sigma
            )
            rotation = -(targets * torch.log_softmax(rot_logits, dim=-1)).sum(-1).mean()
            # Residual at the predicted cell, where that cell is close enough to be corrected.
            cell = rot_logits.argmax(-1)
            g = self.group.rotations.to(dtype)[cell]
            near = (g * T[bi, :3, :3]).sum((-1, -2)) > 1.0 + 2.0 * math.cos(1.0)  # < 57 deg
            if near.any():
                r = head.pair_rotation(fs[near], ft[near], cell[near])
                residual = (r - T[bi[near], :3, :3]).flatten(1).norm(dim=1).mean()
            else:
                residual = zero
        else:
            descriptor = rotation = residual = zero
        # Pose: Huber of the Procrustes pose on the source level points vs their true place.
        p = src.positions
        truth = p @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]
        rot, trans = output.procrustes_rotation, output.procrustes_translation
        pred = p @ rot.transpose(1, 2) + trans.unsqueeze(1)
        per_point = F.huber_loss(pred, truth, reduction="none", delta=self.delta).sum(-1)
        w = src.weights.clamp_min(0)
        pose = ((w * per_point).sum(1) / w.sum(1).clamp_min(1e-6)).mean()
        wd, wr, wres, wp = self.weights
        total = wd * descriptor + wr * rotation + wres * residual + wp * pose
        return CorrespondenceLossOutput(total, descriptor, rotation, residual, pose, count)
