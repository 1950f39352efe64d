"""Metrics on hand-made cases: known RE/TE, inlier F1 of perfect and wrong poses, summaries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from surfelcore.data import axis_angle_matrix
from surfelcore.eval import (
    fpfh_correspondences,
    inlier_f1,
    is_success,
    registration_errors,
    rotation_error_deg,
    summarize,
    translation_error_m,
)
from surfelcore.sim import HDL64E, make_pair


def _pose(axis, angle_deg, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = axis_angle_matrix(np.asarray(axis, float), angle_deg)
    T[:3, 3] = t
    return T


@pytest.mark.parametrize("angle", [1e-4, 0.5, 5.0, 10.0, 90.0, 179.0, 180.0])
def test_rotation_error_is_the_relative_angle(angle):
    rng = np.random.default_rng(int(angle * 1000))
    R_gt = axis_angle_matrix(rng.standard_normal(3), 37.0)
    R_est = R_gt @ axis_angle_matrix(rng.standard_normal(3), angle)
    assert rotation_error_deg(R_est, R_gt) == pytest.approx(angle, abs=1e-7)
    assert rotation_error_deg(R_gt, R_est) == pytest.approx(angle, abs=1e-7)
    assert rotation_error_deg(R_gt, R_gt) == 0.0


def test_registration_errors_known_case():
    T_gt = _pose([0, 0, 1], 5.2, [16.2, -0.04, 0.26])
    T_est = T_gt.copy()
    T_est[:3, :3] = axis_angle_matrix(np.array([1.0, 2.0, 3.0]), 3.0) @ T_gt[:3, :3]
    T_est[:3, 3] += [0.3, 0.4, 0.0]  # 50 cm
    re, te = registration_errors(T_est, T_gt)
    assert re == pytest.approx(3.0, abs=1e-9) and te == pytest.approx(0.5, abs=1e-12)
    assert is_success(re, te, 5.0, 0.6) and not is_success(re, te, 5.0, 0.4)
    assert not is_success(float("nan"), 0.0, 5.0, 0.6)
    assert translation_error_m([0, 0, 0], [3, 4, 0]) == 5.0
    with pytest.raises(ValueError, match="T_est"):
        registration_errors(np.eye(3), T_gt)
    with pytest.raises(ValueError, match="T_gt"):
        registration_errors(T_est, np.full((4, 4), np.nan))
    # graded as perfect before (RE 0, TE 0): a scale, a reflection, a garbage bottom row
    garbage_row = np.eye(4)
    garbage_row[3] = 9.0
    for bad in (np.diag([2.0, 2, 2, 1]), np.diag([1.0, 1, -1, 1]), garbage_row):
        with pytest.raises(ValueError, match="T_est must"):
            registration_errors(bad, np.eye(4))
    with pytest.raises(ValueError, match="R_est must be a rotation"):
        rotation_error_deg(5 * np.eye(3), np.eye(3))
    with pytest.raises(ValueError, match="shape"):
        translation_error_m([1, 2, 3], [0])  # broadcast before
    # float32 rounding of a rotation is still a rotation
    assert registration_errors(T_est.astype(np.float32), T_gt)[0] == pytest.approx(3.0, abs=1e-3)


@pytest.mark.parametrize("name", ["source_points", "target_points"])
def test_inlier_f1_refuses_non_finite_matches(name):
    """NaN matches dropped out of both counts: 50 good and 50 NaN rows scored F1 = 1."""
    good = np.random.default_rng(0).uniform(-10, 10, (50, 3))
    points = {"source_points": good.copy(), "target_points": good.copy()}
    points[name][::2] = np.nan  # every other match
    with pytest.raises(ValueError, match=f"{name} must be finite"):
        inlier_f1(points["source_points"], points["target_points"], np.eye(4), np.eye(4), 0.6)


def test_inlier_f1_hand_made():
    """10 correspondences at 10 m intervals; the estimate is the reference moved 0.4 m in x.

    Offsets of q from p along x, and whether they are inliers (< 0.6 m) under the reference
    (identity) and under the estimate (p + 0.4 x):
    0..2: +0.2 -> both; 3..5: -0.3 -> reference only; 6: +0.9 -> estimate only;
    7..9: 5 m in y -> neither. So precision 3/4, recall 3/6.
    """
    P = np.zeros((10, 3))
    P[:, 0] = np.arange(10) * 10.0
    Q = P.copy()
    Q[0:3, 0] += 0.2
    Q[3:6, 0] -= 0.3
    Q[6, 0] += 0.9
    Q[7:, 1] += 5.0
    T_est = np.eye(4)
    T_est[0, 3] = 0.4
    p, r, f = inlier_f1(P, Q, T_est, np.eye(4), 0.6)
    assert p == pytest.approx(3 / 4) and r == pytest.approx(3 / 6)
    assert f == pytest.approx(2 * 0.75 * 0.5 / 1.25)
    # the perfect pose scores 1; a pose that keeps no reference inlier scores 0
    assert inlier_f1(P, Q, np.eye(4), np.eye(4), 0.6) == (1.0, 1.0, 1.0)
    far = np.eye(4)
    far[2, 3] = 3.0
    assert inlier_f1(P, Q, far, np.eye(4), 0.6) == (0.0, 0.0, 0.0)
    # no reference inlier at all: F1 is undefined
    assert all(math.isnan(v) for v in inlier_f1(P, Q + 10.0, T_est, np.eye(4), 0.6))
    with pytest.raises(ValueError, match="source_points"):
        inlier_f1(P[:3], Q, T_est, np.eye(4))


def test_f1_of_fpfh_matches_on_a_simulated_pair():
    pytest.importorskip("open3d", reason="FPFH matches need the [bench] extra (open3d)")
    s, t, T = make_pair(seed=4, sensor=HDL64E.replace(azimuth_step_deg=0.3))
    ps, pt = fpfh_correspondences(s, t, 0.3)
    assert len(ps) > 200 and ps.shape == pt.shape
    assert inlier_f1(ps, pt, T, T) == (1.0, 1.0, 1.0)
    wrong = T @ _pose([0, 0, 1], 30.0, [2.0, 0.0, 0.0])
    _, _, f_wrong = inlier_f1(ps, pt, wrong, T)
    assert f_wrong < 0.1
    near = T.copy()
    near[:3, 3] += [0.1, 0.0, 0.0]
    _, _, f_near = inlier_f1(ps, pt, near, T)
    assert 0.7 < f_near <= 1.0


def test_summarize_hand_made_records():
    recs = [
        {"re_deg": 1.0, "te_m": 0.2, "success": True, "success_2m": True, "f1": 0.8, "time_s": 0.1},
        {"re_deg": 3.0, "te_m": 0.4, "success": True, "success_2m": True, "f1": 0.6, "time_s": 0.3},
        {
            "re_deg": 2.0,
            "te_m": 1.5,
            "success": False,
            "success_2m": True,
            "f1": float("nan"),
            "time_s": 0.2,
        },
        {
            "re_deg": 90.0,
            "te_m": 9.0,
            "success": False,
            "success_2m": False,
            "f1": 0.0,
            "time_s": 0.4,
        },
        {
            "re_deg": None,
            "te_m": None,
            "success": False,
            "success_2m": False,
            "f1": None,
            "time_s": None,
            "error": "RuntimeError: boom",
        },
    ]
    s = summarize(recs)
    assert s["pairs"] == 5 and s["errors"] == 1
    assert s["rr"] == pytest.approx(2 / 5) and s["rr_2m"] == pytest.approx(3 / 5)
    assert s["re_mean"] == pytest.approx(2.0) and s["te_mean"] == pytest.approx(0.3)
    assert s["re_median"] == pytest.approx(2.5) and s["te_median"] == pytest.approx(0.95)
    assert s["f1_mean"] == pytest.approx((0.8 + 0.6 + 0.0) / 3)
    assert s["time_mean"] == pytest.approx(0.25) and s["time_median"] == pytest.approx(0.25)
    empty = summarize([])
    assert empty["pairs"] == 0 and math.isnan(empty["rr"])


def test_errors_of_huge_or_missing_values_are_named_or_exact():
    """A NaN translation came back as a NaN error, 1e200 against -1e200 as Inf (the squares
    overflowed), is_success(2**70, ...) was np.isfinite's TypeError, summarize(None) Python's
    "'NoneType' object is not iterable" and an array value "truth value is ambiguous"."""
    from surfelcore.eval import summarize, translation_error_m

    assert translation_error_m([1e200, 0.0, 0.0], [-1e200, 0.0, 0.0]) == 2e200
    assert translation_error_m([3.0, 4.0, 0.0], [0.0, 0.0, 0.0]) == 5.0
    for t_est, t_gt, name in (
        ([np.nan, 0, 0], [0, 0, 0], "t_est"),
        ([0, 0, 0], [np.inf, 0, 0], "t_gt"),
    ):
        with pytest.raises(ValueError, match=f"{name} must be finite"):
            translation_error_m(t_est, t_gt)
    assert not is_success(2**70, 0.1, 5.0, 0.6) and not is_success(0.1, 10**400, 5.0, 0.6)
    assert is_success(1, 0, 5.0, 0.6)  # ints are numbers
    with pytest.raises(TypeError, match="records must be an iterable of mappings"):
        summarize(None)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="records must be an iterable of mappings"):
        summarize({"re_deg": 1.0})  # one record, not a list of them
    with pytest.raises(TypeError, match="records' re_deg must be a number"):
        summarize([{"re_deg": np.array([1.0, 2.0])}])


def test_metric_helpers_refuse_values_no_metric_gives():
    """Negative errors counted as successes, a zero or NaN inlier threshold gave NaN, and
    Thresholds took anything."""
    from surfelcore.eval import Thresholds, fpfh_correspondences, inlier_f1

    with pytest.raises(ValueError, match="re_deg must not be negative"):
        is_success(-1.0, 0.1, 5.0, 0.6)
    with pytest.raises(TypeError, match="te_m must be a number"):
        is_success(1.0, None, 5.0, 0.6)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="translation_m must be positive"):
        is_success(1.0, 0.1, 5.0, float("nan"))
    assert not is_success(float("nan"), 0.1, 5.0, 0.6)  # NaN stays a failure
    with pytest.raises(ValueError, match="Thresholds.rotation_deg must be positive"):
        Thresholds(-1.0)
    with pytest.raises(TypeError, match="Thresholds.translation_m must be a number"):
        Thresholds(5.0, "x")  # type: ignore[arg-type]
    P = np.random.default_rng(0).normal(size=(10, 3))
    for bad in (0.0, float("nan")):
        with pytest.raises(ValueError, match="threshold must be positive"):
            inlier_f1(P, P, np.eye(4), np.eye(4), threshold=bad)
    cloud = np.random.default_rng(1).uniform(-10, 10, (2000, 3))
    for kwargs, words in (
        ({"voxel_size": 0.0}, "voxel_size must be positive"),
        ({"voxel_size": float("nan")}, "voxel_size must be positive"),
        ({"max_keypoints": -1}, "max_keypoints must be at least 1"),
        # Open3D's RuntimeError (with colour codes) for a voxel too small for the extent
        ({"voxel_size": 1e-12}, "voxel_size .* is too small for source's extent"),
        ({"seed": -1}, "seed must be at least 0"),  # NumPy's message named no argument
    ):
        with pytest.raises(ValueError, match=words):
            fpfh_correspondences(cloud, cloud, **kwargs)
    with pytest.raises(ValueError, match="too small for source's extent"):
        fpfh_correspondences(cloud * 1e30, cloud)
    with pytest.raises(TypeError, match="seed must be an integer"):
        fpfh_correspondences(cloud, cloud, seed="x")
    with pytest.raises(TypeError, match="source must be an array of real numbers"):
        fpfh_correspondences(cloud.astype(object), cloud)
    with pytest.raises(ValueError, match="target must be a non-empty"):
        fpfh_correspondences(cloud, np.zeros((0, 3)))
    bad_cloud = cloud.copy()
    bad_cloud[5] = np.nan
    with pytest.raises(ValueError, match="source must be finite"):
        fpfh_correspondences(bad_cloud, cloud)
