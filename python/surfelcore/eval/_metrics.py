"""Registration metrics of the KITTI protocol (FCGF, PointDSC): RE, TE, RR and inlier F1."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from .. import geometry
from ..surfels._validation import (
    _as_numeric_array,
    _real,
    integer,
    positive_float,
    rigid_pose,
    rotation_matrix,
)

RR_ROTATION_DEG = 5.0
"""Success: RE below this (degrees)."""
RR_TRANSLATION_M = 0.6
"""Success: TE below this (metres); the KITTI registration recall of FCGF / PointDSC."""
RR_LOOSE_TRANSLATION_M = 2.0
"""The looser 2 m variant reported by some papers (with the same 5 degrees)."""
INLIER_THRESHOLD_M = 0.6
"""A correspondence is an inlier when the aligned points are closer than this (metres)."""


@dataclass(frozen=True)
class Thresholds:
    """Success and inlier thresholds (degrees, metres) used for one pair."""

    rotation_deg: float = RR_ROTATION_DEG
    translation_m: float = RR_TRANSLATION_M
    loose_translation_m: float = RR_LOOSE_TRANSLATION_M
    inlier_m: float = INLIER_THRESHOLD_M

    def __post_init__(self) -> None:
        for name in ("rotation_deg", "translation_m", "loose_translation_m", "inlier_m"):
            positive_float(getattr(self, name), f"Thresholds.{name}")


OUTDOOR_THRESHOLDS = Thresholds()
"""KITTI: RE < 5 deg and TE < 60 cm (also 2 m); inliers within 60 cm."""
INDOOR_THRESHOLDS = Thresholds(15.0, 0.3, 0.3, 0.1)
"""3DMatch-style pose recall: RE < 15 deg and TE < 30 cm; inliers within 10 cm."""


RIGID_ATOL = 1e-4
"""How far from orthonormal (and from the (0, 0, 0, 1) bottom row) a graded pose may be: a
float32 rotation is within ~1e-6; a scaled or reflected matrix (which the angle formula would
grade as perfect) is refused."""


def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray) -> float:
    """Angle of ``R_est^T R_gt`` in degrees, in [0, 180] (see :mod:`surfelcore.geometry`)."""
    Re = rotation_matrix(R_est, "R_est", RIGID_ATOL)
    Rg = rotation_matrix(R_gt, "R_gt", RIGID_ATOL)
    return float(geometry._angle_deg(Re.T @ Rg))  # checked here: geometry's check would repeat


def translation_error_m(t_est: np.ndarray, t_gt: np.ndarray) -> float:
    """``||t_est - t_gt||`` in metres (both finite; ``ValueError`` naming them otherwise)."""
    te = _as_numeric_array(t_est, "t_est").astype(np.float64)
    tg = _as_numeric_array(t_gt, "t_gt").astype(np.float64)
    if te.shape != (3,) or tg.shape != (3,):  # not broadcast: (3,) against (1,) is no error
        raise ValueError(f"t_est and t_gt must have shape (3,), got {te.shape} and {tg.shape}")
    for value, name in ((te, "t_est"), (tg, "t_gt")):
        if not np.isfinite(value).all():  # a NaN error would count as neither success nor miss
            raise ValueError(f"{name} must be finite, got {value.tolist()}")
    with np.errstate(over="ignore"):
        plain = float(np.linalg.norm(te - tg))
    if np.isfinite(plain):
        return plain
    # Overflowed in the squares: 1e200 against -1e200 is 2e200 m, scaled, not Inf (Inf only
    # for a distance beyond float64 itself).
    scale = max(float(np.abs(te).max()), float(np.abs(tg).max()))
    with np.errstate(over="ignore"):
        return float(scale * np.linalg.norm(te / scale - tg / scale))


def registration_errors(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    """(RE in degrees, TE in metres) of an estimated 4x4 pose against the reference."""
    Te, Tg = rigid_pose(T_est, "T_est", RIGID_ATOL), rigid_pose(T_gt, "T_gt", RIGID_ATOL)
    re = float(geometry._angle_deg(Te[:3, :3].T @ Tg[:3, :3]))  # rotations: rigid_pose checked
    return re, translation_error_m(Te[:3, 3], Tg[:3, 3])


def is_success(re_deg: float, te_m: float, rotation_deg: float, translation_m: float) -> bool:
    """RE < rotation_deg and TE < translation_m (NaN: failure; a negative error is no error
    any metric here gives, so it is refused)."""
    # As floats: np.isfinite refused a Python int beyond int64 (2**70 is just a huge error).
    re_deg, te_m = (_real(v, name) for v, name in ((re_deg, "re_deg"), (te_m, "te_m")))
    for value, name in ((re_deg, "re_deg"), (te_m, "te_m")):
        if value < 0:
            raise ValueError(f"{name} must not be negative, got {value}")
    positive_float(rotation_deg, "rotation_deg")
    positive_float(translation_m, "translation_m")
    return bool(
        np.isfinite(re_deg) and np.isfinite(te_m) and re_deg < rotation_deg and te_m < translation_m
    )


def inlier_f1(
    source_points: np.ndarray,
    target_points: np.ndarray,
    T_est: np.ndarray,
    T_gt: np.ndarray,
    threshold: float = INLIER_THRESHOLD_M,
) -> tuple[float, float, float]:
    """Inlier precision, recall and F1 of putative correspondences under an estimated pose.

    Correspondence ``k`` pairs ``source_points[k]`` with ``target_points[k]``. Its reference
    label is *inlier* when ``||T_gt p_k - q_k|| < threshold``; its predicted label is *inlier*
    when ``||T_est p_k - q_k|| < threshold``. Then precision = (predicted and reference
    inliers) / predicted inliers, recall = (predicted and reference inliers) / reference
    inliers and F1 = 2 P R / (P + R). This is PointDSC's inlier-classification F1 with the
    classifier replaced by "consistent with the estimated pose", so any method that outputs a
    pose gets one. A perfect pose gives F1 = 1.

    Parameters
    ----------
    source_points, target_points : (K, 3) float
        Matched points (metres), e.g. from :func:`fpfh_correspondences`.
    T_est, T_gt : (4, 4) float
    threshold : float
        Inlier distance (metres).

    Returns
    -------
    precision, recall, f1 : float
        NaN (all three) when no correspondence is a reference inlier (F1 is undefined; such
        pairs are left out of F1 means). Precision is 0 when nothing is predicted inlier.
    """
    threshold = positive_float(threshold, "threshold")  # 0 or NaN gave NaN silently
    P = _as_numeric_array(source_points, "source_points").astype(np.float64)
    Q = _as_numeric_array(target_points, "target_points").astype(np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape != Q.shape:
        raise ValueError(
            f"source_points and target_points must both be (K, 3), got {P.shape}, {Q.shape}"
        )
    # A NaN match is neither inlier nor not: it dropped out of both counts silently, and all-NaN
    # matches read as the "no reference inlier" NaN.
    for name, M in (("source_points", P), ("target_points", Q)):
        if not np.isfinite(M).all():
            raise ValueError(f"{name} must be finite (it holds NaN or Inf)")
    Te, Tg = rigid_pose(T_est, "T_est", RIGID_ATOL), rigid_pose(T_gt, "T_gt", RIGID_ATOL)
    gt = np.linalg.norm(P @ Tg[:3, :3].T + Tg[:3, 3] - Q, axis=1) < threshold
    pred = np.linalg.norm(P @ Te[:3, :3].T + Te[:3, 3] - Q, axis=1) < threshold
    n_gt = int(gt.sum())
    if n_gt == 0:
        return float("nan"), float("nan"), float("nan")
    tp = int((gt & pred).sum())
    precision = tp / int(pred.sum()) if pred.any() else 0.0
    recall = tp / n_gt
    f1 = 0.0 if tp == 0 else 2 * precision * recall / (precision + recall)
    return float(precision), float(recall), float(f1)


_OPEN3D_MAX_VOXELS = 2**31 - 1
"""Voxels along an axis Open3D's downsampling indexes (an int): beyond, it raises."""


