"""Cross-attention, rotation scores and the pose heads: how poses follow rotated inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from surfelcore.nn import (
    CrossAttention,
    DescriptorCorrelation,
    FlattenHead,
    GroupCorrelationHead,
    LayerConfig,
    ModelConfig,
    PairFrame,
    SurfelBatch,
    SurfelRegNet,
    bound_rotation_vector,
    group_tables,
    quaternion_to_matrix,
    rotation_angle,
    rotation_scores,
    so3_exp,
)

from .nn_helpers import random_rotations, tie_free_cloud

T = group_tables()
PERM, INV, MULT = torch.tensor(T.perm), torch.tensor(T.inv), torch.tensor(T.mult)


def test_so3_exp_matches_matrix_exp_and_has_finite_gradient_at_zero(dtype, tol):
    axis = torch.nn.functional.normalize(torch.randn(20, 3), dim=1)
    omega = axis * torch.logspace(-9, 0.47, 20).unsqueeze(1)  # angles up to 2.95 rad
    hat = torch.zeros(20, 3, 3)
    hat[:, 0, 1], hat[:, 0, 2], hat[:, 1, 2] = -omega[:, 2], omega[:, 1], -omega[:, 0]
    hat = hat - hat.transpose(1, 2)
    torch.testing.assert_close(so3_exp(omega), torch.linalg.matrix_exp(hat), atol=100 * tol, rtol=0)
    zero = torch.zeros(3, requires_grad=True)
    so3_exp(bound_rotation_vector(zero, 0.8)).sum().backward()
    assert torch.isfinite(zero.grad).all()
    torch.testing.assert_close(so3_exp(torch.zeros(3)), torch.eye(3))
    big = bound_rotation_vector(torch.tensor([10.0, 0.0, 0.0]), 0.8)
    assert 0.79 < float(big.norm()) < 0.8
    angles = rotation_angle(so3_exp(omega))
    torch.testing.assert_close(
        angles, omega.norm(dim=1), atol=1e-3 if dtype == torch.float32 else 1e-9, rtol=0
    )


def test_quaternion_to_matrix_is_a_rotation():
    q = torch.randn(10, 4)
    R = quaternion_to_matrix(q)
    torch.testing.assert_close(
        R @ R.transpose(1, 2), torch.eye(3).expand(10, 3, 3), atol=1e-5, rtol=0
    )
    assert torch.all(torch.linalg.det(R) > 0.999)
    half = torch.tensor([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]).to(q.dtype)  # 90 deg, z
    torch.testing.assert_close(
        quaternion_to_matrix(half),
        torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]),
        atol=1e-6,
        rtol=0,
    )


def test_rotation_scores_sum_the_map_along_each_permutation():
    s = torch.randn(2, 12, 12)
    scores = rotation_scores(s, PERM)
    brute = torch.stack(
        [
            torch.stack([sum(s[b, a, T.perm[r, a]] for a in range(12)) for r in range(60)])
            for b in range(2)
        ]
    )
    torch.testing.assert_close(scores, brute)
    # A map that is the permutation matrix of rotation k peaks at k.
    k = 37
    onehot = torch.zeros(1, 12, 12)
    onehot[0, torch.arange(12), PERM[k]] = 1.0
    assert int(rotation_scores(onehot, PERM).argmax()) == k


def test_attention_permutes_with_the_anchors(tol):
    att = CrossAttention(16, 16)
    src, tgt = torch.randn(1, 12, 16), torch.randn(1, 12, 16)
    out = att(src, tgt)
    h = 11
    moved = PERM[INV[h]]  # F'[perm[h, a]] = F[a]
    rs = att(src[:, moved], tgt)
    torch.testing.assert_close(rs.scores, out.scores[:, moved], atol=tol, rtol=tol)
    torch.testing.assert_close(rs.attended, out.attended[:, moved], atol=tol, rtol=tol)
    rt = att(src, tgt[:, moved])
    torch.testing.assert_close(rt.scores, out.scores[:, :, moved], atol=tol, rtol=tol)
    torch.testing.assert_close(rt.attended, out.attended, atol=tol, rtol=tol)  # invariant


def test_descriptor_correlation_is_the_parameter_free_map(tol):
    """Without attention: S = F_src F_tgt^T / sqrt(C), no parameters, no attended context."""
    corr = DescriptorCorrelation()
    src, tgt = torch.randn(2, 12, 16), torch.randn(2, 12, 16)
    out = corr(src, tgt)
    torch.testing.assert_close(out.scores, src @ tgt.transpose(1, 2) / 4.0, atol=tol, rtol=tol)
    assert torch.count_nonzero(out.attended) == 0 and out.attended.shape == src.shape
    assert not list(corr.parameters())
    with_attention = SurfelRegNet(small_config())
    without = SurfelRegNet(small_config(attention=False))
    n_params = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    assert n_params(with_attention) - n_params(without) == n_params(with_attention.attention)
    with pytest.raises(ValueError, match="attention"):
        ModelConfig(attention=False, head="flatten")
    assert ModelConfig(attention=False).digest() != ModelConfig().digest()


def randomised(module: torch.nn.Module) -> torch.nn.Module:
    """Random weights everywhere, including the zero-initialised output layer."""
    with torch.no_grad():
        for p in module.parameters():
            p.normal_(0.0, 0.3)
    return module


def test_group_head_transforms_with_rotated_source_and_target(dtype, tol):
    c = 16
    att, head = randomised(CrossAttention(c, c)), randomised(GroupCorrelationHead(c, 8))
    src, tgt = torch.randn(1, 12, c), torch.randn(1, 12, c)
    frame = PairFrame(torch.randn(1, 3), torch.randn(1, 3), torch.tensor([1.7]))
    G = torch.tensor(T.rotations, dtype=dtype)

    def run(s, t, fr):
        return head(att(s, t), s, t, fr, top_k=3)

    ref = run(src, tgt, frame)
    assert ref.rotation.shape == (1, 3, 3, 3) and ref.translation.shape == (1, 3, 3)
    assert torch.allclose(
        ref.rotation.transpose(-1, -2) @ ref.rotation, torch.eye(3), atol=100 * tol
    )
    for h in range(60):
        moved = PERM[INV[h]]
        # Source rotated by h: R -> R h^-1, t unchanged, hypothesis r -> r h^-1.
        out = run(
            src[:, moved],
            tgt,
            PairFrame(frame.source_centroid @ G[h].T, frame.target_centroid, frame.scale),
        )
        np.testing.assert_array_equal(out.rotation_index, MULT[ref.rotation_index, INV[h]])
        torch.testing.assert_close(out.rotation, ref.rotation @ G[h].T, atol=100 * tol, rtol=0)
        torch.testing.assert_close(out.translation, ref.translation, atol=100 * tol, rtol=0)
        # Target rotated by h: R -> h R, t -> h t, hypothesis r -> h r.
        out = run(
            src,
            tgt[:, moved],
            PairFrame(frame.source_centroid, frame.target_centroid @ G[h].T, frame.scale),
        )
        np.testing.assert_array_equal(out.rotation_index, MULT[h, ref.rotation_index])
        torch.testing.assert_close(out.rotation, G[h] @ ref.rotation, atol=100 * tol, rtol=0)
        torch.testing.assert_close(
            out.translation, ref.translation @ G[h].T, atol=100 * tol, rtol=0
        )


def test_group_head_decodes_requested_hypotheses_and_bounds_the_residual():
    c = 16
    att, head = (
        randomised(CrossAttention(c, c)),
        randomised(GroupCorrelationHead(c, 8, max_angle=0.8)),
    )
    src, tgt = torch.randn(2, 12, c), torch.randn(2, 12, c)
    frame = PairFrame(torch.zeros(2, 3), torch.zeros(2, 3), torch.ones(2))
    index = torch.tensor([[5, 0], [59, 12]])
    out = head(att(src, tgt), src, tgt, frame, rotation_index=index)
    np.testing.assert_array_equal(out.rotation_index, index)
    G = torch.tensor(T.rotations, dtype=src.dtype)[index]
    residual = rotation_angle(out.rotation @ G.transpose(-1, -2))
    assert torch.all(residual < 0.8 + 1e-5)
    with pytest.raises(ValueError, match="rotation_index"):
        head(att(src, tgt), src, tgt, frame, rotation_index=torch.zeros(3, 1, dtype=torch.long))
    with pytest.raises(ValueError, match="top_k"):
        head(att(src, tgt), src, tgt, frame, top_k=61)


def test_flatten_head_gives_one_proper_pose(tol):
    c = 16
    att, head = CrossAttention(c, c), randomised(FlattenHead(c, (8,)))
    src, tgt = torch.randn(2, 12, c), torch.randn(2, 12, c)
    out = head(
        att(src, tgt),
        src,
        tgt,
        PairFrame(torch.zeros(2, 3), torch.zeros(2, 3), torch.ones(2)),
        top_k=3,
    )
    assert out.rotation.shape == (2, 1, 3, 3) and out.rotation_index.shape == (2, 1)
    torch.testing.assert_close(
        out.rotation @ out.rotation.transpose(-1, -2),
        torch.eye(3).expand(2, 1, 3, 3),
        atol=100 * tol,
        rtol=0,
    )
    # Untrained, it starts at the identity with centroid alignment.
    fresh = FlattenHead(c, (8,))(
        att(src, tgt), src, tgt, PairFrame(torch.zeros(2, 3), torch.ones(2, 3), torch.ones(2))
    )
    torch.testing.assert_close(fresh.rotation, torch.eye(3).expand(2, 1, 3, 3))
    torch.testing.assert_close(fresh.translation, torch.ones(2, 1, 3))


def small_config(**kw) -> ModelConfig:
    """The default layer geometry with narrow channels (equivariance does not need width)."""
    layers = [
        LayerConfig(8, 2, 0.20, 32),
        LayerConfig(16, 2, 0.30, 32),
        LayerConfig(16, 1, 0.40, 24),
        LayerConfig(32, 2, 0.55, 32),
    ]
    return ModelConfig(
        num_points=128,
        layers=tuple(layers),
        descriptor_channels=32,
        attention_channels=32,
        head_hidden=16,
        **kw,
    )


def with_active_residual(net: SurfelRegNet) -> SurfelRegNet:
    """The untrained head adds no residual (zero output layer); give it one."""
    with torch.no_grad():
        net.head.out.weight.normal_(0.0, 0.3)
        net.head.out.bias.normal_(0.0, 0.3)
    return net


def pair_batch(dtype, n=128, rotations=None):
    cfg = small_config()
    ps, ns, ws = tie_free_cloud(n, cfg, seed=0)
    pt, nt, wt = tie_free_cloud(n, cfg, seed=1)
    return (ps, ns, ws), (pt, nt, wt)


def to_batch(pos, nrm, w, dtype) -> SurfelBatch:
    return SurfelBatch(
        torch.tensor(pos, dtype=dtype), torch.tensor(nrm, dtype=dtype), torch.tensor(w, dtype=dtype)
    )


@pytest.mark.slow
@pytest.mark.parametrize("attention", [True, False], ids=["attention", "no-attention"])
def test_whole_model_pose_follows_group_rotations_of_either_cloud(dtype, tol, attention):
    net = with_active_residual(SurfelRegNet(small_config(attention=attention))).eval()
    (ps, ns, ws), (pt, nt, wt) = pair_batch(dtype)
    R = T.rotations  # float64 transforms, cast after
    src = to_batch(ps, ns, ws, dtype)
    tgt = to_batch(pt, nt, wt, dtype)
    one = lambda b: SurfelBatch(*(x[None] for x in b))  # noqa: E731
    many = lambda b: SurfelBatch(*(x[None].expand(60, *x.shape) for x in b))  # noqa: E731
    rot_src = to_batch(
        np.einsum("gij,nj->gni", R, ps),
        np.einsum("gij,nj->gni", R, ns),
        np.broadcast_to(ws, (60, len(ws))),
        dtype,
    )
    rot_tgt = to_batch(
        np.einsum("gij,nj->gni", R, pt),
        np.einsum("gij,nj->gni", R, nt),
        np.broadcast_to(wt, (60, len(wt))),
        dtype,
    )
    G = torch.tensor(R, dtype=dtype)
    with torch.no_grad():
        ref = net(one(src), one(tgt), top_k=2).transformation  # (1, 2, 4, 4)
        by_src = net(rot_src, many(tgt), top_k=2).transformation
        by_tgt = net(many(src), rot_tgt, top_k=2).transformation
    H = torch.zeros(60, 1, 4, 4)
    H[:, 0, :3, :3], H[:, 0, 3, 3] = G, 1.0
    scale = ref.abs().max()
    # p_tgt = T p_src; with p_src' = h p_src the pose is T h^-1, with p_tgt' = h p_tgt it is h T.
    assert (by_src - ref @ H.transpose(-1, -2)).abs().max() <= 20 * tol * scale
    assert (by_tgt - H @ ref).abs().max() <= 20 * tol * scale


def test_whole_model_pose_follows_translations(dtype):
    net = with_active_residual(SurfelRegNet(small_config())).eval()
    (ps, ns, ws), (pt, nt, wt) = pair_batch(dtype)
    a, b = np.array([2.0, -1.0, 0.5]), np.array([-0.7, 3.0, 1.0])
    R = random_rotations(1, np.random.default_rng(2))[0]
    src = to_batch(ps[None], ns[None], ws[None], dtype)
    tgt = to_batch(pt[None], nt[None], wt[None], dtype)
    moved_src = to_batch((ps @ R.T + a)[None], (ns @ R.T)[None], ws[None], dtype)
    moved_tgt = to_batch((pt + b)[None], nt[None], wt[None], dtype)
    with torch.no_grad():
        ref = net(src, tgt).transformation[0, 0].double()
        pose_src = net(moved_src, tgt).transformation[0, 0].double()
        moved = net(src, moved_tgt).transformation[0, 0].double()
    # Translations are exact (centroids): T' = [I, b] T.
    shift = torch.eye(4, dtype=torch.float64)
    shift[:3, 3] = torch.tensor(b)
    atol = 1e-4 if dtype == torch.float32 else 1e-9
    torch.testing.assert_close(moved, shift @ ref, atol=atol, rtol=0)
    assert torch.isfinite(pose_src).all()


def test_forward_checks_top_k_and_rotation_index():
    """-1 decoded as cell 59 silently, 60 was an IndexError, 2.7 truncated to 2; top_k=0 became
    1 in one head and 2.5 a torch error in the other."""
    net = SurfelRegNet(small_config()).eval()
    (ps, ns, ws), (pt, nt, wt) = pair_batch(torch.float32)
    src = to_batch(ps[None], ns[None], ws[None], torch.float32)
    tgt = to_batch(pt[None], nt[None], wt[None], torch.float32)
    cases = [
        ({"rotation_index": torch.tensor([-1])}, ValueError, r"\[0, 60\)"),
        ({"rotation_index": torch.tensor([60])}, ValueError, r"\[0, 60\)"),
        ({"rotation_index": torch.tensor([2.7])}, TypeError, "integer Tensor"),
        ({"rotation_index": [3]}, TypeError, "rotation_index must be"),
        ({"top_k": 0}, ValueError, "top_k must be at least 1"),
        ({"top_k": 2.5}, TypeError, "top_k must be an integer"),
    ]
    with torch.no_grad():
        for kwargs, error, match in cases:
            with pytest.raises(error, match=match):
                net(src, tgt, **kwargs)
        forced = net(src, tgt, rotation_index=torch.tensor([59]))
    assert int(forced.rotation_index[0, 0]) == 59
