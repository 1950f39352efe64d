"""A torch Dataset of fixed-size surfel pairs with ground truth, safe in DataLoader workers.

Workers and OpenMP. ``DataLoader(num_workers > 0)`` forks its workers by default on Linux.
We measured (2 cores, torch 2.13 CPU, GCC libgomp) that a forked worker whose ``make_surfels``
runs an OpenMP region with more than one thread *deadlocks* when the parent process had
already run any OpenMP region (our core's, or torch's own intra-op pool, which shares the
same libgomp). With one OpenMP thread per worker the same setup works, and is also the fastest
(2 workers x 2 threads on 2 cores oversubscribe: ~4x slower with spawn/forkserver, which do not
hang). Embree (simulated pairs) was fine in forked workers. So this Dataset runs the core with
``num_threads=1`` inside DataLoader workers unless told otherwise; in the main process it uses
every core.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from ..config import DEPTH_DEFAULTS, SURFEL_DEFAULTS
from ..geometry import check_pose
from ..surfels._validation import integer, positive_float
from ..surfels._validation import num_threads as _validated_threads
from ..surfels._validation import seed as _validated_seed
from ._index import item_index
from ._pair import Pair

VOXEL_SIZE = {"outdoor": SURFEL_DEFAULTS.voxel_size, "indoor": DEPTH_DEFAULTS.voxel_size}
"""Default surfel voxel (metres) per pair scale profile."""


def _worker_threads(num_threads: int | None) -> int | None:
    if num_threads is not None:
        return num_threads
    return 1 if torch.utils.data.get_worker_info() is not None else None


_MAX_SURFELS = 1 << 20
"""Most surfels a side: ~8 times a KITTI scan's at 0.3 m, ~50 MB of tensors a pair."""


def _checked_surfel_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    """``kwargs`` when each names a :func:`~surfelcore.make_surfels` parameter the dataset does
    not pass itself, else ``TypeError`` naming it: ``bogus=1`` (or ``points=``) was refused
    only by make_surfels at ``dataset[0]``, inside a DataLoader worker."""
    import inspect

    from ..surfels._make import make_surfels

    # The scan, and this class's own parameters (never in **surfel_kwargs, named explicitly).
    own = {"points", "voxel_size", "num_surfels", "seed", "num_threads"}
    accepted = set(inspect.signature(make_surfels).parameters) - own
    for name in kwargs:
        if name not in accepted:
            raise TypeError(
                f"SurfelPairDataset got an unexpected keyword argument {name!r} (make_surfels "
                f"keywords it forwards: {', '.join(sorted(accepted))})"
            )
    return kwargs


