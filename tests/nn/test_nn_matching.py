"""The correspondence head's dual-softmax statistics (``surfelcore.nn._matching``): the core's
kernel (inference) and torch's form (autograd) against the product of the two softmaxes written
out, against each other, and the kernel's refusals."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from surfelcore import _core
from surfelcore.nn import _layers
from surfelcore.nn._matching import dual_softmax_log_weight, dual_softmax_maxima


def scores(dtype: torch.dtype, b: int = 2, m: int = 300, n: int = 270) -> torch.Tensor:
    """Scaled cosines of unit descriptors, as the head's: a partner per row, ~20 wide."""
    g = torch.Generator().manual_seed(5)
    d1 = torch.nn.functional.normalize(torch.randn(b, m, 32, generator=g, dtype=dtype), dim=-1)
    d2 = torch.nn.functional.normalize(
        d1[:, :n] + 0.4 * torch.randn(b, n, 32, generator=g, dtype=dtype), dim=-1
    )
    return 20.0 * d1 @ d2.transpose(1, 2)


def explicit(s: torch.Tensor) -> torch.Tensor:
    """P = softmax over each row times softmax over each column, in float64."""
    s = s.double()
    return torch.softmax(s, dim=2) * torch.softmax(s, dim=1)


@pytest.mark.parametrize("core", [True, False], ids=["core", "torch"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_statistics_are_those_of_the_product_of_the_two_softmaxes(monkeypatch, core, dtype):
    monkeypatch.setattr(_layers, "CORE_INFERENCE", core)
    s = scores(dtype)
    row_lse, col_lse, best_col, best_row = dual_softmax_maxima(s)
    p = explicit(s)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(row_lse.double(), torch.logsumexp(s.double(), 2), rtol=tol, atol=tol)
    torch.testing.assert_close(col_lse.double(), torch.logsumexp(s.double(), 1), rtol=tol, atol=tol)
    assert torch.equal(best_col, p.argmax(dim=2)) and torch.equal(best_row, p.argmax(dim=1))
    assert best_col.dtype == best_row.dtype == torch.int64
    # The weight of a chosen match is P there.
    rows = torch.arange(s.shape[1]).expand(s.shape[0], -1)
    weight = dual_softmax_log_weight(s, row_lse, col_lse, rows, best_col).exp()
    torch.testing.assert_close(weight.double(), p.max(dim=2).values, rtol=10 * tol, atol=1e-9)


def test_the_kernel_and_torch_agree_and_torch_carries_the_gradient(monkeypatch):
    s = scores(torch.float32)
    core = dual_softmax_maxima(s)
    monkeypatch.setattr(_layers, "CORE_INFERENCE", False)
    leaf = s.clone().requires_grad_(True)
    reference = dual_softmax_maxima(leaf)
    for a, b in zip(core[:2], reference[:2], strict=True):
        torch.testing.assert_close(a, b.detach(), rtol=2e-6, atol=2e-6)
    assert torch.equal(core[2], reference[2]) and torch.equal(core[3], reference[3])
    # Under autograd the weights are differentiable through both normalisers.
    rows = torch.arange(s.shape[1]).expand(s.shape[0], -1)
    dual_softmax_log_weight(leaf, reference[0], reference[1], rows, reference[2]).sum().backward()
    assert leaf.grad is not None and leaf.grad.abs().sum() > 0
    # ... and the same gradient as log of the explicit product.
    twin = s.double().clone().requires_grad_(True)
    log_p = explicit(twin).log()
    log_p[torch.arange(s.shape[0])[:, None], rows, reference[2]].sum().backward()
    torch.testing.assert_close(leaf.grad.double(), twin.grad, rtol=1e-4, atol=1e-5)


def test_the_kernel_gives_the_same_bits_for_any_thread_count_and_refuses_bad_input():
    s = scores(torch.float32, b=1, m=700, n=600)[0:1].numpy()
    one = _core.dual_softmax_maxima(s, 1)
    for threads in (2, 3):
        for a, b in zip(one, _core.dual_softmax_maxima(s, threads), strict=True):
            assert np.array_equal(a, b)
    with pytest.raises(ValueError, match=r"shape \(B, M, N\)"):
        _core.dual_softmax_maxima(s[0], 1)
    with pytest.raises(ValueError, match=r"shape \(B, M, N\)"):
        _core.dual_softmax_maxima(np.zeros((1, 0, 4), np.float32), 1)
    with pytest.raises(ValueError, match="num_threads"):
        _core.dual_softmax_maxima(s, 0)
    # A NaN score reaches its row's and column's normalisers (register then refuses the pose).
    bad = s.copy()
    bad[0, 3, 5] = np.nan
    row_lse, col_lse, _, _ = _core.dual_softmax_maxima(bad, 2)
    assert np.isnan(row_lse[0, 3]) and np.isnan(col_lse[0, 5])
    assert np.isfinite(np.delete(row_lse[0], 3)).all()