def check_open3d_voxel(xyz: np.ndarray, voxel_size: float, name: str) -> None:
    """ValueError naming ``voxel_size`` and ``name`` when Open3D's voxel grid would refuse the
    cloud (its RuntimeError "voxel_size is too small.", with colour codes, named neither)."""
    extent = float(np.ptp(np.asarray(xyz)[:, :3].astype(np.float64), axis=0).max())
    if extent / voxel_size >= _OPEN3D_MAX_VOXELS:
        raise ValueError(
            f"voxel_size ({voxel_size:g} m) is too small for {name}'s extent ({extent:.3g} "
            f"m): at most {_OPEN3D_MAX_VOXELS} voxels along an axis"
        )


def fpfh_correspondences(
    source: np.ndarray,
    target: np.ndarray,
    voxel_size: float = 0.3,
    *,
    max_keypoints: int = 5000,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Putative FPFH matches between two clouds (the correspondences F1 is measured on).

    Both clouds are voxel-downsampled (Open3D, ``voxel_size``); normals use a hybrid search of
    radius ``2 * voxel_size`` (30 neighbours) and face the sensor at the origin (Open3D's own
    sign depends on the frame, which would make the matches, and so F1, depend on a rotation
    of the source); FPFH a radius of ``5 * voxel_size`` (100
    neighbours), the usual KITTI setting at 0.3 m. At most ``max_keypoints`` downsampled points
    per cloud are kept (uniform, seeded; FCGF's KITTI evaluation uses 5000), and the putative
    correspondences are the *mutual* nearest neighbours between the two keypoint sets in
    33-D FPFH space (Euclidean).

    Returns
    -------
    source_points, target_points : (K, 3) float64
        Matched keypoints in the source and target frames.
    """
    from scipy.spatial import cKDTree

    voxel_size = positive_float(voxel_size, "voxel_size")  # Open3D's RuntimeError, or one match
    max_keypoints = integer(max_keypoints, "max_keypoints", 1)
    seed = integer(seed, "seed", 0)  # NumPy's own message named no argument
    for name, cloud in (("source", source), ("target", target)):
        xyz = np.asarray(cloud)
        if xyz.dtype.kind not in "fiu":
            raise TypeError(f"{name} must be an array of real numbers, got dtype {xyz.dtype}")
        if xyz.ndim != 2 or xyz.shape[1] < 3 or len(xyz) == 0:
            raise ValueError(f"{name} must be a non-empty (N, 3+) array, got shape {xyz.shape}")
        if not np.all(np.isfinite(xyz[:, :3])):
            raise ValueError(f"{name} must be finite")
        check_open3d_voxel(xyz, voxel_size, name)
    ps, fs = _fpfh(source, voxel_size)
    pt, ft = _fpfh(target, voxel_size)
    rng = np.random.default_rng(seed)
    if len(ps) > max_keypoints:
        keep = np.sort(rng.choice(len(ps), max_keypoints, replace=False))
        ps, fs = ps[keep], fs[keep]
    if len(pt) > max_keypoints:
        keep = np.sort(rng.choice(len(pt), max_keypoints, replace=False))
        pt, ft = pt[keep], ft[keep]
    _, s2t = cKDTree(ft).query(fs, k=1)
    _, t2s = cKDTree(fs).query(ft, k=1)
    mutual = t2s[s2t] == np.arange(len(fs))
    return ps[mutual], pt[s2t[mutual]]


def _fpfh(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    import open3d as o3d

    pc = o3d.geometry.PointCloud(
        o3d.utility.Vector3dVector(np.asarray(points)[:, :3].astype(np.float64))
    )
    pc = pc.voxel_down_sample(voxel_size)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel_size, max_nn=30))
    pc.orient_normals_towards_camera_location(np.zeros(3))  # a frame-independent sign
    feat = o3d.pipelines.registration.compute_fpfh_feature(
        pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel_size, max_nn=100)
    )
    return np.asarray(pc.points), np.asarray(feat.data).T.copy()


def summarize(records: Iterable[Mapping[str, object]]) -> dict[str, float]:
    """Aggregate per-pair records of one method (see :func:`surfelcore.eval.evaluate`).

    Returns
    -------
    dict
        ``pairs``; ``rr`` and ``rr_2m`` (fraction of *all* pairs, errors count as failures);
        ``re_mean`` / ``te_mean`` over successful pairs only (degrees, metres; the papers'
        RE/TE columns); ``re_median`` / ``te_median`` over all pairs that returned a pose;
        ``f1_mean`` over pairs where F1 is defined; ``time_mean`` / ``time_median`` (seconds);
        ``errors`` (pairs where the method raised).
    """
    if isinstance(records, (str, bytes, Mapping)) or not isinstance(records, Iterable):
        raise TypeError(
            "records must be an iterable of mappings (evaluate's records, or rows of its CSV), "
            f"got {type(records).__name__}"
        )
    recs = list(records)
    n = len(recs)
    if not all(isinstance(r, Mapping) for r in recs):
        raise TypeError("records must be mappings (evaluate's records, or rows of its CSV)")

    def number(value: object, key: str) -> float:
        # None, or "" in a row read back from write_csv: no value; "0.5" from a CSV: a number
        if value is None or (isinstance(value, str) and value == ""):
            return np.nan
        try:
            return float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise TypeError(f"records' {key} must be a number, got {value!r}") from None

    def col(key: str) -> np.ndarray:
        return np.array([number(r.get(key), key) for r in recs])

    def flag(value: object, key: str) -> bool:
        # bool("False") is True: a CSV row's strings are read as what write_csv wrote
        if value in (None, "") or isinstance(value, bool | np.bool_):
            return bool(value)
        if value in ("True", "False"):
            return value == "True"
        raise TypeError(f"records' {key} must be a bool, got {value!r}")

    re, te, f1, lat = col("re_deg"), col("te_m"), col("f1"), col("time_s")
    ok = np.array([flag(r.get("success"), "success") for r in recs], dtype=bool)
    ok2 = np.array([flag(r.get("success_2m"), "success_2m") for r in recs], dtype=bool)
    errors = sum(1 for r in recs if r.get("error"))

    def mean(x: np.ndarray) -> float:
        x = x[np.isfinite(x)]
        return float(x.mean()) if x.size else float("nan")

    def median(x: np.ndarray) -> float:
        x = x[np.isfinite(x)]
        return float(np.median(x)) if x.size else float("nan")

    return {
        "pairs": n,
        "rr": float(ok.mean()) if n else float("nan"),
        "rr_2m": float(ok2.mean()) if n else float("nan"),
        "re_mean": mean(re[ok]),
        "te_mean": mean(te[ok]),
        "re_median": median(re),
        "te_median": median(te),
        "f1_mean": mean(f1),
        "time_mean": mean(lat),
        "time_median": median(lat),
        "errors": errors,
    }
