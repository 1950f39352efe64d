"""``register``'s hypotheses and their refinement: the starts of the rotation search around the
network's hypotheses, screening them on a stride of the source surfels, and the refinement of
the network's own pose (first pass, then every surfel)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from ..config import RegisterConfig
from ..surfels._surfels import Surfels

if TYPE_CHECKING:
    from ._refine import PreparedTarget, RefineResult
    from ._visibility import PoseVerifier

__all__ = [
    "coarse_subset",
    "distinct_rotations",
    "refine_every_surfel",
    "refine_hypotheses",
    "refine_network_pose",
    "searched_hypotheses",
]


def searched_hypotheses(config: RegisterConfig) -> int:
    """How many of the network's best hypotheses the rotation search looks around (0: off)."""
    return config.search_hypotheses if config.search_starts > 0 else 0


def distinct_rotations(
    rotations: np.ndarray, order: np.ndarray, count: int, min_deg: float
) -> list[int]:
    """Greedy non-maximum suppression: the first ``count`` of ``order`` at least ``min_deg``
    apart from every one kept before."""
    kept: list[int] = []
    if count <= 0:
        return kept
    cos_min = np.cos(np.radians(min_deg))
    for j in order:
        if kept:
            # cos of the angle between R_j and R_k: (trace(R_j^T R_k) - 1) / 2
            traces = np.einsum("ij,kij->k", rotations[j], rotations[kept])
            if np.any((traces - 1) / 2 > cos_min):
                continue
        kept.append(int(j))
        if len(kept) == count:
            break
    return kept


def _search_seeds(hypotheses: np.ndarray, cells: np.ndarray | None) -> np.ndarray:
    """(S, 3, 3) rotations the search may look around, in order of preference: the network's
    hypotheses, then the 60 group rotations ``cells`` in the order of its votes. A
    correspondence head's hypotheses are mostly near-copies of a few poses (of 60, often fewer
    than ``search_hypotheses`` distinct ones), so its own cell votes complete the regions."""
    rotations = hypotheses[:, :3, :3]
    return rotations if cells is None else np.concatenate([rotations, cells])


