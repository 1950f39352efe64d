"""The baselines, each through its own library (``pip install surfelcore[bench]``): Open3D for
ICP and FPFH + RANSAC, small_gicp for GICP, KISS-Matcher alone and followed by small_gicp GICP.

Each has one parameter set per scale profile: "outdoor" (KITTI-like LiDAR, metres) and
"indoor" (3DMatch RGB-D fragments); the parameter classes check their fields when made. Every
baseline is a callable ``(source_points, target_points) -> (4, 4)``
(:class:`~surfelcore.eval.RegistrationMethod`), registered by name in :mod:`._methods`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ..config import SURFEL_DEFAULTS
from ..surfels._validation import boolean, finite_xyz, integer, narrowed, number_in
from ..surfels._validation import num_threads as _validated_threads

MIN_POINTS = SURFEL_DEFAULTS.k
"""Fewest finite points a baseline takes (``register``'s own floor, make_surfels' k): with
fewer (an all-NaN scan, three points) ICP, GICP and FPFH + RANSAC returned the identity as
if they had registered something."""


def _xyz(points: np.ndarray, name: str) -> np.ndarray:
    """(N, 3) contiguous float64 of the finite rows of ``points`` (a NaN row is no return), or
    an error naming ``name``: every baseline's input check."""
    xyz = finite_xyz(points, name)
    if len(xyz) < MIN_POINTS:
        raise ValueError(
            f"{name} holds {len(xyz)} finite points, too few to register (at least {MIN_POINTS})"
        )
    return np.ascontiguousarray(xyz, dtype=np.float64)


# Fields of the baselines' parameters that are not positive: a seed may be 0; a confidence is
# a probability below 1.
_PARAM_MINIMUM = {"seed": 0}
_PARAM_BELOW_ONE = {"ransac_confidence"}


def _check_params(params: object) -> None:
    """Refuse a baseline's parameters its library would fail on deep inside, or silently
    misuse, naming the field: every float finite and positive (a probability below 1), every
    int positive (a seed non-negative), every bool a bool. ``voxel_size=0`` made Open3D raise
    "voxel_size <= 0." in colour codes, a NaN distance matched nothing."""
    cls = type(params).__name__
    for f in fields(params):  # type: ignore[arg-type]
        value, name = getattr(params, f.name), f"{cls}.{f.name}"
        if f.type == "float":
            high = 1.0 if f.name in _PARAM_BELOW_ONE else math.inf
            number_in(value, name, 0.0, high, low_included=False, high_included=False)
        elif f.type == "int":
            integer(value, name, _PARAM_MINIMUM.get(f.name, 1))  # a C int: what the libraries take
        elif f.type == "bool":
            boolean(value, name)


def _o3d_cloud(
    points: np.ndarray, voxel: float, normal_radius: float, name: str, max_nn: int = 30
) -> Any:
    """Voxel-downsampled Open3D cloud with normals oriented towards the sensor at the origin;
    ``ValueError`` naming ``name`` for a cloud too wide for Open3D's voxel grid.

    Open3D leaves the normal sign to its eigen solver, which depends on the frame: FPFH (signed
    angles) then stops matching across large rotations. We measured it on the shared KITTI
    pair perturbed by 75-180 degrees: FPFH + RANSAC failed with Open3D's default signs and
    succeeded with sensor-facing normals. Scans come in their sensor frames, so the origin is
    the sensor (within the perturbation's translation for a perturbed source).
    """
    import open3d as o3d

    from ._metrics import check_open3d_voxel

    # One far point (1e300 m, a unit slip) made Open3D raise its RuntimeError "voxel_size is
    # too small." in colour codes, naming neither the cloud nor its extent.
    check_open3d_voxel(points, voxel, name)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc = pc.voxel_down_sample(voxel)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius, max_nn=max_nn))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    return pc


@dataclass(frozen=True)
class IcpParams:
    """Open3D point-to-plane ICP from the identity.

    Both clouds are voxel-downsampled to ``voxel_size``; target normals come from a hybrid
    search (``normal_radius``, 30 neighbours). Correspondences farther than ``max_distance``
    are rejected; at most ``max_iterations`` Gauss-Newton steps. Metres throughout.

    Outdoor ``max_distance`` was chosen on 12 pairs of the simulated *val* split (6 scenes)
    among 1, 2, 3 and 5 m (2 m: half of them converge from the identity, 10 m apart).
    """

    voxel_size: float = 0.3
    normal_radius: float = 1.0
    max_distance: float = 2.0
    max_iterations: int = 100

    def __post_init__(self) -> None:
        _check_params(self)


