"""make_surfels and make_surfels_from_depth on odd arguments at the edge of their ranges.

A voxel_size beyond float32's range (7e38 m, 1e300 m) is positive and finite, so it passes the
argument check, but the voxel grid's local coordinates then overflow float32 in the core, whose
neighbour search said "points: every coordinate must be finite" (make_surfels_from_depth: "depth
(back-projected ...): points: ..."), blaming input that was finite. The error names voxel_size,
and comes from the core itself (Python used to rewrite the core's message by matching it).
"""

from __future__ import annotations

import numpy as np
import pytest

import surfelcore
from surfelcore import _core


@pytest.mark.parametrize("voxel_size", [7e38, 1e39, 1e300])
def test_a_voxel_size_beyond_float32_names_voxel_size_not_the_points(voxel_size):
    rng = np.random.default_rng(0)
    points = rng.uniform(5.0, 15.0, (500, 3))  # one voxel's side of the origin on every axis
    with pytest.raises(ValueError, match=r"^voxel_size \(.* m\) is too large"):
        surfelcore.make_surfels(points, voxel_size=voxel_size, k=3)

    depth = np.full((24, 32), 2.0)
    K = np.array([[30.0, 0.0, 16.0], [0.0, 30.0, 12.0], [0.0, 0.0, 1.0]])
    with pytest.raises(ValueError, match=r"^voxel_size \(.* m\) is too large"):
        surfelcore.make_surfels_from_depth(depth, K, voxel_size=voxel_size, k=3)

    # Non-finite points are still skipped, and all of them still named as the points' fault.
    with pytest.raises(ValueError, match="points: no valid point"):
        surfelcore.make_surfels(np.full((10, 3), np.nan), k=3)


def _too_large(voxel_size: float) -> str:
    return (
        f"voxel_size ({voxel_size:g} m) is too large: the voxel grid's local coordinates overflow "
        "float32 (the neighbour search takes voxel_size up to 2e17 m)"
    )


@pytest.mark.parametrize("voxel_size", [7e38, 1e300])
def test_the_core_itself_names_voxel_size_and_the_message_comes_through(voxel_size):
    points = np.random.default_rng(1).uniform(5.0, 15.0, (200, 3))
    # The binding alone, with no Python layer to reword its message.
    with pytest.raises(ValueError) as core:
        _core.make_surfels(
            points, None, voxel_size, 3, 0, 0, (0.0, 0.0, 0.0), np.zeros((0, 3)), np.zeros(0),
            0.1, 100.0, "density", 1.0, 0.0, 1,
        )  # fmt: skip
    assert str(core.value) == _too_large(voxel_size)

    with pytest.raises(ValueError) as public:
        surfelcore.make_surfels(points, voxel_size=voxel_size, k=3)
    assert str(public.value) == _too_large(voxel_size)

    depth = np.full((24, 32), 2.0)
    K = np.array([[30.0, 0.0, 16.0], [0.0, 30.0, 12.0], [0.0, 0.0, 1.0]])
    with pytest.raises(ValueError) as from_depth:
        surfelcore.make_surfels_from_depth(depth, K, voxel_size=voxel_size, k=3)
    assert str(from_depth.value) == _too_large(voxel_size)


@pytest.mark.parametrize("m", [1, 2])
def test_a_scalar_radius_is_refused_for_one_surfel_as_for_two(m):
    """np.ascontiguousarray made a scalar radius (1,): radii=0.5 passed for one surfel (and
    valid=True was refused), while for two it was "radii has 1 rows"."""
    positions, normals = np.zeros((m, 3)), np.tile([0.0, 0.0, 1.0], (m, 1))
    for name, kwargs in (("radii", {"radii": 0.5}), ("intensity", {"intensity": 7.0})):
        kwargs = {"radii": np.full(m, 0.5), **kwargs}
        with pytest.raises(ValueError, match=rf"{name} must have shape \(M,\), got a scalar"):
            surfelcore.Surfels(positions, normals, **kwargs)
    assert len(surfelcore.Surfels(positions, normals, np.full(m, 0.5))) == m
