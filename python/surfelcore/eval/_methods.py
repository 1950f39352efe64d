"""Registration methods as plain callables ``(source_points, target_points) -> (4, 4)``, by name.

The baselines (:mod:`._baselines`: Open3D ICP and FPFH + RANSAC, small_gicp GICP, KISS-Matcher
alone and followed by GICP) and the surfelcore network with its ablation rows share one
registry (:data:`METHODS`, extended with :func:`register_method`); :func:`make_method` builds
one for a scale profile ("outdoor" or "indoor").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from typing import Any, Protocol

import numpy as np

from ..surfels._validation import boolean
from ..surfels._validation import num_threads as _validated_threads
from ._baselines import (
    FPFH_RANSAC_PARAMS,
    GICP_PARAMS,
    ICP_PARAMS,
    KISS_MATCHER_GICP_PARAMS,
    KISS_MATCHER_PARAMS,
    KissMatcher,
    KissMatcherGicp,
    Open3DFpfhRansac,
    Open3DIcp,
    SmallGicp,
)


class RegistrationMethod(Protocol):
    """``method(source_points, target_points) -> T`` with ``p_target = T @ p_source``.

    Points are (N, 3+) float arrays in metres (extra columns ignored); T is (4, 4) float64.
    """

    def __call__(self, source_points: np.ndarray, target_points: np.ndarray) -> np.ndarray: ...


MethodFactory = Callable[..., RegistrationMethod]
"""``factory(profile="outdoor", num_threads=None) -> RegistrationMethod``; may raise (e.g.
ImportError) when the method cannot run here."""


CHECKPOINT_ENV = "SURFELCORE_CHECKPOINT"
"""Checkpoint the "surfelcore" method loads (default: the bundled weights, if any)."""


class SurfelcoreNetwork:
    """The surfelcore registration network: ``surfelcore.register(source, target)``.

    Imported lazily. The model is loaded once, at construction, with
    ``surfelcore.load_model($SURFELCORE_CHECKPOINT or bundled weights)``; construction raises
    when no weights exist, and the harness then reports the row as unavailable with that reason.
    Outdoor pairs go in as raw points (``register`` builds surfels with its defaults); indoor
    pairs first become surfels with the depth defaults (3 cm voxels) and the virtual cameras
    ``register`` would use (``RegisterConfig.cameras``). ``refine=False`` gives the
    network's own pose (the "surfelcore_net" method). The ablation rows: ``untrained=True``
    builds an untrained network of the same architecture (seeded), ``config`` changes
    ``register``'s settings (e.g. the search mode, or a search around all 60 cells).
    """

    name = "surfelcore"

    def __init__(
        self,
        profile: str = "outdoor",
        num_threads: int | None = None,
        checkpoint: str | None = None,
        refine: bool = True,
        untrained: bool = False,
        config: object = None,
        version: str | None = None,
    ) -> None:
        import os

        import torch

        import surfelcore

        self._register = surfelcore.register
        path = checkpoint or os.environ.get(CHECKPOINT_ENV) or None
        self.model = (
            surfelcore.load_model(version=version) if version else surfelcore.load_model(path)
        )
        if untrained:
            torch.manual_seed(0)
            self.model = surfelcore.nn.SurfelRegNet(self.model.config).eval()
        self.profile = profile
        self.refine = refine
        self.config = config
        self.num_threads = _validated_threads(num_threads)

    def __call__(self, source_points: np.ndarray, target_points: np.ndarray) -> np.ndarray:
        src: Any = source_points
        tgt: Any = target_points
        if self.profile == "indoor":
            from ..config import DEPTH_DEFAULTS as D
            from ..config import REGISTER_DEFAULTS
            from ..registration._register import surfel_cameras
            from ..surfels._make import make_surfels

            # The virtual cameras register would give raw points (RegisterConfig.cameras):
            # make_surfels' own default, a horizontal ring about the frame's z axis, left all
            # but 41 of a 3DMatch fragment's 12,984 surfels outside every cone (radius 1, no
            # confidence), and the network matched those 41.
            config = self.config if self.config is not None else REGISTER_DEFAULTS
            src, tgt = (
                make_surfels(
                    p,
                    voxel_size=D.voxel_size,
                    min_range=D.min_range,
                    max_range=D.max_range,
                    cameras=surfel_cameras(config),
                    num_threads=self.num_threads,
                )
                for p in (source_points, target_points)
            )
        result = self._register(
            src,
            tgt,
            model=self.model,
            refine=self.refine,
            config=self.config,
            num_threads=self.num_threads,
        )
        return pose_of(result)


def pose_of(result: object) -> np.ndarray:
    """The (4, 4) float64 pose of a method's return value.

    Accepts an array-like (NumPy, torch, nested lists) or a result object with a
    ``transformation``, ``T_target_source`` or ``T`` attribute (first found).
    """
    if not isinstance(result, np.ndarray | list | tuple) and not hasattr(result, "detach"):
        # a result object (NumPy arrays and tensors have a ``.T`` too: the transpose)
        for attr in ("transformation", "T_target_source", "T"):
            if hasattr(result, attr):
                result = getattr(result, attr)
                break
    if hasattr(result, "detach"):
        result = result.detach().cpu().numpy()  # type: ignore[union-attr]
    raw = np.asarray(result)
    if raw.dtype.kind not in "fiu":  # a complex pose lost its imaginary part, strings parsed
        raise ValueError(f"a registration method must return a real 4x4 pose, got {raw.dtype}")
    T = raw.astype(np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"a registration method must return a 4x4 pose, got shape {T.shape}")
    return T


def _icp(profile: str = "outdoor", num_threads: int | None = None) -> RegistrationMethod:
    return Open3DIcp(ICP_PARAMS[profile])


def _fpfh_ransac(profile: str = "outdoor", num_threads: int | None = None) -> RegistrationMethod:
    return Open3DFpfhRansac(FPFH_RANSAC_PARAMS[profile])


def _gicp(profile: str = "outdoor", num_threads: int | None = None) -> RegistrationMethod:
    return SmallGicp(GICP_PARAMS[profile], num_threads)


def _kiss_matcher(profile: str = "outdoor", num_threads: int | None = None) -> RegistrationMethod:
    return KissMatcher(KISS_MATCHER_PARAMS[profile])


def _kiss_matcher_gicp(
    profile: str = "outdoor", num_threads: int | None = None
) -> RegistrationMethod:
    return KissMatcherGicp(KISS_MATCHER_GICP_PARAMS[profile], num_threads)


def _surfelcore(profile: str = "outdoor", num_threads: int | None = None) -> RegistrationMethod:
    return SurfelcoreNetwork(profile, num_threads)


def _surfelcore_net(profile: str = "outdoor", num_threads: int | None = None) -> RegistrationMethod:
    return SurfelcoreNetwork(profile, num_threads, refine=False)


def _register_config(**changes: object) -> object:
    import dataclasses

    from ..config import REGISTER_DEFAULTS

    return dataclasses.replace(REGISTER_DEFAULTS, **changes)


def _surfelcore_nosearch(profile: str = "outdoor", num_threads: int | None = None):  # noqa: ANN202
    """The network's own pose and the refinement, never the rotation search."""
    return SurfelcoreNetwork(profile, num_threads, config=_register_config(search="never"))


