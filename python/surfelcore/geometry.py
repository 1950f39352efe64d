"""SO(3) / SE(3) helpers in NumPy (float64): the one home of the package's rotation maths.

Conventions: a pose is a (4, 4) float64 matrix ``T`` with ``p_target = T @ p_source``; angles
are degrees at the API and radians nowhere outside this module.

>>> import numpy as np
>>> R = axis_angle_matrix([0, 0, 1], 90.0)
>>> round(rotation_angle_deg(R), 6)
90.0
>>> T = pose_matrix(R, [1.0, 2.0, 3.0])
>>> transform_points(T, np.array([[1.0, 0.0, 0.0]])).round(6).tolist()
[[1.0, 3.0, 3.0]]
>>> bool(np.allclose(invert_pose(T) @ T, np.eye(4)))
True
"""

from __future__ import annotations

import math

import numpy as np

from .surfels._validation import (
    _as_numeric_array,
    _real,
    no_masked_entries,
    number_in,
    rigid_pose,
    rotation_stack,
)
from .surfels._validation import angle_deg as checked_angle

__all__ = [
    "ROTATION_ATOL",
    "axis_angle_matrix",
    "check_pose",
    "invert_pose",
    "pose_matrix",
    "random_rotation",
    "rotation_angle_deg",
    "rotation_error_deg",
    "transform_points",
]


ROTATION_ATOL = 1e-4
"""How far from orthonormal a rotation given to these functions may be: a float32 rotation is
within ~1e-6; a scale, a shear or a reflection (which the angle formula would grade as no
rotation at all) is refused."""


def rotation_angle_deg(R: object) -> float | np.ndarray:
    """Angle of a rotation (or of each of a (..., 3, 3) stack) in degrees, in [0, 180].

    ``atan2(|vee(R - R^T)| / 2, (trace(R) - 1) / 2)``: accurate near 0 and 180 degrees, where
    ``arccos`` of the trace loses precision (1e-8 rad of noise in the trace is 0.01 degrees
    at a small angle). ``R`` must be rotations (:data:`ROTATION_ATOL`).
    """
    return _angle_deg(rotation_stack(R, "R", ROTATION_ATOL))


def _angle_deg(A: np.ndarray) -> float | np.ndarray:
    """:func:`rotation_angle_deg` of a float64 stack already checked to be rotations."""
    vee = np.stack(
        [A[..., 2, 1] - A[..., 1, 2], A[..., 0, 2] - A[..., 2, 0], A[..., 1, 0] - A[..., 0, 1]],
        axis=-1,
    )
    s = 0.5 * np.linalg.norm(vee, axis=-1)
    c = 0.5 * (np.trace(A, axis1=-2, axis2=-1) - 1.0)
    angle = np.degrees(np.arctan2(s, c))
    return float(angle) if angle.ndim == 0 else angle


def rotation_error_deg(R_est: object, R_gt: object) -> float | np.ndarray:
    """Angle of ``R_est^T R_gt`` in degrees (the KITTI protocol's RE); broadcasts over stacks.
    Both must be rotations (:data:`ROTATION_ATOL`)."""
    Re = rotation_stack(R_est, "R_est", ROTATION_ATOL)
    Rg = rotation_stack(R_gt, "R_gt", ROTATION_ATOL)
    try:
        np.broadcast_shapes(Re.shape[:-2], Rg.shape[:-2])
    except ValueError:
        raise ValueError(
            f"R_est and R_gt must be rotation stacks that broadcast, got shapes {Re.shape} and "
            f"{Rg.shape}"
        ) from None
    return _angle_deg(np.swapaxes(Re, -1, -2) @ Rg)  # a product of checked rotations is one


