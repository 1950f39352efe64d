"""The dual-softmax statistics of the correspondence head's matching.

The head matches two clouds by ``P = softmax(S, rows) * softmax(S, columns)`` of their
descriptor scores ``S`` (B, M, N). Everything it takes from ``P`` follows from the two
softmaxes' log normalisers, since ``log P = 2 S - row_lse[:, :, None] - col_lse[:, None, :]``:
each row's best column, each column's best row, and the weight of a chosen match. So ``P``
itself is never built: at inference on the CPU the core streams over ``S`` a few times
(``surfelcore._core.dual_softmax_maxima``: 1,024 x 1,024 in ~6 ms on one thread, where torch's
two softmaxes and their product took ~15 ms; ``benchmarks/bench_matching.py``); under autograd,
or on other devices, torch's ``logsumexp`` gives the same normalisers with their gradients.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ._layers import in_core

__all__ = ["dual_softmax_maxima", "dual_softmax_log_weight"]


def dual_softmax_maxima(scores: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``(row_lse (B, M), col_lse (B, N), best_col (B, M), best_row (B, N))`` of ``scores``
    (B, M, N): the log normalisers of the row and column softmaxes and the argmaxes of their
    product ``P`` along each row and each column (int64; the argmaxes carry no gradient)."""
    if in_core(scores):
        from .. import _core

        stats = _core.dual_softmax_maxima(scores.detach().contiguous().numpy(), 1)
        return tuple(torch.from_numpy(s) for s in stats)  # type: ignore[return-value]
    row_lse = torch.logsumexp(scores, dim=2)
    col_lse = torch.logsumexp(scores, dim=1)
    with torch.no_grad():
        best_col = (2.0 * scores - col_lse.unsqueeze(1)).argmax(dim=2)
        best_row = (2.0 * scores - row_lse.unsqueeze(2)).argmax(dim=1)
    return row_lse, col_lse, best_col, best_row


def dual_softmax_log_weight(
    scores: Tensor, row_lse: Tensor, col_lse: Tensor, rows: Tensor, cols: Tensor
) -> Tensor:
    """``log P`` at the matches ``(rows[b, k], cols[b, k])`` (B, K): differentiable in
    ``scores`` and the normalisers."""
    batch = torch.arange(scores.shape[0], device=scores.device)[:, None]
    return (
        2.0 * scores[batch, rows, cols]
        - torch.gather(row_lse, 1, rows)
        - torch.gather(col_lse, 1, cols)
    )
