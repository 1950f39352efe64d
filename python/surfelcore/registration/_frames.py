"""Which frame ``register`` works in: each scan's valid points and centre, the local frame of
georeferenced scans (centred on the target), the sensors' frames when the caller names them,
and the pose carried back to the caller's frames."""

from __future__ import annotations

import math

import numpy as np

from ..config import RegisterConfig
from ..surfels._surfels import Surfels
from ..surfels._validation import _as_numeric_array, vector3

__all__ = [
    "checked_sensor_origins",
    "local_origin",
    "surely_near",
    "to_caller",
    "to_local",
    "valid_xyz",
]


def _raw_points(value: object) -> np.ndarray | None:
    """Raw (N, 3)/(N, 4) points as make_surfels reads them (a masked entry is NaN: missing),
    without a copy where none is needed; None where make_surfels would refuse them (it names
    the problem then). np.asarray and np.array dropped a mask, so in a sensor or local frame
    the masked entries' hidden values were registered as points."""
    try:
        arr = _as_numeric_array(value, "points")
    except Exception:  # noqa: BLE001 - ragged, bool, complex: as_surfels raises the named error
        return None
    return arr if arr.ndim == 2 and arr.shape[1] in (3, 4) else None


def _xyz_view(value: object) -> np.ndarray | None:
    """The (N, 3) coordinates of raw points or surfel positions, without a copy; None when the
    input is not an array of points (make_surfels names the problem then)."""
    if isinstance(value, Surfels):
        return value.positions
    arr = _raw_points(value)
    return None if arr is None else arr[:, :3]


def valid_xyz(value: object) -> np.ndarray | None:
    """float64 (x, y, z) of the finite rows of raw points or surfel positions that are not the
    (0, 0, 0) no-return placeholder (what make_surfels would use); None when the input is not an
    array of points."""
    xyz = _xyz_view(value)
    if xyz is None:
        return None
    xyz = xyz.astype(np.float64)
    return xyz[np.all(np.isfinite(xyz), axis=1) & np.any(xyz != 0.0, axis=1)]


def surely_near(value: object, distance: float) -> bool:
    """True when every coordinate of ``value`` (raw points or surfels) is finite and so small
    that every point, hence any centre of them, lies within ``distance`` of the origin: then
    :func:`local_origin` would say None, without the float64 copy and masks of
    :func:`valid_xyz` (8 ms for a 120k-point KITTI scan; this is two passes, ~1 ms). False
    decides nothing: the exact rule runs."""
    xyz = _xyz_view(value)
    if xyz is None:
        return False
    if len(xyz) == 0:
        return True
    reach = max(float(xyz.max()), -float(xyz.min()))  # NaN or inf: not near
    return bool(reach * math.sqrt(3.0) * (1.0 + 1e-9) <= distance)


def _centre(xyz: np.ndarray | None) -> np.ndarray | None:
    """The coordinate-wise median of a scan's valid points: where the scan is. Its mean moved
    with stray points (2.5 % of garbage returns 50 km out took the mean of a scan at its
    sensor's origin past 1 km, into a local frame far from every real point)."""
    return np.median(xyz, axis=0) if xyz is not None and len(xyz) else None


def local_origin(
    source_xyz: np.ndarray | None, target_xyz: np.ndarray | None, config: RegisterConfig
) -> np.ndarray | None:
    """The origin of register's local frame (the target's centre, :func:`_centre`), or None to
    work in the caller's frame: see ``RegisterConfig.local_frame_distance``."""
    centres = [_centre(source_xyz), _centre(target_xyz)]
    if centres[1] is None or not any(
        c is not None and np.linalg.norm(c) > config.local_frame_distance for c in centres
    ):
        return None
    return centres[1]


def to_local(
    value: object, origin: np.ndarray, scan: str = "source", origin_name: str | None = None
) -> object:
    """``value`` (raw points or Surfels) moved by ``-origin``, in float64 for raw points; the
    (0, 0, 0) placeholders stay where they are, so that make_surfels still skips them. At a
    zero origin ``value`` itself (a sensor already at its frame's origin: the same surfels).
    ``scan`` names ``value`` and ``origin_name`` the caller's argument ``origin`` came from (None:
    register's local frame), for the error of surfels it would move beyond float32's range."""
    if not np.any(origin):
        return value
    if isinstance(value, Surfels):
        T = np.eye(4)
        T[:3, 3] = -origin
        try:
            return value.transform(T)
        except ValueError:
            # A finite translation of valid surfels fails only past float32's range, and
            # Surfels.transform's error spoke of a "T" the caller never passed.
            if origin_name is None:
                raise ValueError(
                    f"{scan}'s surfels lie too far from the target's centre {origin.tolist()} "
                    "for register's local frame: moved there, positions go beyond float32's "
                    "range (|p| > 3.4e38)"
                ) from None
            raise ValueError(
                f"{origin_name} must lie within float32's range of the {scan}'s surfels: "
                "moving them to that sensor's frame puts positions beyond it (|p| > 3.4e38), "
                f"got {origin.tolist()}"
            ) from None
    points = _raw_points(value)
    if points is None:
        # Not points: as_surfels names the problem. np.array here gave NumPy's own errors (a
        # string, a 1-D or (N, 2) array) or read bool and complex arrays as coordinates.
        return value
    arr = np.array(points, dtype=np.float64)  # a copy: the caller's array is not touched
    placeholder = np.all(arr[:, :3] == 0.0, axis=1)
    arr[:, :3] -= origin
    arr[placeholder, :3] = 0.0
    return arr


def to_caller(T: np.ndarray, source_origin: np.ndarray, target_origin: np.ndarray) -> np.ndarray:
    """A pose between the local frames (source p - source_origin, target p - target_origin)
    as a pose between the caller's frames: t = t_local + target_origin - R source_origin."""
    out = np.array(T, dtype=np.float64)
    out[..., :3, 3] += target_origin - out[..., :3, :3] @ source_origin
    return out


def checked_sensor_origins(value: object) -> tuple[np.ndarray, np.ndarray]:
    """``register``'s ``sensor_origins`` as two float64 3-vectors, or an error naming it."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise TypeError(
            "sensor_origins must be a pair (source sensor, target sensor) of 3 numbers each, "
            f"got {type(value).__name__}"
        )
    if len(value) != 2:  # type: ignore[arg-type]
        raise ValueError(
            "sensor_origins must be a pair (source sensor, target sensor) of 3 numbers each, "
            f"got {len(value)} items"  # type: ignore[arg-type]
        )
    return tuple(  # type: ignore[return-value]
        np.array(vector3(o, f"sensor_origins[{i}]"))
        for i, o in enumerate(value)  # type: ignore[arg-type]
    )
