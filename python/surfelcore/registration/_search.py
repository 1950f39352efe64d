"""Coarse pose search for ``register``: scores for candidate rotations, and their translation.

The network ranks the 60 group cells well but says little about the rotation inside a cell, and
its translation is metres off (an equivariant encoder is translation invariant by construction,
so translation must be regressed). Two cheap, network-free measures fill the gap:

- :func:`normal_agreement`: how well the scans' normal distributions agree under a rotation;
  translation-free, so hundreds of candidate rotations cost milliseconds;
- :func:`correlation_peaks`: for a fixed rotation, the translation that best overlaps the two
  scans, the peak of the cross-correlation of their occupancy grids (every shift at once, by
  FFT), and how large that overlap is.
"""

from __future__ import annotations

import functools

import numpy as np

from ..config import REGISTER_DEFAULTS, RegisterConfig, grid_slack, search_grid_size
from ..geometry import ROTATION_ATOL, axis_angle_matrix
from ..surfels._surfels import Surfels
from ..surfels._validation import num_threads as _validated_threads
from ..surfels._validation import rotation_stack

__all__ = ["correlation_peaks", "dominant_normal", "local_rotations", "normal_agreement"]


def checked_surfels(value: object, name: str) -> Surfels:
    """``value`` if it is a :class:`~surfelcore.Surfels`, else ``TypeError`` naming ``name``
    (the search stages read its fields; an array said "no attribute 'valid_weights'")."""
    if not isinstance(value, Surfels):
        raise TypeError(
            f"{name} must be surfelcore.Surfels (from make_surfels), got {type(value).__name__}"
        )
    return value


def checked_config(
    config: object, default: RegisterConfig | None = REGISTER_DEFAULTS
) -> RegisterConfig:
    """``config`` if it is a RegisterConfig (``None``: ``default``, when there is one), else
    ``TypeError``."""
    if config is None and default is not None:
        return default
    if not isinstance(config, RegisterConfig):
        raise TypeError(f"config must be a RegisterConfig, got {type(config).__name__}")
    return config


def _checked_rotations(rotations: object) -> np.ndarray:
    return rotation_stack(rotations, "rotations", ROTATION_ATOL).reshape(-1, 3, 3)


def _occupancy(points: np.ndarray, lo: np.ndarray, cell: float, shape: np.ndarray) -> np.ndarray:
    """Binary grid of the points in the box [lo, lo + shape * cell), as float32."""
    idx = np.floor((points - lo) / cell).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < shape), axis=1)
    grid = np.zeros(tuple(shape), dtype=np.float32)
    grid[tuple(idx[ok].T)] = 1.0
    return grid


def _fft_size(n: int) -> int:
    """The smallest 2^a 3^b 5^c >= n (sizes pocketfft transforms fastest)."""
    while True:
        m = n
        for p in (2, 3, 5):
            while m % p == 0:
                m //= p
        if m == 1:
            return n
        n += 1


def dominant_normal(surfels: Surfels) -> np.ndarray:
    """Unit axis most normals lie along (the top eigenvector of their weighted scatter): the
    ground's normal in a LiDAR scan, the floor's indoors. Its sign is arbitrary."""
    surfels = checked_surfels(surfels, "surfels")
    n = surfels.normals.astype(np.float64)
    w = surfels.valid_weights.astype(np.float64)
    return np.linalg.eigh((n * w[:, None]).T @ n)[1][:, -1]


