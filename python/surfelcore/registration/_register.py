"""``surfelcore.register``: network pose hypotheses, then surfel ICP refinement of the best few."""

from __future__ import annotations

import dataclasses
import functools
import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .._extras import require
from .._fork import in_forked_child
from ..config import REGISTER_DEFAULTS, SURFEL_DEFAULTS, RegisterConfig
from ..surfels._make import as_surfels
from ..surfels._surfels import Surfels
from ..surfels._validation import boolean, integer, open3d_points
from ..surfels._validation import num_threads as _validated_threads
from ._frames import (
    checked_sensor_origins,
    local_origin,
    surely_near,
    to_caller,
    to_local,
    valid_xyz,
)
from ._hypotheses import (
    coarse_subset,
    refine_hypotheses,
    refine_network_pose,
    searched_hypotheses,
)

if TYPE_CHECKING:
    from ..nn import SurfelRegNet
    from ._refine import RefineResult

__all__ = ["RegistrationResult", "register"]

_log = logging.getLogger(__name__)


# eq=False: the generated == compared the arrays as a whole ("truth value of an array ... is
# ambiguous"); results (whose timings differ from run to run) compare by identity.
@dataclass(eq=False)
class RegistrationResult:
    """Outcome of :func:`register`.

    Attributes
    ----------
    transformation : (4, 4) float64
        ``p_target = T @ p_source`` (metres): the refined pose, or the network's with
        ``refine=False``.
    rotation_scores : (60,) float64
        Network logits of the 60 icosahedral rotations.
    network_transformation : (4, 4) float64
        The network's best hypothesis before refinement.
    hypotheses : (K, 4, 4) float64
        All network hypotheses, best score first.
    hypothesis : int or None
        Which of ``hypotheses`` ``transformation`` came from (0 without refinement); None when
        it came from the rotation search around a group rotation the network voted for, beyond
        its distinct hypotheses (see ``RegisterConfig.search_hypotheses``).
    fitness : float or None
        Inlier share of the kept refinement (None with ``refine=False``).
    rmse : float or None
        Inlier point-to-plane RMSE of the kept refinement, metres.
    searched : bool or None
        Whether the rotation search ran (``RegisterConfig.search``); None without refinement.
    score : float or None
        The kept pose's verification score, the one the fallback and the search rank poses
        by: its ``fitness`` minus ``RegisterConfig.visibility_weight`` times the share of
        surfels it puts where the other scan's sensor saw through (fitness alone for clouds
        registered in a local frame); below ``RegisterConfig.fallback_fitness`` the search has
        run. None without refinement and with ``search="never"``, which scores nothing. It
        ranks poses of one pair; it is **not** a success test across pairs: on the simulated
        val pairs registered poses score as low as -0.14 (low overlap) and wrong ones as high
        as 0.57 (a street or corridor seen both ways; benchmarks/score_separation.py).
    timings : dict
        Seconds per stage: "surfels" (extraction and the network's input sampling), "encoder",
        "attention", "decoder", "refinement" and "total"; with refinement also its steps:
        "network_refinement" (the network's own pose, unless the search runs every time), and
        where the search ran "starts" (rotation search and correlations), "first_pass", "polish"
        and "final_refinement".
    """

    transformation: np.ndarray
    rotation_scores: np.ndarray
    network_transformation: np.ndarray
    hypotheses: np.ndarray
    hypothesis: int | None = 0
    fitness: float | None = None
    rmse: float | None = None
    searched: bool | None = None
    score: float | None = None
    timings: dict[str, float] = field(default_factory=dict)


def _search_mode(config: RegisterConfig, net: SurfelRegNet) -> str:
    """``config.search`` with "auto" resolved for this network (see RegisterConfig.search)."""
    if config.search != "auto":
        return config.search
    return "fallback" if net.config.head == "correspondence" else "always"


def surfel_cameras(config: RegisterConfig) -> str | None:
    """``make_surfels``' ``cameras`` for raw points under ``config.cameras``: "scan" (the ring
    turned onto the scan's spin axis), or None for "sensor" (make_surfels' default ring)."""
    return "scan" if config.cameras == "scan" else None