def _starts(
    coarse: Surfels,
    tgt: Surfels,
    hypotheses: np.ndarray,
    cells: np.ndarray | None,
    config: RegisterConfig,
    num_threads: int | None,
) -> list[tuple[int | None, np.ndarray]]:
    """(hypothesis index, initial pose) of every start of the first refinement pass; the index
    is None for a start around one of ``cells``.

    Two per each of the ``config.top_k`` best hypotheses: the network's translation, and the one
    that best overlaps the scans under its rotation. Then a rotation search: rotations near the
    first ``search_hypotheses`` distinct :func:`_search_seeds` (``search_hypothesis_separation_deg``
    apart), ranked by how well the scans can overlap (with ``search_prefilter`` > 0: first by how
    well the scans' normals agree under them, and only the best distinct ones by overlap), the
    best few with their own translation. One batched occupancy correlation serves all of them
    (see registration/_search.py).
    """
    from ._search import correlation_peaks, local_rotations, normal_agreement

    seeds = _search_seeds(hypotheses, cells)
    searched = distinct_rotations(
        seeds,
        np.arange(len(seeds)),
        searched_hypotheses(config),
        config.search_hypothesis_separation_deg,
    )
    local = local_rotations(config.search_radius_deg, config.search_step_deg)
    candidates = (seeds[searched, None] @ local).reshape(-1, 3, 3)
    prefilter = config.search_prefilter
    if prefilter and len(candidates) > prefilter:
        agreement = normal_agreement(coarse, tgt, candidates, config)
        order = np.argsort(-agreement, kind="stable")
        picked = distinct_rotations(candidates, order, prefilter, config.search_min_separation_deg)
    else:
        picked = list(range(len(candidates)))
    k = min(config.top_k, len(hypotheses))  # the flatten head gives one
    rotations = np.concatenate([hypotheses[:k, :3, :3], candidates[picked]])
    shifts, overlaps = correlation_peaks(coarse, tgt, rotations, config, num_threads=num_threads)
    with_shift = hypotheses[:k].copy()
    with_shift[:, :3, 3] = shifts[:k]
    starts: list[tuple[int | None, np.ndarray]] = [
        (i, start) for i in range(k) for start in (hypotheses[i], with_shift[i])
    ]
    for j in k + np.argsort(-overlaps[k:], kind="stable")[: config.search_starts]:
        start = np.eye(4)
        start[:3, :3], start[:3, 3] = rotations[j], shifts[j]
        seed = searched[picked[int(j) - k] // len(local)]
        starts.append((seed if seed < len(hypotheses) else None, start))
    return starts


def _scores(results: list[RefineResult], verifier: PoseVerifier) -> list[float]:
    """``verifier.score`` of every refined start."""
    return [verifier.score(r.fitness, r.transformation) for r in results]


def _best(scores: list[float], count: int) -> list[int]:
    """Indices of the ``count`` best scores, best first (ties: the earlier start)."""
    return sorted(range(len(scores)), key=lambda j: (-scores[j], j))[:count]


def coarse_subset(src: Surfels, config: RegisterConfig) -> tuple[Surfels, int]:
    """(the first pass's source surfels, their stride): an even stride to about
    ``config.coarse_surfels`` of them (all with ``coarse_surfels=0``)."""
    coarse_surfels = config.coarse_surfels
    stride = max(1, len(src) // coarse_surfels) if coarse_surfels > 0 else 1
    return (src.select(np.arange(0, len(src), stride)) if stride > 1 else src), stride


def refine_hypotheses(
    src: Surfels,
    subset: tuple[Surfels, int],
    target: PreparedTarget,
    hypotheses: np.ndarray,
    cells: np.ndarray | None,
    config: RegisterConfig,
    verifier: PoseVerifier,
    num_threads: int | None,
    timings: dict[str, float],
) -> tuple[int | None, RefineResult]:
    """(index of the kept hypothesis or None, its refinement): see :func:`register`, with every
    setting from ``config``; ``subset`` is :func:`coarse_subset` of ``src``; ``cells`` the
    group rotations in the network's vote order (see :func:`_search_seeds`); ``verifier`` ranks
    the refined starts. Adds the seconds of its steps to ``timings``."""
    from ._refine import refine_pose
    from ._search import correlation_peaks

    tgt = target.surfels

    # First pass: every start refined on an even stride of the source (the surfels are in
    # voxel-key order, so a stride covers the whole scan), few updates and a wide pair gate;
    # the fitness on that subset ranks the starts. Only the winner is refined on every surfel
    # with refine_pose's defaults. Bad starts run to their last update, so the stride takes most
    # of the refinement's time off.
    coarse, stride = subset
    first_pass: dict[str, object] = {
        "max_correspondence_distance": config.coarse_max_correspondence_distance,
        "num_threads": num_threads,
    }
    if stride > 1:
        first_pass["max_iterations"] = config.coarse_iterations
    t0 = time.perf_counter()
    starts = _starts(coarse, tgt, hypotheses, cells, config, num_threads)
    t1 = time.perf_counter()
    # One call for every start: the target's kd-tree is built once. Screening: after a few
    # updates only the best few starts go on, which saves most of the updates of starts that
    # were never going to win. The rest of the pass (and the polish below) then has the updates
    # the screening left over.
    poses = np.stack([pose for _, pose in starts])
    origin = list(range(len(starts)))
    rest = first_pass
    screen, keep = config.coarse_screen_iterations, config.coarse_keep
    if stride > 1 and 0 < screen < config.coarse_iterations and len(starts) > keep:
        screened = refine_pose(coarse, target, poses, **{**first_pass, "max_iterations": screen})
        origin = _best(_scores(screened, verifier), keep)
        poses = np.stack([screened[j].transformation for j in origin])
        rest = {**first_pass, "max_iterations": config.coarse_iterations - screen}
    results = refine_pose(coarse, target, poses, **rest)
    scores = _scores(results, verifier)
    winner = _best(scores, 1)[0]
    best = (starts[origin[winner]][0], results[winner])
    t2 = time.perf_counter()
    # Polish: a start whose rotation was off can converge to the right rotation but a shifted
    # translation (streets repeat along the road). Under the refined rotation the correlation
    # finds the translation again; the better of the two goes on to all surfels.
    pose = best[1].transformation
    shifted = pose.copy()
    shifts, _ = correlation_peaks(coarse, tgt, pose[None, :3, :3], config, num_threads=num_threads)
    shifted[:3, 3] = shifts[0]
    polished = refine_pose(coarse, target, shifted, **rest)
    better = verifier.score(polished.fitness, polished.transformation) > scores[winner]
    kept = polished if better else best[1]
    t3 = time.perf_counter()
    final = refine_every_surfel(src, target, kept.transformation, config, num_threads)
    timings.update(starts=t1 - t0, first_pass=t2 - t1, polish=t3 - t2)
    timings["final_refinement"] = time.perf_counter() - t3
    return best[0], final


def refine_every_surfel(
    src: Surfels,
    target: PreparedTarget,
    pose: np.ndarray,
    config: RegisterConfig,
    num_threads: int | None,
) -> RefineResult:
    """The last refinement: ``pose`` (already refined on the first pass's stride) on every
    source surfel (or ``config.final_surfels`` of them) with ``refine_pose``'s defaults, its
    kernel from ``config.final_kernel_scale_initial``."""
    from ._refine import refine_pose

    count = config.final_surfels
    if 0 < count < len(src):
        # exactly `count`, evenly through the voxel-key order (a whole stride would keep all
        # of a scan with fewer than twice as many)
        src = src.select(np.arange(count) * len(src) // count)
    return refine_pose(
        src,
        target,
        pose,
        kernel_scale_initial=config.final_kernel_scale_initial,
        num_threads=num_threads,
    )


def refine_network_pose(
    src: Surfels,
    subset: tuple[Surfels, int],
    target: PreparedTarget,
    pose: np.ndarray,
    config: RegisterConfig,
    num_threads: int | None,
    timings: dict[str, float],
    verifier: PoseVerifier | None = None,
) -> RefineResult | None:
    """The network's own pose refined: a first pass on the same stride of the source and with
    the same wide pair gate as the search's starts get, then ``refine_pose`` on every surfel;
    ``subset`` is :func:`coarse_subset` of ``src``.

    With a ``verifier`` (the fallback), None when the first pass already scores below
    ``config.fallback_fitness``: the search takes over then, and it starts from the network's
    pose too. A wrong pose's refinement on every surfel runs to its last update, ~60-170 ms
    for nothing on a street scan (sim val: the first pass's score and the refined one fall on
    the same side of the threshold on 110 of the 112 pairs).
    """
    from ._refine import refine_pose

    t0 = time.perf_counter()
    first = refine_pose(
        subset[0],
        target,
        pose,
        max_correspondence_distance=config.coarse_max_correspondence_distance,
        max_iterations=config.coarse_iterations,
        num_threads=num_threads,
    )
    hopeless = (
        verifier is not None
        and verifier.score(first.fitness, first.transformation) < config.fallback_fitness
    )
    final = (
        None
        if hopeless
        else refine_every_surfel(src, target, first.transformation, config, num_threads)
    )
    timings["network_refinement"] = time.perf_counter() - t0
    return final