def _setting_methods(**changes: object) -> tuple[MethodFactory, MethodFactory]:
    """The default pipeline and the network alone, both with these ``RegisterConfig`` fields
    changed: the two rows of one setting."""

    def pipeline(profile: str = "outdoor", num_threads: int | None = None) -> RegistrationMethod:
        return SurfelcoreNetwork(profile, num_threads, config=_register_config(**changes))

    def alone(profile: str = "outdoor", num_threads: int | None = None) -> RegistrationMethod:
        config = _register_config(**changes)
        return SurfelcoreNetwork(profile, num_threads, refine=False, config=config)

    return pipeline, alone


SETTING_METHODS: dict[str, dict[str, object]] = {
    # The network's pose on the pooled matches of two farthest-point samples per cloud (an
    # option, not the default).
    "surfelcore_pooled": {"network_samples": 2},
    # 0.7.4's network pose: its rounds on its matching level's matches, on the target normals.
    "surfelcore_level": {"network_matches": "level", "network_residual": "point_to_plane"},
    # 0.7.5's network pose: the upsampled matches in the level's window, on the target normals.
    "surfelcore_plane": {"network_residual": "point_to_plane", "network_window": "level"},
    # The network's products in float32 whatever the CPU.
    "surfelcore_f32": {"network_precision": "float32"},
}
"""Method name -> the RegisterConfig fields it changes; each gives the pipeline's row under
that name and the network alone's under the name + ``_net``."""


def _surfelcore_search(profile: str = "outdoor", num_threads: int | None = None):  # noqa: ANN202
    """The rotation search around the network's best cells on every pair (0.1.0's pipeline)."""
    return SurfelcoreNetwork(profile, num_threads, config=_register_config(search="always"))


def _surfelcore_untrained(profile: str = "outdoor", num_threads: int | None = None):  # noqa: ANN202
    """An untrained network of the bundled architecture in the default pipeline."""
    return SurfelcoreNetwork(profile, num_threads, untrained=True)


def _surfelcore_untrained_nosearch(profile: str = "outdoor", num_threads: int | None = None):  # noqa: ANN202
    """An untrained network's own pose and the refinement, never the search: beside
    ``surfelcore_nosearch``, what training buys the pipeline before the search rescues a pose."""
    config = _register_config(search="never")
    return SurfelcoreNetwork(profile, num_threads, untrained=True, config=config)


def _surfelcore_untrained_net(profile: str = "outdoor", num_threads: int | None = None):  # noqa: ANN202
    return SurfelcoreNetwork(profile, num_threads, refine=False, untrained=True)


