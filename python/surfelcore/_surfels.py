"""The Surfels container: positions, normals and uncertainty radii as float32 arrays."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch


def _float32_rows(value: object, name: str, width: int | None) -> np.ndarray:
    arr = np.ascontiguousarray(value, dtype=np.float32)
    expected = (-1, width) if width else (-1,)
    if arr.ndim != len(expected) or (width and arr.shape[1] != width):
        shape = "(M, 3)" if width else "(M,)"
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


@dataclass(eq=False)
class Surfels:
    """A set of M surfels. All arrays are C-contiguous and share the first dimension.

    Attributes
    ----------
    positions : (M, 3) float32
        Surfel centres (voxel centroids), metres, in the input frame.
    normals : (M, 3) float32
        Unit normals, oriented toward the sensor.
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
        self.positions = _float32_rows(self.positions, "positions", 3)
        m = len(self.positions)
        self.normals = _float32_rows(self.normals, "normals", 3)
        self.radii = _float32_rows(self.radii, "radii", None)
        if self.intensity is not None:
            self.intensity = _float32_rows(self.intensity, "intensity", None)
        if self.valid is None:
            self.valid = np.ones(m, dtype=bool)
        self.valid = np.ascontiguousarray(self.valid, dtype=bool)
        for name in ("normals", "radii", "intensity", "valid"):
            arr = getattr(self, name)
            if arr is not None and len(arr) != m:
                raise ValueError(f"{name} has {len(arr)} rows, positions has {m}")
        if not (np.all(np.isfinite(self.positions)) and np.all(np.isfinite(self.normals))):
            raise ValueError("positions and normals must be finite")
        if m and (
            np.nanmin(self.radii) < 0.0
            or np.nanmax(self.radii) > 1.0
            or not np.all(np.isfinite(self.radii))
        ):
            raise ValueError("radii must lie in [0, 1]")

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
        """A new Surfels with the rows picked by an index or boolean mask."""
        index = np.asarray(index)
        if index.dtype == bool and index.shape != (len(self),):
            raise IndexError(f"boolean index has shape {index.shape}, expected ({len(self)},)")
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
        """Apply a rigid 4x4 pose: positions -> R p + t, normals -> R n; radii are kept."""
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"T must be a 4x4 matrix, got shape {T.shape}")
        R, t = T[:3, :3], T[:3, 3]
        return Surfels(
            self.positions.astype(np.float64) @ R.T + t,
            self.normals.astype(np.float64) @ R.T,
            self.radii,
            self.intensity,
            self.valid,
            dict(self.timings),
            self.num_input,
            self.num_skipped,
        )

    def to_torch(self) -> dict[str, torch.Tensor]:
        """The arrays as CPU tensors sharing memory with NumPy (no copy).

        Returns a dict with "positions" (M, 3), "normals" (M, 3), "radii" (M,), "weights" (M,)
        and "valid" (M,) tensors.
        """
        import torch

        return {
            "positions": torch.from_numpy(self.positions),
            "normals": torch.from_numpy(self.normals),
            "radii": torch.from_numpy(self.radii),
            "weights": torch.from_numpy(self.weights),
            "valid": torch.from_numpy(self.valid),
        }
