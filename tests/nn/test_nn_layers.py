"""E2PN layers: orbit tables, dense vs orbit form, exact equivariance of every block."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import surfelcore
from surfelcore.nn import (
    E2PNBlock,
    KernelConv,
    ModelConfig,
    _layers,
    aggregate,
    ball_neighbours,
    direction_kernel_weights,
    equivariant_instance_norm,
    farthest_point_order,
    gather_points,
    group_tables,
    kernel_orbits,
)
from surfelcore.nn._layers import (
    _k_nearest_torch,
    _Neighbours,
    antipode_table,
    k_nearest,
    position_kernel_perm,
)

from .nn_helpers import fps_numpy, rotate_batch, surface_cloud, tie_free_cloud

T = group_tables()
PERMS = {"position": position_kernel_perm(), "normal": T.perm}
PERM, INV = torch.tensor(T.perm), torch.tensor(T.inv)


@pytest.mark.parametrize(("branch", "expected"), [("position", 36), ("normal", 32)])
def test_orbit_counts_and_stabiliser_invariance(branch, expected):
    kperm = PERMS[branch]
    table, count = kernel_orbits(kperm)
    assert count == expected
    assert sorted(np.unique(table[0])) == list(range(expected))
    for h in T.stabiliser:  # W0(h k, h a) = W0(k, a)
        np.testing.assert_array_equal(table[0][kperm[h][:, None], T.perm[h][None, :]], table[0])


@pytest.mark.parametrize("branch", ["position", "normal"])
def test_weights_do_not_depend_on_the_section_chosen_in_a_coset(branch):
    kperm = PERMS[branch]
    table, _ = kernel_orbits(kperm)
    for r in range(12):
        for h in T.stabiliser:  # any s = s_r h maps the reference vertex to r
            s_inv = T.inv[T.mult[T.sections[r], h]]
            other = table[0][kperm[s_inv][:, None], T.perm[s_inv][None, :]]
            np.testing.assert_array_equal(other, table[r])


@pytest.mark.parametrize("branch", ["position", "normal"])
def test_dense_and_orbit_forms_agree(branch, tol):
    dense = KernelConv(5, 7, PERMS[branch], "dense")
    orbit = KernelConv(5, 7, PERMS[branch], "orbit")
    orbit.load_state_dict(dense.state_dict())
    g = torch.randn(2, 9, PERMS[branch].shape[1], 5, 12)
    a, b = dense(g), orbit(g)
    assert a.shape == (2, 9, 7, 12)
    assert (a - b).abs().max() <= 10 * tol * a.abs().max()


@pytest.mark.parametrize("branch", ["position", "normal"])
@pytest.mark.parametrize(
    "channels, inference", [(3, False), (16, True)], ids=["dense-autograd", "orbit-sums"]
)
def test_kernel_conv_is_exactly_equivariant(branch, channels, inference, tol):
    kperm = PERMS[branch]
    conv = KernelConv(channels, 4, kperm)
    g = torch.randn(1, 6, kperm.shape[1], channels, 12)
    with torch.set_grad_enabled(not inference):
        assert conv.uses_orbit_product(g) == inference
        out = conv(g)
        for e in range(60):
            ie = T.inv[e]
            # Rotating the input by e: G'(k, a) = G(e^-1 k, e^-1 a).
            rotated = g[..., PERM[ie]][:, :, torch.tensor(kperm[ie])]
            expected = out[..., PERM[ie]]
            assert (conv(rotated) - expected).abs().max() <= tol * out.abs().max()


@pytest.mark.parametrize("branch", ["position", "normal"])
def test_inference_sums_the_orbits_and_agrees_with_the_dense_product(branch, dtype, tol):
    # Without autograd on the CPU the convolution sums its input over the weight's orbits in
    # the core, then multiplies by the unexpanded weight (blocks of 32 surfels: 74 rows here
    # make two full blocks and a partial one); under autograd it runs the dense product.
    torch.manual_seed(0)
    kperm = PERMS[branch]
    nk = kperm.shape[1]
    conv = KernelConv(16, 7, kperm)
    wide = torch.randn(2, 37, nk + 3, 16, 12)
    g = wide[:, :, :nk]  # a slice along the kernel axis: the core reads it in place
    dense = conv(g)
    assert not conv.uses_orbit_product(g) and dense.requires_grad
    with torch.no_grad():
        assert conv.uses_orbit_product(g)
        fast = conv(g)
        assert fast.equal(conv(g.contiguous()))
        # Channels last in memory (the core aggregation's output): the same sums, read in place.
        last = g.transpose(3, 4).contiguous().transpose(3, 4)
        assert last.equal(g) and not last.is_contiguous()
        assert conv(last).equal(fast)
        flat = last.reshape(-1, nk, 16, 12).numpy()
        assert not flat.flags.c_contiguous
        assert np.array_equal(
            surfelcore._core.orbit_bins(flat, conv.orbit_table, conv.num_orbits, 1),
            surfelcore._core.orbit_bins(
                g.contiguous().reshape(-1, nk, 16, 12).numpy(), conv.orbit_table, conv.num_orbits, 2
            ),
        )
        dense_again = KernelConv(16, 7, kperm, "orbit")
        dense_again.load_state_dict(conv.state_dict())
        assert dense_again(g).equal(fast)  # orbit mode: the same inference
    assert fast.shape == dense.shape == (2, 37, 7, 12)
    assert (fast - dense).abs().max() <= 10 * tol * dense.abs().max()
    # The orbit form of the weight follows an in-place update, as the expanded one does.
    with torch.no_grad():
        conv.weight.mul_(2.0)
        assert (conv(g) - 2.0 * fast).abs().max() <= 10 * tol * fast.abs().max()
    # The switch of the benchmarks' torch form turns every compiled inference kernel off.
    with torch.no_grad(), pytest.MonkeyPatch.context() as mp:
        mp.setattr(_layers, "CORE_INFERENCE", False)
        assert not conv.uses_orbit_product(g) and not _layers.in_core(g)
    # Few input channels (the first layer's occupancy) keep the dense product.
    assert not KernelConv(1, 7, kperm).uses_orbit_product(torch.zeros(1, 2, nk, 1, 12))


def test_unoriented_normal_branch_folds_antipodal_directions(dtype, tol):
    # |n . v| = |n . -v|: the input at a direction equals that at its antipode, so inference
    # takes one direction per pair and half the orbits (their weights summed); under autograd
    # the folded input is unfolded for the dense product.
    torch.manual_seed(0)
    anti = antipode_table()
    assert np.array_equal(anti[anti], np.arange(12))
    v = T.vertices
    np.testing.assert_allclose(v[anti], -v, atol=1e-12)
    conv = KernelConv(16, 7, T.perm, antipodes=anti)
    assert len(conv.fold_rows) == 6 and conv.fold_table.max() + 1 == conv.num_orbits // 2
    half = torch.randn(2, 37, 6, 16, 12)
    full = half[:, :, conv.unfold_index]
    assert full[:, :, anti].equal(full)
    dense = conv(full)
    assert conv(half).equal(dense)  # autograd: unfolded, then the dense product
    with torch.no_grad():
        folded, unfolded = conv(half), conv(full)
    assert (folded - dense).abs().max() <= 10 * tol * dense.abs().max()
    assert (unfolded - dense).abs().max() <= 10 * tol * dense.abs().max()
    with pytest.raises(ValueError, match="involution"):
        KernelConv(4, 4, T.perm, antipodes=np.arange(1, 13) % 12)
    with pytest.raises(ValueError, match="orbits onto orbits"):
        KernelConv(4, 4, T.perm, antipodes=np.array([1, 0, 3, 2, 5, 4, 7, 6, 9, 8, 11, 10]))
    # A block folds only with unoriented normals.
    assert E2PNBlock(8, 8, radius=0.4, neighbours=8, stride=1).normal_conv.fold_rows is not None
    oriented = E2PNBlock(8, 8, radius=0.4, neighbours=8, stride=1, oriented_normals=True)
    assert oriented.normal_conv.fold_rows is None


def test_inference_aggregates_in_the_core_as_the_gathered_product(dtype, tol):
    # The core fuses the gather into the sums and skips zero kernel weights; autograd gathers
    # and multiplies in torch. Two clouds in one batch (the flat index carries the offsets).
    torch.manual_seed(2)
    features = torch.randn(2, 50, 6, 12)
    index = torch.randint(0, 50, (2, 20, 9))
    weights = torch.rand(2, 20, 13, 9).clamp_min(0.6) - 0.6  # ~60 % zeros
    expected = aggregate(weights, gather_points(features, index))
    with torch.no_grad():
        fused = _Neighbours(features, index).aggregate(weights)
    assert fused.shape == (2, 20, 13, 6, 12)
    assert fused.transpose(3, 4).is_contiguous()  # channels last in memory, for the orbit sums
    assert (fused - expected).abs().max() <= 10 * tol * expected.abs().max()
    tracked = _Neighbours(features.requires_grad_(), index).aggregate(weights)
    assert tracked.requires_grad and (tracked - expected).abs().max() == 0


def test_orbit_sums_name_bad_input():
    table, orbits = kernel_orbits(PERMS["position"])
    g = np.zeros((4, 13, 8, 12), dtype=np.float32)
    with pytest.raises(ValueError, match="table values"):
        surfelcore._core.orbit_bins(g, np.full_like(table, orbits), orbits, 1)
    with pytest.raises(ValueError, match="match grouped"):
        surfelcore._core.orbit_bins(g[:, :12], table, orbits, 1)
    with pytest.raises(ValueError, match="contiguous"):
        surfelcore._core.orbit_bins(g[..., ::-1], table, orbits, 1)
    with pytest.raises(ValueError, match="out must be"):
        surfelcore._core.orbit_bins(g, table, orbits, 1, np.empty((4, 12, orbits, 7), np.float32))
    with pytest.raises(ValueError, match="out must be"):
        surfelcore._core.orbit_bins(g, table, orbits, 1, np.empty((4, 12, orbits, 8)))
    rows, index = np.zeros((5, 3), np.float32), np.zeros((2, 4), np.int64)
    weights = np.zeros((2, 13, 4), np.float32)
    with pytest.raises(ValueError, match="index values"):
        surfelcore._core.aggregate_neighbours(rows, index + 5, weights, 1)
    with pytest.raises(ValueError, match="weights must have shape"):
        surfelcore._core.aggregate_neighbours(rows, index, weights[:, :, :3], 1)


def block_inputs(n: int, channels: int, dtype: torch.dtype):
    cfg = ModelConfig()
    pos, nrm, w = tie_free_cloud(n, cfg)
    feats = torch.randn(1, n, channels, 12)
    return pos, nrm, torch.tensor(w, dtype=dtype), feats


@pytest.mark.parametrize(
    "layer, c_in", [(0, 1), (1, 4), (2, 4), (3, 4), (1, 8), (3, 8)], ids=lambda v: str(v)
)
def test_every_default_block_is_exactly_equivariant_for_all_60_rotations(layer, c_in, dtype, tol):
    # The default geometry (radius, neighbours, stride) of each layer; narrow channels keep the
    # 60-rotation batch cheap (equivariance does not depend on the width). Eight input channels
    # take the orbit sums at inference, the normal branch on one direction per antipodal pair.
    spec = ModelConfig().layers[layer]
    c_out = 8
    block = E2PNBlock(
        c_in, c_out, radius=spec.radius, neighbours=spec.neighbours, stride=spec.stride
    ).eval()
    n = 256
    pos, nrm, w, feats = block_inputs(n, c_in, dtype)
    p, q = rotate_batch(T.rotations, pos, nrm, dtype)  # (60, n, 3)
    # Rotated features: F'[..., perm[g, a]] = F[..., a], i.e. F' = F[..., perm[g^-1]].
    f = feats[0][..., PERM[INV]].permute(2, 0, 1, 3)  # (60, n, C, 12)
    with torch.no_grad():
        ref = block(feats, p[:1], q[:1], w[None])  # p[0] is the identity
        out = block(f, p, q, w.expand(60, n))
    assert out.shape == (60, n // spec.stride, c_out, 12)
    expected = ref[0][..., PERM[INV]].permute(2, 0, 1, 3)
    err = (out - expected).abs().max() / ref.abs().max()
    assert err <= tol, f"equivariance error {err:.2e}"
    # Translation: only relative coordinates enter a block.
    shift = torch.tensor([0.3, -0.2, 0.1], dtype=dtype)
    with torch.no_grad():
        moved = block(feats, p[:1] + shift, q[:1], w[None])
    assert (moved - ref).abs().max() <= 10 * tol * ref.abs().max()


def test_block_normal_branch_sees_normals(dtype):
    block = E2PNBlock(1, 8, radius=0.4, neighbours=16, stride=2)
    pos, nrm, w, feats = block_inputs(128, 1, dtype)
    p, q = torch.tensor(pos, dtype=dtype)[None], torch.tensor(nrm, dtype=dtype)[None]
    with torch.no_grad():
        a = block(feats, p, q, w[None])
        b = block(feats, p, torch.roll(q, 1, dims=1), w[None])
        c = block(feats, p, -q, w[None])  # unoriented: a flipped normal is the same
    assert (a[..., 4:, :] - b[..., 4:, :]).abs().max() > 1e-3
    torch.testing.assert_close(a, c)


def test_aggregate_and_norm_match_their_definitions(dtype):
    torch.manual_seed(1)
    w = torch.rand(2, 5, 13, 7, dtype=dtype)
    f = torch.randn(2, 5, 7, 3, 12, dtype=dtype)
    expected = torch.einsum("bmkj,bmjca->bmkca", w, f)
    torch.testing.assert_close(aggregate(w, f), expected)
    x = 3.0 + 2.0 * torch.randn(2, 50, 4, 12, dtype=dtype)
    var, mean = torch.var_mean(x, dim=(1, 3), correction=0, keepdim=True)
    torch.testing.assert_close(equivariant_instance_norm(x), (x - mean) / torch.sqrt(var + 1e-5))
    constant = torch.full((1, 9, 2, 12), 4.0, dtype=dtype)
    assert equivariant_instance_norm(constant).abs().max() == 0


def test_gradcheck_small_layer(dtype):
    if dtype != torch.float64:
        pytest.skip("gradcheck needs float64")
    conv = KernelConv(2, 3, PERMS["position"])
    w = torch.rand(1, 3, 13, 5)
    f = torch.randn(1, 3, 5, 2, 12, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: conv(aggregate(w, x)), (f,))
    assert torch.autograd.gradcheck(
        lambda x: equivariant_instance_norm(x), (f[0].detach().requires_grad_(),)
    )


def test_ball_neighbours_match_brute_force(dtype):
    rng = np.random.default_rng(3)
    pts = torch.tensor(rng.uniform(-1, 1, (1, 200, 3)), dtype=dtype)
    index, inside = ball_neighbours(pts[:, :50], pts, 0.35, 16)
    d = torch.cdist(pts[:, :50].double(), pts.double())[0]
    for m in range(50):
        got = set(index[0, m][inside[0, m]].tolist())
        within = torch.nonzero(d[m] <= 0.35).flatten()
        if len(within) <= 16:
            assert got == set(within.tolist())
        else:
            assert got == set(torch.topk(d[m], 16, largest=False).indices.tolist())
        assert m in got  # a centre is its own neighbour


def test_k_nearest_core_matches_torch_with_ties():
    """The compiled search (CPU) and the torch one (other devices) give the same answer: the k
    smallest (distance, index) within the ball, on a grid full of equal distances."""
    grid = torch.stack(torch.meshgrid(*[torch.arange(5.0)] * 3, indexing="ij"), -1).view(1, -1, 3)
    pts = torch.cat([grid, grid[:, ::7]], dim=1).double()  # duplicates too
    queries = torch.cat([pts[:, :40], pts[:, :40] + 0.25], dim=1)
    for k, radius in ((1, math.inf), (6, 1.0), (27, 1.5), (pts.shape[1], math.inf)):
        index, d2 = k_nearest(queries, pts, k, radius)
        want_index, want_d2 = _k_nearest_torch(queries, pts, k, radius)
        assert torch.equal(index, want_index) and torch.equal(d2, want_d2), (k, radius)
    # float32 input is searched in float64 all the same
    index32, _ = k_nearest(queries.float(), pts.float(), 6, 1.0)
    assert torch.equal(index32, k_nearest(queries, pts, 6, 1.0)[0])
    for bad in (0, pts.shape[1] + 1):
        with pytest.raises(ValueError, match="k must be in"):
            k_nearest(queries, pts, bad)


def test_direction_weights_unoriented():
    n = torch.nn.functional.normalize(torch.randn(1, 4, 6, 3), dim=-1)
    v = torch.tensor(T.vertices, dtype=n.dtype)
    a = direction_kernel_weights(n, v, 0.7)
    torch.testing.assert_close(a, direction_kernel_weights(-n, v, 0.7))
    assert a.shape == (1, 4, 12, 6) and a.min() >= 0
    oriented = direction_kernel_weights(n, v, 0.7, oriented=True)
    assert (oriented - direction_kernel_weights(-n, v, 0.7, oriented=True)).abs().max() > 0.1


def test_instance_norm_of_constant_is_zero_not_nan():
    out = equivariant_instance_norm(torch.ones(2, 5, 3, 12))
    assert torch.all(out == 0)


def test_farthest_point_order_matches_reference(dtype):
    pos, _ = surface_cloud(300, np.random.default_rng(1))
    order = farthest_point_order(torch.tensor(pos, dtype=dtype))
    assert sorted(order.tolist()) == list(range(300))
    if dtype == torch.float64:
        np.testing.assert_array_equal(order.numpy(), fps_numpy(pos))
    # A farthest-point order is its own fixed point, and prefixes are consistent.
    again = farthest_point_order(torch.tensor(pos, dtype=dtype)[order])
    np.testing.assert_array_equal(again.numpy(), np.arange(300))
    np.testing.assert_array_equal(
        farthest_point_order(torch.tensor(pos, dtype=dtype), 40), order[:40]
    )
    with pytest.raises(ValueError, match="num_samples"):
        farthest_point_order(torch.zeros(5, 3), 6)
    with pytest.raises(ValueError, match="positions"):
        farthest_point_order(torch.zeros(5, 2))


def test_make_surfels_output_is_already_in_fps_order():
    from surfelcore.data._synthetic import synthetic_scan

    s = surfelcore.make_surfels(synthetic_scan(seed=0, azimuth_steps=256), num_surfels=512)
    order = farthest_point_order(torch.from_numpy(s.positions))
    # The C++ sampler and this one agree up to float32 distance ties.
    assert (order.numpy() == np.arange(len(s))).mean() > 0.98
