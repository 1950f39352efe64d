"""Differentiable pose solvers on weighted correspondences: weighted Procrustes (Kabsch) and a
damped point-to-plane Gauss-Newton step, and the symmetric residual's planes.

The correspondence head (:mod:`._correspondence`) runs them on its matches; they are exactly
equivariant (a rotation of either cloud rotates the pose with it) and train through the pose
loss.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ..surfels._validation import number_in
from ._geometry import so3_exp

__all__ = ["point_to_plane_step", "symmetric_normals", "weighted_procrustes"]


def _finite_or_zero(grad: Tensor) -> Tensor:
    """``grad`` with every problem (leading index) that holds a NaN or inf zeroed."""
    bad = ~torch.isfinite(grad).flatten(-2).all(-1)
    return torch.where(bad[..., None, None], torch.zeros_like(grad), grad)


def weighted_procrustes(
    source: Tensor, target: Tensor, weights: Tensor, eps: float = 1e-9
) -> tuple[Tensor, Tensor]:
    """Weighted Kabsch: ``argmin_{R, t} sum_k w_k |R p_k + t - q_k|^2`` (differentiable).

    The SVD runs in float64 (its gradient is ill-conditioned near repeated singular values);
    all-zero weights fall back to uniform ones rather than NaN, and a problem whose rotation is
    undetermined (collinear points, a single point) passes no gradient through its rotation
    rather than NaN to the whole batch.

    Parameters
    ----------
    source, target : (..., K, 3) Tensor
        Corresponding points ``p_k``, ``q_k``.
    weights : (..., K) Tensor
        Non-negative.

    Returns
    -------
    rotation : (..., 3, 3) Tensor
    translation : (..., 3) Tensor
    """
    if not (source.is_floating_point() and target.is_floating_point()):
        # integer points came back as a truncated non-rotation
        raise TypeError(f"source and target must be floating, got {source.dtype}, {target.dtype}")
    if (
        source.shape != target.shape
        or source.shape[-1:] != (3,)
        or weights.shape != source.shape[:-1]
    ):
        # mismatched batches were broadcast into poses of pairs nobody asked for
        raise ValueError(
            f"weighted_procrustes: source and target must be (..., K, 3) and weights (..., K), "
            f"got {tuple(source.shape)}, {tuple(target.shape)}, {tuple(weights.shape)}"
        )
    dtype = source.dtype
    p, q, w = source.double(), target.double(), weights.double().clamp_min(0.0)
    total = w.sum(-1, keepdim=True)
    w = torch.where(total > eps, w, torch.ones_like(w)) + eps
    w = w / w.sum(-1, keepdim=True)
    p_mean = (w.unsqueeze(-1) * p).sum(-2)
    q_mean = (w.unsqueeze(-1) * q).sum(-2)
    cov = ((p - p_mean.unsqueeze(-2)) * w.unsqueeze(-1)).transpose(-1, -2) @ (
        q - q_mean.unsqueeze(-2)
    )  # sum_k w_k p_k q_k^T = U S V^T
    # A tiny isotropic term keeps a rank-deficient covariance invertible for the forward pass.
    cov = cov + 1e-12 * torch.eye(3, dtype=cov.dtype, device=cov.device)
    if cov.requires_grad:
        # It cannot separate equal singular values (collinear points, a single point), where
        # the SVD's gradient is 0 * inf = NaN and the rotation is not determined: such a
        # problem passes no gradient through its rotation, so one degenerate pair no longer
        # spoils (and skips) a whole batch. Finite gradients pass bit for bit.
        cov.register_hook(_finite_or_zero)
    u, _, vh = torch.linalg.svd(cov)
    v = vh.transpose(-1, -2)
    d = torch.linalg.det(v @ u.transpose(-1, -2))
    fix = torch.ones(*d.shape, 3, dtype=d.dtype, device=d.device)
    fix = torch.cat([fix[..., :2], d.sign().unsqueeze(-1)], dim=-1)
    rotation = (v * fix.unsqueeze(-2)) @ u.transpose(-1, -2)
    translation = q_mean - (rotation @ p_mean.unsqueeze(-1)).squeeze(-1)
    return rotation.to(dtype), translation.to(dtype)


def point_to_plane_step(
    rotation: Tensor,
    translation: Tensor,
    source: Tensor,
    target: Tensor,
    normals: Tensor,
    weights: Tensor,
    damping: float = 1e-6,
    max_angle: float = 0.1,
    max_shift: Tensor | float | None = None,
) -> tuple[Tensor, Tensor]:
    """One damped Gauss-Newton step of ``sum_k w_k (n_k . (R p_k + t - q_k))^2`` (differentiable).

    The update ``x -> exp(omega) (x - c) + c + v`` is taken about the weighted centroid ``c`` of
    the targets, so it is equivariant to rotations of either cloud and well conditioned.

    Parameters
    ----------
    rotation : (B, 3, 3) Tensor
    translation : (B, 3) Tensor
    source, target, normals : (B, K, 3) Tensor
        ``p_k``, ``q_k`` and the (unit, either sign) target normals.
    weights : (B, K) Tensor
    damping : float
        Relative Levenberg term (degenerate geometry, e.g. a corridor, stays finite).
    max_angle : float
        The rotation step is scaled down to at most this (radians): on wrong correspondences
        an undamped step could fling the pose anywhere.
    max_shift : (B,) Tensor or float, optional
        Likewise for the translation step (metres).

    Returns
    -------
    rotation, translation
    """
    # Bounds a caller could get wrong silently: a negative angle flips the step, NaN poisons it.
    number_in(damping, "damping", 0.0)
    number_in(max_angle, "max_angle", 0.0, low_included=False)
    b, k = source.shape[:2]
    if not (
        rotation.shape == (b, 3, 3)
        and translation.shape == (b, 3)
        and source.shape == target.shape == normals.shape == (b, k, 3)
        and weights.shape == (b, k)
    ):
        raise ValueError(
            "point_to_plane_step needs rotation (B, 3, 3), translation (B, 3), source, target "
            f"and normals (B, K, 3), weights (B, K); got {tuple(rotation.shape)}, "
            f"{tuple(translation.shape)}, {tuple(source.shape)}, {tuple(target.shape)}, "
            f"{tuple(normals.shape)}, {tuple(weights.shape)}"
        )
    dtype = source.dtype
    R, t = rotation.double(), translation.double()
    p, q, n, w = source.double(), target.double(), normals.double(), weights.double()
    w = w.clamp_min(0.0)
    c = (w.unsqueeze(-1) * q).sum(1) / w.sum(1, keepdim=True).clamp_min(1e-12)
    x = (R.unsqueeze(1) @ p.unsqueeze(-1)).squeeze(-1) + t.unsqueeze(1) - c.unsqueeze(1)
    r = (n * (x + c.unsqueeze(1) - q)).sum(-1)  # (B, K)
    jac = torch.cat([torch.cross(x, n, dim=-1), n], dim=-1)  # (B, K, 6)
    hess = (jac * w.unsqueeze(-1)).transpose(1, 2) @ jac
    grad = (jac * (w * r).unsqueeze(-1)).sum(1)
    scale = hess.diagonal(dim1=-2, dim2=-1).mean(-1).clamp_min(1e-12)
    eye = torch.eye(6, dtype=hess.dtype, device=hess.device)
    xi = -torch.linalg.solve(hess + (damping * scale)[:, None, None] * eye, grad)
    # Norm bounds (rotation invariant, so the step stays equivariant).
    omega, shift = xi[:, :3], xi[:, 3:]
    omega = omega * (max_angle / omega.norm(dim=-1, keepdim=True).clamp_min(max_angle))
    if max_shift is not None:
        limit = torch.as_tensor(max_shift, dtype=shift.dtype, device=shift.device).reshape(-1, 1)
        shift = shift * (limit / torch.maximum(shift.norm(dim=-1, keepdim=True), limit))
    xi = torch.cat([omega, shift], dim=-1)
    step = so3_exp(xi[:, :3])
    new_r = step @ R
    moved_c = (step @ (t - c).unsqueeze(-1)).squeeze(-1)
    new_t = moved_c + c + xi[:, 3:]
    return new_r.to(dtype), new_t.to(dtype)


def symmetric_normals(rotation: Tensor, source_normals: Tensor, target_normals: Tensor) -> Tensor:
    """Per correspondence the bisector of the moved source normal and the target normal (the
    source normal's sign flipped to the target's side first): the plane of the symmetric
    residual, ``n = (R n_p + n_q) / |R n_p + n_q|`` (B, K, 3), no gradient. Either normal alone
    measures the offset of two samples of a surface along one of its two estimates; the
    bisector averages the two normals' errors (Rusinkiewicz's symmetric objective). It is
    equivariant: rotating either cloud rotates the pose and the bisector with it."""
    moved = (rotation.unsqueeze(1) @ source_normals.unsqueeze(-1)).squeeze(-1)
    sign = torch.where((moved * target_normals).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    # |a + b|^2 = 2 + 2 a.b >= 2 once a.b >= 0: never near zero.
    return F.normalize(moved * sign.to(moved.dtype) + target_normals, dim=-1).detach()