ICP_PARAMS = {
    "outdoor": IcpParams(),
    "indoor": IcpParams(voxel_size=0.05, normal_radius=0.15, max_distance=0.2, max_iterations=100),
}


class Open3DIcp:
    """Open3D point-to-plane ICP from the identity (see :class:`IcpParams`)."""

    name = "icp"

    def __init__(
        self, params: IcpParams = ICP_PARAMS["outdoor"], init: np.ndarray | None = None
    ) -> None:
        import open3d  # noqa: F401  (fail at construction if missing)

        self.params = params
        self.init = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)

    def __call__(self, source_points: np.ndarray, target_points: np.ndarray) -> np.ndarray:
        import open3d as o3d

        p = self.params
        src = _o3d_cloud(
            _xyz(source_points, "source_points"), p.voxel_size, p.normal_radius, "source_points"
        )
        tgt = _o3d_cloud(
            _xyz(target_points, "target_points"), p.voxel_size, p.normal_radius, "target_points"
        )
        reg = o3d.pipelines.registration.registration_icp(
            src,
            tgt,
            p.max_distance,
            self.init,
            o3d.pipelines.registration.TransformationEstimationPointToPlane(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=p.max_iterations),
        )
        return np.asarray(reg.transformation, dtype=np.float64).copy()


@dataclass(frozen=True)
class FpfhRansacParams:
    """Open3D FPFH + RANSAC global registration, then point-to-plane ICP refinement.

    Voxel-downsample to ``voxel_size``; normals within ``normal_radius`` (30 neighbours),
    oriented towards the sensor at the origin (see :func:`_o3d_cloud`); FPFH
    within ``feature_radius`` (100 neighbours); mutual-filtered feature matches; RANSAC on 3
    correspondences with the edge-length (0.9) and distance (``ransac_distance``) checkers,
    ``ransac_iterations`` iterations at confidence ``ransac_confidence``; then ICP within
    ``icp_distance`` (skipped when 0). Open3D's RNG is seeded with ``seed`` per call; its
    RANSAC runs in parallel, so results may still vary slightly between runs.
    """

    voxel_size: float = 0.3
    normal_radius: float = 1.0
    feature_radius: float = 1.5
    ransac_distance: float = 0.6
    ransac_iterations: int = 100_000
    ransac_confidence: float = 0.999
    icp_distance: float = 0.6
    icp_iterations: int = 50
    seed: int = 0

    def __post_init__(self) -> None:
        _check_params(self)


FPFH_RANSAC_PARAMS = {
    "outdoor": FpfhRansacParams(),
    "indoor": FpfhRansacParams(
        voxel_size=0.05,
        normal_radius=0.1,
        feature_radius=0.25,
        ransac_distance=0.1,
        icp_distance=0.1,
    ),
}


class Open3DFpfhRansac:
    """Open3D FPFH + RANSAC (+ point-to-plane ICP), see :class:`FpfhRansacParams`."""

    name = "fpfh_ransac"

    def __init__(self, params: FpfhRansacParams = FPFH_RANSAC_PARAMS["outdoor"]) -> None:
        import open3d  # noqa: F401

        self.params = params

    def __call__(self, source_points: np.ndarray, target_points: np.ndarray) -> np.ndarray:
        import open3d as o3d

        reg = o3d.pipelines.registration
        p = self.params
        o3d.utility.random.seed(p.seed)
        src = _o3d_cloud(
            _xyz(source_points, "source_points"), p.voxel_size, p.normal_radius, "source_points"
        )
        tgt = _o3d_cloud(
            _xyz(target_points, "target_points"), p.voxel_size, p.normal_radius, "target_points"
        )
        search = o3d.geometry.KDTreeSearchParamHybrid(radius=p.feature_radius, max_nn=100)
        fs = reg.compute_fpfh_feature(src, search)
        ft = reg.compute_fpfh_feature(tgt, search)
        result = reg.registration_ransac_based_on_feature_matching(
            src,
            tgt,
            fs,
            ft,
            True,
            p.ransac_distance,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [
                reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                reg.CorrespondenceCheckerBasedOnDistance(p.ransac_distance),
            ],
            reg.RANSACConvergenceCriteria(p.ransac_iterations, p.ransac_confidence),
        )
        T = np.asarray(result.transformation, dtype=np.float64)
        if p.icp_distance > 0:
            T = np.asarray(
                reg.registration_icp(
                    src,
                    tgt,
                    p.icp_distance,
                    T,
                    reg.TransformationEstimationPointToPlane(),
                    reg.ICPConvergenceCriteria(max_iteration=p.icp_iterations),
                ).transformation,
                dtype=np.float64,
            )
        return T.copy()


