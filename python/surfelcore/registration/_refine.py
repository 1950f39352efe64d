"""Fine alignment of two surfel sets: robust, confidence-weighted ICP on SE(3) in the C++ core."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .. import _core
from ..config import REFINE_DEFAULTS, RefineConfig
from ..surfels._make import as_surfels
from ..surfels._surfels import Surfels
from ..surfels._validation import _as_numeric_array, boolean, rigid_pose
from ..surfels._validation import num_threads as _num_threads


# eq=False: the generated == compared the pose arrays as a whole ("truth value of an array ...
# is ambiguous") and hash() failed on them; results compare by identity, as Open3D's do.
@dataclass(frozen=True, eq=False)
class RefineResult:
    """Outcome of :func:`refine_pose`.

    Attributes
    ----------
    transformation : (4, 4) float64
        Refined pose, ``p_target = T @ p_source``.
    fitness : float
        Share of source surfels whose nearest target surfel lies within ``inlier_distance`` at
        the refined pose, in [0, 1].
    rmse : float
        Root mean square point-to-plane distance (target normal) over those inliers (m); 0 when
        there are none.
    iterations : int
        Gauss-Newton updates applied.
    converged : bool
        The last update fell below both epsilons at the final kernel scale. False when the
        iteration budget ran out, too few correspondences were left or the normal equations
        could not be factored (a degenerate scene: then the last good pose is returned; it is
        never NaN). Directions the pairs do not constrain (along a plane) get no step.
    num_inliers : int
        Source surfels counted by ``fitness``.
    """

    transformation: np.ndarray = field(repr=False)
    fitness: float
    rmse: float
    iterations: int
    converged: bool
    num_inliers: int = 0


class PreparedTarget:
    """A target surfel set with its exact kd-tree, built once for many :func:`refine_pose` calls.

    Pass it as ``target`` to align many sources to one map, or one source from many starts in
    separate calls (:func:`surfelcore.register` refines against one target two to six times; the
    tree of 20k surfels takes ~3 ms to build). Results are bitwise those of passing the surfels
    themselves. The tree is built with the GIL released, on a copy of the surfels whose positions
    are read-only (an edit in place would leave the tree answering for the old ones). It pickles
    (for worker processes): the surfels are sent and the tree is rebuilt on arrival.

    Parameters
    ----------
    target : Surfels or (N, 3)/(N, 4) array_like
        Raw points go through :func:`surfelcore.make_surfels` with its defaults.
    num_threads : int, optional
        For ``make_surfels`` of raw points (default: every core).

    Attributes
    ----------
    surfels : Surfels
        The target's copy (at least one surfel; positions read-only). Read-only too: the tree
        answers for these surfels, so other surfels need a new ``PreparedTarget``.
    """

    def __init__(self, target: Surfels | np.ndarray, num_threads: int | None = None) -> None:
        surfels = as_surfels(target, "target", _c_int(_num_threads(num_threads), "num_threads"))
        if len(surfels) == 0:
            raise ValueError("target must contain at least one surfel")
        self._prepare(surfels.select(np.arange(len(surfels))))

    def _prepare(self, surfels: Surfels) -> None:
        surfels.positions.flags.writeable = False
        self._surfels = surfels
        self._tree = _core.TargetTree(surfels.positions)

    @property
    def surfels(self) -> Surfels:
        """The target's copy that the kd-tree was built on (positions read-only)."""
        return self._surfels

    @surfels.setter
    def surfels(self, value: object) -> None:
        # A plain attribute before: `prepared.surfels = None` failed later, deep inside
        # refine_pose, with a raw TypeError, and other surfels left the tree answering for
        # the old ones.
        raise AttributeError(
            "PreparedTarget.surfels cannot be reassigned: its kd-tree was built on these "
            "surfels; make a new PreparedTarget(surfels) for other ones"
        )

    @surfels.deleter
    def surfels(self) -> None:
        raise AttributeError(
            "PreparedTarget.surfels cannot be deleted: its kd-tree was built on these surfels"
        )

    def __len__(self) -> int:
        return len(self.surfels)

    def __repr__(self) -> str:
        return f"PreparedTarget({len(self)} surfels)"

    def __getstate__(self) -> dict:
        # The compiled tree does not pickle: the surfels travel (to a worker process, say)
        # and the receiver builds the same tree from them.
        return {"surfels": self._surfels}

    def __setstate__(self, state: dict) -> None:
        self._prepare(state["surfels"])


# An initial pose may come from float32 (a network, another tool, a file): rigid to this.
_INITIAL_POSE_TOLERANCE = 1e-3


def _pose(value: object, name: str) -> np.ndarray:
    if value is None:
        return np.eye(4)
    # The last row is no float32 product: (0, 0, 0, 1) to round-off.
    return np.array(rigid_pose(value, name, _INITIAL_POSE_TOLERANCE, last_row_atol=1e-9), order="C")


