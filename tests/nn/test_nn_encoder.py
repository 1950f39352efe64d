"""The whole E2PN encoder: exact I-equivariance, approximate SO(3) behaviour, robustness."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from surfelcore.nn import E2PNEncoder, ModelConfig, group_tables, nearest_group_element

from .nn_helpers import random_rotations, rotate_batch, tie_free_cloud

T = group_tables()
PERM, INV = torch.tensor(T.perm), torch.tensor(T.inv)


def permuted(desc: torch.Tensor, g: np.ndarray) -> torch.Tensor:
    """Expected descriptors of the cloud rotated by each g: enc(x)[:, perm[g^-1]]."""
    return desc[:, PERM[INV[torch.as_tensor(g)]]]  # (G, 12, C)


def test_encoder_is_exactly_equivariant_for_all_60_rotations(dtype, tol):
    cfg = ModelConfig()
    enc = E2PNEncoder(cfg).eval()
    pos, nrm, w = tie_free_cloud(128, cfg)
    p, q = rotate_batch(T.rotations, pos, nrm, dtype)
    with torch.no_grad():
        out = enc(p, q, torch.tensor(w, dtype=dtype).expand(60, -1))
    assert out.shape == (60, 12, cfg.descriptor_channels)
    expected = permuted(out[:1], np.arange(60)).squeeze(0)  # out[0] is the identity
    err = (out - expected).abs().max() / out.abs().max()
    assert err <= tol, f"relative equivariance error {err:.2e}"
    assert out.abs().max() > 0


def test_encoder_equivariance_at_the_default_size(dtype, tol):
    if dtype != torch.float32:
        pytest.skip("the 60-rotation test covers float64; this one checks 1024 points")
    cfg = ModelConfig()
    enc = E2PNEncoder(cfg).eval()
    pos, nrm, w = tie_free_cloud(cfg.num_points, cfg)
    g = np.array([0, 1, 7, 23, 42])  # identity, 72, 144, 120 and 180 degree classes
    p, q = rotate_batch(T.rotations[g], pos, nrm, dtype)
    with torch.no_grad():
        out = enc(p, q, torch.tensor(w, dtype=dtype).expand(len(g), -1))
    err = (out - permuted(out[:1], g).squeeze(0)).abs().max() / out.abs().max()
    assert err <= tol, f"relative equivariance error {err:.2e}"


@pytest.mark.slow
def test_encoder_is_approximately_equivariant_for_arbitrary_rotations(dtype):
    """Off-group rotations: error vs the nearest element's permutation, against a baseline.

    The baseline compares with random permutations of the anchors. At initialisation the last
    block's feature map measured about 0.5 vs 0.9 and the pooled descriptors 0.29 vs 0.40 (their
    anchor-invariant part is large); e2pn.md's prototype reported 0.22 vs 0.83.
    """
    cfg = ModelConfig()
    enc = E2PNEncoder(cfg).eval()
    pos, nrm, w = tie_free_cloud(512, cfg)
    rng = np.random.default_rng(5)
    R = random_rotations(8, rng)
    p, q = rotate_batch(np.concatenate([np.eye(3)[None], R]), pos, nrm, dtype)
    c = torch.tensor(w, dtype=dtype).expand(len(p), -1)
    g = nearest_group_element(torch.tensor(R, dtype=dtype), torch.tensor(T.rotations, dtype=dtype))
    shuffles = torch.stack([torch.tensor(rng.permutation(12)) for _ in range(8)])

    def ratio(out: torch.Tensor) -> tuple[float, float]:
        ref, rotated = out[0], out[1:]
        expected = ref[..., PERM[INV[g]]].movedim(-2, 0)  # anchors are the last axis
        shuffled = ref[..., shuffles].movedim(-2, 0)
        err = ((rotated - expected).flatten(1).norm(dim=1) / ref.norm()).mean()
        base = ((rotated - shuffled).flatten(1).norm(dim=1) / ref.norm()).mean()
        return float(err), float(base)

    with torch.no_grad():
        feats = p.new_ones(len(p), len(pos), 1, 12)
        x, n_, c_ = p, q, c
        for block in enc.blocks:
            feats = block(feats, x, n_, c_)
            m = feats.shape[1]
            x, n_, c_ = x[:, :m], n_[:, :m], c_[:, :m]
        desc = enc(p, q, c).transpose(1, 2)  # (B, C, 12): anchors last
    err, base = ratio(feats)
    assert err < 0.7 * base, f"last block: error {err:.3f} vs random-permutation {base:.3f}"
    err, base = ratio(desc)
    assert err < 0.85 * base, f"descriptors: error {err:.3f} vs random-permutation {base:.3f}"


def test_encoder_has_no_nan_for_degenerate_input(dtype):
    cfg = ModelConfig()
    enc = E2PNEncoder(cfg)
    pos, nrm, w = tie_free_cloud(128, cfg)
    p = torch.tensor(pos, dtype=dtype)[None]
    q = torch.tensor(nrm, dtype=dtype)[None]
    cases = {
        "zero confidence": (p, q, torch.zeros(1, 128)),
        "all points identical": (torch.zeros(1, 128, 3), q, torch.ones(1, 128)),
        "duplicated points": (
            p[:, torch.arange(128) // 4],
            q[:, torch.arange(128) // 4],
            torch.ones(1, 128),
        ),
        # Far apart points: every ball holds only its centre.
        "isolated points": (p * 1e3, q, torch.ones(1, 128)),
    }
    for name, (x, n, c) in cases.items():
        x = x.clone().requires_grad_()
        out = enc(x, n, c)
        out.sum().backward()
        assert torch.isfinite(out).all(), name
        assert all(
            torch.isfinite(par.grad).all() for par in enc.parameters() if par.grad is not None
        ), name
        enc.zero_grad()
