"""Input normalisation at the boundary: one place that turns user input into what _core takes.

Every check raises ``TypeError`` (wrong kind of value) or ``ValueError`` (right kind, bad value)
naming the argument, so the C++ core only ever sees well-formed arrays.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Callable, Mapping, Set
from pathlib import Path

import numpy as np

from .._fork import thread_limit

_FLOATS = (np.float32, np.float64)

#: Largest value of an ``int`` parameter of the C++ core (a C ``int``); above it pybind11 would
#: refuse the call with its "incompatible function arguments" dump instead of naming the argument.
INT_MAX = 2**31 - 1
#: Largest seed (the core's seeds are unsigned 64-bit).
SEED_MAX = 2**64 - 1
#: Narrowest camera cone (degrees): ``Camera``'s bound on ``fov_deg``.
#: Here, not in _cameras, so that ``SurfelConfig`` can check its ring with it: _cameras imports
#: surfelcore.config, which cannot import _cameras back while it builds its defaults.
MIN_FOV_DEG = 1e-3
#: Most cameras of a ring (one per 0.1 degree): ``ring_cameras``' bound, as ``MIN_FOV_DEG``.
MAX_RING_CAMERAS = 3600


def open3d_points(value: object, name: str = "points") -> object:
    """An Open3D point cloud as the array of points surfelcore takes; any other value as it is.

    ``open3d.geometry.PointCloud``: its ``points``, (N, 3) float64. The tensor API's
    ``open3d.t.geometry.PointCloud``: its ``positions``, with its ``intensity`` as a fourth
    column when it has one. Normals and colours are not read (surfelcore fits its own normals).
    Without this, NumPy saw an object array ("got dtype object") or a 0-d array.
    """
    kind = type(value)
    if kind.__name__ != "PointCloud" or not kind.__module__.startswith("open3d"):
        return value
    if not hasattr(value, "point"):  # the legacy API
        return np.asarray(value.points)
    attributes = value.point
    if "positions" not in attributes:
        raise ValueError(f"{name}: the open3d.t.geometry.PointCloud has no positions")
    xyz = attributes["positions"].cpu().numpy()
    if "intensity" not in attributes:
        return xyz
    intensity = attributes["intensity"].cpu().numpy()
    if intensity.size != len(xyz):
        raise ValueError(
            f"{name}: the open3d.t.geometry.PointCloud holds {intensity.size} intensity "
            f"values for {len(xyz)} positions; one per point is needed"
        )
    return np.column_stack([xyz, intensity.reshape(len(xyz))])


def masked_as_missing(value: object) -> object:
    """A numeric ``numpy.ma`` array with its masked entries NaN (in a floating dtype that holds
    NaN); anything else as given. np.asarray drops the mask, so masked entries counted as data:
    they are missing, NaN (a point, pixel or intensity that every reader here skips; a pose
    that is refused)."""
    if isinstance(value, np.ma.MaskedArray) and value.dtype.kind in "fiu":
        return np.ma.filled(value.astype(np.promote_types(value.dtype, np.float32)), np.nan)
    return value


def no_masked_entries(value: object, name: str, needs: str) -> None:
    """Refuse a ``numpy.ma`` array with masked entries where every value is needed (a pose,
    a flag per surfel): np.asarray drops the mask, and the hidden values were used as data.
    ``needs`` ends the message ("a translation needs every value")."""
    if isinstance(value, np.ma.MaskedArray) and np.ma.getmaskarray(value).any():
        raise ValueError(f"{name} has masked entries: {needs}")


def _as_numeric_array(value: object, name: str) -> np.ndarray:
    value = masked_as_missing(open3d_points(value, name))
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise TypeError(f"{name} must be an array of numbers") from exc
    if arr.dtype.kind not in "fiu":  # bool, complex, object, str, datetime...
        raise TypeError(f"{name} must be a float32 or float64 array, got dtype {arr.dtype}")
    if arr.dtype.kind in "iu":
        arr = arr.astype(np.float64)
    elif arr.dtype.itemsize > 8:  # longdouble: float64 keeps what float32 would lose
        arr = arr.astype(np.float64)
    elif arr.dtype.itemsize < 4:  # float16
        arr = arr.astype(np.float32)
    # The core reads native float32/float64 only: byte-swapped arrays (big-endian files,
    # astype('>f4')) are swapped here, once. Pickled arrays are native already; the core compares
    # dtypes by kind and size, so their distinct-but-equal dtype objects pass as they are.
    if not arr.dtype.isnative:
        arr = arr.astype(arr.dtype.newbyteorder("="))
    return arr


def _whole_element_strides(arr: np.ndarray) -> np.ndarray:
    """The core reads strided views; strides that are not whole elements need a copy."""
    if any(s % arr.itemsize for s in arr.strides):
        return np.ascontiguousarray(arr)
    return arr


def narrowed(values: np.ndarray, dtype: np.dtype, name: str, hint: str = "") -> np.ndarray:
    """``values`` cast to ``dtype`` (no copy when they already are), or ``ValueError`` naming
    ``name`` when a finite value would come out as Inf (NumPy's cast of 1e300 to float32 only
    warns). ``hint`` ends the message."""
    with np.errstate(over="ignore"):  # checked just below, by name
        out = values.astype(dtype, copy=False)
    if out.dtype.itemsize < values.dtype.itemsize and np.count_nonzero(
        np.isinf(out)
    ) != np.count_nonzero(np.isinf(values)):
        top = float(np.finfo(out.dtype).max)
        raise ValueError(
            f"{name}: values beyond the {out.dtype} range (|{name}| > {top:.2g}) would come out "
            f"as Inf{hint}"
        )
    return out


def finite_xyz(value: object, name: str) -> np.ndarray:
    """The (x, y, z) of the finite rows of (N, 3+) points (a row holding NaN or Inf, e.g. an
    organised scan's missing return, is no point), as given (no copy where none is needed), or
    ``TypeError`` / ``ValueError`` naming ``name``: the baselines', the overlap's and the
    figure's input check."""
    arr = _as_numeric_array(value, name)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise ValueError(f"{name} must be (N, 3+) points, got shape {arr.shape}")
    xyz = arr[:, :3]
    finite = np.isfinite(xyz).all(axis=1)
    return xyz if finite.all() else xyz[finite]


def points_and_intensity(
    points: object, intensity: object | None, name: str = "points"
) -> tuple[np.ndarray, np.ndarray | None]:
    """Split (N, 3)/(N, 4) points into an (N, 3) view and an intensity column.

    An explicit ``intensity`` wins over a fourth column. Neither is copied when it is already
    float32/float64 with whole-element strides (a column slice of a bigger array is fine).
    """
    arr = _as_numeric_array(points, name)
    if arr.ndim != 2:
        raise ValueError(
            f"{name} must be a 2-D array of shape (N, 3) or (N, 4), got ndim={arr.ndim}"
        )
    if arr.shape[1] not in (3, 4):
        raise ValueError(
            f"{name} must have 3 or 4 columns (x, y, z[, intensity]), got {arr.shape[1]}"
        )
    if arr.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    arr = _whole_element_strides(arr)
    column = arr[:, 3] if arr.shape[1] == 4 else None
    if intensity is not None:
        column = _as_numeric_array(intensity, "intensity")
        if column.ndim != 1 or column.shape[0] != arr.shape[0]:
            raise ValueError(
                f"intensity must have shape ({arr.shape[0]},), one value per point, "
                f"got {column.shape}"
            )
    if column is not None:
        # float64 intensity with float32 points: a finite 1e300 would become Inf, and the core
        # would then skip its row as if it had no return.
        converted = narrowed(
            column, arr.dtype, "intensity", " (the points are float32); rescale intensity"
        )
        column = _whole_element_strides(converted)
    return arr[:, :3], column


def _real(value: object, name: str) -> float:
    """``value`` as a float64 when it is a real number (NumPy's too; bool is refused, an int
    beyond any float reads as an infinity of its sign), else ``TypeError`` naming ``name``:
    what every number check below starts with."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    try:
        return float(value)  # checked in float64 (not a float16's rounding)
    except OverflowError:  # the sign kept: -10**5000 read as +inf
        return math.inf if value > 0 else -math.inf


def positive_float(value: object, name: str) -> float:
    out = _real(value, name)
    if not np.isfinite(out) or out <= 0.0:
        raise ValueError(f"{name} must be positive and finite, got {_shown_number(value, str)}")
    return out


def _int_text(n: int) -> str:
    """``n`` for a message: its digits, or how many there are past 128 bits. ``str()`` refuses
    more than 4,300 digits (so ``num_surfels=10**5000`` raised Python's "Exceeds the limit"
    naming no argument), and thousands of digits say nothing anyway."""
    if abs(n).bit_length() <= 128:
        return str(n)
    return f"an integer of about {int(abs(n).bit_length() * math.log10(2)) + 1} digits"


def _shown_number(value: object, text: Callable[[object], str] = repr) -> str:
    """A number for a message: :func:`_int_text` of an int (``str()`` and ``repr()`` raise
    Python's digit-limit error past 4,300 digits, naming no argument), ``text`` of the rest."""
    return _int_text(value) if isinstance(value, int) else text(value)


def integer(value: object, name: str, minimum: int, maximum: int = INT_MAX) -> int:
    """An integer in [minimum, maximum] (NumPy integers too; bool is refused).

    The default maximum is the C++ core's ``int``, so every integer this validates reaches the
    core intact; pass a larger ``maximum`` only where the core takes 64 bits (seeds, counts).
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    out = int(value)
    if out < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {_int_text(out)}")
    if out > maximum:
        raise ValueError(f"{name} must be at most {maximum}, got {_int_text(out)}")
    return out


def number_in(
    value: object,
    name: str,
    low: float,
    high: float = math.inf,
    *,
    low_included: bool = True,
    high_included: bool = True,
) -> float:
    """A finite real number in ``[low, high]`` (an open end where ``low_included`` or
    ``high_included`` is False), as a Python float: ``TypeError`` for a non-number (bool
    included), ``ValueError`` naming ``name`` for NaN, infinity or a value outside. The
    package's one range check."""
    out = _real(value, name)
    above = low <= out if low_included else low < out
    below = out <= high if high_included else out < high
    if not (math.isfinite(out) and above and below):
        if high == math.inf:
            where = f"{'>=' if low_included else '>'} {low:g}"
        else:
            where = (
                f"in {'[' if low_included else '('}{low:g}, {high:g}{']' if high_included else ')'}"
            )
        # repr(10**5000) raised Python's "Exceeds the limit (4300 digits)" here, naming no
        # argument (and 10**400 printed its 401 digits)
        raise ValueError(f"{name} must be a finite number {where}, got {_shown_number(value)}")
    return out


def as_path(value: object, name: str) -> Path:
    """``value`` as a Path, or ``TypeError`` naming ``name`` (bytes paths too: pathlib's own
    error for them names nothing)."""
    if not isinstance(value, str | os.PathLike) or isinstance(os.fspath(value), bytes):
        raise TypeError(f"{name} must be a str or os.PathLike, got {type(value).__name__}")
    return Path(os.fspath(value))


def boolean(value: object, name: str) -> bool:
    """``value`` as a Python bool: ``True``/``False`` or a NumPy bool, else ``TypeError`` naming
    ``name`` ("no", 0 and None read as truth values before)."""
    if not isinstance(value, bool | np.bool_):
        raise TypeError(f"{name} must be a bool, got {value!r}")
    return bool(value)


def choice(value: object, name: str, options: tuple[str, ...]) -> str:
    """One of the strings ``options``."""
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a string, got {type(value).__name__}")
    if value not in options:
        raise ValueError(f"{name} must be one of {options}, got {value!r}")
    return value


def angle_deg(value: object, name: str, upper: float) -> float:
    """An angle in [0, upper] degrees, as a float."""
    out = _real(value, name)
    if not (0.0 <= out <= upper):
        # 10**5000 raised Python's "Exceeds the limit (4300 digits)" here
        raise ValueError(f"{name} must lie in [0, {upper}], got {_shown_number(value, str)}")
    return out


def seed(value: object, name: str = "seed") -> int:
    """A seed for the core: an integer in [0, 2**64 - 1]."""
    return integer(value, name, 0, SEED_MAX)


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def max_threads() -> int:
    """The largest ``num_threads`` accepted: max(256, cores), the C++ core's own rule.

    Results never depend on the thread count and threads beyond the cores only cost time, while
    a huge team kills the process inside libgomp (10**6 threads segfaulted; 1,000 under a 6 GB
    address-space cap exited). The fixed 256 keeps a script that runs on one machine running on
    a smaller one; bigger machines may use all their cores.
    """
    from .. import _core  # lazy: importing the validators must not load the extension

    return int(_core.max_threads())


def num_threads(value: object) -> int:
    """``None`` means every core this process may run on; else 1 <= value <= max_threads().

    In a forked child the result is 1 whatever was asked (see _fork: libgomp's pool does not
    survive a fork, and results never depend on the thread count)."""
    if value is None:
        return thread_limit(min(available_cores(), max_threads()))
    return thread_limit(integer(value, "num_threads", 1, max_threads()))


def shown_sequence(value: object) -> str:
    """``repr(value)`` for a message, each int of a list or tuple as :func:`_int_text` gives it
    (the repr of ``(1, 10**5000)`` raised Python's digit-limit error, naming nothing)."""
    if isinstance(value, (list, tuple)) and any(isinstance(v, int) for v in value):
        inner = ", ".join(_shown_number(v) for v in value)
        return (
            f"[{inner}]"
            if isinstance(value, list)
            else f"({inner}{',' if len(value) == 1 else ''})"
        )
    try:
        return repr(value)
    except ValueError:  # a container of huge ints of another kind
        return f"a {type(value).__name__}"


def ordered_floats(value: object, message: str, count: int | None = None) -> tuple[float, ...]:
    """The numbers of a sequence (of ``count`` of them, if given), in its order, or
    ``TypeError(message)``: a string ("123" read as 1, 2, 3), a mapping (its keys: ``{0: 90,
    1: 30}`` read as (0, 1)) and a set (no order: ``{90, 30}`` came out either way) are
    refused, as are a bare number and anything but real numbers (bools and numeric strings
    too, as :func:`_real` refuses them); an int beyond every float reads as an infinity of its
    sign, for the caller's finiteness check."""
    if isinstance(value, (str, bytes, Mapping, Set)):
        raise TypeError(message)
    try:
        items = list(value)  # type: ignore[call-overload]
    except TypeError:  # 30.0
        raise TypeError(message) from None
    if any(isinstance(v, bool) or not isinstance(v, numbers.Real) for v in items):
        raise TypeError(message)  # ("90", "30") was read as numbers, True as 1
    if count is not None and len(items) != count:  # (1, 2, 3) for a pair
        raise TypeError(message)
    return tuple(_real(v, "") for v in items)  # 10**400: inf, which the callers refuse


def vector3(value: object, name: str) -> tuple[float, float, float]:
    arr = _as_numeric_array(value, name)
    if arr.shape != (3,):
        raise ValueError(f"{name} must be 3 numbers (x, y, z), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def rotation_matrix(value: object, name: str, atol: float) -> np.ndarray:
    """``value`` as a (3, 3) float64 rotation (orthonormal within ``atol``, det > 0), or
    ``TypeError`` / ``ValueError`` naming ``name``: the package's one rotation check."""
    R = _float64_matrix(value, name, 3)
    _check_rotation_block(R, name, atol, "a rotation")
    return R


def rotation_stack(value: object, name: str, atol: float) -> np.ndarray:
    """``value`` as a float64 (..., 3, 3) stack of rotations (each orthonormal within ``atol``,
    det > 0), or ``TypeError`` / ``ValueError`` naming ``name`` (a stack's first bad matrix by
    its index): :func:`rotation_matrix` for stacks."""
    A = _float64_matrix(value, name, 3, stack=True)
    with np.errstate(over="ignore", invalid="ignore"):  # huge entries fail below
        off = np.abs(np.swapaxes(A, -1, -2) @ A - np.eye(3)).max(axis=(-2, -1), initial=0.0)
    good = off <= atol
    good &= np.linalg.det(np.where(good[..., None, None], A, np.eye(3))) > 0.0
    if not good.all():
        where = name if A.ndim == 2 else f"{name}[{', '.join(map(str, np.argwhere(~good)[0]))}]"
        raise ValueError(
            f"{where} must be a rotation: finite, orthonormal within {atol:g} with det +1 (a "
            "scale or a reflection is not a rotation)"
        )
    return A


def rigid_pose(
    value: object, name: str, atol: float, last_row_atol: float | None = None
) -> np.ndarray:
    """``value`` as a (4, 4) float64 rigid pose, or ``TypeError`` / ``ValueError`` naming
    ``name``: the package's one pose check (``surfelcore.geometry.check_pose`` is its public
    name).

    Its rotation block must be orthonormal within ``atol`` with det > 0 (a scale or a
    reflection is refused, not "repaired"), its last row (0, 0, 0, 1) within ``last_row_atol``
    (default ``atol``). Each caller states its tolerance: 1e-6 where a pose is applied to data
    as given, looser where float32 or file round-off is expected (the tolerance is the caller's
    reason, the check is this one). No copy when ``value`` already is a float64 array.
    """
    T = _float64_matrix(value, name, 4)
    _check_rotation_block(T[:3, :3], name, atol, "a rigid pose")
    row_atol = atol if last_row_atol is None else last_row_atol
    if np.abs(T[3] - (0.0, 0.0, 0.0, 1.0)).max() > row_atol:
        raise ValueError(f"{name} must have the last row (0, 0, 0, 1), got {T[3].tolist()}")
    return T


def _float64_matrix(value: object, name: str, n: int, stack: bool = False) -> np.ndarray:
    """``value`` as a finite float64 ``(n, n)`` matrix (``stack``: a ``(..., n, n)`` stack)."""
    what = f"a (..., {n}, {n}) array" if stack else f"a {n}x{n} matrix"
    # A masked entry is missing (masked_as_missing), and a pose missing one is none.
    no_masked_entries(value, name, f"{what} needs every value")
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise TypeError(f"{name} must be {what} of numbers") from exc
    if arr.dtype.kind not in "fiu":  # bool, complex (its imaginary part dropped), object, str
        raise TypeError(f"{name} must be {what} of numbers, got dtype {arr.dtype}")
    if (arr.shape[-2:] if stack else arr.shape) != (n, n):
        raise ValueError(f"{name} must be {what}, got shape {arr.shape}")
    arr = np.asarray(arr, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (it holds NaN or Inf)")
    return arr


def _check_rotation_block(R: np.ndarray, name: str, atol: float, what: str) -> None:
    # Finite entries of 1e200 overflow R^T R and det R to Inf (NumPy's "overflow encountered
    # in matmul / det" RuntimeWarning before this ValueError): only a refused matrix overflows
    # (a rotation's entries are at most 1), so the warnings are silenced and it is refused.
    with np.errstate(over="ignore", invalid="ignore"):
        off = float(np.abs(R.T @ R - np.eye(3)).max())
        det = float(np.linalg.det(R))
    if not (off <= atol and det > 0.0):
        raise ValueError(
            f"{name} must be {what}: its rotation must be orthonormal within {atol:g} with "
            f"det +1 (a scale or a reflection is not a rotation); got |R^T R - I| = {off:.3g}, "
            f"det R = {det:.6g}"
        )
