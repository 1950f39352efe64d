"""surfelcore.geometry: the rotation maths every module uses, against independent references."""

from __future__ import annotations

import numpy as np
import pytest

from surfelcore import geometry as g


def _rodrigues_reference(axis, angle_deg):
    """Quaternion route, independent of the Rodrigues formula in geometry."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    h = np.deg2rad(angle_deg) / 2
    w, (x, y, z) = np.cos(h), np.sin(h) * a
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@pytest.mark.parametrize("angle", [0.0, 1e-6, 0.01, 5.0, 90.0, 179.99, 180.0])
def test_axis_angle_and_angle_round_trip(angle):
    axis = [0.3, -0.5, 0.8]
    R = g.axis_angle_matrix(axis, angle)
    np.testing.assert_allclose(R, _rodrigues_reference(axis, angle), atol=1e-14)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    # accurate at both ends, where arccos of the trace is not
    assert abs(g.rotation_angle_deg(R) - angle) < 1e-9


def test_stacks_and_error():
    rng = np.random.default_rng(0)
    Rs = np.stack([g.random_rotation(rng, 180.0) for _ in range(8)])
    angles = g.rotation_angle_deg(Rs)
    assert angles.shape == (8,) and np.all((angles >= 0) & (angles <= 180))
    np.testing.assert_allclose(g.rotation_error_deg(Rs, Rs), 0.0, atol=1e-6)
    R = g.axis_angle_matrix([1, 2, 3], 40.0)
    assert abs(g.rotation_error_deg(np.eye(3), R) - 40.0) < 1e-9


def test_pose_inverse_and_transform():
    T = g.pose_matrix(g.axis_angle_matrix([0, 1, 0], 30.0), [1.0, -2.0, 0.5])
    np.testing.assert_allclose(g.invert_pose(T) @ T, np.eye(4), atol=1e-15)
    p = np.random.default_rng(1).normal(size=(10, 4)).astype(np.float32)
    q = g.transform_points(T, p)
    assert q.dtype == np.float32 and np.array_equal(q[:, 3], p[:, 3])
    np.testing.assert_allclose(q[:, :3], p[:, :3] @ T[:3, :3].T + T[:3, 3], atol=1e-6)


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.eye(3), "4x4"),
        (np.diag([2.0, 1, 1, 1]), r"must be a rigid pose.*\|R\^T R - I\| = 3"),
        (np.diag([-1.0, 1, 1, 1]), "must be a rigid pose.*det R = -1"),
        (np.r_[np.eye(4)[:3], [[0, 0, 1, 1]]], r"must have the last row \(0, 0, 0, 1\)"),
        (np.full((4, 4), np.nan), "finite"),
    ],
)
def test_check_pose_refuses(bad, message):
    with pytest.raises(ValueError, match=message):
        g.check_pose(bad, "T")


@pytest.mark.parametrize("scale", [1e155, 1e200, 1e300])
def test_check_pose_refuses_huge_entries_without_a_warning(scale):
    """Finite entries of 1e200 overflowed R^T R and det R: NumPy's "overflow encountered in
    matmul" / "in det" RuntimeWarning came before the ValueError. The message is unchanged."""
    import warnings

    flips = np.array([[1.0, -1.0, 1.0], [-1.0, 1.0, 1.0], [1.0, 1.0, -1.0]])
    for R in (scale * np.eye(3), scale * flips, np.diag([scale, 1.0, 1.0])):
        T = np.eye(4)
        T[:3, :3] = R
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with pytest.raises(
                ValueError, match=r"^T must be a rigid pose: .*\|R\^T R - I\| = inf"
            ):
                g.check_pose(T, "T")
            with pytest.raises(ValueError, match=r"^R must be a rotation: "):
                g.rotation_angle_deg(R)


def test_axis_must_be_non_zero():
    with pytest.raises(ValueError, match="axis"):
        g.axis_angle_matrix([0, 0, 0], 10.0)


def test_axes_whose_norm_under_or_overflows_are_axes():
    """(1e-200, 0, 0) and (1e200, 1e200, 0) were refused as "non-zero" axes: their norms
    underflow to 0 and overflow to inf."""
    np.testing.assert_allclose(
        g.axis_angle_matrix([1e-200, 0, 0], 90.0), g.axis_angle_matrix([1, 0, 0], 90.0)
    )
    np.testing.assert_allclose(
        g.axis_angle_matrix([1e200, 1e200, 0], 180.0),
        g.axis_angle_matrix([1, 1, 0], 180.0),
        atol=1e-15,
    )


def test_rotation_error_names_stacks_that_do_not_broadcast():
    with pytest.raises(ValueError, match=r"R_est and R_gt .* shapes \(2, 3, 3\) and \(3, 3, 3\)"):
        g.rotation_error_deg(np.stack([np.eye(3)] * 2), np.stack([np.eye(3)] * 3))
    assert g.rotation_error_deg(np.stack([np.eye(3)] * 2), np.eye(3)).shape == (2,)


