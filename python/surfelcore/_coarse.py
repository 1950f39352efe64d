"""Coarse translation search: given a rotation, where does the source sit in the target?

The network's rotation hypotheses are reliable long before its translation is (an equivariant
encoder is translation invariant by construction, so translation must be regressed). For a fixed
rotation, the translation that best overlaps two scans is the peak of the cross-correlation of
their occupancy grids, computed for every shift at once with FFTs. ``register`` refines both
starts (the network's translation and this one) and keeps the better-fitting result.
"""

from __future__ import annotations

import numpy as np

from ._surfels import Surfels

__all__ = ["correlation_translations"]


def _occupancy(
    points: np.ndarray, lo: np.ndarray, cell: float, shape: tuple[int, ...]
) -> np.ndarray:
    idx = np.floor((points - lo) / cell).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < np.asarray(shape) // 2), axis=1)  # lower half: zero padding
    grid = np.zeros(shape, dtype=np.float32)
    grid[tuple(idx[ok].T)] = 1.0
    return grid


def correlation_translations(
    source: Surfels,
    target: Surfels,
    rotations: np.ndarray,
    *,
    cell: float = 1.0,
    extent: float = 48.0,
    height: float = 8.0,
) -> np.ndarray:
    """Per rotation R, the translation t best overlapping ``R @ source + t`` with ``target``.

    Parameters
    ----------
    source, target : Surfels
        Only positions within ``extent`` (horizontally) and ``height`` (vertically) metres of
        each cloud's own sensor origin count.
    rotations : (K, 3, 3) array_like
        Rotations applied to the source first; the target's spectrum is computed once for all.
    cell : float
        Grid cell (m): the answer is good to about one cell, which the refinement removes.

    Returns
    -------
    (K, 3) float64
        The translations (metres).
    """
    Rs = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    half = np.array([extent, extent, height])
    n = np.ceil(2 * half / cell).astype(int)
    shape = tuple(int(2 * v) for v in n)  # twice the box: shifts do not wrap around
    spectrum = np.fft.rfftn(_occupancy(target.positions.astype(np.float64), -half, cell, shape))
    src = source.positions.astype(np.float64)
    out = np.zeros((len(Rs), 3))
    for i, R in enumerate(Rs):
        gs = _occupancy(src @ R.T, -half, cell, shape)
        corr = np.fft.irfftn(spectrum * np.conj(np.fft.rfftn(gs)), s=shape)
        peak = np.array(np.unravel_index(int(np.argmax(corr)), shape))
        out[i] = np.where(peak > np.asarray(shape) // 2, peak - np.asarray(shape), peak) * cell
    return out
