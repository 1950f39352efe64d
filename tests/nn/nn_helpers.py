"""Test inputs for the network tests: tie-free random clouds and float64 group transforms."""

from __future__ import annotations

import numpy as np
import torch

import surfelcore
from surfelcore.nn import LayerConfig, ModelConfig, group_tables


def surface_cloud(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points and unit normals on a noisy box corner plus a sphere cap (anisotropic, like a scan).

    Returns float64 (n, 3) positions centred near 0 with spread about 1, and (n, 3) normals.
    """
    parts, normals = [], []
    sizes = rng.multinomial(n, [0.35, 0.25, 0.2, 0.2])
    for axis, m in enumerate(sizes[:3]):
        p = rng.uniform(0.0, [1.6, 1.0, 0.7], size=(m, 3))
        p[:, axis] = rng.normal(0.0, 0.01, m)
        nrm = np.zeros((m, 3))
        nrm[:, axis] = 1.0
        parts.append(p)
        normals.append(nrm)
    d = rng.normal(size=(sizes[3], 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:, 2] = np.abs(d[:, 2])
    parts.append(np.array([1.2, 0.6, 0.2]) + 0.35 * d)
    normals.append(d)
    pos = np.concatenate(parts)
    nrm = np.concatenate(normals)
    nrm = nrm + rng.normal(0.0, 0.05, nrm.shape)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    order = rng.permutation(n)
    pos, nrm = pos[order], nrm[order]
    return pos - pos.mean(0), nrm


def fps_numpy(points: np.ndarray) -> np.ndarray:
    """Brute-force farthest-point order from point 0 (reference)."""
    picked = [0]
    d = np.full(len(points), np.inf)
    for _ in range(len(points) - 1):
        d = np.minimum(d, ((points - points[picked[-1]]) ** 2).sum(1))
        picked.append(int(np.argmax(d)))
    return np.array(picked)


def neighbour_margin(positions: np.ndarray, config: ModelConfig) -> float:
    """Smallest gap of any neighbour distance to a ball radius or to the k-th/k+1-th boundary.

    A margin far above float32 rounding means a rotated copy finds the same neighbourhoods.
    """
    margin = np.inf
    n = len(positions)
    for layer in config.layers:
        m = max(1, n // layer.stride)
        d = np.sqrt(((positions[:m, None] - positions[None, :n]) ** 2).sum(-1))
        margin = min(margin, np.abs(d - layer.radius).min())
        ds = np.sort(d, axis=1)
        if n > layer.neighbours:
            kth, nxt = ds[:, layer.neighbours - 1], ds[:, layer.neighbours]
            crowded = nxt <= layer.radius  # the cap, not the radius, decides membership
            if crowded.any():
                margin = min(margin, (nxt - kth)[crowded].min())
        n = m
    return float(margin)


def normalise(pos: np.ndarray, weights: np.ndarray, quantile: float = 0.9) -> np.ndarray:
    """What ``pair_frame`` does to one cloud: centre on the weighted centroid, unit quantile."""
    w = weights + 1e-6
    centred = pos - (w[:, None] * pos).sum(0) / w.sum()
    return centred / np.quantile(np.linalg.norm(centred, axis=1), quantile)


def tie_free_cloud(
    n: int, config: ModelConfig, seed: int = 0, margin: float = 2e-6
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A farthest-point-ordered surface cloud, already normalised, without neighbour near-ties.

    The positions are centred on their confidence-weighted centroid and scaled to a unit 0.9
    quantile radius (so the model's own normalisation is the identity up to rounding); no
    neighbour distance comes within ``margin`` of a ball radius or a k-th-neighbour boundary.

    Returns float64 positions (n, 3), normals (n, 3) and confidences (n,) in [0.2, 1].
    """
    for s in range(seed, seed + 200):
        rng = np.random.default_rng(s)
        pos, nrm = surface_cloud(n, rng)
        weights = rng.uniform(0.2, 1.0, n)
        order = fps_numpy(pos)
        pos, nrm, weights = normalise(pos[order], weights[order]), nrm[order], weights[order]
        if neighbour_margin(pos, config) > margin:
            return pos, nrm, weights
    raise RuntimeError("no tie-free cloud found")  # would be a bug in the helper


def group_rotations_f64() -> np.ndarray:
    return group_tables().rotations


def rotate_batch(
    rotations: np.ndarray, pos: np.ndarray, nrm: np.ndarray, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotate in float64, then cast: (G, n, 3) positions and normals."""
    p = np.einsum("gij,nj->gni", rotations, pos)
    q = np.einsum("gij,nj->gni", rotations, nrm)
    return torch.tensor(p, dtype=dtype), torch.tensor(q, dtype=dtype)


def random_rotations(k: int, rng: np.random.Generator) -> np.ndarray:
    """k uniformly random rotation matrices (float64)."""
    q = rng.normal(size=(k, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def small_config(**kw) -> ModelConfig:
    """A two-block network of 32 points: fast enough for the input-checking tests."""
    layers = (LayerConfig(8, 2, 0.25, 16), LayerConfig(16, 2, 0.4, 16))
    return ModelConfig(
        num_points=32,
        layers=layers,
        descriptor_channels=16,
        attention_channels=16,
        head_hidden=8,
        **kw,
    )


def gaussian_surfels(n: int = 80, seed: int = 0) -> surfelcore.Surfels:
    """``n`` surfels at Gaussian positions with random unit normals and radii in [0, 0.5]."""
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return surfelcore.Surfels(rng.normal(size=(n, 3)), normals, rng.uniform(0.0, 0.5, n))