@dataclass(frozen=True)
class GicpParams:
    """small_gicp GICP from the identity (``small_gicp.align``).

    Voxel-grid downsampling to ``downsampling_resolution``, covariances from ``num_neighbors``
    neighbours, correspondences within ``max_distance``, at most ``max_iterations``
    iterations. ``num_threads`` is always passed explicitly (small_gicp defaults to 1).

    Outdoor values were chosen on 12 pairs of the simulated *val* split (6 scenes): small_gicp's
    odometry defaults (0.25 m, 1 m, 20 iterations) never converge from the identity on pairs
    10 m apart, 0.5 m / 3 m / 200 iterations did on a third of them.
    """

    downsampling_resolution: float = 0.5
    max_distance: float = 3.0
    num_neighbors: int = 20
    max_iterations: int = 200

    def __post_init__(self) -> None:
        _check_params(self)


GICP_PARAMS = {
    "outdoor": GicpParams(),
    "indoor": GicpParams(downsampling_resolution=0.05, max_distance=0.2, max_iterations=100),
}


class SmallGicp:
    """small_gicp GICP from the identity (see :class:`GicpParams`)."""

    name = "gicp"

    def __init__(
        self, params: GicpParams = GICP_PARAMS["outdoor"], num_threads: int | None = None
    ) -> None:
        import small_gicp  # noqa: F401

        self.params = params
        self.num_threads = _validated_threads(num_threads)

    def __call__(self, source_points: np.ndarray, target_points: np.ndarray) -> np.ndarray:
        return _small_gicp(source_points, target_points, np.eye(4), self.params, self.num_threads)


def _small_gicp(
    source_points: np.ndarray,
    target_points: np.ndarray,
    initial: np.ndarray,
    p: GicpParams,
    num_threads: int,
) -> np.ndarray:
    """small_gicp's own preprocessing (voxel grid, covariances) and GICP from ``initial``; ``p``
    is any parameter set with GicpParams' fields."""
    import small_gicp

    tgt, tgt_tree = small_gicp.preprocess_points(
        _xyz(target_points, "target_points"),
        p.downsampling_resolution,
        num_neighbors=p.num_neighbors,
        num_threads=num_threads,
    )
    src, _ = small_gicp.preprocess_points(
        _xyz(source_points, "source_points"),
        p.downsampling_resolution,
        num_neighbors=p.num_neighbors,
        num_threads=num_threads,
    )
    result = small_gicp.align(
        tgt,
        src,
        tgt_tree,
        initial,
        registration_type="GICP",
        max_correspondence_distance=p.max_distance,
        num_threads=num_threads,
        max_iterations=p.max_iterations,
    )
    return np.asarray(result.T_target_source, dtype=np.float64).copy()


KISS_MATCHER_PIP = "pip install kiss-matcher"
"""How to get KISS-Matcher (also in the ``bench`` extra)."""


def _import_kiss_matcher() -> Any:
    """``kiss_matcher``, or ImportError naming the pip command (the harness shows it)."""
    try:
        import kiss_matcher
    except ImportError as exc:
        raise ImportError(
            f"KISS-Matcher is not installed ({exc}); install it with `{KISS_MATCHER_PIP}`"
            " (or `pip install surfelcore[bench]`)"
        ) from exc
    return kiss_matcher


