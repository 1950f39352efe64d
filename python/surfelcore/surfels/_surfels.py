"""The Surfels container: positions, normals and uncertainty radii as float32 arrays."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ._validation import _as_numeric_array, integer, narrowed, no_masked_entries, rigid_pose

if TYPE_CHECKING:
    import open3d
    import torch


def _float32_rows(value: object, name: str, width: int | None) -> np.ndarray:
    # Numbers only, named: complex lost its imaginary part with a ComplexWarning, a string or a
    # ragged list raised NumPy's own error.
    # narrowed: 1e300 in float64 warned about an overflow, then "must be finite" blamed a
    # value that was finite.
    arr = narrowed(_as_numeric_array(value, name), np.float32, name)
    if arr.ndim == 0:  # ascontiguousarray makes a scalar (1,): radii=0.5 passed for one surfel
        shape = "(M, 3)" if width else "(M,)"
        raise ValueError(f"{name} must have shape {shape}, got a scalar")
    arr = np.ascontiguousarray(arr)
    expected = (-1, width) if width else (-1,)
    if arr.ndim != len(expected) or (width and arr.shape[1] != width):
        shape = "(M, 3)" if width else "(M,)"
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


# Normals whose length is within this of 1 are accepted (and rescaled to unit length when
# they are more than _UNIT_EXACT off): a float64 -> float32 round trip or a user's own
# normalisation in float32 stays far inside it; a zero or a length-2 normal does not.
_UNIT_TOLERANCE = 1e-3
_UNIT_EXACT = 1e-6
# Surfels.transform applies the pose as given: it must be rigid to this (float64 round-off).
_RIGID_TOLERANCE = 1e-6


def _unit_normals(normals: np.ndarray) -> np.ndarray:
    """``normals`` (finite, (M, 3) float32) checked to be unit vectors, nearly-unit rows
    rescaled; ValueError naming normals otherwise."""
    length = np.linalg.norm(normals.astype(np.float64), axis=1)
    off = np.abs(length - 1.0)
    bad = np.flatnonzero(off > _UNIT_TOLERANCE)
    if len(bad):
        raise ValueError(
            f"normals must be unit vectors: {len(bad)} of {len(normals)} rows are not (row "
            f"{bad[0]} has length {length[bad[0]]:.6g}; zero normals are refused, others must be "
            f"within {_UNIT_TOLERANCE:g} of length 1)"
        )
    rescale = off > _UNIT_EXACT
    if np.any(rescale):
        normals = normals.copy()
        normals[rescale] = (normals[rescale] / length[rescale, None]).astype(np.float32)
    return normals


@dataclass(eq=False, frozen=True)
class Surfels:
    """A set of M surfels. All arrays are C-contiguous and share the first dimension.

    Attributes
    ----------
    positions : (M, 3) float32
        Surfel centres (voxel centroids), metres, in the input frame.
    normals : (M, 3) float32
        Unit normals, oriented toward the sensor. The constructor refuses zero or non-unit
        normals and rescales those within 1e-3 of unit length.
    radii : (M,) float32
        Uncertainty radius ``eps`` in [0, 1] (0: certain, 1: no information).
    intensity : (M,) float32 or None
        Mean raw intensity of the points in each voxel (None when the input had none).
    valid : (M,) bool
        False where the neighbourhood did not define a plane (fewer than 3 distinct points or
        collinear); those surfels carry the fallback normal "toward the sensor".
    timings : dict
        Seconds per pipeline stage (empty when built by hand).
    num_input, num_skipped : int
        Input rows seen and rows skipped (NaN/Inf, (0, 0, 0) placeholders).

    A Surfels is frozen: its fields cannot be reassigned (a shorter ``positions`` set by hand
    broke every call downstream). Derive new sets with :meth:`select`, :meth:`transform` or
    ``dataclasses.replace(s, radii=...)``, which checks every field again.
    """

    positions: np.ndarray
    normals: np.ndarray
    radii: np.ndarray
    intensity: np.ndarray | None = None
    valid: np.ndarray | None = None
    timings: dict[str, float] = field(default_factory=dict)
    num_input: int = 0
    num_skipped: int = 0

    def __post_init__(self) -> None:
        # Frozen: the checked arrays are stored through object.__setattr__, once.
        def put(name: str, value: object) -> None:
            object.__setattr__(self, name, value)

        put("positions", _float32_rows(self.positions, "positions", 3))
        m = len(self.positions)
        put("normals", _float32_rows(self.normals, "normals", 3))
        put("radii", _float32_rows(self.radii, "radii", None))
        if self.intensity is not None:
            put("intensity", _float32_rows(self.intensity, "intensity", None))
        if self.valid is None:
            put("valid", np.ones(m, dtype=bool))
        no_masked_entries(self.valid, "valid", "every surfel needs its flag")
        try:
            valid = np.asarray(self.valid)
        except ValueError:  # ragged: NumPy's "inhomogeneous shape", no name
            raise TypeError("valid must be a boolean (or 0/1) array") from None
        if valid.dtype.kind in "iu" and np.all((valid == 0) | (valid == 1)):
            valid = valid.astype(bool)  # a 0/1 mask
        if valid.dtype != bool:  # strings, NaN and 0.5 were all cast to True
            raise TypeError(f"valid must be a boolean (or 0/1) array, got dtype {valid.dtype}")
        if valid.ndim != 1:
            raise ValueError(f"valid must have shape ({m},), got {valid.shape}")
        put("valid", np.ascontiguousarray(valid))
        for name in ("normals", "radii", "intensity", "valid"):
            arr = getattr(self, name)
            if arr is not None and len(arr) != m:
                raise ValueError(f"{name} has {len(arr)} rows, positions has {m}")
        for name in ("positions", "normals", "radii", "intensity"):
            arr = getattr(self, name)
            if arr is not None and not np.all(np.isfinite(arr)):
                rows = int(np.count_nonzero(~np.isfinite(arr).reshape(m, -1).all(axis=1)))
                raise ValueError(f"{name} must be finite ({rows} of {m} rows are not)")
        if m and (self.radii.min() < 0.0 or self.radii.max() > 1.0):
            raise ValueError("radii must lie in [0, 1]")
        put("normals", _unit_normals(self.normals))
        if not isinstance(self.timings, dict):
            raise TypeError(f"timings must be a dict, got {type(self.timings).__name__}")
        put("num_input", integer(self.num_input, "num_input", 0))
        put("num_skipped", integer(self.num_skipped, "num_skipped", 0))

    def __len__(self) -> int:
        return len(self.positions)

    @classmethod
    def _trusted(
        cls,
        positions: np.ndarray,
        normals: np.ndarray,
        radii: np.ndarray,
        intensity: np.ndarray | None,
        valid: np.ndarray,
        timings: dict[str, float],
        num_input: int,
        num_skipped: int,
    ) -> Surfels:
        """Wrap arrays that already satisfy every invariant (the core's outputs, rows of a
        valid Surfels) without re-checking them: the checks cost ~1% of a make_surfels call."""
        out = cls.__new__(cls)
        out.__dict__.update(
            positions=positions,
            normals=normals,
            radii=radii,
            intensity=intensity,
            valid=valid,
            timings=timings,
            num_input=num_input,
            num_skipped=num_skipped,
        )
        return out

    def __repr__(self) -> str:
        return f"Surfels(M={len(self)}, valid={int(self.valid.sum())})"

    @property
    def weights(self) -> np.ndarray:
        """Confidence ``1 - radii`` in [0, 1], (M,) float32."""
        return 1.0 - self.radii

    @property
    def valid_weights(self) -> np.ndarray:
        """:attr:`weights`, and 0 for invalid surfels (no plane fitted: their normal is a
        fallback and must not count), (M,) float32."""
        return np.where(self.valid, self.weights, np.float32(0.0))

    def select(self, index: np.ndarray) -> Surfels:
        """A new Surfels with the rows picked by a 1-D integer index or an (M,) boolean mask.

        Raises
        ------
        TypeError
            ``index`` holds neither integers nor booleans.
        ValueError
            ``index`` is not 1-D (a scalar picked a row's three coordinates as three
            "surfels"), or a mask of the wrong length.
        IndexError
            An integer outside [-M, M).
        """
        try:
            index = np.asarray(index)
        except ValueError:  # ragged
            raise ValueError("index must be a 1-D integer index or boolean mask") from None
        if index.ndim != 1:
            raise ValueError(f"index must be 1-D (an integer index or a mask), got {index.shape}")
        if index.size == 0:
            index = index.astype(np.intp)  # [] is float64 to NumPy
        if index.dtype == bool:
            if index.shape != (len(self),):
                raise ValueError(f"boolean index has shape {index.shape}, expected ({len(self)},)")
        elif index.dtype.kind not in "iu":
            raise TypeError(f"index must hold integers or booleans, got {index.dtype}")
        elif len(index) and not -len(self) <= int(index.min()) <= int(index.max()) < len(self):
            raise IndexError(f"index holds rows outside [-{len(self)}, {len(self)})")
        return Surfels._trusted(
            np.ascontiguousarray(self.positions[index]),
            np.ascontiguousarray(self.normals[index]),
            np.ascontiguousarray(self.radii[index]),
            None if self.intensity is None else np.ascontiguousarray(self.intensity[index]),
            np.ascontiguousarray(self.valid[index]),
            dict(self.timings),
            self.num_input,
            self.num_skipped,
        )

    def transform(self, T: np.ndarray) -> Surfels:
        """Apply a rigid 4x4 pose: positions -> R p + t, normals -> R n; radii are kept.

        Raises
        ------
        ValueError
            ``T`` is not a finite rigid pose (R^T R = I, det R = +1, last row 0 0 0 1, within
            1e-6): a scale or shear would make the normals non-unit; or it moves positions
            beyond float32's range.
        """
        from ._make import _warn_if_far

        T = rigid_pose(T, "T", _RIGID_TOLERANCE)
        R, t = T[:3, :3], T[:3, 3]
        moved = self.positions.astype(np.float64) @ R.T + t
        # As make_surfels does: a pose into UTM-sized coordinates rounds the moved positions to
        # float32's spacing there (0.3 m of a 1e7 m shift was lost without a word); beyond
        # float32's range they would be Inf, blamed on "positions" by the constructor.
        _warn_if_far(
            moved,
            "Surfels.transform",
            "T: moves positions beyond the float32 range (|p| > 3.4e38), where surfel "
            "positions cannot be stored",
        )
        return Surfels(
            moved,
            self.normals.astype(np.float64) @ R.T,
            self.radii,
            self.intensity,
            self.valid,
            dict(self.timings),
            self.num_input,
            self.num_skipped,
        )

    def to_open3d(self) -> open3d.geometry.PointCloud:
        """The surfels as an ``open3d.geometry.PointCloud``: positions as its points and normals as
        its normals (float64, copies), one per surfel in order, so that ``radii[i]`` and
        ``valid[i]`` describe point ``i``. For Open3D's viewer and registration::

            open3d.visualization.draw_geometries([surfels.to_open3d()])
        """
        from .._extras import require

        require("open3d", feature="Surfels.to_open3d")
        import open3d

        cloud = open3d.geometry.PointCloud(
            open3d.utility.Vector3dVector(self.positions.astype(np.float64))
        )
        cloud.normals = open3d.utility.Vector3dVector(self.normals.astype(np.float64))
        return cloud

    def to_torch(self) -> dict[str, torch.Tensor]:
        """The arrays as CPU tensors sharing memory with NumPy (no copy), except read-only ones.

        Returns a dict with "positions" (M, 3), "normals" (M, 3), "radii" (M,), "weights" (M,)
        and "valid" (M,) tensors. A read-only array (a :class:`PreparedTarget`'s surfels, whose
        kd-tree indexes them) is copied: torch has no read-only tensors, and an in-place edit of
        a shared one moved the positions under the tree, which then answered for the old ones.
        """
        import torch

        def tensor(arr: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(arr if arr.flags.writeable else arr.copy())

        return {
            "positions": tensor(self.positions),
            "normals": tensor(self.normals),
            "radii": tensor(self.radii),
            "weights": tensor(self.weights),
            "valid": tensor(self.valid),
        }
