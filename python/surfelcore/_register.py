"""``surfelcore.register``: network pose hypotheses, then surfel ICP refinement of the best few."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ._preprocess import as_surfels
from ._surfels import Surfels
from ._validation import integer

if TYPE_CHECKING:
    from .nn import SurfelRegNet

__all__ = ["RegistrationResult", "register"]


@dataclass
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
    hypothesis : int
        Which hypothesis ``transformation`` came from (the best refined fitness; 0 without
        refinement).
    fitness : float or None
        Inlier share of the kept refinement (None with ``refine=False``).
    rmse : float or None
        Inlier point-to-plane RMSE of the kept refinement, metres.
    timings : dict
        Seconds per stage: "surfels", "encoder", "attention", "decoder", "refinement", "total".
    """

    transformation: np.ndarray
    rotation_scores: np.ndarray
    network_transformation: np.ndarray
    hypotheses: np.ndarray
    hypothesis: int = 0
    fitness: float | None = None
    rmse: float | None = None
    timings: dict[str, float] = field(default_factory=dict)


def _resolve_model(model: object) -> SurfelRegNet:
    from .nn import SurfelRegNet

    if model is None:
        from ._model_io import load_model

        try:
            return load_model()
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


def register(
    source: Surfels | np.ndarray,
    target: Surfels | np.ndarray,
    *,
    model: SurfelRegNet | None = None,
    refine: bool = True,
    top_k: int = 3,
    num_threads: int | None = None,
) -> RegistrationResult:
    """Register ``source`` onto ``target``: network pose hypotheses, then ICP refinement.

    The network sees ``model.config.num_points`` (1024) surfels per cloud in farthest-point
    order, the same ones ``make_surfels(..., num_surfels=1024)`` keeps. With ``refine=True``
    each of the ``top_k`` best rotation hypotheses is refined with
    :func:`surfelcore.refine_pose` on all surfels, from the network's translation and from the
    translation that best overlaps the scans under that rotation (an FFT occupancy
    correlation), and the result with the highest fitness is kept.

    Parameters
    ----------
    source, target : Surfels or (N, 3)/(N, 4) array_like
        Raw points (metres, optional intensity column) go through :func:`make_surfels` with
        its defaults.
    model : surfelcore.nn.SurfelRegNet, optional
        Default: :func:`surfelcore.load_model` (the bundled weights; none ship yet, so this
        raises ``RuntimeError`` until they do).
    refine : bool
        False returns the network's own best pose.
    top_k : int
        Rotation hypotheses to refine (1 for the flatten head).
    num_threads : int, optional
        Threads for surfel extraction, the network (torch, restored afterwards) and the
        refinement. Default: every core for the C++ stages, torch's current setting.

    Returns
    -------
    RegistrationResult

    Raises
    ------
    RuntimeError
        ``model=None`` and no trained weights are available.
    TypeError, ValueError
        Naming the offending argument.
    """
    import torch

    t_start = time.perf_counter()
    if not isinstance(refine, bool):
        raise TypeError(f"refine must be a bool, got {type(refine).__name__}")
    top_k = integer(top_k, "top_k", 1)
    if top_k > 60:
        raise ValueError(f"top_k must be at most 60 (the rotation hypotheses), got {top_k}")
    if num_threads is not None:
        num_threads = integer(num_threads, "num_threads", 1)
    net = _resolve_model(model)
    timings: dict[str, float] = {}

    previous_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        from .nn import SurfelBatch

        t0 = time.perf_counter()
        src = as_surfels(source, "source", num_threads)
        tgt = as_surfels(target, "target", num_threads)
        param = next(net.parameters())
        net_src, net_tgt = (
            SurfelBatch.from_surfels(
                s, num_points=net.config.num_points, dtype=param.dtype, device=param.device
            )
            for s in (src, tgt)
        )
        timings["surfels"] = time.perf_counter() - t0
        pred = net.predict(net_src, net_tgt, top_k=top_k)
    finally:
        torch.set_num_threads(previous_threads)
    timings.update(pred.timings)

    result = RegistrationResult(
        transformation=pred.transformation.copy(),
        rotation_scores=pred.rotation_scores,
        network_transformation=pred.transformation,
        hypotheses=pred.hypotheses,
        timings=timings,
    )
    t0 = time.perf_counter()
    if refine:
        from ._coarse import correlation_translation
        from ._refine import refine_pose

        best = None
        for i, hypothesis in enumerate(pred.hypotheses):
            # Two starts per rotation hypothesis: the network's translation, and the one that
            # best overlaps the scans under that rotation (see _coarse.py).
            searched = hypothesis.copy()
            searched[:3, 3] = correlation_translation(src, tgt, hypothesis[:3, :3])
            for initial in (hypothesis, searched):
                refined = refine_pose(src, tgt, initial, num_threads=num_threads)
                if best is None or refined.fitness > best[1].fitness:  # ties keep the earlier
                    best = (i, refined)
        assert best is not None  # at least one hypothesis
        result.hypothesis = best[0]
        result.transformation = np.asarray(best[1].transformation, dtype=np.float64)
        result.fitness = float(best[1].fitness)
        result.rmse = float(best[1].rmse)
    timings["refinement"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    return result
