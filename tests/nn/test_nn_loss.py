"""The training loss: Huber on transformed points, cross-entropy on the rotation scores."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from surfelcore.nn import (
    RegistrationLoss,
    RegistrationOutput,
    SurfelBatch,
    group_tables,
    huber_point_loss,
    nearest_neighbours,
    rotation_labels,
)

from .nn_helpers import random_rotations

T = group_tables()


def rigid(R: np.ndarray, t: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R, t
    return torch.tensor(out, dtype=dtype)


def toy_pair(dtype: torch.dtype, n: int = 50):
    rng = np.random.default_rng(0)
    src = rng.uniform(-2, 2, (n, 3))
    R = random_rotations(1, rng)[0]
    t = np.array([1.0, -0.5, 2.0])
    order = rng.permutation(n)
    tgt = (src @ R.T + t)[order]  # shuffled copy: correspondence of source i is argsort
    return (
        torch.tensor(src, dtype=dtype)[None],
        torch.tensor(tgt, dtype=dtype)[None],
        rigid(R, t, dtype)[None],
        np.argsort(order),
    )


def test_correspondences_and_zero_loss_at_ground_truth(dtype):
    src, tgt, T_gt, expected = toy_pair(dtype)
    moved = src @ T_gt[:, :3, :3].transpose(1, 2) + T_gt[:, None, :3, 3]
    np.testing.assert_array_equal(nearest_neighbours(moved, tgt)[0].numpy(), expected)
    loss = huber_point_loss(T_gt[:, :3, :3], T_gt[:, :3, 3], src, tgt, T_gt)
    assert float(loss.abs().max()) < (1e-9 if dtype == torch.float64 else 1e-9)
    off = huber_point_loss(T_gt[:, :3, :3], T_gt[:, :3, 3] + 0.1, src, tgt, T_gt)
    # Quadratic below delta: 3 components x 0.5 x 0.1^2.
    torch.testing.assert_close(off, torch.full_like(off, 0.015))
    far = huber_point_loss(T_gt[:, :3, :3], T_gt[:, :3, 3] + 2.0, src, tgt, T_gt, delta=0.6)
    torch.testing.assert_close(far, torch.full_like(far, 3 * 0.6 * (2.0 - 0.3)))  # linear part


def test_weighted_loss_and_zero_confidence(dtype):
    src, tgt, T_gt, _ = toy_pair(dtype)
    R = T_gt[:, :3, :3]
    t = T_gt[:, :3, 3] + 0.5
    w = torch.zeros(1, src.shape[1])
    zero = huber_point_loss(R, t.requires_grad_(), src, tgt, T_gt, weights=w)
    zero.sum().backward()
    assert float(zero.detach()) == 0.0 and torch.isfinite(t.grad).all()
    w[0, :10] = 1.0
    part = huber_point_loss(R, t.detach(), src, tgt, T_gt, weights=w)
    full = huber_point_loss(R, t.detach(), src, tgt, T_gt)
    torch.testing.assert_close(part, full)  # a uniform shift costs the same on every point


def test_duplicate_and_isolated_points_stay_finite():
    src = torch.zeros(1, 20, 3)  # all duplicates
    tgt = torch.cat([torch.zeros(1, 19, 3), torch.full((1, 1, 3), 1e4)], dim=1)  # one isolated
    R = torch.eye(3)[None].requires_grad_()
    loss = huber_point_loss(R, torch.zeros(1, 3), src, tgt, torch.eye(4)[None])
    loss.sum().backward()
    assert torch.isfinite(loss).all() and torch.isfinite(R.grad).all()


def test_rotation_labels_pick_the_nearest_group_element(dtype):
    G = torch.tensor(T.rotations, dtype=dtype)
    np.testing.assert_array_equal(rotation_labels(G, G).numpy(), np.arange(60))


def test_registration_loss_combines_both_terms(dtype):
    src, tgt, T_gt, _ = toy_pair(dtype)
    label = int(rotation_labels(T_gt[:, :3, :3], torch.tensor(T.rotations, dtype=dtype)))
    scores = torch.zeros(1, 60)
    scores[0, label] = 30.0
    out = RegistrationOutput(
        T_gt[:, None, :3, :3],
        T_gt[:, None, :3, 3],
        torch.tensor([[label]]),
        scores,
        torch.zeros(1, 12, 12),
    )
    batch_s = SurfelBatch(src, torch.zeros_like(src), torch.ones(1, src.shape[1]))
    batch_t = SurfelBatch(tgt, torch.zeros_like(tgt), torch.ones(1, tgt.shape[1]))
    loss = RegistrationLoss()(out, batch_s, batch_t, T_gt)
    assert float(loss.point) < 1e-9 and float(loss.rotation) < 1e-9
    wrong = out._replace(rotation_scores=torch.zeros(1, 60))
    loss = RegistrationLoss(rotation_weight=2.0)(wrong, batch_s, batch_t, T_gt)
    torch.testing.assert_close(loss.rotation, torch.tensor(float(np.log(60.0))))
    torch.testing.assert_close(loss.total, loss.point + 2.0 * loss.rotation)


def test_l1_and_l2_point_losses_are_the_plain_penalties():
    src, tgt, T_gt, _ = toy_pair(torch.float64)
    R = T_gt[:, :3, :3]
    t = T_gt[:, :3, 3] + torch.tensor(
        [[0.3, 0.0, -2.0]], dtype=torch.float64
    )  # offset (0.3, 0, -2)
    args = (R, t, src, tgt, T_gt)
    assert float(huber_point_loss(*args, kind="l1")) == pytest.approx(2.3)
    assert float(huber_point_loss(*args, kind="l2")) == pytest.approx(0.09 + 4.0)
    huber = 0.5 * 0.09 + 0.6 * (2.0 - 0.3)  # quadratic below delta 0.6, linear above
    assert float(huber_point_loss(*args, kind="huber")) == pytest.approx(huber)
    with pytest.raises(ValueError, match="point_loss"):
        RegistrationLoss(point_loss="l3")


def test_residual_term_is_the_chordal_rotation_error():
    src, tgt, T_gt, _ = toy_pair(torch.float64)
    R_gt = T_gt[:, :3, :3]
    turn = torch.tensor(T.rotations[5], dtype=torch.float64)  # a non-identity group rotation
    out = RegistrationOutput(
        (turn @ R_gt)[:, None],
        T_gt[:, None, :3, 3],
        torch.tensor([[0]]),
        torch.zeros(1, 60, dtype=torch.float64),
        torch.zeros(1, 12, 12),
    )
    batch_s = SurfelBatch(src, torch.zeros_like(src), torch.ones(1, src.shape[1]))
    batch_t = SurfelBatch(tgt, torch.zeros_like(tgt), torch.ones(1, tgt.shape[1]))
    loss = RegistrationLoss(residual_weight=3.0)(out, batch_s, batch_t, T_gt)
    expected = float(torch.linalg.norm(turn - torch.eye(3, dtype=torch.float64)))  # ||(G - I) R||
    assert float(loss.residual) == pytest.approx(expected) and expected > 0.5
    torch.testing.assert_close(loss.total, loss.point + loss.rotation + 3.0 * loss.residual)
    exact = RegistrationLoss()(out._replace(rotation=R_gt[:, None]), batch_s, batch_t, T_gt)
    assert float(exact.residual) < 1e-12
    with pytest.raises(ValueError, match="residual_weight"):
        RegistrationLoss(residual_weight=-1.0)
