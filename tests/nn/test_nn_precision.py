"""The encoder's convolution products in bfloat16: where it applies, how close, what decides.

``precision`` ("float32", "bfloat16", "auto") only changes the dense anchor convolutions'
matrix products at inference on float32 input; autograd, float64 (the equivariance checks) and
"float32" stay bitwise as they were.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import surfelcore
from conftest import small_correspondence_config
from surfelcore.config import RegisterConfig
from surfelcore.nn import (
    PRECISIONS,
    E2PNBlock,
    KernelConv,
    SurfelBatch,
    SurfelRegNet,
    matmul_dtype,
    native_bfloat16,
)
from surfelcore.nn._layers import position_kernel_perm


@pytest.fixture(autouse=True)
def one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def test_precision_names_resolve_and_bad_ones_are_refused():
    assert PRECISIONS == ("auto", "float32", "bfloat16")
    assert matmul_dtype("float32") is None
    assert matmul_dtype("bfloat16") is torch.bfloat16
    assert matmul_dtype("auto") is (torch.bfloat16 if native_bfloat16() else None)
    for bad in ("fp16", "BF16", None, 16):
        with pytest.raises(ValueError, match="precision"):
            matmul_dtype(bad)
        with pytest.raises(ValueError if isinstance(bad, str) else TypeError, match="precision"):
            RegisterConfig(network_precision=bad)


def test_an_onednn_isa_cap_turns_auto_to_float32(monkeypatch):
    """Under ONEDNN_MAX_CPU_ISA (no AMX) a bfloat16 product runs hundreds of times slower."""
    native_bfloat16.cache_clear()
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    try:
        assert not native_bfloat16()
        assert matmul_dtype("auto") is None
    finally:
        monkeypatch.undo()
        native_bfloat16.cache_clear()


def test_bfloat16_products_are_close_and_only_at_float32_inference():
    torch.manual_seed(0)
    conv = KernelConv(8, 6, position_kernel_perm())
    grouped = torch.randn(2, 40, 13, 8, 12)
    with torch.no_grad():
        exact = conv(grouped)
        low = conv(grouped, torch.bfloat16)
        again = conv(grouped, torch.bfloat16)
        assert conv(grouped, None).equal(exact)
        # float64 input keeps its precision (the exact-equivariance tests run there).
        assert conv.double()(grouped.double(), torch.bfloat16).equal(conv(grouped.double()))
        conv.float()
    assert low.dtype == torch.float32 and low.equal(again)  # deterministic
    assert not low.equal(exact)
    assert (low - exact).norm() / exact.norm() < 1e-2
    # Under autograd the float32 (dense) product runs and gradients reach the weight; inference
    # sums the orbits first (KernelConv.orbit_product): the same sums in another order.
    out = conv(grouped, torch.bfloat16)
    assert out.dtype == torch.float32
    assert (out - exact).abs().max() <= 1e-5 * exact.abs().max()
    out.square().sum().backward()
    assert conv.weight.grad is not None
    # The cast weight is cached, and follows an in-place update of the weight.
    with torch.no_grad():
        conv.weight.mul_(2.0)
        doubled = conv(grouped, torch.bfloat16)
    assert (doubled - 2.0 * low).norm() / low.norm() < 1e-2


def test_a_block_aggregates_in_bfloat16_only_at_inference():
    """At bfloat16 inference a block gathers and aggregates its neighbours in bfloat16 (the
    convolution then takes that input as it is); under autograd it stays float32, bit for bit."""
    torch.manual_seed(1)
    block = E2PNBlock(4, 8, radius=0.5, neighbours=12, stride=2)
    pts = torch.rand(1, 60, 3)
    normals = torch.nn.functional.normalize(torch.randn(1, 60, 3), dim=-1)
    weights, feats = torch.rand(1, 60), torch.randn(1, 60, 4, 12)
    with torch.no_grad():
        exact = block(feats, pts, normals, weights)
        low = block(feats, pts, normals, weights, matmul_dtype=torch.bfloat16)
        grouped = torch.randn(1, 5, 13, 4, 12)
        conv = block.position_conv
        assert conv(grouped.bfloat16(), torch.bfloat16).equal(
            conv(grouped.bfloat16().float(), torch.bfloat16)
        )
    assert low.dtype == torch.float32 and not low.equal(exact)
    assert (low - exact).norm() / exact.norm() < 3e-2
    tracked = block(feats, pts, normals, weights, matmul_dtype=torch.bfloat16)
    assert tracked.equal(exact)
    tracked.square().sum().backward()
    assert block.position_conv.weight.grad is not None


def test_predict_in_bfloat16_stays_near_float32(hdl32_pair):
    torch.manual_seed(0)
    net = SurfelRegNet(small_correspondence_config(num_points=256, corr_top_k=64)).eval()
    src, tgt, _ = hdl32_pair
    a = SurfelBatch.from_surfels(surfelcore.make_surfels(src[:, :3]), num_points=256)
    b = SurfelBatch.from_surfels(surfelcore.make_surfels(tgt[:, :3]), num_points=256)
    frame = net.frame(a, b)
    with torch.no_grad():
        f32 = net.level_features(a, b, frame, precision="float32")[0]
        default = net.level_features(a, b, frame)[0]
        bf16 = net.level_features(a, b, frame, precision="bfloat16")[0]
    assert f32.features.equal(default.features)  # float32 is the nn default, bit for bit
    err = (bf16.features - f32.features).norm() / f32.features.norm()
    assert 0 < err < 3e-2
    with pytest.raises(ValueError, match="precision"):
        net.predict(a, b, precision="half")


@pytest.mark.skipif(not native_bfloat16(), reason="bfloat16 products are slow without AMX")
def test_register_in_bfloat16_lands_where_float32_does(hdl32_surfels):
    src, tgt, T_true = hdl32_surfels
    poses = {}
    for precision in ("float32", "bfloat16"):
        result = surfelcore.register(src, tgt, config=RegisterConfig(network_precision=precision))
        poses[precision] = result
    for result in poses.values():
        R = result.transformation[:3, :3] @ T_true[:3, :3].T
        assert np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 1.0
        assert np.linalg.norm(result.transformation[:3, 3] - T_true[:3, 3]) < 0.05
    a, b = (p.network_transformation for p in poses.values())
    assert not np.array_equal(a, b)  # the two precisions did run
    assert np.abs(a[:3, 3] - b[:3, 3]).max() < 0.05
