"""The one place where surfelcore's defaults live.

Every public function takes its defaults from these frozen dataclasses; the C++ core receives
explicit values and has no defaults of its own. ``surfelcore config`` prints them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class SurfelConfig:
    """Defaults of :func:`surfelcore.make_surfels` (LiDAR scale, metres)."""

    voxel_size: float = 0.3
    """Edge of the downsampling voxel grid (m)."""
    k: int = 16
    """Neighbours per surfel for the PCA normal (the surfel itself included)."""
    min_range: float = 1.0
    """Depths below this clamp the inverse depth: rho_hat <= 1 / min_range (m)."""
    max_range: float = 120.0
    """Depths above this clamp the inverse depth: rho_hat >= 1 / max_range (m)."""
    radius_mode: str = "perspective"
    """"perspective" (the paper's equations 1-3) or "density" (local point spacing)."""
    density_scale: float = 4.0
    """Density mode: eps = min(1, mean neighbour spacing / (density_scale * voxel_size))."""
    ring_cameras: int = 4
    """Default virtual cameras for a 360-degree LiDAR: a horizontal ring of this many."""
    ring_fov_deg: float = 120.0
    """Full cone opening angle of each ring camera (degrees)."""
    seed: int = 0
    """Seed of the farthest-point sampling start point."""


@dataclass(frozen=True)
class DepthConfig:
    """Defaults of :func:`surfelcore.make_surfels_from_depth` (indoor RGB-D scale, metres)."""

    voxel_size: float = 0.03
    k: int = 16
    min_range: float = 0.2
    max_range: float = 10.0


SURFEL_DEFAULTS = SurfelConfig()
DEPTH_DEFAULTS = DepthConfig()


def as_dict() -> dict[str, dict[str, object]]:
    """All defaults as nested plain dicts (what ``surfelcore config`` prints)."""
    return {
        "make_surfels": asdict(SURFEL_DEFAULTS),
        "make_surfels_from_depth": asdict(DEPTH_DEFAULTS),
    }