class SurfelPairDataset(torch.utils.data.Dataset):
    """Fixed-size surfel pairs (``num_surfels`` each side) and their ground-truth pose.

    Parameters
    ----------
    pairs : sequence of Pair
        Any pair source (:class:`SimKittiPairs`, :class:`KittiPairs`, :class:`PerturbedPairs`,
        a list of pairs). Pairs are loaded inside ``__getitem__`` (in the worker).
    num_surfels : int
        Surfels per cloud, chosen by farthest-point sampling. Clouds with fewer surfels are
        padded by repeating rows cyclically; ``*_mask`` marks the real ones.
    voxel_size : float, optional
        Surfel voxel (metres); default :data:`VOXEL_SIZE` of the pair's scale.
    num_threads : int, optional
        OpenMP threads of the core. Default: 1 in a DataLoader worker (see the module notes),
        all cores otherwise.
    seed : int
        Farthest-point sampling start (results are independent of worker count and order).
    **surfel_kwargs
        Further :func:`surfelcore.make_surfels` keywords (``k``, ``radius_mode``, ...); any
        other name raises ``TypeError`` here, not at the first item. For a
        perturbed pair (``meta["perturbation"] = P``) the source's ``sensor_origin`` and
        camera axes are moved by ``P`` too, so its surfels are those of the unperturbed scan,
        moved.

    Returns (per item)
    ------------------
    dict of tensors
        ``source_positions``, ``source_normals`` (n, 3) float32; ``source_radii`` (n,) float32
        in [0, 1]; ``source_valid`` (n,) bool (plane defined); ``source_mask`` (n,) bool (not
        padding); the same for ``target_*``; ``T`` (4, 4) float64 with ``p_target = T @
        p_source``; ``index`` () int64. ``n = num_surfels``; each cloud in its own frame.
    """

    def __init__(
        self,
        pairs: Sequence[Pair],
        num_surfels: int = 1024,
        *,
        voxel_size: float | None = None,
        num_threads: int | None = None,
        seed: int = 0,
        **surfel_kwargs: Any,
    ) -> None:
        # a str passed (it has len() and indexing) and failed at dataset[0], in a worker
        if isinstance(pairs, str | bytes) or not (
            hasattr(pairs, "__getitem__") and hasattr(pairs, "__len__")
        ):
            raise TypeError("pairs must be a sequence of Pair (supporting len() and indexing)")
        self.pairs = pairs
        # Small clouds are padded cyclically to num_surfels rows: 10**9 asked for 7 GiB at once.
        self.num_surfels = integer(num_surfels, "num_surfels", 1, _MAX_SURFELS)
        self.voxel_size = None if voxel_size is None else positive_float(voxel_size, "voxel_size")
        self.num_threads = None if num_threads is None else _validated_threads(num_threads)
        self.seed = _validated_seed(seed)
        self.surfel_kwargs = _checked_surfel_kwargs(surfel_kwargs)

    def __len__(self) -> int:
        return len(self.pairs)

    def _surfels(
        self, points: np.ndarray, voxel: float, P: np.ndarray | None
    ) -> dict[str, torch.Tensor]:
        from ..surfels._cameras import Camera, ring_cameras
        from ..surfels._make import make_surfels

        kwargs = dict(self.surfel_kwargs)
        if P is not None:  # a perturbed source: its sensor and cameras moved with it
            kwargs["sensor_origin"] = P[:3, 3]
            cams = kwargs.get("cameras") or ring_cameras(
                SURFEL_DEFAULTS.ring_cameras, SURFEL_DEFAULTS.ring_fov_deg
            )
            kwargs["cameras"] = [
                Camera(tuple(P[:3, :3] @ np.asarray(c.axis)), c.fov_deg) for c in cams
            ]
        s = make_surfels(
            points,
            voxel_size=voxel,
            num_surfels=self.num_surfels,
            seed=self.seed,
            num_threads=_worker_threads(self.num_threads),
            **kwargs,
        )
        m = len(s)
        idx = np.arange(self.num_surfels) % m
        mask = np.arange(self.num_surfels) < m
        return {
            "positions": torch.from_numpy(np.ascontiguousarray(s.positions[idx])),
            "normals": torch.from_numpy(np.ascontiguousarray(s.normals[idx])),
            "radii": torch.from_numpy(np.ascontiguousarray(s.radii[idx])),
            "valid": torch.from_numpy(np.ascontiguousarray(s.valid[idx])),
            "mask": torch.from_numpy(mask),
        }

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        # The pair sequences' own check (no slices here): 1.5 got a list's own error, True was
        # item 1, '0' and None a failed comparison with an int.
        index = item_index(index, len(self), "an integer")
        pair = self.pairs[index]
        # Checked as PerturbedPairs checks its base: a list of (source, target) tuples or of
        # file names was "'tuple' object has no attribute 'scale'", in a DataLoader worker.
        if not isinstance(pair, Pair):
            raise TypeError(f"pairs must hold surfelcore.data.Pair, got {type(pair).__name__}")
        voxel = self.voxel_size or VOXEL_SIZE[pair.scale]
        out: dict[str, torch.Tensor] = {}
        P = pair.meta.get("perturbation")
        if P is not None:  # 0.1 (a level) was "'float' object is not subscriptable"
            P = check_pose(P, 'meta["perturbation"]')
        for side, pts, pose in (("source", pair.source, P), ("target", pair.target, None)):
            for key, value in self._surfels(pts, voxel, pose).items():
                out[f"{side}_{key}"] = value
        out["T"] = torch.from_numpy(np.ascontiguousarray(pair.T, dtype=np.float64))
        out["index"] = torch.tensor(index, dtype=torch.int64)
        return out