@dataclass(frozen=True)
class KissMatcherParams:
    """KISS-Matcher (Lim et al., ICRA 2025) global registration, called as its authors do.

    ``voxel_size`` is the one setting the authors' examples pass
    (``KISSMatcherConfig(resolution)``); every other field is the library's default:
    SO(3) GNC (``use_quatro=False``: the perturbations here are not yaw-only, and the authors
    advise it whenever pitch/roll are not negligible), normal and FPFH radii 3x and 5x the voxel,
    at most 5,000 correspondences, noise bounds from the voxel. Outdoor 0.3 m is the authors'
    resolution for KITTI HDL-64E scan pairs (their ``run_kiss_matcher`` example B-1; VLP-16
    pairs get 0.2 m, maps 2 m). Indoor 0.05 m is the voxel of the other indoor baselines here
    (the authors give no RGB-D setting). Non-finite points are dropped first, as their Python
    example does. KISS-Matcher runs on its own TBB thread pool (``num_threads`` is not exposed
    by its bindings), and its parallel matching makes repeated calls differ slightly.
    The pose is returned even when the library flags it invalid (no translation inliers): that
    is what a user of the library gets; RR then counts it.
    """

    voxel_size: float = 0.3
    use_quatro: bool = False

    def __post_init__(self) -> None:
        _check_params(self)


KISS_MATCHER_PARAMS = {
    "outdoor": KissMatcherParams(),
    "indoor": KissMatcherParams(voxel_size=0.05),
}


class KissMatcher:
    """KISS-Matcher alone (``pip install kiss-matcher``), see :class:`KissMatcherParams`."""

    name = "kiss_matcher"

    def __init__(self, params: KissMatcherParams = KISS_MATCHER_PARAMS["outdoor"]) -> None:
        self._km = _import_kiss_matcher()  # fail at construction: the row is "unavailable"
        self.params = params
        self.last_valid: bool | None = None
        """The library's ``valid`` flag of the last call."""

    def __call__(self, source_points: np.ndarray, target_points: np.ndarray) -> np.ndarray:
        src = _finite_f32(source_points, "source_points")
        tgt = _finite_f32(target_points, "target_points")
        _check_describable(src, self.params.voxel_size, "source_points")
        _check_describable(tgt, self.params.voxel_size, "target_points")
        km = self._km
        cfg = km.KISSMatcherConfig(self.params.voxel_size, use_quatro=self.params.use_quatro)
        # a fresh matcher per call: it keeps the last clouds' state between calls
        solution = km.KISSMatcher(cfg).estimate(src, tgt)
        self.last_valid = bool(solution.valid)
        T = np.eye(4)
        T[:3, :3] = np.asarray(solution.rotation, dtype=np.float64)
        T[:3, 3] = np.asarray(solution.translation, dtype=np.float64).reshape(3)
        return T


KISS_MIN_FEATURES = 3
"""Fewest describable points (see :func:`_check_describable`) a cloud must have."""

_KISS_PROBE = 2048
"""Voxels probed by :func:`_check_describable` (all of them in smaller clouds)."""

_KISS_MAX_VOXEL_INDEX = float(2**62)
"""Largest voxel index (|coordinate| / voxel) :func:`_check_describable` takes: its int64 voxel
keys, and their offsets from the smallest one, must fit."""


def _finite_f32(points: np.ndarray, name: str) -> np.ndarray:
    """(N, 3) contiguous float32 of the finite rows of ``points``; ``ValueError`` naming ``name``
    for a coordinate beyond float32 (1e300 m came out as Inf, which SciPy's kd-tree then refused
    as "data must be finite", naming nothing)."""
    xyz = narrowed(_xyz(points, name), np.float32, name, " (KISS-Matcher takes float32 points)")
    return np.ascontiguousarray(xyz)