def axis_angle_matrix(axis: object, angle_deg: float) -> np.ndarray:
    """(3, 3) rotation by ``angle_deg`` degrees about ``axis`` (normalised; Rodrigues)."""
    a = _as_numeric_array(axis, "axis").astype(np.float64)  # 'abc', complex, ragged: named
    if a.shape != (3,) or not np.isfinite(a).all() or not np.any(a):
        raise ValueError(f"axis must be a finite non-zero 3-vector, got {axis!r}")
    with np.errstate(over="ignore", under="ignore"):  # handled just below
        n = np.linalg.norm(a)
    if not 0.0 < n < math.inf:
        # The norm of (1e-200, 0, 0) underflows to 0 and of (1e200, 1e200, 0) overflows, and
        # both are good axes: scaled first (only then, so that every other axis keeps its bits).
        a = a / np.abs(a).max()
        n = np.linalg.norm(a)
    a = a / n
    angle = _real(angle_deg, "angle_deg")  # 10**400 reads as infinity, not an OverflowError
    if not math.isfinite(angle):
        raise ValueError(f"angle_deg must be finite, got {angle:g}")
    if abs(angle) >= 360.0:
        # Whole turns dropped in degrees first (fmod is exact): in radians they were rounded
        # with the angle, so 1e20 degrees (280 mod 360) turned by 162 and 3.6e14 + 90 by 89.997.
        # Only here, so that every angle within a turn keeps its bits.
        angle = math.fmod(angle, 360.0)
    th = np.deg2rad(angle)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def random_rotation(rng: np.random.Generator, max_angle_deg: float = 180.0) -> np.ndarray:
    """A rotation about a uniformly random axis by an angle uniform in [0, max_angle_deg]."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    max_angle_deg = checked_angle(max_angle_deg, "max_angle_deg", 180)  # NaN too
    return axis_angle_matrix(rng.normal(size=3), rng.uniform(0.0, max_angle_deg))


def pose_matrix(R: object, t: object) -> np.ndarray:
    """The (4, 4) float64 pose of a (3, 3) rotation (:data:`ROTATION_ATOL`) and a finite (3,)
    translation."""
    R = rotation_stack(R, "R", ROTATION_ATOL)
    # a masked entry's hidden value became the translation (a masked R is refused the same way)
    no_masked_entries(t, "t", "a translation needs every value")
    try:
        t = np.asarray(t)
    except ValueError:  # ragged: NumPy's "inhomogeneous shape", no name
        raise TypeError("t must be a 3-vector of numbers") from None
    except Exception as exc:
        # A torch tensor that requires grad (or is bfloat16) raised torch's RuntimeError /
        # TypeError naming nothing, where R's check names R
        raise TypeError(f"t must be a 3-vector of numbers, got {type(t).__name__}: {exc}") from exc
    if t.dtype.kind not in "fiu":
        raise TypeError(f"t must be a 3-vector of numbers, got dtype {t.dtype}")
    if R.shape != (3, 3) or t.shape != (3,):  # not broadcast: t = [5] meant (5, 5, 5)
        raise ValueError(f"R must be (3, 3) and t (3,), got {R.shape} and {t.shape}")
    t = t.astype(np.float64)
    if not np.isfinite(t).all():
        raise ValueError(f"t must be finite, got {t.tolist()}")
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert_pose(T: object) -> np.ndarray:
    """Inverse of a rigid pose: ``(R^T, -R^T t)`` (exact, unlike a general matrix inverse);
    ``ValueError`` for a matrix that is not one (its inverse would be wrong)."""
    T = check_pose(T, "T")
    R, t = T[:3, :3], T[:3, 3]
    return pose_matrix(R.T, -R.T @ t)


def check_pose(T: object, name: str = "T", atol: float = 1e-5) -> np.ndarray:
    """A finite rigid (4, 4) float64 pose, or ``ValueError`` (``TypeError`` for non-numbers)
    naming ``name``: its rotation block orthonormal within ``atol`` with det +1, its last row
    (0, 0, 0, 1) within ``atol``. The package checks every pose it takes with this one check,
    each caller with its own tolerance, in [0, 1]."""
    return rigid_pose(T, name, number_in(atol, "atol", 0.0, 1.0))


def transform_points(T: object, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 pose to the xyz columns of (N, 3+) points; extra columns are kept.

    Computed in float64; returned in the input's floating dtype (float64 for integer input,
    which would otherwise truncate the moved coordinates). ``T`` must be rigid
    (:data:`ROTATION_ATOL`). A moved coordinate beyond that dtype's range (float16: 65,504)
    is a ``ValueError``, not an Inf. A masked entry of a ``numpy.ma`` array is missing, as
    everywhere in surfelcore: NaN in the result.
    """
    T = rigid_pose(T, "T", ROTATION_ATOL)
    if isinstance(points, np.ma.MaskedArray) and points.dtype.kind in "fiu":
        # np.asarray drops the mask: the hidden values were moved and returned as points
        floating = points if points.dtype.kind == "f" else points.astype(np.float64)
        points = np.ma.filled(floating, np.nan)
    try:
        p = np.asarray(points)
    except ValueError:  # ragged: NumPy's "inhomogeneous shape", no name
        raise TypeError("points must be an (N, 3+) array of numbers") from None
    except Exception as exc:  # a torch tensor that requires grad: torch's error, no name
        raise TypeError(
            f"points must be an (N, 3+) array of numbers, got {type(points).__name__}: {exc}"
        ) from exc
    if p.dtype.kind not in "fiu":  # complex would lose its imaginary part, silently
        raise TypeError(f"points must be real numbers, got dtype {p.dtype}")
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"points must be (N, 3+), got shape {p.shape}")
    if p.dtype.kind != "f":
        p = p.astype(np.float64)
    with np.errstate(over="ignore", invalid="ignore"):  # checked just below, by name
        xyz = p[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        out = p.copy()
        out[:, :3] = xyz
    finite_in = np.isfinite(p[:, :3]).all(axis=1)
    if not np.isfinite(out[finite_in, :3]).all():
        # float16 points moved past 65,504 m (float32 past 3.4e38, float64 past 1.8e308) came
        # back as Inf, silently
        raise ValueError(
            f"points: moved coordinates beyond the {p.dtype} range would come out as Inf"
            + ("; pass float32 or float64 points" if p.dtype.itemsize < 8 else "")
        )
    return out