def test_pose_helpers_refuse_what_they_would_broadcast_or_truncate():
    """pose_matrix(I, [5]) gave t = (5, 5, 5); transform_points of integer points truncated the
    moved coordinates; invert_pose of a scale returned a wrong inverse."""
    with pytest.raises(ValueError, match=r"t \(3,\)"):
        g.pose_matrix(np.eye(3), [5.0])
    with pytest.raises(ValueError, match=r"R must be a \(\.\.\., 3, 3\) array"):
        g.pose_matrix(2.0, [0.0, 0.0, 0.0])
    T = g.pose_matrix(g.axis_angle_matrix([0, 0, 1], 30.0), [0.5, 0.0, 0.0])
    moved = g.transform_points(T, np.array([[1, 2, 3]]))
    assert moved.dtype == np.float64
    np.testing.assert_allclose(moved, g.transform_points(T, np.array([[1.0, 2.0, 3.0]])))
    assert g.transform_points(T, np.ones((2, 3), np.float32)).dtype == np.float32
    with pytest.raises(ValueError, match="points must be"):
        g.transform_points(T, np.ones((2, 2)))
    with pytest.raises(ValueError, match="T must be a 4x4"):
        g.transform_points(np.eye(3), np.ones((2, 3)))
    with pytest.raises(ValueError, match="T must be a rigid pose"):
        g.invert_pose(np.diag([2.0, 2.0, 2.0, 1.0]))
    np.testing.assert_allclose(g.invert_pose(T) @ T, np.eye(4), atol=1e-12)


def test_transform_points_refuses_to_overflow_the_points_dtype():
    """float16 points moved past 65,504 came back as Inf without a word; an Inf already in the
    input stays what it was (no error for it)."""
    T = g.pose_matrix(np.eye(3), [60_000.0, 0.0, 0.0])
    near = np.array([[1_000.0, 0.0, 0.0]], np.float16)
    assert g.transform_points(T, near)[0, 0] == np.float16(61_000.0)
    with pytest.raises(ValueError, match="points: moved coordinates beyond the float16 range"):
        g.transform_points(T, np.array([[10_000.0, 0.0, 0.0]], np.float16))
    with_inf = np.array([[np.inf, 0.0, 0.0, 7.0]], np.float16)
    out = g.transform_points(T, with_inf)  # Inf times the rotation's zeros: NaN, no warning
    assert np.isinf(out[0, 0]) and out[0, 3] == 7.0
    assert np.isfinite(g.transform_points(T, np.array([[1e5, 0, 0]], np.float32))).all()
    # float64 overflowing in the product itself (a 45-degree yaw of 1.7e308)
    yaw = g.pose_matrix(g.axis_angle_matrix([0, 0, 1], 45.0), [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="beyond the float64 range"):
        g.transform_points(yaw, np.full((3, 3), 1.7e308))


@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.float64, np.int32])
def test_transform_points_reads_a_masked_entry_as_missing(dtype):
    """np.asarray dropped the mask: the hidden 1e4 was moved and returned as a point."""
    T = g.pose_matrix(g.axis_angle_matrix([0, 0, 1], 90.0), [1.0, 2.0, 3.0])
    data = np.array([[1.0, 0.0, 0.0, 5.0], [10_000.0, 0.0, 0.0, 6.0]]).astype(dtype)
    points = np.ma.masked_array(data, mask=[[0, 0, 0, 0], [1, 0, 0, 0]])
    out = g.transform_points(T, points)
    assert type(out) is np.ndarray and out.dtype == (np.float64 if dtype == np.int32 else dtype)
    np.testing.assert_allclose(out[0], [1.0, 3.0, 3.0, 5.0], atol=1e-3)
    assert np.isnan(out[1, :3]).all() and out[1, 3] == 6.0  # the point is missing, its row kept
    unmasked = g.transform_points(T, np.ma.masked_array(data[:1]))  # nothing masked: as plain
    np.testing.assert_array_equal(unmasked, g.transform_points(T, data[:1]))


def test_rotation_helpers_refuse_what_is_not_a_rotation():
    """A reflection, a scale or NaN was graded as a perfect (or NaN) rotation and a scaled or
    NaN pose built without a word: each now raises naming its argument (and a stack's index)."""
    good = g.axis_angle_matrix([1, 2, 3], 40.0)
    cases = [
        (lambda: g.rotation_error_deg(np.diag([1.0, 1.0, -1.0]), np.eye(3)), "R_est must"),
        (lambda: g.rotation_error_deg(np.eye(3), 1.01 * np.eye(3)), "R_gt must"),
        (lambda: g.rotation_angle_deg(3.0 * np.eye(3)), "R must be a rotation"),
        (lambda: g.rotation_angle_deg(np.full((3, 3), np.nan)), "R must be finite"),
        (lambda: g.rotation_angle_deg(np.stack([good, good, -good])), r"R\[2\] must"),
        (lambda: g.pose_matrix(2.0 * np.eye(3), [0.0, 0.0, 0.0]), "R must be a rotation"),
        (lambda: g.pose_matrix(good, [np.nan, 0.0, 0.0]), "t must be finite"),
        (lambda: g.transform_points(np.diag([2.0, 2.0, 2.0, 1.0]), np.ones((2, 3))), "T must"),
        (lambda: g.check_pose(5.0 * np.eye(4), "T", float("inf")), "atol"),
        (lambda: g.check_pose(np.eye(4), "T", -1.0), "atol"),
    ]
    for call, match in cases:
        with pytest.raises(ValueError, match=match):
            call()
    with pytest.raises(TypeError, match="atol must be a number"):
        g.check_pose(np.eye(4), "T", "x")
    with pytest.raises(TypeError, match="points must be real"):
        g.transform_points(np.eye(4), np.ones((2, 3), np.complex128))
    with pytest.raises(TypeError, match="R must be"):
        g.rotation_angle_deg(np.eye(3, dtype=bool))
    # float32 rotations pass (round-off ~1e-7), and empty stacks give empty answers.
    assert g.rotation_angle_deg(good.astype(np.float32)) == pytest.approx(40.0, abs=1e-4)
    assert g.rotation_angle_deg(np.zeros((0, 3, 3))).shape == (0,)