def _check_enough(name: str, xyz: np.ndarray | None, value: object) -> None:
    """Refuse a scan too small to register, naming it and its count (not make_surfels' "k (16)
    is larger ..." about a k the caller never passed)."""
    from ..config import REFINE_DEFAULTS

    need = REFINE_DEFAULTS.min_correspondences
    if isinstance(value, Surfels):
        if len(value) < need:
            raise ValueError(
                f"{name} has {len(value)} surfels, too few to register: the refinement needs at "
                f"least {need} (refine_pose's min_correspondences)"
            )
        # The network weighs its input by confidence and the refinement pairs only weighted
        # surfels: with (nearly) none of them both return an arbitrary pose (a scan with every
        # surfel invalid came back metres and 60 degrees off with nothing said).
        usable = int(np.count_nonzero(value.valid_weights > 0))
        if usable < need:
            raise ValueError(
                f"{name} has {usable} valid surfels with a positive confidence (1 - radius) of "
                f"{len(value)}, too few to register: at least {need} are needed"
            )
        if usable < len(value) // 2:
            # Enough to run, too few to trust: a surfel outside every virtual camera gets radius
            # 1, and make_surfels' default ring (horizontal, about the frame's z axis) leaves
            # most of a cloud whose z axis is not its spin axis (an RGB-D fragment) there: of a
            # 3DMatch fragment's 12,984 surfels 41 kept a weight, and the pose was 121° off.
            _log.warning(
                "%s: only %d of its %d surfels have a positive confidence (1 - radius); the "
                "network and the refinement use only those. Surfels made outside the virtual "
                "cameras get radius 1: make them with make_surfels(..., cameras='scan') (what "
                "register does for raw points) or make_surfels_from_depth for a depth image",
                name,
                usable,
                len(value),
            )
    elif xyz is not None and len(xyz) < SURFEL_DEFAULTS.k:
        raise ValueError(
            f"{name} has {len(xyz)} valid points, too few to register: surfel extraction needs "
            f"at least {SURFEL_DEFAULTS.k} (make_surfels' k) and the refinement {need} surfels"
        )


def _resolve_model(model: object) -> SurfelRegNet:
    from ..nn import SurfelRegNet

    if model is None:
        from ..nn._checkpoint import bundled_weights_name

        try:
            return _bundled_model(bundled_weights_name())
        except FileNotFoundError as exc:
            raise RuntimeError(
                "surfelcore.register needs a trained network, and no trained weights were found "
                "in the package. Pass model=surfelcore.load_model('checkpoint.pt') with your own "
                "weights (or model=surfelcore.nn.SurfelRegNet() for an untrained network, which "
                f"only exercises the API). Details: {exc}"
            ) from exc
    if not isinstance(model, SurfelRegNet):
        raise TypeError(f"model must be a surfelcore.nn.SurfelRegNet, got {type(model).__name__}")
    return model


@functools.lru_cache(maxsize=2)
def _bundled_model(name: str) -> SurfelRegNet:
    """The bundled weights ``name``, loaded (and their digest checked) once per process.

    Loading them on every call cost ~22 ms, and a fresh network rebuilds the convolutions'
    expanded weights (cached per instance) on its first pass: ~40 ms more per call. This copy
    never leaves the module, so nobody can change it; ``surfelcore.load_model()`` still returns
    a new network every time. Keyed by the file name, which is what ``load_model()`` reads.
    """
    from ..nn._checkpoint import load_model

    return load_model()