def correlation_peaks(
    source: Surfels,
    target: Surfels,
    rotations: np.ndarray,
    config: RegisterConfig | None = None,
    *,
    num_threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per rotation R, the translation t best overlapping ``R @ source + t`` with ``target``
    (the peak of the cross-correlation of their occupancy grids), and that overlap as a share of
    the source's occupied cells: both what a start's translation and a rotation's rank need. One
    target spectrum for all rotations, which go through SciPy's FFT in batches (float32).

    Parameters
    ----------
    source, target : Surfels
        Only positions within ``extent`` (horizontally) and ``height`` (vertically) metres of
        each cloud's own sensor origin count.
    rotations : (K, 3, 3) array_like
        Rotations applied to the source first (orthonormal within
        :data:`surfelcore.geometry.ROTATION_ATOL`).
    config : RegisterConfig, optional
        The ``correlation_*`` fields (default ``REGISTER_DEFAULTS``):

        * ``correlation_cell``: grid cell (m); the answer is good to about one cell, which the
          refinement removes;
        * ``correlation_extent``, ``correlation_height``: the box (m, horizontally and
          vertically around each cloud's own origin) whose surfels count;
        * ``correlation_max_shift``, ``correlation_max_vertical_shift``: translations searched
          (m, per horizontal axis and vertically). The grids are padded by just this much, so a
          smaller window is cheaper: the default 32 m takes the 96 m box to 64 cells of 2 m
          instead of the 96 a full-range search needs;
        * ``correlation_plane_angle_deg``: surfels whose normal (rotated, in the source) lies
          within this angle of the target's :func:`dominant_normal` are left out of both grids.
          In a LiDAR scan those are the ground: two scans' ground disks, each centred on its
          sensor, overlap best at zero shift whatever the true translation, and with the
          rotation a few degrees off they outweigh the walls, poles and cars that pin the
          shift. None keeps every surfel;
        * ``correlation_chunk``: rotations per FFT batch.
    num_threads : int, optional
        FFT workers (default: every core); the result does not depend on it.

    Returns
    -------
    shifts : (K, 3) float64
        The translations (metres).
    overlaps : (K,) float64
        The overlap at each peak, in [0, 1].
    """
    from scipy import fft

    source, target = checked_surfels(source, "source"), checked_surfels(target, "target")
    Rs, cfg = _checked_rotations(rotations), checked_config(config)
    workers = _validated_threads(num_threads)  # 1 in a forked child
    cell, extent, height = cfg.correlation_cell, cfg.correlation_extent, cfg.correlation_height
    max_shift, max_vertical_shift = cfg.correlation_max_shift, cfg.correlation_max_vertical_shift
    plane_angle_deg, chunk = cfg.correlation_plane_angle_deg, cfg.correlation_chunk
    half = np.array([extent, extent, height])
    window = np.array([max_shift, max_shift, max_vertical_shift])
    box = np.ceil(2 * half / cell).astype(int)
    reach = np.ceil(window / cell).astype(int)
    # Circular correlation equals the linear one for every shift |s| <= reach when the grid
    # holds the box plus reach: a shifted cell either stays inside the grid or wraps onto the
    # zero padding. Shifts beyond the window are masked out (they may alias).
    shape = tuple(_fft_size(int(b + r)) for b, r in zip(box, reach, strict=True))
    dims = (1, 2, 3)
    src, tgt = source.positions.astype(np.float64), target.positions.astype(np.float64)
    src_normals = source.normals.astype(np.float64)
    if plane_angle_deg is not None:
        axis = dominant_normal(target)
        cos_max = float(np.cos(np.radians(plane_angle_deg)))
        tgt = tgt[np.abs(target.normals.astype(np.float64) @ axis) < cos_max]

    def source_grid(R: np.ndarray) -> np.ndarray:
        # (R n) . axis = n . (R^T axis): the plane test without rotating every normal.
        kept = src if plane_angle_deg is None else src[np.abs(src_normals @ (R.T @ axis)) < cos_max]
        return _occupancy(kept @ R.T, -half, cell, box)

    spectrum = fft.rfftn(_occupancy(tgt, -half, cell, box), s=shape, workers=workers)
    offsets = [np.where(np.arange(n) > n // 2, np.arange(n) - n, np.arange(n)) for n in shape]
    inside = np.logical_and.reduce(
        np.meshgrid(*[np.abs(o) <= r for o, r in zip(offsets, reach, strict=True)], indexing="ij")
    )
    shifts, scores = np.zeros((len(Rs), 3)), np.zeros(len(Rs))
    for start in range(0, len(Rs), chunk):
        g = np.stack([source_grid(R) for R in Rs[start : start + chunk]])
        spectra = fft.rfftn(g, s=shape, axes=dims, workers=workers)
        corr = fft.irfftn(spectrum * np.conj(spectra), s=shape, axes=dims, workers=workers)
        corr = np.where(inside, corr, -1.0).reshape(len(g), -1)
        flat = corr.argmax(1)
        value = corr[np.arange(len(g)), flat]
        peak = np.unravel_index(flat, shape)
        done = slice(start, start + len(g))
        shifts[done] = np.stack([o[i] for o, i in zip(offsets, peak, strict=True)], axis=1) * cell
        scores[done] = np.maximum(value, 0.0) / np.maximum(g.reshape(len(g), -1).sum(1), 1.0)
    return shifts, scores


def local_rotations(radius_deg: float, step_deg: float) -> np.ndarray:
    """Rotations exp([w]) for rotation vectors w on a cubic grid of ``step_deg`` inside the ball
    of ``radius_deg`` (the identity first): the neighbourhood a rotation hypothesis is searched
    in. 30 / 15 degrees gives 33 rotations, each within ~13 degrees of any rotation of the ball.
    ``radius_deg`` in [0, 180], ``step_deg`` > 0, a grid of at most RegisterConfig's bound.

    Each axis runs from ``-radius_deg`` in steps of ``step_deg``, so the grid holds 0 only when
    the radius is a whole number of steps; otherwise the identity takes the place of the grid
    point nearest it (the first by norm). RegisterConfig's 37.5 / 15 gives the points
    +-7.5 and +-22.5 degrees an axis, 56 inside the ball, and the identity replaces
    (-7.5, -7.5, -7.5): 56 rotations. On val that corner costs nothing (99 of 112 pairs with it
    added, as without), and a grid through zero (81) registers one fewer
    (``benchmarks/val_search_grid.py``), so the grid stays as it is."""
    # both angles checked, and a huge grid refused
    search_grid_size(radius_deg, step_deg, "radius_deg / step_deg")
    radius_deg, step_deg = float(radius_deg), float(step_deg)
    slack = grid_slack(step_deg)
    r = np.arange(-radius_deg, radius_deg + slack, step_deg)
    w = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    w = w[np.linalg.norm(w, axis=1) <= radius_deg + slack]
    w = w[np.argsort(np.linalg.norm(w, axis=1), kind="stable")]
    out = [np.eye(3)]
    for v in w[1:]:
        angle = float(np.linalg.norm(v))
        out.append(axis_angle_matrix(v / angle, angle))
    return np.array(out)


# Normal-distribution agreement (an extended Gaussian image on an equal-area sphere grid of
# nz bands in z times nphi in azimuth).


_AGREEMENT_CHUNK = 4096
"""Rotations scored at once by normal_agreement (~50 MB of float64 at 512 bins)."""


def _sphere_bins(normals: np.ndarray, nz: int, nphi: int) -> np.ndarray:
    iz = np.clip(((normals[..., 2] + 1.0) * (0.5 * nz)).astype(np.int64), 0, nz - 1)
    phi = np.arctan2(normals[..., 1], normals[..., 0])
    ip = np.clip(((phi + np.pi) * (nphi / (2 * np.pi))).astype(np.int64), 0, nphi - 1)
    return iz * nphi + ip


@functools.cache
def _bin_centres(nz: int, nphi: int) -> np.ndarray:
    z = -1.0 + (np.arange(nz) + 0.5) * (2.0 / nz)
    phi = -np.pi + (np.arange(nphi) + 0.5) * (2 * np.pi / nphi)
    Z, P = np.meshgrid(z, phi, indexing="ij")
    S = np.sqrt(1.0 - Z**2)
    centres = np.stack([S * np.cos(P), S * np.sin(P), Z], -1).reshape(-1, 3)
    centres.flags.writeable = False  # cached: shared by every call
    return centres


@functools.lru_cache(maxsize=4)
def _smoothing(kappa: float, nz: int, nphi: int) -> np.ndarray:
    """(cells, cells) von Mises-Fisher weights between the cell centres (~7 ms to build for 512
    cells: cached). The last few only: unbounded, a sweep over agreement_kappa kept every
    matrix (128 MB each at RegisterConfig's 4,096 cells; 12 kappas held 1.7 GB)."""
    centres = _bin_centres(nz, nphi)
    kernel = np.exp(kappa * (centres @ centres.T - 1.0))
    kernel.flags.writeable = False
    return kernel


def _normal_histogram(surfels: Surfels, power: float, nz: int, nphi: int) -> np.ndarray:
    w = surfels.valid_weights.astype(np.float64)
    h = np.bincount(
        _sphere_bins(surfels.normals.astype(np.float64), nz, nphi), weights=w, minlength=nz * nphi
    )
    h = h**power
    return h / max(h.sum(), 1e-12)


def normal_agreement(
    source: Surfels,
    target: Surfels,
    rotations: np.ndarray,
    config: RegisterConfig | None = None,
) -> np.ndarray:
    """Per rotation R, how well the normals of ``R @ source`` agree with the target's.

    Both clouds' normals are binned on an equal-area sphere grid (``agreement_z_bins`` x
    ``agreement_azimuth_bins`` of ``config``, default 512 cells of ~9 degrees), weighted by
    confidence; the source's histogram is scored against a von Mises-Fisher smoothing
    (concentration ``agreement_kappa``, ~13 degrees) of the target's. Translation plays no part,
    so a thousand rotations cost a few milliseconds. Cell masses are raised to
    ``agreement_power`` first: the ground holds most of a LiDAR scan's normals and pins only two
    of the three angles, and at full weight a degree of tilt outweighs the walls that fix the
    heading.

    Returns
    -------
    (K,) float64
        Higher is better; comparable across rotations of one pair only.
    """
    source, target = checked_surfels(source, "source"), checked_surfels(target, "target")
    Rs, cfg = _checked_rotations(rotations), checked_config(config)
    nz, nphi = int(cfg.agreement_z_bins), int(cfg.agreement_azimuth_bins)
    power = cfg.agreement_power
    centres = _bin_centres(nz, nphi)
    density = _smoothing(float(cfg.agreement_kappa), nz, nphi) @ _normal_histogram(
        target, power, nz, nphi
    )
    h_src = _normal_histogram(source, power, nz, nphi)
    used = np.flatnonzero(h_src)
    out = np.empty(len(Rs))
    # In chunks of rotations: (K, M, 3) float64 at once wanted 7 GB for the largest grid
    # RegisterConfig allows (60 hypotheses x 9,261 rotations); the default's 1,250 are one chunk.
    for lo in range(0, len(Rs), _AGREEMENT_CHUNK):
        chunk = Rs[lo : lo + _AGREEMENT_CHUNK]
        turned = centres[used] @ chunk.transpose(0, 2, 1)  # (k, M, 3): R applied to every bin
        out[lo : lo + len(chunk)] = density[_sphere_bins(turned, nz, nphi)] @ h_src[used]
    return out