def test_angles_and_random_rotations_are_checked():
    with pytest.raises(ValueError, match="angle_deg must be finite"):
        g.axis_angle_matrix([0, 0, 1], float("nan"))
    with pytest.raises(TypeError, match="angle_deg must be a number"):
        g.axis_angle_matrix([0, 0, 1], "30")
    with pytest.raises(ValueError, match=r"max_angle_deg must lie in \[0, 180\]"):
        g.random_rotation(np.random.default_rng(0), float("nan"))  # OverflowError before
    with pytest.raises(TypeError, match="rng must be a numpy.random.Generator"):
        g.random_rotation(0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="must be finite"):  # "got shape (4, 4)" before
        g.check_pose(np.full((4, 4), np.nan))
    with pytest.raises(TypeError, match="T must be a 4x4 matrix of numbers, got dtype <U1"):
        g.check_pose("x")
    with pytest.raises(TypeError, match="got dtype complex128"):  # imaginary part was dropped
        g.check_pose(np.eye(4) * (1 + 1j))
    with pytest.raises(TypeError, match="got dtype bool"):
        g.check_pose(np.eye(4, dtype=bool))


def _pose_callers():
    """Every public way a pose enters the package, with the argument name its message uses."""
    import surfelcore
    from surfelcore.data import Pair
    from surfelcore.eval import registration_errors
    from surfelcore.sim import interpolate_pose

    cloud = np.random.default_rng(0).normal(size=(400, 3)) * [10, 10, 1]
    surfels = surfelcore.make_surfels(cloud, voxel_size=0.5)
    pts = np.zeros((5, 4), np.float32)
    return {
        "check_pose": (lambda T: g.check_pose(T), "T"),
        "invert_pose": (lambda T: g.invert_pose(T), "T"),
        "Surfels.transform": (lambda T: surfels.transform(T), "T"),
        "refine_pose": (lambda T: surfelcore.refine_pose(surfels, surfels, T), "initial"),
        "registration_errors": (lambda T: registration_errors(T, np.eye(4)), "T_est"),
        "interpolate_pose": (lambda T: interpolate_pose(np.eye(4), T, 0.5), "pose_end"),
        "Pair": (lambda T: Pair("p", pts, pts, T), "T"),
    }


def test_every_pose_argument_goes_through_the_one_check():
    """Six checks with six messages (and tolerances) became one (surfels._validation
    .rigid_pose); each caller keeps its tolerance: the pose applied to data as given (1e-6),
    the public check (1e-5), a graded method's pose (1e-4), an initial pose for the
    refinement (1e-3, float32 networks and files)."""
    reflection = np.diag([1.0, 1.0, -1.0, 1.0])
    tilted = np.eye(4)
    tilted[0, 1] = 3e-5  # |R^T R - I| = 3e-5: float32 round-off of a few products
    accepts = {"refine_pose", "registration_errors"}
    for what, (call, name) in _pose_callers().items():
        with pytest.raises(ValueError, match=rf"^{name} must be a rigid pose: .*det R = -1"):
            call(reflection)
        with pytest.raises(ValueError, match=rf"^{name} must be finite \(it holds NaN or Inf\)"):
            call(np.full((4, 4), np.nan))
        with pytest.raises(TypeError, match=rf"^{name} must be a 4x4 matrix of numbers"):
            call(np.eye(4, dtype=complex))
        if what in accepts:
            call(tilted)
        else:
            with pytest.raises(ValueError, match=r"\|R\^T R - I\| = 3e-05"):
                call(tilted)


def test_pose_matrix_refuses_a_masked_translation():
    """np.asarray dropped t's mask: the masked entry's hidden value became the translation
    (a masked R was already refused)."""
    t = np.ma.masked_array([1.0, 2.0, 3.0], mask=[False, True, False])
    with pytest.raises(ValueError, match="t has masked entries"):
        g.pose_matrix(np.eye(3), t)
    unmasked = np.ma.masked_array([1.0, 2.0, 3.0])  # nothing masked: every value is there
    assert g.pose_matrix(np.eye(3), unmasked)[:3, 3].tolist() == [1.0, 2.0, 3.0]
