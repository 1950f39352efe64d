"""Free-space verification: a pose is wrong where it puts one scan's surfels in space the other
scan's sensor saw through.

The refinement's fitness (the share of source surfels near a target surfel) cannot tell a
corridor or a street from itself shifted along its axis or turned by 180 degrees: walls stay
walls. Worse, each scan covers the space near its own sensor best, so the pose that puts the
two sensors together overlaps more than the true one. What breaks the tie is what the sensors
did *not* see: under a wrong pose a wall of the source lands where the target's rays passed
through a doorway, a car of the target stands where the source saw open road. Each scan's
sensor sits at its frame's origin (the same assumption as the correlation's box, see
``correlation_peaks``), so the nearest surfel per direction bin from the origin is where its
rays stopped; a surfel of the other scan clearly nearer than that, in that bin, contradicts
the pose. Bins without surfels (sky, beyond the range) contradict nothing.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import MIN_VISIBILITY_BIN_DEG, RegisterConfig
from ..geometry import ROTATION_ATOL
from ..surfels._surfels import Surfels
from ..surfels._validation import _as_numeric_array, finite_xyz, number_in, rigid_pose
from ._hypotheses import coarse_subset
from ._search import checked_config, checked_surfels

__all__ = ["FreeSpace", "PoseVerifier"]


class FreeSpace:
    """Per direction bin from a scan's sensor (its frame's origin), the range of the nearest
    surfel: what the sensor saw through on its way there.

    Parameters
    ----------
    positions : (N, 3) array_like
        The scan's surfel positions in its sensor frame (metres); rows holding NaN or Inf are
        no surfel and are left out.
    bin_deg : float
        Azimuth and elevation step of the bins (degrees), finite and at least
        :data:`surfelcore.config.MIN_VISIBILITY_BIN_DEG` (0.25).
    """

    def __init__(self, positions: np.ndarray, bin_deg: float) -> None:
        # Checked here, as RegisterConfig checks visibility_bin_deg: 0 was a ZeroDivisionError,
        # 0.01 asked for 5 GB of bins, a negative step gave bins of nothing; a transposed (3, N)
        # array passed as three points and a NaN row spoilt the bin it wrapped into.
        bin_deg = number_in(bin_deg, "bin_deg", MIN_VISIBILITY_BIN_DEG)
        xyz = np.asarray(finite_xyz(positions, "positions"), dtype=np.float64)
        self._step = math.radians(bin_deg)
        self._azimuths = math.ceil(2 * math.pi / self._step)
        self._elevations = math.ceil(math.pi / self._step) + 1
        ranges, bins = self._locate(xyz)
        self._nearest = np.full(self._azimuths * self._elevations, np.inf)
        np.minimum.at(self._nearest, bins, ranges)

    def _locate(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(range, bin index) of every point."""
        # A coordinate past ~1e154 m overflows the squared norm to an infinite range: beyond
        # every surfel (nothing seen through) and, as a surfel, no bound; NumPy's "overflow
        # encountered in multiply" RuntimeWarning said nothing more (a 1e200 m shift as well).
        with np.errstate(over="ignore"):
            r = np.linalg.norm(xyz, axis=1)
        azimuth = np.arctan2(xyz[:, 1], xyz[:, 0]) + math.pi  # [0, 2 pi]
        elevation = np.arcsin(np.clip(xyz[:, 2] / np.maximum(r, 1e-12), -1.0, 1.0)) + math.pi / 2
        ia = np.minimum((azimuth / self._step).astype(np.int64), self._azimuths - 1)
        ie = np.minimum((elevation / self._step).astype(np.int64), self._elevations - 1)
        return r, ia * self._elevations + ie

    def seen_through(self, points: np.ndarray, margin: float, margin_ratio: float) -> np.ndarray:
        """Which ``points`` (this scan's frame, (N, 3), finite) lie nearer than the nearest
        surfel in their bin by more than ``margin + margin_ratio * that range`` (a bool mask);
        ``margin >= 0`` metres, ``margin_ratio`` in [0, 1)."""
        # One answer per point: a NaN row cannot be left out (it was put in some wrapped bin).
        given = _as_numeric_array(points, "points")  # an Open3D cloud or a masked array too
        xyz, rows = finite_xyz(given, "points"), len(given)
        if len(xyz) != rows:
            raise ValueError(
                f"points must be finite: {rows - len(xyz)} of {rows} rows hold NaN or Inf"
            )
        margin = number_in(margin, "margin", 0.0)
        margin_ratio = number_in(margin_ratio, "margin_ratio", 0.0, 1.0, high_included=False)
        return self._seen_through(np.asarray(xyz, dtype=np.float64), margin, margin_ratio)

    def _seen_through(self, xyz: np.ndarray, margin: float, margin_ratio: float) -> np.ndarray:
        """:meth:`seen_through` of checked float64 points and margins."""
        ranges, bins = self._locate(xyz)
        nearest = self._nearest[bins]
        seen = np.isfinite(nearest)  # an empty bin (sky, out of range) contradicts nothing
        bound = np.where(seen, nearest, 0.0) * (1.0 - margin_ratio) - margin
        return seen & (ranges < bound)