_C_INT_MAX = 2**31 - 1  # the C++ fields are int (or size_t bounded alike)


def _c_int(value: int, name: str) -> int:
    """An already checked integer that must also fit the C++ int field it goes to."""
    if value > _C_INT_MAX:
        raise ValueError(f"{name} must be at most {_C_INT_MAX}, got {value}")
    return value


def _weights(s: Surfels, weighted: bool) -> np.ndarray:
    w = s.weights if weighted else np.ones(len(s), dtype=np.float32)
    return np.ascontiguousarray(np.where(s.valid, w, 0.0), dtype=np.float32)


def refine_pose(
    source: Surfels | np.ndarray,
    target: Surfels | np.ndarray | PreparedTarget,
    initial: np.ndarray | None = None,
    *,
    config: RefineConfig | None = None,
    max_correspondence_distance: float | None = None,
    max_iterations: int | None = None,
    residual: str | None = None,
    kernel: str | None = None,
    kernel_scale: float | None = None,
    kernel_anneal: float | None = None,
    kernel_scale_initial: float | None = None,
    max_normal_angle_deg: float | None = None,
    plane_epsilon: float | None = None,
    inlier_distance: float | None = None,
    rotation_epsilon_deg: float | None = None,
    translation_epsilon: float | None = None,
    min_correspondences: int | None = None,
    weighted: bool = True,
    num_threads: int | None = None,
) -> RefineResult | list[RefineResult]:
    """Refine a coarse pose by robust, confidence-weighted surfel ICP (Gauss-Newton on SE(3)).

    Every iteration moves the source by the current pose, pairs each source surfel with its
    nearest target surfel (exact kd-tree over the target, built once) if it lies within
    ``max_correspondence_distance`` and the normals agree within ``max_normal_angle_deg``,
    weighs the pair by ``w_source * w_target * kernel(r)`` with ``w = 1 - radii`` (0 for
    invalid surfels), and solves the 6x6 normal equations for a left update of the pose. The
    kernel scale anneals geometrically from ``kernel_scale_initial`` (by default
    ``max_correspondence_distance``) to ``kernel_scale``, so far-off starts are pulled in by
    many pairs and the end is robust.

    Parameters
    ----------
    source, target : Surfels or (N, 3)/(N, 4) array_like
        Surfel sets; raw points go through :func:`surfelcore.make_surfels` with its defaults.
        ``target`` may also be a :class:`PreparedTarget` (its kd-tree is then reused).
    initial : (4, 4) or (K, 4, 4) array_like, optional
        Initial pose ``p_target = T @ p_source`` (default identity). Its rotation block is
        projected onto SO(3); it must be a rotation to within 1e-3. A stack of K poses refines
        from each of them against one kd-tree of the target (built once) and returns a list.
    config : RefineConfig, optional
        Every setting below (default :data:`surfelcore.config.REFINE_DEFAULTS`). A keyword
        given explicitly overrides the config's field of the same name.
    max_correspondence_distance : float
        Pairs farther apart than this (m) are not used.
    max_iterations : int
        Gauss-Newton updates at most (0: evaluate ``initial`` only), below 2**31.
    residual : {"point_to_plane", "symmetric", "plane_to_plane"}
        "point_to_plane": distance to the target surfel's plane. "symmetric": distance along
        the mean of both normals (Rusinkiewicz 2019). "plane_to_plane": GICP Mahalanobis
        distance with surfel covariances ``plane_epsilon`` along the normal, 1 across.
    kernel : {"geman_mcclure", "huber", "none"}
        Robust kernel, applied as an IRLS weight.
    kernel_scale : float
        Final kernel scale (m); must not exceed ``max_correspondence_distance``.
    kernel_anneal : float
        Factor in (0, 1] by which the kernel scale shrinks after every update.
    kernel_scale_initial : float or None
        Kernel scale of the first update (m), from ``kernel_scale`` to
        ``max_correspondence_distance``; None starts at ``max_correspondence_distance``. Lower
        it for a start that is already aligned (e.g. by a pass on fewer surfels): the updates
        the annealing would need to come back down are skipped.
    max_normal_angle_deg : float
        In [0, 90]; 90 keeps every pair. Orientation is ignored (normals face their sensor).
    plane_epsilon : float
        See ``residual="plane_to_plane"``; in (0, 1].
    inlier_distance : float
        Radius (m) for ``fitness`` and ``rmse`` at the refined pose.
    rotation_epsilon_deg, translation_epsilon : float
        Convergence: an update smaller than both (degrees, metres) once the kernel is annealed.
    min_correspondences : int
        At least 6, below 2**31. Fewer weighted pairs stop the iteration with ``converged=False``.
    weighted : bool
        Use the confidences ``1 - radii``; False weighs every valid surfel 1.
    num_threads : int, optional
        OpenMP threads (default: every available core). Results never depend on it.

    Returns
    -------
    RefineResult, or a list of K for a stack of initial poses

    Raises
    ------
    TypeError, ValueError
        Naming the offending argument.

    Examples
    --------
    >>> import numpy as np, surfelcore
    >>> from surfelcore.data._synthetic import synthetic_scan
    >>> s = surfelcore.make_surfels(synthetic_scan(seed=0))
    >>> T = np.eye(4); T[:3, 3] = [0.3, -0.2, 0.05]
    >>> r = surfelcore.refine_pose(s, s.transform(T))
    >>> bool(np.abs(r.transformation - T).max() < 1e-3 and r.converged)
    True
    """
    if config is None:
        config = REFINE_DEFAULTS
    elif not isinstance(config, RefineConfig):
        raise TypeError(f"config must be a RefineConfig, got {type(config).__name__}")
    nt = _c_int(_num_threads(num_threads), "num_threads")
    src = as_surfels(source, "source", nt)
    prepared = target if isinstance(target, PreparedTarget) else None
    tgt = prepared.surfels if prepared is not None else as_surfels(target, "target", nt)
    if len(src) == 0 or len(tgt) == 0:
        raise ValueError("source and target must each contain at least one surfel")
    try:
        stacked = initial is not None and np.ndim(initial) == 3
    except ValueError:  # ragged nested lists: NumPy's message would not say which argument
        raise ValueError("initial must be a (4, 4) or (K, 4, 4) array of numbers") from None
    if stacked:
        # A masked stack stays masked, so that _pose names the start with masked entries
        # (_as_numeric_array turns them into NaN: "initial[1] must be finite").
        masked = isinstance(initial, np.ma.MaskedArray)
        starts = initial if masked else _as_numeric_array(initial, "initial").astype(np.float64)
        if starts.shape[1:] != (4, 4) or len(starts) == 0:
            raise ValueError(f"initial must be (4, 4) or a non-empty (K, 4, 4), got {starts.shape}")
        T0 = np.stack([_pose(T, f"initial[{k}]") for k, T in enumerate(starts)])
    else:
        T0 = _pose(initial, "initial")[None]
    # The keywords given override the config's fields; RefineConfig checks the result (its
    # messages name the field, which is the keyword's name).
    overrides = {
        name: value
        for name, value in (
            ("max_correspondence_distance", max_correspondence_distance),
            ("max_iterations", max_iterations),
            ("residual", residual),
            ("kernel", kernel),
            ("kernel_scale", kernel_scale),
            ("kernel_anneal", kernel_anneal),
            ("kernel_scale_initial", kernel_scale_initial),
            ("max_normal_angle_deg", max_normal_angle_deg),
            ("plane_epsilon", plane_epsilon),
            ("inlier_distance", inlier_distance),
            ("rotation_epsilon_deg", rotation_epsilon_deg),
            ("translation_epsilon", translation_epsilon),
            ("min_correspondences", min_correspondences),
        )
        if value is not None
    }
    c = dataclasses.replace(config, **overrides) if overrides else config
    weighted = boolean(weighted, "weighted")

    # The kernel anneals from kernel_scale_initial (None: the pair gate) down to kernel_scale
    # (see the docstring); the angles go to C++ in degrees, which converts them as
    # math.radians/math.cos would.
    params = _core.RefineParams(
        residual=c.residual,
        kernel=c.kernel,
        max_correspondence_distance=c.max_correspondence_distance,
        kernel_scale=c.kernel_scale,
        kernel_scale_initial=(
            c.max_correspondence_distance
            if c.kernel_scale_initial is None
            else c.kernel_scale_initial
        ),
        kernel_anneal=c.kernel_anneal,
        max_normal_angle_deg=c.max_normal_angle_deg,
        plane_epsilon=c.plane_epsilon,
        inlier_distance=c.inlier_distance,
        max_iterations=c.max_iterations,
        rotation_epsilon_deg=c.rotation_epsilon_deg,
        translation_epsilon=c.translation_epsilon,
        min_correspondences=c.min_correspondences,
        num_threads=nt,
    )
    try:
        out = _core.refine_pose(
            src.positions,
            src.normals,
            _weights(src, weighted),
            tgt.positions,
            tgt.normals,
            _weights(tgt, weighted),
            T0,
            params,
            None if prepared is None else prepared._tree,
        )
    except ValueError as exc:  # the core names the input; keep the message
        raise ValueError(str(exc)) from None
    results = [
        RefineResult(
            transformation=np.asarray(r["transformation"], dtype=np.float64),
            fitness=float(r["fitness"]),
            rmse=float(r["rmse"]),
            iterations=int(r["iterations"]),
            converged=bool(r["converged"]),
            num_inliers=int(r["num_inliers"]),
        )
        for r in out
    ]
    return results if stacked else results[0]
