"""Rotation helpers with safe gradients: exponential map, bounded rotation vectors, quaternions."""

from __future__ import annotations

import torch
from torch import Tensor

from ..surfels._validation import number_in
from ._config import _FLOAT_RANGES

__all__ = [
    "bound_rotation_vector",
    "pose_matrix",
    "quaternion_to_matrix",
    "rotation_angle",
    "so3_exp",
]


def floating(value: object, name: str) -> Tensor:
    """``value`` if it is a floating torch.Tensor, else ``TypeError`` naming ``name``: a NumPy
    array was torch's "'numpy.ndarray' object has no attribute ...", an integer tensor its
    "Expected a floating point tensor" or a silent result (nearest_group_element cast the
    group's rotations to integers). A type check only: these run inside the forward pass."""
    if not isinstance(value, Tensor):
        raise TypeError(
            f"{name} must be a floating torch.Tensor, got {type(value).__name__}"
            + (" (torch.as_tensor(x) converts it)" if hasattr(value, "__array__") else "")
        )
    if not value.is_floating_point():
        raise TypeError(f"{name} must be a floating torch.Tensor, got {value.dtype}")
    return value


def _hat(omega: Tensor) -> Tensor:
    x, y, z = omega.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).view(*omega.shape, 3)


def so3_exp(omega: Tensor) -> Tensor:
    """Rotation matrices ``exp([omega]_x)`` (Rodrigues), finite gradients at ``omega = 0``.

    Parameters
    ----------
    omega : (..., 3) Tensor
        Rotation vectors (axis times angle in radians).

    Returns
    -------
    (..., 3, 3) Tensor
    """
    floating(omega, "omega")
    theta2 = omega.square().sum(-1, keepdim=True).unsqueeze(-1)  # (..., 1, 1)
    small = theta2 < 1e-8
    # Evaluate the closed forms only where theta is not tiny; the Taylor series covers the rest
    # (torch.where alone would still propagate NaN gradients from the unused branch).
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = safe2.sqrt()
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / safe2)
    k = _hat(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device)
    return eye + a * k + b * (k @ k)


def bound_rotation_vector(omega: Tensor, max_angle: float) -> Tensor:
    """Smoothly squash rotation vectors to a norm below ``max_angle`` (tanh on the norm).

    Parameters
    ----------
    omega : (..., 3) Tensor
    max_angle : float
        Radians.

    Returns
    -------
    (..., 3) Tensor
        Same direction, norm ``max_angle * tanh(|omega| / max_angle)``.
    """
    floating(omega, "omega")
    # The heads' range (ModelConfig.max_residual_angle): 0 gave zeros, NaN NaN, silently.
    max_angle = number_in(
        max_angle, "max_angle", *_FLOAT_RANGES["max_residual_angle"], low_included=False
    )
    norm = (omega.square().sum(-1, keepdim=True) + 1e-12).sqrt()
    return omega * (max_angle * torch.tanh(norm / max_angle) / norm)


def quaternion_to_matrix(quaternion: Tensor) -> Tensor:
    """Rotation matrices of (not necessarily unit) quaternions ``(w, x, y, z)``.

    Parameters
    ----------
    quaternion : (..., 4) Tensor

    Returns
    -------
    (..., 3, 3) Tensor
    """
    floating(quaternion, "quaternion")
    q = quaternion / (quaternion.square().sum(-1, keepdim=True) + 1e-12).sqrt()
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).view(*q.shape[:-1], 3, 3)  # fmt: skip


def rotation_angle(rotation: Tensor) -> Tensor:
    """Angle (radians) of rotation matrices, via atan2 (stable near 0 and pi).

    Parameters
    ----------
    rotation : (..., 3, 3) Tensor

    Returns
    -------
    (...) Tensor
    """
    floating(rotation, "rotation")
    cos = (rotation.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
    skew = rotation - rotation.transpose(-1, -2)
    sin = 0.5 * torch.stack([skew[..., 2, 1], skew[..., 0, 2], skew[..., 1, 0]], -1).norm(dim=-1)
    return torch.atan2(sin, cos)


def pose_matrix(rotation: Tensor, translation: Tensor) -> Tensor:
    """Homogeneous ``(..., 4, 4)`` poses from ``(..., 3, 3)`` rotations and ``(..., 3)`` shifts."""
    floating(rotation, "rotation")
    floating(translation, "translation")
    top = torch.cat([rotation, translation.unsqueeze(-1)], dim=-1)
    bottom = torch.zeros(*top.shape[:-2], 1, 4, dtype=top.dtype, device=top.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def ground_truth_poses(transformation: object, batch: int) -> Tensor:
    """The losses' ``transformation``: a finite ``(batch, 4, 4)`` Tensor, or TypeError /
    ValueError naming it.

    A NumPy pose (the package's own type for one) was "'numpy.ndarray' object has no attribute
    'to'", an unbatched (4, 4) pose an IndexError, a batch of another size torch's gather or
    cross-entropy error, and a NaN pose a NaN loss."""
    if not isinstance(transformation, Tensor):
        raise TypeError(
            "transformation must be a (B, 4, 4) torch.Tensor, got "
            f"{type(transformation).__name__} (one NumPy pose: torch.as_tensor(T)[None])"
        )
    if tuple(transformation.shape) != (batch, 4, 4):
        raise ValueError(
            f"transformation must have shape ({batch}, 4, 4) (B = the output's batch), got "
            f"{tuple(transformation.shape)}"
        )
    if transformation.is_complex() or not bool(torch.isfinite(transformation).all()):
        raise ValueError("transformation must hold finite real poses")
    return transformation
