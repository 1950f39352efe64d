"""Geometric context for the surfel descriptors: invariant self- and cross-attention.

Each matching-level surfel's descriptor only sees its encoder neighbourhood, so repeated
structure (poles, façades, a corridor's walls) gives many equally good matches. Following
GeoTransformer (``docs: equivariant-correspondences.md``), the descriptors of both clouds attend
to each other before matching:

- **self-attention** within a cloud, its logits biased by an embedding of each pair's distance
  (in units of the cloud's point spacing) and of the angle between their normals: where the
  others are, not only what they look like;
- **cross-attention** from each cloud to the other one (no geometry: the clouds' frames are
  unrelated).

Every input is rotation invariant (descriptors pooled over the group, distances, unoriented
normal angles), so the output is too, and the head stays exactly equivariant. The last map
starts at zero, so an untrained context returns the descriptors unchanged.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..surfels._validation import integer

__all__ = ["GeometricContext", "geometric_embedding"]


def geometric_embedding(
    positions: Tensor,
    normals: Tensor,
    spacing: Tensor,
    buckets: int = 16,
    angle_bins: int = 4,
    keys: int | None = None,
) -> Tensor:
    """Invariant pair classes of one cloud: distance bucket x normal-angle bin.

    Distances are bucketed by half octaves from half a point spacing (bucket 0: nearer than
    that, including the surfel itself; the last bucket: everything beyond), the angle between
    the two normals (unoriented, ``|n_i . n_j|``) in ``angle_bins`` equal bins. A learnt table
    per layer turns each class into a bias per attention head: a gather instead of a kernel
    expansion (a 16-kernel RBF embedding of 512 x 512 pairs took ~100 ms per cloud).

    Parameters
    ----------
    positions, normals : (B, M, 3) Tensor
    spacing : (B,) Tensor
        Metres per unit (the cloud's point spacing): the classes are scale free.
    buckets, angle_bins : int
    keys : int, optional
        Classes against the first ``keys`` surfels only (default: all M).

    Returns
    -------
    (B, M, K) int64 Tensor
        ``bucket * angle_bins + bin``, in ``[0, buckets * angle_bins)``.
    """
    # Distances from coordinate differences (not cdist's expanded form), so rotated copies
    # of a cloud get the same classes up to the rounding of the coordinates themselves.
    k = positions.shape[1] if keys is None else min(int(keys), positions.shape[1])
    r2 = sum(
        (x.unsqueeze(2) - x[:, None, :k]).square() for x in positions.unbind(-1)
    )  # per coordinate: three contiguous (M, K) passes
    r = r2.sqrt() / spacing.view(-1, 1, 1)
    bucket = (2.0 * torch.log2(r.clamp_min(1e-12) / 0.5)).floor().clamp(-1, buckets - 2) + 1
    cos = (normals @ normals[:, :k].transpose(1, 2)).abs()
    angle = (cos * angle_bins).floor().clamp(0, angle_bins - 1)
    return (bucket * angle_bins + angle).long()


class _Attention(nn.Module):
    """Multi-head attention with an optional additive bias per head."""

    def __init__(self, channels: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(channels, 3 * channels)
        self.out = nn.Linear(channels, channels)

    def forward(self, x: Tensor, y: Tensor, bias: Tensor | None, key_mask: Tensor) -> Tensor:
        b, m, c = x.shape
        h = self.heads
        q = F.linear(x, self.qkv.weight[:c], self.qkv.bias[:c])
        kv = F.linear(y, self.qkv.weight[c:], self.qkv.bias[c:])
        k, v = kv.split(c, dim=-1)

        def split(t: Tensor) -> Tensor:
            return t.view(b, -1, h, c // h).transpose(1, 2)  # (B, h, M, c/h)

        # Torch's fused attention: softmax(q k^T / sqrt(c/h) + mask) v by blocks of queries,
        # without the (heads, M, K) logits and weights in memory (~40 % of the time here).
        mask = bias
        if not bool(key_mask.all()):
            hidden = ~key_mask[:, None, None, :]
            mask = (
                torch.zeros(hidden.shape, dtype=x.dtype, device=x.device) if mask is None else mask
            ).masked_fill(hidden, -math.inf)
        att = F.scaled_dot_product_attention(
            split(q), split(k), split(v), attn_mask=mask, scale=1.0 / math.sqrt(c // h)
        )
        return self.out(att.transpose(1, 2).reshape(b, m, c))


class _ContextLayer(nn.Module):
    """Self-attention (geometry-biased), cross-attention, feed-forward; pre-norm residuals.

    Works on both clouds as one batch ``z = [source; target]`` of ``2B``: the cross-attention's
    partner of row ``b`` is row ``b + B`` and back (:func:`_swap`), so every product runs once.
    """

    def __init__(self, channels: int, heads: int, geometry: int, hidden: int) -> None:
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(geometry, heads))
        self.self_norm = nn.LayerNorm(channels)
        self.self_attention = _Attention(channels, heads)
        self.cross_norm = nn.LayerNorm(channels)
        self.cross_attention = _Attention(channels, heads)
        self.ffn_norm = nn.LayerNorm(channels)
        self.ffn = nn.Sequential(
            nn.Linear(channels, hidden), nn.GELU(), nn.Linear(hidden, channels)
        )

    def forward(self, z: Tensor, classes: Tensor, key_mask: Tensor) -> Tensor:
        keys = key_mask.shape[1]  # each cloud's first surfels
        # The table (heads, classes) gathered straight into (2B, heads, M, K), contiguous as
        # the fused attention reads it: both broadcast over what they do not vary in (an
        # embedding's (2B, M, K, heads) rows of 4 values, permuted, took ~4x as long with the
        # copy the attention then made of it).
        b, m, k = classes.shape
        heads = self.bias.shape[1]
        table = self.bias.t().view(1, heads, 1, -1).expand(b, heads, m, -1)
        bias = torch.gather(table, 3, classes.unsqueeze(1).expand(b, heads, m, k))
        h = self.self_norm(z)
        z = z + self.self_attention(h, h[:, :keys], bias, key_mask)
        h = self.cross_norm(z)
        z = z + self.cross_attention(h, _swap(h)[:, :keys], None, _swap(key_mask))
        return z + self.ffn(self.ffn_norm(z))


def _swap(z: Tensor) -> Tensor:
    """``[source; target]`` -> ``[target; source]`` along the batch axis."""
    half = len(z) // 2
    return torch.cat([z[half:], z[:half]])


class GeometricContext(nn.Module):
    """Self- and cross-attention over two clouds' invariant descriptors (GeoTransformer-like).

    Parameters
    ----------
    channels : int
        Descriptor width D.
    layers : int
        Self + cross + feed-forward blocks.
    heads : int
    buckets, angle_bins : int
        Pair classes of :func:`geometric_embedding`.
    keys : int, optional
        Every surfel attends to the first ``keys`` surfels of each cloud only (a farthest-point
        prefix: spread over the whole scan), which costs ``M * keys`` instead of ``M^2``
        (default: all of them).
    hidden : int
        Feed-forward width.
    """

    def __init__(
        self,
        channels: int,
        layers: int = 2,
        heads: int = 4,
        buckets: int = 16,
        angle_bins: int = 4,
        hidden: int = 128,
        keys: int | None = None,
    ) -> None:
        super().__init__()
        # heads=0 was a ZeroDivisionError, 2.5 layers a TypeError from range; keys=0 silently
        # attended to nothing (the head's context_keys=0 means all: it passes None). At most
        # ModelConfig's 16 blocks.
        channels = integer(channels, "channels", 1)
        layers = integer(layers, "layers", 0, 16)
        heads = integer(heads, "heads", 1)
        hidden = integer(hidden, "hidden", 1)
        if channels % heads:
            raise ValueError(f"channels ({channels}) must be a multiple of heads ({heads})")
        self.buckets = integer(buckets, "buckets", 1)
        self.angle_bins = integer(angle_bins, "angle_bins", 1)
        self.keys = None if keys is None else integer(keys, "keys", 1)
        self.layers = nn.ModuleList(
            _ContextLayer(channels, heads, self.buckets * self.angle_bins, hidden)
            for _ in range(layers)
        )
        self.norm = nn.LayerNorm(channels)
        self.out = nn.Linear(channels, channels)
        nn.init.zeros_(self.out.weight)  # untrained: the descriptors pass unchanged
        nn.init.zeros_(self.out.bias)

    def forward(
        self,
        source: tuple[Tensor, Tensor, Tensor, Tensor],
        target: tuple[Tensor, Tensor, Tensor, Tensor],
        source_spacing: Tensor,
        target_spacing: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """Unit descriptors of both clouds with context.

        Parameters
        ----------
        source, target : tuple of Tensor
            ``(positions (B, M, 3), normals (B, M, 3), weights (B, M), descriptors (B, M, D))``.
            Surfels with zero weight are not attended to (unless no surfel has weight).
        source_spacing, target_spacing : (B,) Tensor
            Each cloud's point spacing (metres).

        Returns
        -------
        (B, M, D), (B, N, D) Tensor
            Unit norm.
        """
        (ps, ns, ws, ds), (pt, nt, wt, dt) = source, target
        m, n = ds.shape[1], dt.shape[1]
        size = max(m, n)

        def padded(t: Tensor) -> Tensor:  # (B, M, ...) -> (B, size, ...) with zeros
            extra = size - t.shape[1]
            if not extra:
                return t
            return torch.cat([t, t.new_zeros(t.shape[0], extra, *t.shape[2:])], dim=1)

        # Both clouds as one batch; a smaller cloud is padded with surfels no one attends to.
        pos, nrm, d = (torch.cat([padded(x), padded(y)]) for x, y in ((ps, pt), (ns, nt), (ds, dt)))
        spacing = torch.cat([source_spacing, target_spacing])
        classes = geometric_embedding(pos, nrm, spacing, self.buckets, self.angle_bins, self.keys)
        keys = classes.shape[2]
        valid = torch.cat([padded(ws), padded(wt)])[:, :keys] > 0
        b = len(ds)
        count = torch.tensor([m] * b + [n] * b, device=valid.device)
        real = torch.arange(keys, device=valid.device) < count[:, None]  # not padding
        # Surfels with weight are the keys; a cloud with none attends to all its own.
        key_mask = valid | (real & ~valid.any(dim=1, keepdim=True))
        z = d
        for layer in self.layers:
            z = layer(z, classes, key_mask)
        out = F.normalize(d + self.out(self.norm(z)), dim=-1)
        return out[:b, :m], out[b:, :n]
