"""E2PN building blocks: ball neighbourhoods, kernel correlation and the S2 anchor convolution.

Feature layout throughout is ``(B, N, C, A)``: batch, points, channels, the 12 anchors. A rotation
``g`` of the input permutes the anchor axis, ``F'[..., perm[g, a]] = F[..., a]``, and leaves the
point axis alone (farthest-point order and neighbourhoods depend on distances only).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..surfels._validation import boolean, integer, number_in
from ._config import leaky_slope as _leaky_slope
from ._geometry import floating
from ._group import group_tables

__all__ = [
    "E2PNBlock",
    "KernelConv",
    "aggregate",
    "ball_neighbours",
    "direction_kernel_weights",
    "equivariant_instance_norm",
    "farthest_point_order",
    "gather_points",
    "k_nearest",
    "kernel_orbits",
    "position_kernel_weights",
]

NUM_ANCHORS = 12


def kernel_orbits(kernel_perm: np.ndarray) -> tuple[np.ndarray, int]:
    """Orbit (weight index) of every (output anchor, kernel point, input anchor) triple.

    The weight of the reference output anchor, ``W0(k, a)``, is tied to be invariant under the
    stabiliser ``H`` acting on ``(k, a)`` together; output anchor ``r`` reads
    ``W_r(k, a) = W0(s_r^-1 k, s_r^-1 a)``, which makes the layer exactly equivariant.

    Parameters
    ----------
    kernel_perm : (60, K) int64 array
        How each group element permutes the K kernel points (a centre point maps to itself).

    Returns
    -------
    table : (12, K, 12) int64 array
        ``table[r, k, a]``: the free weight used by output anchor r for kernel point k and input
        anchor a.
    num_orbits : int
        36 for the 13 position kernel points, 32 for the 12 direction kernels.
    """
    t = group_tables()
    num_k = kernel_perm.shape[1]
    ref = -np.ones((num_k, NUM_ANCHORS), dtype=np.int64)
    count = 0
    for k in range(num_k):
        for a in range(NUM_ANCHORS):
            if ref[k, a] < 0:
                for h in t.stabiliser:
                    ref[kernel_perm[h, k], t.perm[h, a]] = count
                count += 1
    table = np.empty((NUM_ANCHORS, num_k, NUM_ANCHORS), dtype=np.int64)
    for r in range(NUM_ANCHORS):
        s_inv = t.inv[t.sections[r]]
        table[r] = ref[kernel_perm[s_inv][:, None], t.perm[s_inv][None, :]]
    return table, count


def position_kernel_perm() -> np.ndarray:
    """(60, 13) action on the position kernel points: 12 vertices, then the fixed centre."""
    perm = group_tables().perm
    return np.concatenate([perm, np.full((60, 1), NUM_ANCHORS, dtype=np.int64)], axis=1)


def antipode_table() -> np.ndarray:
    """(12,) the antipode of every icosahedron vertex (the direction kernel's points)."""
    v = group_tables().vertices
    return np.argmin(np.linalg.norm(v[:, None] + v[None], axis=-1), axis=1).astype(np.int64)


def flat_index(index: Tensor, n: int) -> Tensor:
    """Per-batch point indices (B, ...) into N points as indices into the B * N rows of the
    batch flattened (the same shape): batch b's are offset by b * N."""
    b = index.shape[0]
    return index + n * torch.arange(b, device=index.device).view(b, *([1] * (index.dim() - 1)))


def gather_points(values: Tensor, index: Tensor) -> Tensor:
    """Rows of ``values`` picked per batch: (B, N, *rest) and (B, M, k) -> (B, M, k, *rest).

    A flat index on the point axis only, so the backward pass is one ``index_add`` into ``values``
    and never builds an expanded zero tensor.
    """
    b, n = values.shape[:2]
    out = values.reshape(b * n, -1).index_select(0, flat_index(index, n).reshape(-1))
    return out.view(*index.shape, *values.shape[2:])


@torch.no_grad()
def farthest_point_order(positions: Tensor, num_samples: int | None = None) -> Tensor:
    """Farthest-point order starting at point 0, so every prefix is a farthest-point sample.

    For input that is already in farthest-point order from its first point (the output of
    ``make_surfels(num_surfels=...)``), the order is the identity up to distance ties. Ties go
    to the smaller index, as in the C++ sampler.

    Parameters
    ----------
    positions : (B, N, 3) or (N, 3) Tensor
    num_samples : int, optional
        Length of the order (default N).

    Returns
    -------
    (B, num_samples) or (num_samples,) int64 Tensor
    """
    # An integer tensor was "value cannot be converted to type int64_t without overflow".
    floating(positions, "positions")
    squeeze = positions.dim() == 2
    pts = positions.unsqueeze(0) if squeeze else positions
    if pts.dim() != 3 or pts.shape[-1] != 3:
        raise ValueError(
            f"positions must have shape (B, N, 3) or (N, 3), got {tuple(positions.shape)}"
        )
    b, n, _ = pts.shape
    # Not int(): 2.7 was truncated to 2 and True taken as 1 (NumPy integers still pass).
    m = n if num_samples is None else integer(num_samples, "num_samples", -(2**63), 2**63 - 1)
    if not 1 <= m <= n:
        raise ValueError(f"num_samples must be in [1, {n}], got {num_samples}")
    order = torch.zeros(b, m, dtype=torch.long, device=pts.device)
    rows = torch.arange(b, device=pts.device)
    min_d2 = torch.full((b, n), math.inf, dtype=pts.dtype, device=pts.device)
    last = torch.zeros(b, dtype=torch.long, device=pts.device)
    for s in range(1, m):
        d2 = (pts - pts[rows, last].unsqueeze(1)).square().sum(-1)
        torch.minimum(min_d2, d2, out=min_d2)
        last = min_d2.argmax(dim=1)
        order[:, s] = last
    return order[0] if squeeze else order


@torch.no_grad()
def k_nearest(
    queries: Tensor, points: Tensor, k: int, radius: float = math.inf
) -> tuple[Tensor, Tensor]:
    """The k nearest ``points`` of every query (within ``radius``), float64 and exact.

    Ordered by (squared distance, index), so a rotated copy of a cloud finds the same
    neighbours in the same order (float32 rounding would flip near-ties at the k-th place).
    CPU tensors go to the compiled core (a brute-force pass per query, the GIL released:
    ``cdist`` + ``topk`` took ~5 ms for the encoder's first level); tensors on other devices
    take the same distances and a stable sort there. Slots beyond the points in the ball hold
    index 0 and distance inf.

    Parameters
    ----------
    queries : (B, M, 3) Tensor
    points : (B, N, 3) Tensor
    k : int
        At most N.
    radius : float
        Points farther than this never count (inf: every point does).

    Returns
    -------
    index : (B, M, k) int64 Tensor
    distance2 : (B, M, k) float64 Tensor
        Squared distances summed from coordinate differences.
    """
    # An integer first: 2.5 was the compiled core's "incompatible function arguments", True
    # was taken as 1 (ball_neighbours and interpolate_features pass theirs on).
    k = integer(k, "k", -(2**63), 2**63 - 1)
    if not 1 <= k <= points.shape[1]:
        raise ValueError(f"k must be in [1, {points.shape[1]}] (the points), got {k}")
    if points.device.type == "cpu":
        from .. import _core

        index, d2 = _core.nearest_k(
            points.detach().double().contiguous().numpy(),
            queries.detach().double().contiguous().numpy(),
            k,
            radius,
            1,  # the network's one thread per cloud (see surfelcore.register)
        )
        return torch.from_numpy(index), torch.from_numpy(d2)
    return _k_nearest_torch(queries, points, k, radius)


def _k_nearest_torch(
    queries: Tensor, points: Tensor, k: int, radius: float
) -> tuple[Tensor, Tensor]:
    """:func:`k_nearest` in torch ops, for tensors on other devices (same answer)."""
    d2 = (queries.double().unsqueeze(2) - points.double().unsqueeze(1)).square().sum(-1)
    d2 = d2.masked_fill(~(d2 <= radius * radius), math.inf)  # outside the ball, and NaN
    # The smallest (distance, index): a stable sort keeps equal distances in index order.
    d2, index = torch.sort(d2, dim=-1, stable=True)
    index, d2 = index[..., :k].contiguous(), d2[..., :k].contiguous()
    return torch.where(torch.isfinite(d2), index, 0), d2


@torch.no_grad()
def ball_neighbours(
    centres: Tensor, points: Tensor, radius: float, k: int
) -> tuple[Tensor, Tensor]:
    """The (at most) k nearest points within ``radius`` of each centre.

    See :func:`k_nearest` (float64, exact, the same sets for a rotated copy).

    Parameters
    ----------
    centres : (B, M, 3) Tensor
    points : (B, N, 3) Tensor
    radius : float
    k : int
        Neighbours kept; clipped to N.

    Returns
    -------
    index : (B, M, k') int64 Tensor
        Indices into ``points``, k' = min(k, N), nearest first; slots beyond the points in
        the ball hold index 0.
    inside : (B, M, k') bool Tensor
        True for neighbours within the radius.
    """
    k = integer(k, "k", 1)  # before the clip: min(10.5, N) passed as N
    index, d2 = k_nearest(centres, points, min(k, points.shape[1]), radius)
    return index.to(centres.device), torch.isfinite(d2).to(centres.device)


def position_kernel_weights(relative: Tensor, kernel_points: Tensor, sigma: float) -> Tensor:
    """Correlation ``max(0, 1 - |d_j - kappa_k|^2 / sigma)`` of neighbours with kernel points.

    Parameters
    ----------
    relative : (B, M, k, 3) Tensor
        Neighbour positions relative to their centre.
    kernel_points : (K, 3) Tensor
    sigma : float

    Returns
    -------
    (B, M, K, k) Tensor
    """
    # |d - kappa|^2 = |d|^2 - 2 d.kappa + |kappa|^2, without a (B, M, K, k, 3) intermediate.
    d2 = relative.square().sum(-1).unsqueeze(-2)  # (B, M, 1, k)
    cross = torch.einsum("bmjc,kc->bmkj", relative, kernel_points)
    k2 = kernel_points.square().sum(-1).view(-1, 1)
    return torch.clamp(1.0 - (d2 - 2.0 * cross + k2) / sigma, min=0.0)


def direction_kernel_weights(
    normals: Tensor, directions: Tensor, sigma: float, oriented: bool = False
) -> Tensor:
    """Correlation ``max(0, 1 - |n_j - v_k|^2 / sigma)`` of neighbour normals with directions.

    Unoriented normals take the better of +n and -n; that stays equivariant because the
    icosahedron is centrally symmetric.

    Parameters
    ----------
    normals : (B, M, k, 3) Tensor
        Unit normals of the neighbours.
    directions : (K, 3) Tensor
        Unit kernel directions (the 12 vertices).
    sigma : float
    oriented : bool

    Returns
    -------
    (B, M, K, k) Tensor
    """
    # For unit vectors |n - v|^2 = 2 - 2 n.v, and the better of +-n is 2 - 2 |n.v|.
    dots = torch.einsum("bmjc,kc->bmkj", normals, directions)
    if not oriented:
        dots = dots.abs()
    return torch.clamp(1.0 - (2.0 - 2.0 * dots) / sigma, min=0.0)


def aggregate(weights: Tensor, features: Tensor) -> Tensor:
    """Sum neighbour features onto kernel points: ``G[k, c, a] = sum_j w_kj F[j, c, a]``.

    No division by the neighbour count: the instance norm absorbs density, and an empty ball
    (zero weights) gives zeros rather than NaN. Kernel points lead, so the product is a plain
    ``W @ F`` on contiguous operands (a third faster than producing ``(C, A, K)`` order).

    Parameters
    ----------
    weights : (B, M, K, k) Tensor
    features : (B, M, k, C, A) Tensor

    Returns
    -------
    (B, M, K, C, A) Tensor
    """
    b, m, nk, k = weights.shape
    c, a = features.shape[-2:]
    out = torch.bmm(weights.reshape(b * m, nk, k), features.reshape(b * m, k, c * a))
    return out.view(b, m, nk, c, a)


def equivariant_instance_norm(x: Tensor, eps: float = 1e-5) -> Tensor:
    """Instance norm of ``(B, N, C, A)`` features, statistics over points and anchors.

    Pooling the statistics over the anchor axis keeps it equivariant; a constant channel maps
    to 0 (not NaN).
    """
    # Two passes (mean, then the mean square of the centred values, which are needed anyway):
    # three times faster on a CPU than var_mean's single pass over these strided axes.
    centred = x - x.mean(dim=(1, 3), keepdim=True)
    var = centred.square().mean(dim=(1, 3), keepdim=True)
    return centred * torch.rsqrt(var + eps)


#: False: inference runs torch's forms only, never the compiled kernels (orbit sums, aggregation,
#: interpolation); ``benchmarks/check_inference.py`` compares the two forms.
CORE_INFERENCE = True


def tracked(*tensors: Tensor) -> bool:
    """Whether autograd records an operation on ``tensors``."""
    return torch.is_grad_enabled() and any(t.requires_grad for t in tensors)


def in_core(*tensors: Tensor) -> bool:
    """Whether inference on ``tensors`` runs in the compiled core: :data:`CORE_INFERENCE` on,
    autograd recording none of them, all CPU tensors of one dtype, float32 or float64."""
    dtype = tensors[0].dtype
    return (
        CORE_INFERENCE
        and not tracked(*tensors)
        and dtype in (torch.float32, torch.float64)
        and all(t.device.type == "cpu" and t.dtype == dtype for t in tensors)
    )


class _Neighbours:
    """One block's neighbour features, aggregated for each kernel branch (:meth:`aggregate`).

    Inference on the CPU in float32 or float64 runs in the core
    (``surfelcore._core.aggregate_neighbours``): the gather fused into the sums, which stay in
    registers for up to 8 kernel points while the neighbours' rows stream past once (60-67 % of
    the default layers' kernel weights are zero on real scans, and add nothing).
    Its output keeps channels last in memory, ``(K, 12, C)`` per surfel behind a ``(K, C, 12)``
    view: the orbit sums (:meth:`KernelConv.orbit_product`) then add contiguous rows of channels
    in place, and the one transpose is of the block's input features (N rows) rather than of
    every surfel's aggregation (K times M rows). Autograd, bfloat16 and other devices keep
    torch's gather (once for both branches) and batched product.
    """

    def __init__(self, features: Tensor, index: Tensor) -> None:
        self.features, self.index = features, index
        self._gathered: Tensor | None = None
        self._channels_last: np.ndarray | None = None

    def aggregate(self, weights: Tensor) -> Tensor:
        """:func:`aggregate` of ``weights`` (B, M, K, k) with the features at ``index``."""
        f, index = self.features, self.index
        if in_core(f, weights):
            from .. import _core

            b, n, c, na = f.shape
            if self._channels_last is None:
                self._channels_last = (
                    f.detach().transpose(2, 3).reshape(b * n, na * c).contiguous().numpy()
                )
            out = _core.aggregate_neighbours(
                self._channels_last,
                flat_index(index, n).reshape(-1, index.shape[-1]).numpy(),
                weights.detach().reshape(-1, *weights.shape[-2:]).contiguous().numpy(),
                1,  # the network's one thread (see surfelcore.register)
            )
            return torch.from_numpy(out).view(*weights.shape[:3], na, c).transpose(3, 4)
        if self._gathered is None:
            self._gathered = gather_points(f, index)  # (B, M, k, C, A)
        return aggregate(weights, self._gathered)


class KernelConv(nn.Module):
    """One kernel branch of the S2 anchor convolution, weights tied to stabiliser orbits.

    ``out[p, d, r] = sum_{k, c, a} W[c, table[r, k, a], d] * G[p, k, c, a]`` (no bias: a norm
    follows).

    Parameters
    ----------
    in_channels, out_channels : int
    kernel_perm : (60, K) int64 array
        Action of the group on the kernel points.
    mode : {"dense", "orbit"}
        "dense" expands the weight to ``(K * C * 12, D * 12)`` (rows in :func:`aggregate`'s
        order, columns in the output's, so neither side needs a copy) and does a single matrix
        product; "orbit" sums G into its orbit bins with a fixed 0/1
        matrix and multiplies by the unexpanded ``(O * C, D)`` weight. The results agree; dense
        measured faster on a 2-core CPU for every layer of the default model. Either mode
        runs inference without autograd on the CPU (float32 or float64 products) as
        :meth:`orbit_product`: the orbit sums in the compiled core, then the unexpanded weight,
        ~4x fewer multiplications than the dense product.
    antipodes : (K,) int64 array, optional
        The antipode of every kernel point when the input at a point equals the input at its
        antipode (the normal branch with unoriented normals: ``|n . v| = |n . -v|``). Then
        :meth:`orbit_product` also takes the input of one point per antipodal pair
        (:attr:`fold_rows`), which halves that branch's aggregation and product.
    """

    expand_index: Tensor
    orbit_sum: Tensor

    #: Below this many input channels the dense product is cheaper than summing the orbits (the
    #: first layer's single occupancy channel: 0.7 against 1.1 ms for 512 surfels).
    ORBIT_SUMS_MIN_CHANNELS = 8
    #: Surfels per orbit-sum block: the sums of a block stay in cache for their product (all of
    #: them at once, 28 MB for a 64-channel layer of 256 surfels, took 60 % longer).
    ORBIT_SUMS_BLOCK = 32

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_perm: np.ndarray,
        mode: str = "dense",
        antipodes: np.ndarray | None = None,
    ) -> None:
        super().__init__()
        # 0 channels built an empty weight whose products fail (or return nothing) later.
        in_channels = integer(in_channels, "in_channels", 1)
        out_channels = integer(out_channels, "out_channels", 1)
        if mode not in ("dense", "orbit"):
            raise ValueError(f"mode must be 'dense' or 'orbit', got {mode!r}")
        table, num_orbits = kernel_orbits(kernel_perm)
        self.orbit_table = np.ascontiguousarray(table)  # (12 r, K, 12 a): the core's input
        self._fold_tables(table, num_orbits, antipodes)
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.num_kernel = kernel_perm.shape[1]
        self.num_orbits = num_orbits
        self.mode = mode
        # Expanded weight per dtype (None: the weight's own) and the orbit form ("orbit"), each
        # with the weight's identity.
        self._cache: dict[torch.dtype | str | None, tuple[tuple, Tensor]] = {}
        self.weight = nn.Parameter(torch.empty(in_channels, num_orbits, out_channels))
        # Fan-in of one output: every (channel, anchor, kernel point) triple.
        nn.init.normal_(
            self.weight, std=1.0 / math.sqrt(in_channels * NUM_ANCHORS * self.num_kernel)
        )
        # Orbit of (a, k, r) in that order: the gathered weight is (c, a, k) x (r, d), permuted
        # once (then cached) to (k, c, a) x (d, r).
        expand = torch.from_numpy(np.ascontiguousarray(table.transpose(2, 1, 0)).reshape(-1))
        self.register_buffer("expand_index", expand, persistent=False)
        # Row (a, k), column (r, o): 1 where table[r, k, a] == o.
        r, k, a = np.indices(table.shape).reshape(3, -1)
        summing = torch.zeros(NUM_ANCHORS * self.num_kernel, NUM_ANCHORS * num_orbits)
        summing[
            torch.from_numpy(a * self.num_kernel + k),
            torch.from_numpy(r * num_orbits + table.reshape(-1)),
        ] = 1.0
        self.register_buffer("orbit_sum", summing, persistent=False)

    def _fold_tables(self, table: np.ndarray, orbits: int, antipodes: np.ndarray | None) -> None:
        """:attr:`fold_rows` (one kernel point per antipodal pair), :attr:`fold_table` (their
        cells' orbit pairs), :attr:`fold_pairs` (orbit -> pair) and :attr:`unfold_index`
        (kernel point -> its row in fold_rows); None without antipodes.

        Negating a kernel point commutes with every rotation, so it maps the stabiliser's orbits
        of (kernel point, anchor) cells onto orbits, o -> s(o), never an orbit onto itself (no
        rotation of the stabiliser takes a point to its antipode). With equal input at both
        points, orbits o and s(o) always sum the same input: their weights add up, and the
        product needs half the orbits."""
        # Index tables are buffers (not saved): they follow ``module.to(device)``.
        for name in ("fold_rows", "fold_pairs", "unfold_index"):
            self.register_buffer(name, None, persistent=False)
        self.fold_table = None  # NumPy: the core's input
        if antipodes is None:
            return
        anti = np.asarray(antipodes, dtype=np.int64)
        nk = table.shape[1]
        if anti.shape != (nk,) or not np.array_equal(anti[anti], np.arange(nk)):
            raise ValueError("antipodes must be an involution of the kernel points")
        mirror = np.zeros(orbits, dtype=np.int64)  # s(o)
        mirror[table.reshape(-1)] = table[:, anti].reshape(-1)
        if not np.array_equal(mirror[table], table[:, anti]):
            raise ValueError("antipodes do not map the weight's orbits onto orbits")
        if np.any(mirror == np.arange(orbits)):
            raise ValueError("an orbit is its own antipode: nothing to fold")
        first = np.minimum(np.arange(orbits), mirror)  # each pair named by its smaller orbit
        pairs = np.unique(first, return_inverse=True)[1].astype(np.int64)
        rows = np.flatnonzero(np.arange(nk) < anti)
        self.fold_rows = torch.from_numpy(rows)
        self.fold_table = np.ascontiguousarray(pairs[table[:, rows]])  # (12, K / 2, 12)
        self.fold_pairs = torch.from_numpy(pairs)
        # Kernel point -> its row among fold_rows (the autograd path unfolds with it).
        position = np.empty(nk, dtype=np.int64)
        position[rows] = np.arange(len(rows))
        position[anti[rows]] = np.arange(len(rows))
        self.unfold_index = torch.from_numpy(position)

    def orbit_weight(self, folded: bool = False) -> Tensor:
        """The unexpanded weight as ``(O * C, D)``, rows (orbit, channel), for
        :meth:`orbit_product` (detached, cached until the weight changes); ``folded``: the
        weights of each antipodal pair of orbits summed, ``(O / 2 * C, D)``."""
        w = self.weight
        key = (w.data_ptr(), w._version, w.dtype, w.device)
        name = "orbit-folded" if folded else "orbit"
        cached = self._cache.get(name)
        if cached is None or cached[0] != key:
            weight = w.detach()
            if folded:
                count = int(self.fold_pairs.max()) + 1
                pairs = self.fold_pairs.to(weight.device)
                weight = weight.new_zeros(self.in_channels, count, self.out_channels).index_add_(
                    1, pairs, weight
                )
            flat = weight.permute(1, 0, 2).reshape(-1, self.out_channels)
            cached = self._cache[name] = (key, flat.contiguous())
        return cached[1]

    def uses_orbit_product(self, grouped: Tensor) -> bool:
        """Whether :meth:`forward` takes :meth:`orbit_product` for ``grouped``: inference in
        the core (:func:`in_core`) with at least :attr:`ORBIT_SUMS_MIN_CHANNELS` channels."""
        return in_core(grouped, self.weight) and self.in_channels >= self.ORBIT_SUMS_MIN_CHANNELS

    def orbit_product(self, grouped: Tensor) -> Tensor:
        """The convolution as orbit sums and the unexpanded weight (inference on the CPU).

        The weight of output anchor r at (kernel point k, input anchor a) is that of orbit
        ``table[r, k, a]``, so summing G over each orbit first (``surfelcore._core.orbit_bins``:
        ``12 * O * C`` sums per surfel) leaves a ``(12 * O * C)`` by ``D`` product per surfel
        instead of the expanded ``(K * C * 12)`` by ``(D * 12)``: 36 orbits for 156 (k, a) pairs
        of the position branch, 32 for 144 of the normal one. The same sums as the dense form
        in another order (they agree to rounding), and just as exactly equivariant: a rotation
        permutes the orbit sums as it does the output anchors.

        Parameters
        ----------
        grouped : (B, M, K, C, 12) Tensor
            float32 or float64, the weight's dtype, on the CPU; each surfel's (K, C, 12) block
            contiguous, or a transposed view of a contiguous (K, 12, C) block (channels last,
            what the core's aggregation returns), saves a copy (a slice along the surfels is
            fine). With ``antipodes`` also ``(B, M, K / 2, C, 12)``: the input at
            :attr:`fold_rows` only.

        Returns
        -------
        (B, M, D, 12) Tensor
        """
        from .. import _core

        b, m, nk, c, na = grouped.shape
        folded = self.fold_rows is not None and nk == len(self.fold_rows)
        table = self.fold_table if folded else self.orbit_table
        weight = self.orbit_weight(folded)
        rows, d, orbits = b * m, self.out_channels, len(weight) // c
        flat = grouped.detach().reshape(rows, nk, c, na)
        # Each surfel's block as the core's aggregation leaves it (channels last) or C-contiguous
        # is read in place, also as a row slice of a wider aggregation.
        if flat.stride()[1:] not in ((c * na, 1, c), (c * na, na, 1)):
            flat = flat.contiguous()
        flat = flat.numpy()
        out = grouped.new_empty(rows * na, d)
        block = min(self.ORBIT_SUMS_BLOCK, rows)
        sums = np.empty((block, na, orbits, c), dtype=flat.dtype)
        for start in range(0, rows, block):
            stop = min(start + block, rows)
            part = sums[: stop - start]
            # one thread: the network's rule (see surfelcore.register)
            _core.orbit_bins(flat[start:stop], table, orbits, 1, part)
            torch.mm(
                torch.from_numpy(part).view(-1, orbits * c), weight, out=out[start * na : stop * na]
            )
        return out.view(b, m, na, d).transpose(2, 3)

    def expanded_weight(self, dtype: torch.dtype | None = None) -> Tensor:
        """The dense weight ``(K * C * 12, D * 12)``: rows (k, c, a), columns (d, r).

        Without autograd the expansion is cached until the weight changes (in-place updates
        bump its version), since it is a third of the inference time otherwise. ``dtype``: the
        expansion cast to it (detached; bfloat16 inference), cached beside the weight's own.
        """
        w = self.weight
        recorded = tracked(w)
        key = (w.data_ptr(), w._version, w.dtype, w.device)
        cached = self._cache.get(dtype)
        if not recorded and cached is not None and cached[0] == key:
            return cached[1]
        if dtype is None:
            c, d = self.in_channels, self.out_channels
            out = w.index_select(1, self.expand_index)  # (C, A * K * R, D)
            out = out.view(c, NUM_ANCHORS, self.num_kernel, NUM_ANCHORS, d).permute(2, 0, 1, 4, 3)
            out = out.reshape(self.num_kernel * c * NUM_ANCHORS, d * NUM_ANCHORS)
        else:
            out = self.expanded_weight().detach().to(dtype)
        if recorded:
            self._cache.clear()
        else:
            self._cache[dtype] = (key, out)
        return out

    def forward(self, grouped: Tensor, matmul_dtype: torch.dtype | None = None) -> Tensor:
        """Apply the convolution.

        Parameters
        ----------
        grouped : (B, M, K, C, 12) Tensor
            Neighbour features summed onto the kernel points (:func:`aggregate`); with
            ``antipodes`` also onto :attr:`fold_rows` only, ``(B, M, K / 2, C, 12)``.
        matmul_dtype : torch.dtype, optional
            Dense mode, float32 (or already ``matmul_dtype``) input and no autograd: multiply
            in this dtype (bfloat16, see ``nn._precision``) and return float32. Ignored
            otherwise: training and the float64 equivariance checks keep their own precision.

        Returns
        -------
        (B, M, D, 12) Tensor
        """
        if self.fold_rows is not None and grouped.shape[2] == len(self.fold_rows):
            if self.uses_orbit_product(grouped):
                return self.orbit_product(grouped)
            grouped = grouped[:, :, self.unfold_index.to(grouped.device)]  # every kernel point
        b, m, nk, c, na = grouped.shape
        d = self.out_channels
        low = grouped.dtype in (torch.float32, matmul_dtype)  # bfloat16 aggregation
        if (
            self.mode == "dense"
            and matmul_dtype is not None
            and low
            and not tracked(grouped, self.weight)
        ):
            # AMX multiplies bfloat16 tiles so fast that the dense product wins there.
            flat = grouped.reshape(b * m, nk * c * na)
            return (
                (flat.to(matmul_dtype) @ self.expanded_weight(matmul_dtype))
                .float()
                .view(b, m, d, na)
            )
        if self.uses_orbit_product(grouped):
            return self.orbit_product(grouped)
        if self.mode == "dense":
            return (grouped.reshape(b * m, nk * c * na) @ self.expanded_weight()).view(b, m, d, na)
        by_channel = grouped.permute(0, 1, 3, 4, 2).reshape(b * m * c, na * nk)
        binned = by_channel @ self.orbit_sum.to(grouped.dtype)
        binned = binned.view(b * m, c, na, self.num_orbits).permute(0, 2, 3, 1)
        w = self.weight.permute(1, 0, 2).reshape(self.num_orbits * c, d)
        out = binned.reshape(b * m * na, self.num_orbits * c) @ w
        return out.view(b * m, na, d).transpose(1, 2).reshape(b, m, d, na)

    def extra_repr(self) -> str:
        return (
            f"{self.in_channels}, {self.out_channels}, kernel_points={self.num_kernel}, "
            f"orbits={self.num_orbits}, mode={self.mode!r}"
        )