def register(
    source: Surfels | np.ndarray,
    target: Surfels | np.ndarray,
    *,
    model: SurfelRegNet | None = None,
    refine: bool = True,
    config: RegisterConfig | None = None,
    top_k: int | None = None,
    coarse_surfels: int | None = None,
    sensor_origins: tuple[object, object] | None = None,
    num_threads: int | None = None,
) -> RegistrationResult:
    """Register ``source`` onto ``target``: network pose hypotheses, then ICP refinement.

    The network sees ``model.config.num_points`` surfels per cloud (1,024 for the bundled
    weights) in farthest-point order, the same ones ``make_surfels(..., num_surfels=...)``
    keeps. With ``refine=True`` (settings in ``surfelcore.config.RegisterConfig``; ``search``
    says which path runs) the network's own pose is refined with :func:`surfelcore.refine_pose`:
    a first pass on about ``coarse_surfels`` source surfels with a wide pair gate, then every
    surfel. Refined poses are scored by their fitness minus ``visibility_weight`` times their
    free-space contradiction; when that score stays below ``fallback_fitness`` (after the first
    pass already, or after the refinement on every surfel) a rotation search runs as a
    fallback (for the global heads it always runs), whose starts are:

    * each of the ``top_k`` best rotation hypotheses, with the network's translation and with
      the translation that best overlaps the scans under that rotation (an FFT correlation of
      occupancy grids without the ground);
    * rotations on a grid around ``search_hypotheses`` regions at least
      ``search_hypothesis_separation_deg`` apart (the network's distinct hypotheses, then the
      group rotations it voted for most), ranked by overlap (``search_prefilter`` > 0: first by
      how well the scans' normals agree under them); the best few, each with its own
      correlation translation.

    All starts are refined on about ``coarse_surfels`` source surfels (a few updates, then only
    the best-scored go on); the best is refined on all surfels, after its translation has been
    searched again under its refined rotation (kept when that scores better).

    Each scan's sensor is taken to sit at its frame's origin: the surfels' radii, the
    correlation's box and the free-space check start there. Scans in another frame (a map, an
    odometry frame) say where their sensors are with ``sensor_origins``: each is then
    registered in its sensor's frame. Without it, clouds far from their frame's origin
    (georeferenced: see ``RegisterConfig.local_frame_distance``) are registered in a local
    frame centred on the target, where the sensors are unknown (poses are then compared by
    fitness alone). Every returned pose is in the caller's frames all the same.

    Parameters
    ----------
    source, target : Surfels, (N, 3)/(N, 4) array_like or Open3D PointCloud
        Raw points (metres, optional intensity column; an ``open3d.geometry.PointCloud`` or
        ``open3d.t.geometry.PointCloud`` as :func:`make_surfels` reads it) go through
        :func:`make_surfels` with its defaults (pass float64 for coordinates of thousands of
        metres).
    model : surfelcore.nn.SurfelRegNet, optional
        Default: the bundled weights (:func:`surfelcore.load_model`), loaded on the first call
        and kept for the process's later calls.
    refine : bool
        False returns the network's own best pose.
    config : RegisterConfig, optional
        Every setting of the search and the refinement passes (default
        ``surfelcore.config.REGISTER_DEFAULTS``).
    top_k : int, optional
        Rotation hypotheses to refine (1 for the flatten head); overrides ``config.top_k``.
    coarse_surfels : int, optional
        Source surfels (an even stride) each start is refined with before the best one is
        refined on all; 0 refines every start on all surfels. Overrides
        ``config.coarse_surfels``.
    sensor_origins : (source_xyz, target_xyz), optional
        Where each scan's sensor was, in that scan's frame (metres; e.g. the translations of
        the two scans' poses in a map). Default: each frame's origin. Surfels keep the radii
        they were made with (pass the same origin to :func:`make_surfels`).
    num_threads : int, optional
        Threads for surfel extraction, the correlation and the refinement (default: every
        core; with two or more the two clouds' surfels are extracted at once, half the threads
        each). The network always runs on one torch thread per cloud (with two or more
        threads the two clouds are encoded at once on two Python threads; torch's setting is
        restored afterwards), so that the pose is bitwise the same for every ``num_threads``.
        In a process forked after surfelcore was imported (``multiprocessing``'s default on
        Linux) always 1, since OpenMP cannot start threads there; results do not depend on it.

    Returns
    -------
    RegistrationResult

    Raises
    ------
    RuntimeError
        ``model=None`` and the bundled weights are missing (a broken install).
    TypeError, ValueError
        Naming the offending argument.
    """
    require("torch", "scipy", feature="surfelcore.register")
    import torch

    t_start = time.perf_counter()
    refine = boolean(refine, "refine")
    if config is None:
        config = REGISTER_DEFAULTS
    elif not isinstance(config, RegisterConfig):
        raise TypeError(
            f"config must be a surfelcore.config.RegisterConfig, got {type(config).__name__}"
        )
    # The keywords' own ranges first, so that their errors name them (not RegisterConfig's).
    top_k = integer(config.top_k if top_k is None else top_k, "top_k", 1, 60)
    coarse_surfels = integer(
        config.coarse_surfels if coarse_surfels is None else coarse_surfels,
        "coarse_surfels",
        0,
        1_000_000,
    )
    if (top_k, coarse_surfels) != (config.top_k, config.coarse_surfels):
        config = dataclasses.replace(config, top_k=top_k, coarse_surfels=coarse_surfels)
    if num_threads is not None:  # the package's one rule (range, forked child); None: all cores
        num_threads = _validated_threads(num_threads)
    if in_forked_child():
        # OpenMP (ours and torch's, one libgomp) cannot start threads after fork (see _fork):
        # one thread everywhere, set before load_model builds the network with torch.
        num_threads = 1
        torch.set_num_threads(1)
    net = _resolve_model(model)
    if config.network_samples > 1 and net.config.head != "correspondence":
        raise ValueError(
            f"RegisterConfig.network_samples = {config.network_samples} pools the matches of "
            f"a correspondence head; this model's head is {net.config.head!r} (use 1)"
        )
    timings: dict[str, float] = {}
    # Once here, for the frame checks below as for make_surfels.
    source, target = open3d_points(source, "source"), open3d_points(target, "target")
    # Each scan moves to its sensor's frame when the caller says where the sensors are; else,
    # far from the origin, both to one local frame before make_surfels, whose float32 surfels
    # would lose centimetres there, and whose sensor (like the correlation's box) sits at the
    # origin. origins: (source's, target's) local origin in the caller's frames, or None.
    origins = None if sensor_origins is None else checked_sensor_origins(sensor_origins)
    sensors_known = origins is not None
    if origins is None and not all(
        surely_near(v, config.local_frame_distance) for v in (source, target)
    ):
        centre = local_origin(valid_xyz(source), valid_xyz(target), config)
        origins = None if centre is None else (centre, centre)
    if origins is not None:
        # Named for the error of surfels an origin would move beyond float32's range.
        given = ("sensor_origins[0]", "sensor_origins[1]") if sensors_known else (None, None)
        source = to_local(source, origins[0], "source", given[0])
        target = to_local(target, origins[1], "target", given[1])

    # The network runs on one torch thread whatever num_threads says: torch's CPU matrix
    # products split their sums by thread count, which moves the hypotheses by ~1e-6 and the
    # refined pose by ~1e-15, and the result must not depend on num_threads (bitwise). The
    # second core still works: each cloud's encoder pass gets its own Python thread (same
    # operations on the same shapes, so bitwise the same as one after the other); the C++
    # stages keep num_threads.
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        from ..nn import SurfelBatch

        t0 = time.perf_counter()
        param = next(net.parameters())
        # Each cloud on its own Python thread (the core releases the GIL): its surfels with half
        # the threads, then the farthest-point sample the network sees (one thread, see
        # nn.network_input). Two clouds side by side keep both cores busier than one cloud on
        # two threads after the other (the extraction has serial steps); surfels do not depend
        # on their thread count, so neither does anything downstream.
        total_threads = num_threads or os.cpu_count() or 1
        workers = 2 if total_threads > 1 else 1
        cloud_threads = max(1, total_threads // workers)

        rings = surfel_cameras(config)

        def prepare(name: str, value: object) -> tuple[Surfels, list[SurfelBatch]]:
            try:
                s = as_surfels(value, name, cloud_threads, rings)
            except ValueError:
                # Too few valid points is a register message (make_surfels would speak of a k
                # the caller never passed); counted only here, on the way to an error.
                _check_enough(name, valid_xyz(value), value)
                raise
            _check_enough(name, None, s)  # e.g. 200 points in two voxels, or no plane fitted
            if not isinstance(value, Surfels) and len(s) < net.config.num_points:
                # Raw points get the LiDAR voxel (0.3 m): a room-scale scan has a few hundred
                # surfels then (a 3DMatch fragment: 167, a pose 78 degrees off), fewer than
                # the network samples.
                _log.warning(
                    "%s: %d surfels at make_surfels' default %.2g m voxel, fewer than the "
                    "network's %d; for a small (indoor) scan make surfels at a finer voxel "
                    "first, e.g. make_surfels(points, voxel_size=0.03, cameras='scan')",
                    name,
                    len(s),
                    SURFEL_DEFAULTS.voxel_size,
                    net.config.num_points,
                )
            # One farthest-point sample per network_samples, each from its own start.
            batches = [
                SurfelBatch.from_surfels(
                    s,
                    num_points=net.config.num_points,
                    dtype=param.dtype,
                    device=param.device,
                    seed=SURFEL_DEFAULTS.seed + i,
                )
                for i in range(config.network_samples)
            ]
            return s, batches

        clouds = (("source", source), ("target", target))
        if workers > 1:
            with ThreadPoolExecutor(max_workers=2) as pool:
                # map yields in order: the source's error is raised first, as one after the other
                (src, src_batches), (tgt, tgt_batches) = pool.map(lambda c: prepare(*c), clouds)
        else:
            (src, src_batches), (tgt, tgt_batches) = (prepare(*c) for c in clouds)
        timings["surfels"] = time.perf_counter() - t0
        mode = _search_mode(config, net)
        # The search picks its distinct hypotheses from all the network has (up to 60).
        searching = refine and mode != "never" and searched_hypotheses(config) > 0
        correspondence = net.config.head == "correspondence"
        upsample = config.network_matches == "upsampled" and correspondence
        pred = net.predict(
            src_batches[0],
            tgt_batches[0],
            top_k=60 if searching else top_k,
            workers=workers,
            precision=config.network_precision,
            samples=list(zip(src_batches[1:], tgt_batches[1:], strict=True)),
            # The global head (v1) has no matching level to upsample, nor rounds.
            upsample=upsample,
            residual=config.network_residual if correspondence else "point_to_plane",
            window=config.network_window if upsample else "level",
        )
    finally:
        torch.set_num_threads(previous_threads)
    timings.update(pred.timings)
    if not (np.isfinite(pred.transformation).all() and np.isfinite(pred.hypotheses).all()):
        # NaN or Inf weights (a corrupt or diverged checkpoint) give a NaN pose; say so here
        # rather than return it, or let the refinement blame an "initial" nobody passed.
        raise ValueError(
            "model gave a non-finite pose: its weights hold NaN or Inf, or overflow (a corrupt "
            "or diverged checkpoint?)"
        )

    result = RegistrationResult(
        transformation=pred.transformation.copy(),
        rotation_scores=pred.rotation_scores,
        network_transformation=pred.transformation,
        hypotheses=pred.hypotheses,
        timings=timings,
    )
    t0 = time.perf_counter()
    if refine:
        from ._refine import PreparedTarget
        from ._visibility import PoseVerifier

        # One kd-tree of the target and one coarse source subset for every refinement below
        # (two to six of them).
        target = PreparedTarget(tgt)
        subset = coarse_subset(src, config)
        # Free space is measured from each frame's origin, the sensor; in a local frame of
        # unknown sensors poses are compared by fitness alone.
        unknown = origins is not None and not sensors_known
        verifier = PoseVerifier(
            src, tgt, dataclasses.replace(config, visibility_weight=0.0) if unknown else config
        )
        # The group rotations by the network's votes: where the search goes once the
        # hypotheses' distinct regions run out.
        cells = (
            net.group.rotations.double()
            .cpu()
            .numpy()[np.argsort(-pred.rotation_scores, kind="stable")]
        )

        def search() -> tuple[int | None, RefineResult]:
            result.searched = True
            return refine_hypotheses(
                src, subset, target, pred.hypotheses, cells, config, verifier, num_threads, timings
            )

        result.searched = False
        if mode == "always":
            kept = search()
        else:
            fallback = mode == "fallback"
            direct = refine_network_pose(
                src,
                subset,
                target,
                pred.transformation,
                config,
                num_threads,
                timings,
                verifier if fallback else None,
            )
            if direct is None:  # its first pass already scored below fallback_fitness
                kept = search()
            else:
                kept = (0, direct)
                if fallback:
                    direct_score = verifier.score(direct.fitness, direct.transformation)
                    if direct_score < config.fallback_fitness:
                        found = search()
                        found_score = verifier.score(found[1].fitness, found[1].transformation)
                        if found_score > direct_score:
                            kept = found
        result.hypothesis, refined = kept
        result.transformation = np.asarray(refined.transformation, dtype=np.float64)
        result.fitness = float(refined.fitness)
        result.rmse = float(refined.rmse)
        if mode != "never":  # the free-space images are built by now: a fraction of a ms
            result.score = float(verifier.score(refined.fitness, refined.transformation))
    timings["refinement"] = time.perf_counter() - t0
    if origins is not None:
        result.transformation = to_caller(result.transformation, *origins)
        result.network_transformation = to_caller(result.network_transformation, *origins)
        result.hypotheses = to_caller(result.hypotheses, *origins)
    timings["total"] = time.perf_counter() - t_start
    return result
