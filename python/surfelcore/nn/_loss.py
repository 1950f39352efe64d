"""Training loss: Huber on transformed source points plus cross-entropy on the 60 scores."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..surfels._validation import boolean, choice, number_in
from ._geometry import ground_truth_poses
from ._group import IcosahedralGroup, nearest_group_element
from ._model import RegistrationOutput, SurfelBatch

__all__ = [
    "LossOutput",
    "RegistrationLoss",
    "huber_point_loss",
    "nearest_neighbours",
    "rotation_labels",
]


class LossOutput(NamedTuple):
    """Scalar loss terms.

    Attributes
    ----------
    total : () Tensor
        ``point + rotation_weight * rotation + residual_weight * residual``.
    point : () Tensor
        Confidence-weighted Huber loss (metres).
    rotation : () Tensor
        Cross-entropy of the 60 rotation scores against the nearest group element.
    residual : () Tensor
        Chordal distance ``||R - R_gt||_F`` of the first hypothesis' rotation (0 to 2*sqrt(2)).
    """

    total: Tensor
    point: Tensor
    rotation: Tensor
    residual: Tensor


@torch.no_grad()
def nearest_neighbours(queries: Tensor, points: Tensor) -> Tensor:
    """Index of the nearest point for every query (exact, float64 distances).

    Parameters
    ----------
    queries : (B, N, 3) Tensor
    points : (B, M, 3) Tensor

    Returns
    -------
    (B, N) int64 Tensor
    """
    return torch.cdist(queries.double(), points.double()).argmin(dim=-1)


def rotation_labels(rotation: Tensor, group_rotations: Tensor) -> Tensor:
    """Training label of a ground-truth rotation: ``argmax_r trace(G_r^T R)``.

    Parameters
    ----------
    rotation : (B, 3, 3) Tensor
    group_rotations : (60, 3, 3) Tensor

    Returns
    -------
    (B,) int64 Tensor
    """
    return nearest_group_element(rotation, group_rotations)


def huber_point_loss(
    rotation: Tensor,
    translation: Tensor,
    source: Tensor,
    target: Tensor,
    transformation: Tensor,
    weights: Tensor | None = None,
    delta: float = 0.6,
    kind: str = "huber",
) -> Tensor:
    """Huber distance between predicted source points and their ground-truth correspondences.

    Each source point ``x_i`` is matched to the target point ``y_i`` nearest to ``T_gt x_i``; the
    loss is ``sum_i w_i sum_xyz huber(R x_i + t - y_i, delta) / sum_i w_i``, per pair.

    Parameters
    ----------
    rotation : (B, 3, 3) Tensor
    translation : (B, 3) Tensor
    source : (B, N, 3) Tensor
        Source positions (metres).
    target : (B, M, 3) Tensor
    transformation : (B, 4, 4) Tensor
        Ground truth, ``p_target = T p_source``.
    weights : (B, N) Tensor, optional
        Per-point confidence; all-zero weights give a zero loss, not NaN.
    delta : float
        Huber threshold (metres).
    kind : {"huber", "l1", "l2"}
        The per-coordinate penalty (L1/L2: the ablation of the paper's Table 2).

    Returns
    -------
    (B,) Tensor
    """
    # Checked here too (RegistrationLoss checks its own): kind="Huber" or "L1" fell through to
    # the squared error silently, and a delta <= 0 or NaN was torch's "huber_loss does not
    # support non-positive values for delta".
    kind = choice(kind, "kind", ("huber", "l1", "l2"))
    delta = number_in(delta, "delta", 0.0, low_included=False)
    t_gt = transformation.to(source.dtype)
    gt_points = source @ t_gt[:, :3, :3].transpose(1, 2) + t_gt[:, None, :3, 3]
    index = nearest_neighbours(gt_points, target)
    matched = torch.gather(target, 1, index.unsqueeze(-1).expand(-1, -1, 3))
    predicted = source @ rotation.transpose(1, 2) + translation.unsqueeze(1)
    if kind == "huber":
        per_point = F.huber_loss(predicted, matched, reduction="none", delta=delta).sum(-1)
    elif kind == "l1":
        per_point = (predicted - matched).abs().sum(-1)
    else:  # "l2": squared error, the ablation's L2
        per_point = (predicted - matched).square().sum(-1)
    if weights is None:
        return per_point.mean(dim=1)
    return (weights * per_point).sum(1) / weights.sum(1).clamp_min(1e-6)


class RegistrationLoss(nn.Module):
    """``huber_point_loss`` of the first hypothesis + ``rotation_weight`` x cross-entropy.

    The cross-entropy is needed because the argmax over the 60 scores gets no gradient from the
    point loss.

    Parameters
    ----------
    delta : float
        Huber threshold in metres (the paper's 0.6).
    rotation_weight : float
    confidence_weighted : bool
        Weight source points by their confidence.
    point_loss : {"huber", "l1", "l2"}
        Penalty of the point loss.
    residual_weight : float
        Weight of a direct rotation term, the chordal distance of the first hypothesis' rotation
        to the ground truth. The point loss alone is dominated by the translation error (metres
        while the translation is still poor), which leaves the residual rotation within the
        group cell almost untrained; 0 keeps the paper's loss.
    """

    def __init__(
        self,
        delta: float = 0.6,
        rotation_weight: float = 1.0,
        confidence_weighted: bool = True,
        point_loss: str = "huber",
        residual_weight: float = 0.0,
    ) -> None:
        super().__init__()
        # Finite: an infinite weight gave an Inf or NaN total (inf * 0 for a perfect rotation),
        # a NaN or negative rotation_weight passed unchecked; an infinite delta is no Huber
        # loss (plain L2 / 2). Bool is refused (True read as 1).
        self.residual_weight = number_in(residual_weight, "residual_weight", 0.0)
        self.delta = number_in(delta, "delta", 0.0, low_included=False)
        self.point_loss = choice(point_loss, "point_loss", ("huber", "l1", "l2"))
        self.rotation_weight = number_in(rotation_weight, "rotation_weight", 0.0)
        self.confidence_weighted = boolean(confidence_weighted, "confidence_weighted")
        self.group = IcosahedralGroup()

    def forward(
        self,
        output: RegistrationOutput,
        source: SurfelBatch,
        target: SurfelBatch,
        transformation: Tensor,
    ) -> LossOutput:
        """Mean loss over the batch.

        Parameters
        ----------
        output : RegistrationOutput
            The network's output; the point loss uses its first hypothesis.
        source, target : SurfelBatch
            The pair the output was computed from (metres).
        transformation : (B, 4, 4) Tensor
            Ground truth, ``p_target = T p_source``.

        Returns
        -------
        LossOutput
        """
        batch = len(output.rotation)
        transformation = ground_truth_poses(transformation, batch)
        for name, value in (("source", source), ("target", target)):
            if len(value.positions) != batch:  # torch's gather or cross-entropy error before
                raise ValueError(
                    f"{name} must hold the output's {batch} clouds, got {len(value.positions)}"
                )
        weights = source.weights if self.confidence_weighted else None
        point = huber_point_loss(
            output.rotation[:, 0],
            output.translation[:, 0],
            source.positions,
            target.positions,
            transformation,
            weights,
            self.delta,
            self.point_loss,
        ).mean()
        gt_rotation = transformation[:, :3, :3].to(output.rotation.dtype)
        ce = F.cross_entropy(
            output.rotation_scores, rotation_labels(gt_rotation, self.group.rotations)
        )
        residual = (output.rotation[:, 0] - gt_rotation).flatten(1).norm(dim=1).mean()
        total = point + self.rotation_weight * ce + self.residual_weight * residual
        return LossOutput(total, point, ce, residual)