class E2PNBlock(nn.Module):
    """Strided E2PN block: position and normal kernel branches, norm, leaky ReLU, 1x1 skip.

    Every neighbour's kernel weight is multiplied by its confidence ``1 - eps`` and by the ball
    mask, in both branches.

    Parameters
    ----------
    in_channels, out_channels : int
    radius : float
        Ball radius in normalised units (position kernel at ``kernel_ratio * radius``).
    neighbours : int
    stride : int
    normal_branch : bool
        Split the output channels evenly between the position and the normal branch.
    kernel_ratio, sigma_ratio, normal_sigma : float
    oriented_normals : bool
    leaky_slope : float
    mode : {"dense", "orbit"}
    """

    kernel_points: Tensor
    directions: Tensor

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        *,
        radius: float,
        neighbours: int,
        stride: int,
        normal_branch: bool = True,
        kernel_ratio: float = 0.7,
        sigma_ratio: float = 0.5,
        normal_sigma: float = 0.7,
        oriented_normals: bool = False,
        leaky_slope: float = 0.2,
        mode: str = "dense",
    ) -> None:
        super().__init__()
        # ModelConfig checks its fields; a block built directly took neighbours=0, a negative
        # radius or a NaN width and failed inside the neighbour search or gave NaN features.
        in_channels = integer(in_channels, "in_channels", 1)
        normal_branch = boolean(normal_branch, "normal_branch")
        # The normal branch takes half of the channels: each branch needs one.
        out_channels = integer(out_channels, "out_channels", 2 if normal_branch else 1)
        self.radius = number_in(radius, "radius", 0.0, low_included=False)
        self.neighbours = integer(neighbours, "neighbours", 1)
        self.stride = integer(stride, "stride", 1)
        kernel_ratio = number_in(kernel_ratio, "kernel_ratio", 0.0, low_included=False)
        sigma_ratio = number_in(sigma_ratio, "sigma_ratio", 0.0, low_included=False)
        self.sigma = sigma_ratio * self.radius**2
        self.normal_sigma = number_in(normal_sigma, "normal_sigma", 0.0, low_included=False)
        self.oriented_normals = boolean(oriented_normals, "oriented_normals")
        self.leaky_slope = _leaky_slope(leaky_slope)
        t = group_tables()
        dtype = torch.get_default_dtype()
        kernel = np.concatenate([kernel_ratio * self.radius * t.vertices, np.zeros((1, 3))])
        self.register_buffer("kernel_points", torch.tensor(kernel, dtype=dtype), persistent=False)
        self.register_buffer("directions", torch.tensor(t.vertices, dtype=dtype), persistent=False)
        pos_channels = out_channels // 2 if normal_branch else out_channels
        self.position_conv = KernelConv(in_channels, pos_channels, position_kernel_perm(), mode)
        # Unoriented normals weigh a direction and its antipode alike (|n . v|).
        antipodes = None if self.oriented_normals else antipode_table()
        self.normal_conv = (
            KernelConv(in_channels, out_channels - pos_channels, t.perm, mode, antipodes)
            if normal_branch
            else None
        )
        self.skip = nn.Parameter(torch.empty(in_channels, out_channels))
        nn.init.normal_(self.skip, std=1.0 / math.sqrt(in_channels))

    def forward(
        self,
        features: Tensor,
        positions: Tensor,
        normals: Tensor,
        weights: Tensor,
        neighbourhood: tuple[Tensor, Tensor] | None = None,
        matmul_dtype: torch.dtype | None = None,
    ) -> Tensor:
        """Convolve and subsample to the first ``N // stride`` points.

        Parameters
        ----------
        features : (B, N, C, 12) Tensor
        positions : (B, N, 3) Tensor
            Normalised positions (the radius is in these units), farthest-point order.
        normals : (B, N, 3) Tensor
        weights : (B, N) Tensor
            Confidence in [0, 1].
        neighbourhood : (index, inside), optional
            Precomputed :func:`ball_neighbours` of the first ``N // stride`` points.
        matmul_dtype : torch.dtype, optional
            Dtype of both branches' convolution products (see :meth:`KernelConv.forward`).

        Returns
        -------
        (B, N // stride, D, 12) Tensor
        """
        m = max(1, positions.shape[1] // self.stride)
        centres = positions[:, :m]
        if neighbourhood is None:
            neighbourhood = ball_neighbours(centres, positions, self.radius, self.neighbours)
        index, inside = neighbourhood
        mask = (inside.to(weights.dtype) * gather_points(weights, index)).unsqueeze(2)  # (B,M,1,k)
        # Inference in bfloat16 (see KernelConv.forward): the neighbour features and kernel
        # weights go to bfloat16 before the aggregation rather than its sums after it, so the
        # gather moves half the bytes and the aggregation's output is the convolution's input
        # (its products accumulate in float32 either way).
        low = (
            matmul_dtype is not None
            and features.dtype == torch.float32
            and not torch.is_grad_enabled()
        )
        agg_dtype = matmul_dtype if low else features.dtype
        neighbours = _Neighbours(features.to(agg_dtype), index)
        relative = gather_points(positions, index) - centres.unsqueeze(2)
        w_pos = position_kernel_weights(relative, self.kernel_points, self.sigma) * mask
        out = self.position_conv(neighbours.aggregate(w_pos.to(agg_dtype)), matmul_dtype)
        if self.normal_conv is not None:
            # Unoriented: the input at a direction equals that at its antipode, so inference
            # aggregates onto one of each pair (KernelConv(antipodes=...)).
            conv = self.normal_conv
            fold = conv.fold_rows is not None and conv.uses_orbit_product(neighbours.features)
            directions = self.directions[conv.fold_rows] if fold else self.directions
            w_nrm = (
                direction_kernel_weights(
                    gather_points(normals, index),
                    directions,
                    self.normal_sigma,
                    self.oriented_normals,
                )
                * mask
            )
            normal = self.normal_conv(neighbours.aggregate(w_nrm.to(agg_dtype)), matmul_dtype)
            out = torch.cat([out, normal], dim=2)
        out = F.leaky_relu(equivariant_instance_norm(out), self.leaky_slope)
        skip = torch.einsum("bmca,cd->bmda", features[:, :m], self.skip)
        return out + F.leaky_relu(equivariant_instance_norm(skip), self.leaky_slope)

    def extra_repr(self) -> str:
        return f"radius={self.radius}, neighbours={self.neighbours}, stride={self.stride}"