def _all_cells_model(config: object) -> object:
    """A stand-in for the network that knows nothing: its hypotheses are the 60 group rotations
    in a seeded random order, with zero translation (the "no network" ablation)."""
    import torch

    from ..nn import SurfelRegNet
    from ..nn._model import Prediction

    class AllCells(SurfelRegNet):
        # Whatever register asks of the network (top_k, precision, samples, upsample, ...),
        # the answer is the same: no copy of predict's keywords to keep in step with it.
        def predict(self, source, target, **_options):  # noqa: ANN001, ANN003, ANN202, ARG002
            rotations = self.group.rotations.double().cpu().numpy()
            order = np.random.default_rng(0).permutation(len(rotations))
            poses = np.repeat(np.eye(4)[None], len(rotations), axis=0)
            poses[:, :3, :3] = rotations[order]
            return Prediction(
                transformation=poses[0].copy(),
                hypotheses=poses,
                hypothesis_index=order.astype(np.int64),
                rotation_scores=np.zeros(len(rotations)),
                timings={},
            )

    torch.manual_seed(0)
    return AllCells(config).eval()


def _surfelcore_v1(profile: str = "outdoor", num_threads: int | None = None):  # noqa: ANN202
    """0.1.0's bundled v1 weights: the paper's global group-correlation head, with the search."""
    return SurfelcoreNetwork(profile, num_threads, version="v1")


def _surfelcore_v1_net(profile: str = "outdoor", num_threads: int | None = None):  # noqa: ANN202
    return SurfelcoreNetwork(profile, num_threads, refine=False, version="v1")


def _surfelcore_nonet(profile: str = "outdoor", num_threads: int | None = None):  # noqa: ANN202
    """No network: the rotation search around all 60 group cells (in a random order), then
    the same refinement. The network's architecture only decides the input sampling."""
    method = SurfelcoreNetwork(
        profile, num_threads, config=_register_config(search="always", search_hypotheses=60)
    )
    method.model = _all_cells_model(method.model.config)
    return method


METHODS: dict[str, MethodFactory] = {
    "icp": _icp,
    "fpfh_ransac": _fpfh_ransac,
    "gicp": _gicp,
    "kiss_matcher": _kiss_matcher,
    "kiss_matcher_gicp": _kiss_matcher_gicp,
    "surfelcore": _surfelcore,
    "surfelcore_net": _surfelcore_net,
    "surfelcore_nosearch": _surfelcore_nosearch,
    "surfelcore_search": _surfelcore_search,
    "surfelcore_untrained": _surfelcore_untrained,
    "surfelcore_untrained_net": _surfelcore_untrained_net,
    "surfelcore_untrained_nosearch": _surfelcore_untrained_nosearch,
    "surfelcore_nonet": _surfelcore_nonet,
    "surfelcore_v1": _surfelcore_v1,
    "surfelcore_v1_net": _surfelcore_v1_net,
}
"""Name -> factory. Extend with :func:`register_method`."""
METHODS.update(
    (name + suffix, factory)
    for name, changes in SETTING_METHODS.items()
    for suffix, factory in zip(("", "_net"), _setting_methods(**changes), strict=True)
)

PROFILES = ("outdoor", "indoor")


def register_method(name: str, factory: MethodFactory, *, overwrite: bool = False) -> None:
    """Add a method: ``factory(profile="outdoor", num_threads=None) -> callable``."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"name must be an identifier-like string, got {name!r}")
    if not callable(factory):
        raise TypeError(f"factory must be callable, got {type(factory).__name__}")
    overwrite = boolean(overwrite, "overwrite")  # "no" is truthy: it replaced a built-in
    if name in METHODS and not overwrite:
        raise ValueError(f"name: method {name!r} exists (pass overwrite=True to replace it)")
    METHODS[name] = factory


def make_method(
    name: str, profile: str = "outdoor", num_threads: int | None = None
) -> RegistrationMethod:
    """Build a registered method for a scale profile; raises whatever its factory raises."""
    if not isinstance(name, str):  # a list raised "unhashable type"
        raise TypeError(f"name must be a string, got {type(name).__name__}")
    if name not in METHODS:
        raise ValueError(f"name must be one of {sorted(METHODS)}, got {name!r}")
    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {PROFILES}, got {profile!r}")
    if num_threads is not None:  # "lots" and -7 were accepted (and ICP ignored them)
        from ..surfels._validation import num_threads as checked_threads

        num_threads = checked_threads(num_threads)
    return METHODS[name](profile=profile, num_threads=num_threads)


def method_params(method: object) -> dict[str, Any]:
    """The documented parameters of a method instance (for the JSON record), if any."""
    params = getattr(method, "params", None)
    out = asdict(params) if params is not None and hasattr(params, "__dataclass_fields__") else {}
    if hasattr(method, "num_threads"):
        out["num_threads"] = method.num_threads
    return out
