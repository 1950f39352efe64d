"""Surfel extraction: the public front door over the compiled core."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np

from .. import _core
from ..config import DEPTH_DEFAULTS, RADIUS_MODES, SURFEL_DEFAULTS
from ._cameras import (
    Camera,
    _scan_ring,
    camera_arrays,
    check_intrinsics,
    image_fov_deg,
    pinhole_camera,
    ring_cameras,
)
from ._surfels import Surfels
from ._validation import (
    _as_numeric_array,
    choice,
    integer,
    points_and_intensity,
    positive_float,
    vector3,
)
from ._validation import num_threads as _num_threads
from ._validation import seed as _seed

_D = SURFEL_DEFAULTS


def _default_camera_arrays() -> tuple[np.ndarray, np.ndarray]:
    # Built once: the default ring is the same on every call (read-only, shared).
    axes, half_fov = camera_arrays(ring_cameras(_D.ring_cameras, _D.ring_fov_deg))
    axes.setflags(write=False)
    half_fov.setflags(write=False)
    return axes, half_fov


_DEFAULT_CAMERA_ARRAYS = _default_camera_arrays()

#: |coordinate| in metres from which float32 output positions are 7.8 mm or more apart (float32
#: spacing is 2**-7 m from 65,536 m, 1 m from 8.4e6 m): beyond it the outputs warn.
FAR_COORDINATE = 1e5


def _warn_if_unseen(radii: np.ndarray, valid: np.ndarray) -> None:
    """Warn when most valid surfels lie outside every virtual camera (radius 1: no confidence).

    The default ring is horizontal about the frame's z axis: a cloud whose z axis is not its
    sensor's spin axis (an RGB-D fragment, a scan in a tilted map frame) falls mostly outside
    it, and register then matches the few surfels left (41 of a 3DMatch fragment's 12,984, a
    pose 121 degrees off). A warning, not an error: the radii are what the cameras say.
    """
    count = int(np.count_nonzero(valid))
    unseen = int(np.count_nonzero(radii[valid] >= 1.0))
    if count and 2 * unseen > count:
        warnings.warn(
            f"make_surfels: {unseen} of {count} valid surfels lie outside every virtual camera "
            "(radius 1, no confidence); for a cloud whose z axis is not its sensor's spin axis "
            "pass cameras='scan' (what register uses for raw points), for a depth image use "
            "make_surfels_from_depth",
            stacklevel=3,
        )


def _warn_if_far(
    positions: np.ndarray,
    caller: str,
    beyond: str = "points: coordinates beyond the float32 range (|p| > 3.4e38) cannot be "
    "returned; subtract an origin near the data first",
) -> None:
    """Warn when ``positions`` are too far from the origin for float32 to keep centimetres.

    The core works in a local frame (the voxel grid's centre), so normals and radii keep full
    precision; only the returned float32 positions lose it. A warning, not an error: the
    geometry is still right to the stated resolution, and refusing would break callers whose
    clouds sit at a few hundred km on purpose. Positions float32 cannot hold at all (Inf, or
    float64 beyond its range) raise ``ValueError(beyond)``: Inf must never be returned.
    """
    if positions.size == 0:
        return
    top = max(float(positions.max()), -float(positions.min()))
    # For the core's outputs a defence only: float64 input beyond float32's range fails earlier
    # (the voxel grid's int64 cells, the neighbour search's 1e17 m limit). A pose applied in
    # float64 (Surfels.transform) reaches it.
    if not top <= float(np.finfo(np.float32).max):
        raise ValueError(beyond)
    if top >= FAR_COORDINATE:
        spacing = float(np.spacing(np.float32(top)))
        warnings.warn(
            f"{caller}: coordinates reach {top:.3g} m, where float32 positions are "
            f"{spacing:.3g} m apart; subtract an origin near the data first "
            "(e.g. points[:, :3] - points[:, :3].mean(axis=0)) to keep millimetres",
            UserWarning,
            stacklevel=3,
        )


def intensity_scale_for(intensity: np.ndarray | None) -> float:
    """The documented gamma rule: gamma = clip(intensity / scale, 0, 1) with

    scale = 1 when every finite intensity is <= 1 (KITTI reflectance), 255 when they are <= 255
    (8-bit Velodyne reflectivity, e.g. HDL-32 0-128), else the largest finite intensity. Every
    finite value counts, also those of rows make_surfels skips; make_surfels applies this rule
    in the core (``intensity_scale_for`` in ``cpp/surfelcore/radius.cpp``).
    """
    if intensity is None:
        return 1.0
    # Numbers only, named (a list had no .size, strings failed in np.max, complex lost its
    # imaginary part)
    intensity = _as_numeric_array(intensity, "intensity")
    top = float(np.max(intensity)) if intensity.size else 1.0
    if not np.isfinite(top):  # a NaN or Inf somewhere: the slower masked maximum
        finite = intensity[np.isfinite(intensity)]
        top = float(finite.max()) if finite.size else 1.0
    if top <= 1.0:
        return 1.0
    if top <= 255.0:
        return 255.0
    return top


def make_surfels(
    points: np.ndarray,
    intensity: np.ndarray | None = None,
    *,
    voxel_size: float = _D.voxel_size,
    k: int = _D.k,
    num_surfels: int | None = None,
    sensor_origin: Sequence[float] = (0.0, 0.0, 0.0),
    cameras: Sequence[Camera] | str | None = None,
    min_range: float = _D.min_range,
    max_range: float = _D.max_range,
    radius_mode: str = _D.radius_mode,
    density_scale: float = _D.density_scale,
    intensity_scale: float | None = None,
    seed: int = _D.seed,
    num_threads: int | None = None,
) -> Surfels:
    """Turn a point cloud into surfels: voxel downsampling, PCA normals, uncertainty radius.

    Parameters
    ----------
    points : (N, 3) or (N, 4) array_like, float32 or float64, or an Open3D PointCloud
        x, y, z in metres (any strides); a fourth column is the intensity. Rows with NaN/Inf and
        exact (0, 0, 0) no-return placeholders are ignored. An ``open3d.geometry.PointCloud``
        gives its points; an ``open3d.t.geometry.PointCloud`` its positions and, when it has
        one, its ``intensity`` (normals and colours are not read).
    intensity : (N,) array_like, optional
        Per-point intensity; overrides a fourth column. ``None`` and no fourth column: gamma = 1.
        Rows with NaN/Inf intensity are ignored; finite values beyond float32's range
        (|intensity| > 3.4e38) are refused.
    voxel_size : float
        Voxel edge in metres; one surfel per occupied voxel (its centroid, mean intensity).
    k : int
        Neighbours (the surfel included) for the normal; 3 <= k <= number of valid points.
        When fewer surfels than k exist, all of them are used.
    num_surfels : int, optional
        Keep this many surfels by farthest-point sampling (deterministic for ``seed``); the
        result is in sampling order, so any prefix is also a farthest-point sample. When fewer
        surfels exist, all are kept and ``len(result)`` says how many.
    sensor_origin : (3,) float
        Sensor position in the points' frame; normals face it and rays start at it.
    cameras : sequence of Camera, optional
        Virtual cameras for theta and depth. Default: ``ring_cameras(4, 120)``, horizontal axes
        at azimuths 0, 90, 180, 270 degrees. Each surfel uses the camera closest to its ray.
        ``"scan"``: that ring, turned onto the scan's own spin axis when the points are not in
        their sensor frame (:func:`surfelcore.surfels.scan_camera_arrays`), so that a rotated
        copy of a scan gets the radii of the scan (what :func:`surfelcore.register` uses); a
        scan in its sensor frame gets the default ring's radii, bit for bit.
    min_range, max_range : float
        Inverse depth clamp: rho_hat = clip(1 / depth, 1 / max_range, 1 / min_range).
    radius_mode : {"perspective", "density"}
        "perspective": ``eps = gamma * C * exp(-rho_hat) / (1 + exp(-tan(theta)))`` with
        ``C = (1 + exp(-tan(theta_max))) * exp(1 / max_range)`` so that the largest attainable
        radius is 1 (theta_max: the widest camera's half opening); rays no camera sees get 1.
        "density": ``eps = min(1, mean neighbour spacing / (density_scale * voxel_size))``.
    density_scale : float
        See ``radius_mode="density"``.
    intensity_scale : float, optional
        gamma = clip(intensity / intensity_scale, 0, 1). Default: :func:`intensity_scale_for`.
    seed : int
        Start point of the farthest-point sampling.
    num_threads : int, optional
        OpenMP threads (default: every available core). Results never depend on it.

    Returns
    -------
    Surfels
        float32 arrays; ``timings`` holds seconds per stage. Positions are in the input frame,
        so they carry float32's rounding: up to 4 mm per coordinate at 1e5 m and 0.5 m at
        1e7 m. Normals and radii are computed in a local frame and keep full precision. For
        georeferenced (UTM) clouds subtract an origin near the data first; beyond 1e5 m a
        ``UserWarning`` says so.

    Raises
    ------
    TypeError, ValueError
        Naming the offending argument and the real cause: empty input, wrong shape or dtype,
        bad parameter (``num_threads`` above max(256, cores), integers beyond what the core
        takes), no valid point (all rows NaN/Inf/(0, 0, 0), or intensity all NaN), coordinates
        too large or ``voxel_size`` too small for the voxel grid (|p| / voxel_size < 4e18, at
        most 2^21 voxels per axis), intensity beyond float32.

    Examples
    --------
    >>> import numpy as np, surfelcore
    >>> rng = np.random.default_rng(0)
    >>> xy = rng.uniform(-5, 5, size=(5000, 2))
    >>> plane = np.column_stack([xy + [10.0, 0.0], np.full(5000, -1.7)])
    >>> s = surfelcore.make_surfels(plane, voxel_size=0.3)
    >>> bool(np.all(s.normals[s.valid, 2] > 0.99))
    True
    """
    xyz, column = points_and_intensity(points, intensity)
    voxel_size = positive_float(voxel_size, "voxel_size")
    k = integer(k, "k", 3)
    if k > len(xyz):
        raise ValueError(f"k ({k}) is larger than the number of points ({len(xyz)})")
    # The core takes 64 bits; any count >= the number of surfels means "all of them".
    n_keep = 0 if num_surfels is None else integer(num_surfels, "num_surfels", 1, 2**63 - 1)
    origin = vector3(sensor_origin, "sensor_origin")
    if max(abs(c) for c in origin) > _SEARCH_COORDINATE:
        # Every ray from there points the same way: one radius for all, normals all alike.
        raise ValueError(
            f"sensor_origin must lie within {_SEARCH_COORDINATE:g} m of the frame's origin, as "
            f"the points must, got {origin}"
        )
    min_range = positive_float(min_range, "min_range")
    max_range = positive_float(max_range, "max_range")
    if min_range >= max_range:
        raise ValueError(f"min_range ({min_range}) must be below max_range ({max_range})")
    # A string (a 0-d NumPy array compared equal and reached pybind11's signature dump)
    radius_mode = str(choice(radius_mode, "radius_mode", RADIUS_MODES))
    density_scale = positive_float(density_scale, "density_scale")
    # None: the core applies intensity_scale_for's rule to the maximum it finds while it reads
    # the input anyway (a separate NumPy pass over a strided column costs ~1% of the call).
    scale = 0.0 if intensity_scale is None else positive_float(intensity_scale, "intensity_scale")
    seed = _seed(seed)
    if cameras is None:
        axes, half_fov = _DEFAULT_CAMERA_ARRAYS
    elif isinstance(cameras, str):
        if cameras != "scan":
            raise ValueError(
                f"cameras must be a sequence of Camera, None or 'scan', got {cameras!r}"
            )
        axes, half_fov = _scan_ring(xyz, np.array(origin), _DEFAULT_CAMERA_ARRAYS)
    else:
        axes, half_fov = camera_arrays(cameras)
    try:
        out = _core.make_surfels(
            xyz,
            column,
            voxel_size,
            k,
            n_keep,
            seed,
            origin,
            axes,
            half_fov,
            min_range,
            max_range,
            radius_mode,
            density_scale,
            scale,
            _num_threads(num_threads),
        )
    except ValueError as exc:  # the core names the parameter; keep the message
        raise ValueError(str(exc)) from None
    _warn_if_far(out["positions"], "make_surfels")
    if radius_mode == "perspective":
        _warn_if_unseen(out["radii"], out["valid"])
    return Surfels._trusted(
        out["positions"],
        out["normals"],
        out["radii"],
        out["intensity"],
        out["valid"],
        out["timings"],
        out["num_input"],
        out["num_skipped"],
    )


# The largest depth image make_surfels_from_depth takes: 8192 x 8192 pixels, far beyond any depth
# camera (a few megapixels). Its arrays take 70 to 170 bytes a pixel (float64 depths, the kept
# pixels' rows, columns and points, the core's voxel grid): 5 to 11 GB at the cap, where a
# 100000 x 100000 image (10^10 pixels; the core stops at 2^32 points) asked NumPy for 75 GiB
# and failed with a bare MemoryError; a smaller one that the allocator grants can run the
# machine out of memory as the arrays are filled.
MAX_DEPTH_PIXELS = 8192 * 8192


def _check_depth_pixels(shape: object) -> None:
    """Refuse a depth image over MAX_DEPTH_PIXELS, naming ``depth``, before anything is
    allocated for it (``shape``: any value; only a tuple of integers is checked)."""
    if not (isinstance(shape, tuple) and all(isinstance(n, int) for n in shape)):
        return
    pixels = math.prod(shape)
    if pixels > MAX_DEPTH_PIXELS:
        raise ValueError(
            f"depth has shape {tuple(shape)}: {pixels} pixels, more than "
            f"make_surfels_from_depth takes ({MAX_DEPTH_PIXELS} = 8192 x 8192); downsample it "
            "(and scale K with it)"
        )


def make_surfels_from_depth(
    depth: np.ndarray,
    K: np.ndarray,
    intensity: np.ndarray | None = None,
    *,
    depth_scale: float = 1.0,
    voxel_size: float = DEPTH_DEFAULTS.voxel_size,
    k: int = DEPTH_DEFAULTS.k,
    min_range: float = DEPTH_DEFAULTS.min_range,
    max_range: float = DEPTH_DEFAULTS.max_range,
    **kwargs: object,
) -> Surfels:
    """Surfels from a depth image with pinhole intrinsics, in the camera frame (z forward).

    Parameters
    ----------
    depth : (H, W) array_like
        Depth along the optical axis; ``depth * depth_scale`` is in metres (e.g. 0.001 for
        millimetre PNGs). Zero, negative and non-finite pixels are ignored.
    K : (3, 3) array_like
        Pinhole intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels.
    intensity : (H, W) array_like, optional
        Per-pixel intensity (e.g. a grey image).
    **kwargs
        Any other :func:`make_surfels` keyword. ``cameras`` defaults to the real camera
        (:func:`pinhole_camera`), so theta is measured from its optical axis.

    Raises
    ------
    TypeError, ValueError
        Those of :func:`make_surfels`, naming ``depth`` where the points come from it; and
        ``depth`` not a 2-D image of numbers, without a pixel or a valid one, or larger than
        ``MAX_DEPTH_PIXELS`` (8192 x 8192 = 67,108,864 pixels, refused before anything is
        allocated: the call needs 70 to 170 bytes a pixel); ``K`` not pinhole intrinsics or
        spanning 180 degrees over the image; ``intensity`` of another shape.
    """
    # From the input's own shape first: _as_numeric_array copies an integer or masked image to
    # float (75 GiB for a 100000 x 100000 uint16 image); a list's shape is known only after.
    _check_depth_pixels(getattr(depth, "shape", None))
    d = _as_numeric_array(depth, "depth")
    if d.ndim != 2:
        raise ValueError(f"depth must be a 2-D (H, W) image, got shape {d.shape}")
    h, w = d.shape
    if d.size == 0:
        raise ValueError(f"depth must have at least one pixel, got shape {d.shape}")
    _check_depth_pixels(d.shape)
    Kf = check_intrinsics(K)  # first, and also when cameras= is passed: the points need K
    image_fov_deg(Kf, w, h)  # a K spanning 180 degrees puts the corners' points at 1e30 m
    # Only None means the default: an empty sequence is make_surfels' TypeError, as it is there.
    cams = kwargs.pop("cameras", None)
    if cams is None:
        cams = pinhole_camera(Kf, w, h)
    scale = positive_float(depth_scale, "depth_scale")
    # Depths in metres and the back-projection stay float64: in float32 (no copy of a float32
    # image) depth * depth_scale and (u - cx) * z / fx round differently, so the points and
    # then the surfels change. Only the given (finite, positive) pixels are converted, not the
    # whole image, whose float64 copy stayed alive through make_surfels (8 bytes a pixel). The
    # product (depth_scale is positive and finite) can still overflow to Inf or underflow to
    # 0: those pixels are dropped too, as they were.
    keep = np.isfinite(d) & (d > 0)
    zk = d[keep].astype(np.float64, copy=False)  # d[keep] is a copy already
    with np.errstate(over="ignore", under="ignore"):
        zk *= scale
    in_range = np.isfinite(zk) & (zk > 0)
    if not in_range.any():
        if zk.size:  # finite, positive depths whose product with depth_scale is not
            raise ValueError(
                f"depth * depth_scale has no finite, positive pixel (depth_scale {scale:g} "
                f"takes the largest depth, {float(d[keep].max()):g}, to {float(zk.max()):g})"
            )
        raise ValueError("depth has no valid (finite, positive) pixel")
    if not in_range.all():
        keep[keep] = in_range
        zk = zk[in_range]
    # The kept pixels' rows and columns, in the order zk has them (a full np.mgrid took
    # two int64 images: 6 GB for a 20000 x 20000 depth image).
    v, u = np.nonzero(keep)
    pts = np.column_stack([(u - Kf[0, 2]) * zk / Kf[0, 0], (v - Kf[1, 2]) * zk / Kf[1, 1], zk])
    col = None
    if intensity is not None:
        img = _as_numeric_array(intensity, "intensity")
        if img.shape != d.shape:
            raise ValueError(
                f"intensity must have the depth image's shape {d.shape}, got {img.shape}"
            )
        col = img[keep].astype(np.float64)
    try:
        return make_surfels(
            pts,
            col,
            voxel_size=voxel_size,
            k=k,
            min_range=min_range,
            max_range=max_range,
            cameras=cams,
            **kwargs,
        )  # type: ignore[arg-type]
    except ValueError as exc:
        if not str(exc).startswith("points"):  # the caller passed depth, not points
            raise
        raise ValueError(f"depth (back-projected with K and depth_scale): {exc}") from None


def voxel_downsample(
    points: np.ndarray,
    intensity: np.ndarray | None = None,
    *,
    voxel_size: float = _D.voxel_size,
    num_threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """The first pipeline stage alone: voxel centroids on the grid floor(p / voxel_size).

    Returns
    -------
    centroids : (M, 3) float32
        In the input frame: float32 resolution (see ``make_surfels``; warns beyond 1e5 m).
    intensity : (M,) float32 or None
        Mean intensity per voxel.
    counts : (M,) uint32
        Points per voxel. Voxels are sorted by (z, y, x) cell index.
    """
    xyz, column = points_and_intensity(points, intensity)
    centroids, inten, counts, _ = _core.voxel_downsample(
        xyz, column, positive_float(voxel_size, "voxel_size"), _num_threads(num_threads)
    )
    _warn_if_far(centroids, "voxel_downsample")
    return centroids, inten, counts


def knn_search(
    points: np.ndarray, k: int, queries: np.ndarray | None = None, *, num_threads: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Exact k nearest neighbours (FLANN kd-tree), nearest first.

    Returns (Q, k) int64 indices into ``points`` and (Q, k) float32 squared distances; with
    ``queries=None`` the points query themselves (each point is its own first neighbour).
    The search runs in float32: every coordinate must be finite and within 1e17 m (beyond,
    squared distances overflow), and from 1e5 m on float32 loses millimetres (a warning).
    """
    pts = _search_points(points, "points")
    qs = pts if queries is None else _search_points(queries, "queries")
    k = integer(k, "k", 1)
    if k > len(pts):
        raise ValueError(f"k ({k}) is larger than the number of points ({len(pts)})")
    return _core.knn_search(pts, qs, k, _num_threads(num_threads))


#: |coordinate| in metres up to which float32 squared distances (3 * (2 * 1e17)^2) stay finite.
_SEARCH_COORDINATE = 1e17


def _search_points(value: object, name: str) -> np.ndarray:
    """(N, 3) float32 C-contiguous points for the float32 neighbour search, refused (naming
    ``name``) when a coordinate is not finite or too large for it: FLANN would answer a NaN
    query with index 0 at distance 0, let a NaN point corrupt the others' answers, and crash
    on squared distances that overflow."""
    xyz = points_and_intensity(value, None, name)[0]
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{name} must be finite: row {int(np.flatnonzero(bad)[0])} holds NaN or Inf "
            f"({int(bad.sum())} rows)"
        )
    _check_search_reach(xyz, name, "search")
    out = np.ascontiguousarray(xyz, dtype=np.float32)
    _warn_if_far(out, "knn_search")
    return out


def _check_search_reach(xyz: np.ndarray, name: str, what: str) -> None:
    """Refuse finite coordinates beyond :data:`_SEARCH_COORDINATE` (naming ``name``): the
    core's float32 squared distances overflow there (a neighbour search crashed, the
    farthest-point sample returned index -1, which NumPy reads as the last row). NaN and Inf
    pass: each caller has its own message for them."""
    top = float(np.abs(xyz).max()) if xyz.size else 0.0
    if np.isfinite(top) and top > _SEARCH_COORDINATE:
        raise ValueError(
            f"{name}: coordinates reach {top:.3g} m, beyond the float32 {what}'s "
            f"{_SEARCH_COORDINATE:g} m (squared distances would overflow); subtract an origin "
            "near the data first"
        )


def farthest_point_sampling(
    points: np.ndarray, num_samples: int, *, seed: int = _D.seed, num_threads: int | None = None
) -> np.ndarray:
    """Indices (int64) of a farthest-point sample, in sampling order (see ``make_surfels``).

    Coordinates beyond 1e17 m are refused (``ValueError``), as by :func:`knn_search`."""
    xyz = points_and_intensity(points, None)[0]
    _check_search_reach(xyz, "points", "sampling")  # NaN and Inf: the core's own message
    pts = np.ascontiguousarray(xyz, dtype=np.float32)
    return _core.farthest_point_sampling(
        pts,
        integer(num_samples, "num_samples", 1, 2**63 - 1),
        _seed(seed),
        _num_threads(num_threads),
    )


def as_surfels(
    value: object, name: str, num_threads: int | None = None, cameras: str | None = None
) -> Surfels:
    """``value`` itself when it is :class:`Surfels`; raw (N, 3)/(N, 4) points go through
    :func:`make_surfels` with its defaults (and ``cameras``). Errors name the argument
    ``name``."""
    if isinstance(value, Surfels):
        return value
    if isinstance(value, (np.ndarray, list, tuple)):
        try:
            return make_surfels(value, cameras=cameras, num_threads=num_threads)  # type: ignore[arg-type]
        except (TypeError, ValueError) as exc:
            # Say where the k or voxel_size it names came from: the caller passed neither.
            raise type(exc)(
                f"{name}: (raw points, made surfels with make_surfels' defaults) {exc}"
            ) from None
    raise TypeError(
        f"{name} must be surfelcore.Surfels or an (N, 3)/(N, 4) array, got {type(value).__name__}"
    )