class PoseVerifier:
    """Scores refined poses for :func:`surfelcore.register`: their fitness minus
    ``config.visibility_weight`` times their free-space contradiction (the share of each scan's
    surfels the pose puts where the other scan's sensor saw through, averaged over both
    directions). A weight of 0 scores by fitness alone. The two direction images are built on
    the first score that needs them (``search="never"`` never asks for one).

    Parameters
    ----------
    source, target : Surfels
        In their sensor frames (the origin is the sensor).
    config : RegisterConfig
        ``visibility_*`` fields; each scan's first-pass subset (``coarse_surfels`` of them on
        an even stride, ``register``'s ``_hypotheses.coarse_subset``) is checked.
    """

    def __init__(self, source: Surfels, target: Surfels, config: RegisterConfig) -> None:
        config = checked_config(config, default=None)  # required here
        self.weight = float(config.visibility_weight)
        self._clouds = (checked_surfels(source, "source"), checked_surfels(target, "target"))
        for name, cloud in zip(("source", "target"), self._clouds, strict=True):
            if len(cloud) == 0:  # its share of contradicting surfels was 0 / 0: a NaN score
                raise ValueError(f"{name} must contain at least one surfel")
        self._config = config
        self._built: tuple[FreeSpace, FreeSpace, np.ndarray, np.ndarray] | None = None

    def _views(self) -> tuple[FreeSpace, FreeSpace, np.ndarray, np.ndarray]:
        """(source's free space, target's, the checked source surfels, the target's)."""
        if self._built is None:
            (source, target), config = self._clouds, self._config
            self._built = (
                FreeSpace(source.positions, config.visibility_bin_deg),
                FreeSpace(target.positions, config.visibility_bin_deg),
                *(coarse_subset(c, config)[0].positions.astype(np.float64) for c in self._clouds),
            )
        return self._built

    def contradiction(self, pose: np.ndarray) -> float:
        """Mean over both directions of the share of a scan's checked surfels that ``pose``
        (``p_target = T @ p_source``) puts in the other scan's seen free space, in [0, 1]."""
        T = rigid_pose(pose, "pose", ROTATION_ATOL)  # a scaled or NaN pose scored as a pose
        source_space, target_space, source, target = self._views()
        margin = (self._config.visibility_margin, self._config.visibility_margin_ratio)
        R, t = T[:3, :3], T[:3, 3]
        into_target = source @ R.T + t
        into_source = (target - t) @ R  # R^T (q - t), row-wise
        return 0.5 * float(
            target_space._seen_through(into_target, *margin).mean()
            + source_space._seen_through(into_source, *margin).mean()
        )

    def score(self, fitness: float, pose: np.ndarray) -> float:
        """``fitness - weight * contradiction(pose)``: higher is better. ``fitness`` in [0, 1]
        (a refinement's inlier share), ``pose`` rigid."""
        fitness = number_in(fitness, "fitness", 0.0, 1.0)
        if self.weight == 0.0:
            rigid_pose(pose, "pose", ROTATION_ATOL)
            return fitness
        return fitness - self.weight * self.contradiction(pose)
