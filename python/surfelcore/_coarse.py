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

__all__ = ["correlation_peaks", "local_rotations"]


def _occupancy(
    points: np.ndarray, lo: np.ndarray, cell: float, shape: tuple[int, ...]
) -> np.ndarray:
    idx = np.floor((points - lo) / cell).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < np.asarray(shape) // 2), axis=1)  # lower half: zero padding
    grid = np.zeros(shape, dtype=np.float32)
    grid[tuple(idx[ok].T)] = 1.0
    return grid


def correlation_peaks(
    source: Surfels,
    target: Surfels,
    rotations: np.ndarray,
    *,
    cell: float = 1.0,
    extent: float = 48.0,
    height: float = 8.0,
    chunk: int = 32,
) -> tuple[np.ndarray, np.ndarray]:
    """Per rotation R, the translation t best overlapping ``R @ source + t`` with ``target``
    (the peak of the cross-correlation of their occupancy grids), and that overlap as a share of
    the source's occupied cells: both what a start's translation and a rotation's rank need. One
    target spectrum for all rotations, which go through torch's FFT in batches (float32,
    threaded).

    Parameters
    ----------
    source, target : Surfels
        Only positions within ``extent`` (horizontally) and ``height`` (vertically) metres of
        each cloud's own sensor origin count.
    rotations : (K, 3, 3) array_like
        Rotations applied to the source first.
    cell : float
        Grid cell (m): the answer is good to about one cell, which the refinement removes.
    chunk : int
        Rotations per FFT batch.

    Returns
    -------
    shifts : (K, 3) float64
        The translations (metres).
    overlaps : (K,) float64
        The overlap at each peak, in [0, 1].
    """
    import torch

    Rs = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    half = np.array([extent, extent, height])
    n = np.ceil(2 * half / cell).astype(int)
    shape = tuple(int(2 * v) for v in n)  # twice the box: shifts do not wrap around
    dims = (1, 2, 3)
    target_grid = _occupancy(target.positions.astype(np.float64), -half, cell, shape)
    spectrum = torch.fft.rfftn(torch.from_numpy(target_grid))
    src = source.positions.astype(np.float64)
    shifts, scores = np.zeros((len(Rs), 3)), np.zeros(len(Rs))
    for start in range(0, len(Rs), chunk):
        grids = np.stack(
            [_occupancy(src @ R.T, -half, cell, shape) for R in Rs[start : start + chunk]]
        )
        g = torch.from_numpy(grids)
        corr = torch.fft.irfftn(
            spectrum * torch.conj(torch.fft.rfftn(g, dim=dims)), s=shape, dim=dims
        )
        value, flat = corr.flatten(1).max(1)
        peak = np.stack(np.unravel_index(flat.numpy(), shape), axis=1)
        size = np.asarray(shape)
        shifts[start : start + len(grids)] = np.where(peak > size // 2, peak - size, peak) * cell
        occupied = g.flatten(1).sum(1).clamp_min(1.0)
        scores[start : start + len(grids)] = (value / occupied).numpy()
    return shifts, scores


def local_rotations(radius_deg: float, step_deg: float) -> np.ndarray:
    """Rotations exp([w]) for rotation vectors w on a cubic grid of ``step_deg`` inside the ball
    of ``radius_deg`` (the identity first): the neighbourhood a rotation hypothesis is searched
    in. 30 / 15 degrees gives 33 rotations, each within ~13 degrees of any rotation of the ball."""
    from .data import axis_angle_matrix

    r = np.arange(-radius_deg, radius_deg + 1e-9, step_deg)
    w = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    w = w[np.linalg.norm(w, axis=1) <= radius_deg + 1e-9]
    w = w[np.argsort(np.linalg.norm(w, axis=1), kind="stable")]
    out = [np.eye(3)]
    for v in w[1:]:
        angle = float(np.linalg.norm(v))
        out.append(axis_angle_matrix(v / angle, angle))
    return np.array(out)