def _check_describable(xyz: np.ndarray, voxel: float, name: str) -> None:
    """ValueError naming ``name`` unless KISS-Matcher can compute features on ``xyz``.

    KISS-Matcher 1.0.2 segfaults (kills the interpreter) when a cloud leaves it no FPFH
    feature: all points in one voxel, a line of points farther apart than its normal radius, a
    cloud too sparse for any neighbourhood. Its features exist only at voxels with at least 3
    voxel neighbours within the normal radius (3 voxels); we require :data:`KISS_MIN_FEATURES`
    such voxels among up to :data:`_KISS_PROBE` evenly spread ones (a real scan has thousands).
    """
    from scipy.spatial import cKDTree

    if len(xyz) == 0:
        raise ValueError(f"{name} holds no finite point")
    # Before the division and the cast: a coordinate of 1e30 m (finite in float32) made voxel
    # keys beyond int64 ("RuntimeWarning: invalid value encountered in cast"), and the keys'
    # garbage then said "finds no features ... too sparse". The bound leaves the offsets from
    # the smallest key below 2**63 too. (KISS-Matcher's own grid is 2**21 voxels an axis; it
    # drops the points beyond it, with a line on stderr.)
    reach = float(np.abs(xyz).max())  # float32 magnitudes: no overflow, exact in float64
    if reach >= _KISS_MAX_VOXEL_INDEX * voxel:
        extent = float(np.ptp(xyz.astype(np.float64), axis=0).max())
        raise ValueError(
            f"{name}: coordinates reach {reach:.3g} m (extent {extent:.3g} m), beyond"
            f" {_KISS_MAX_VOXEL_INDEX:.3g} voxels of {voxel:g} m from the origin: too far for"
            " KISS-Matcher's voxel grid (a unit slip?)"
        )
    keys = np.floor(xyz / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    # one integer per voxel (mixed radix; exact while the grid fits in int64, else a few
    # voxels merge, which only makes the check stricter)
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, first = np.unique(flat, return_index=True)
    voxels = xyz[first].astype(np.float64)
    probe = voxels[np.linspace(0, len(voxels) - 1, min(len(voxels), _KISS_PROBE)).astype(int)]
    counts = cKDTree(voxels).query_ball_point(probe, 3.0 * voxel, return_length=True)
    found = int(np.count_nonzero(np.asarray(counts) >= 3))
    if found < KISS_MIN_FEATURES:
        raise ValueError(
            f"{name}: KISS-Matcher finds no features on this cloud ({len(voxels)} voxels of"
            f" {voxel:g} m, {found} with 3 neighbours within {3.0 * voxel:g} m; it needs"
            f" {KISS_MIN_FEATURES}): too sparse or degenerate"
        )


@dataclass(frozen=True)
class KissMatcherGicpParams:
    """KISS-Matcher (:class:`KissMatcherParams`), then small_gicp GICP from its pose.

    The GICP stage uses small_gicp's own ``align`` defaults (``downsampling_resolution``
    0.25 m, ``max_distance`` 1 m, 20 neighbours, ``max_iterations`` 20 — its authors' setting
    for a good initial guess, which KISS-Matcher gives); ``num_threads`` is passed explicitly.
    Indoor: 0.05 m / 0.2 m, as the indoor GICP baseline. Checked (not tuned) on 6 pairs of the
    simulated *val* split (3 scenes), as they are and perturbed by 90 deg / 2 m: KISS-Matcher
    alone ended within 3 deg / 0.3 m on all 12, GICP from there within 0.03 deg / 1 cm.
    """

    kiss: KissMatcherParams = KissMatcherParams()
    downsampling_resolution: float = 0.25
    max_distance: float = 1.0
    num_neighbors: int = 20
    max_iterations: int = 20

    def __post_init__(self) -> None:
        if not isinstance(self.kiss, KissMatcherParams):
            raise TypeError(
                f"KissMatcherGicpParams.kiss must be a KissMatcherParams, got "
                f"{type(self.kiss).__name__}"
            )
        _check_params(self)


KISS_MATCHER_GICP_PARAMS = {
    "outdoor": KissMatcherGicpParams(),
    "indoor": KissMatcherGicpParams(
        kiss=KISS_MATCHER_PARAMS["indoor"],
        downsampling_resolution=0.05,
        max_distance=0.2,
        max_iterations=100,
    ),
}


class KissMatcherGicp:
    """KISS-Matcher followed by small_gicp GICP (see :class:`KissMatcherGicpParams`)."""

    name = "kiss_matcher_gicp"

    def __init__(
        self,
        params: KissMatcherGicpParams = KISS_MATCHER_GICP_PARAMS["outdoor"],
        num_threads: int | None = None,
    ) -> None:
        import small_gicp  # noqa: F401

        self.params = params
        self.num_threads = _validated_threads(num_threads)
        self.kiss = KissMatcher(params.kiss)

    def __call__(self, source_points: np.ndarray, target_points: np.ndarray) -> np.ndarray:
        init = self.kiss(source_points, target_points)
        return _small_gicp(source_points, target_points, init, self.params, self.num_threads)
