"""Odd but plausible inputs to the public search stages and the free-space check: a rotation
grid of a step finer than a nanodegree, a sweep over the normal agreement's concentration, and
coordinates whose squares overflow float64. Each used to cost far more than it asked for (a
grid of rotations outside its ball, memory never given back) or raise NumPy's warning naming
nothing."""

from __future__ import annotations

import tracemalloc
import warnings

import numpy as np
import pytest

import surfelcore
from surfelcore.config import REGISTER_DEFAULTS, RegisterConfig
from surfelcore.data._synthetic import synthetic_scan
from surfelcore.registration import FreeSpace, PoseVerifier, local_rotations, normal_agreement


def angles_deg(rotations: np.ndarray) -> np.ndarray:
    cos = (np.trace(rotations, axis1=1, axis2=2) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_a_step_finer_than_a_nanodegree_keeps_the_grid_in_its_ball():
    """The grid's fixed 1e-9 degree slack outgrew such steps, which the size check (radius /
    step) does not see: (0, 1e-10) gave 645 rotations around the identity, (0, 1e-11) 535,339
    in 20 s, (0, 1e-12) asked for 7.5 GB."""
    assert len(local_rotations(0.0, 1e-10)) == 1  # the ball of radius 0: the identity alone
    assert len(local_rotations(0.0, 1e-12)) == 1
    tiny = local_rotations(1e-11, 1e-11)  # the identity and a step along each axis either way
    assert len(tiny) == 7
    assert angles_deg(tiny).max() <= 1e-11 * (1 + 1e-6)
    # Steps the old slack fitted keep their grids.
    assert len(local_rotations(30.0, 15.0)) == 33
    assert len(local_rotations(REGISTER_DEFAULTS.search_radius_deg, 15.0)) == 56
    assert len(local_rotations(0.3, 0.1)) == 123


def test_the_grid_size_check_counts_the_cube_local_rotations_builds():
    """search_grid_size counted 2 floor(radius / step) + 1 points an axis, but an axis runs from
    -radius in steps of step: 37.5 / 15 builds 6 points an axis (216 in the cube), not 5 (125),
    so the size cap let through grids up to 1.7x its bound."""
    from surfelcore.config import grid_slack, search_grid_size

    for radius, step in [(37.5, 15.0), (30.0, 15.0), (10.0, 1.0), (0.3, 0.1), (1.0, 3.0), (0, 1)]:
        axis = np.arange(-radius, radius + grid_slack(step), step)
        assert search_grid_size(radius, step, "x") == len(axis) ** 3, (radius, step)
    assert search_grid_size(37.5, 15.0, "x") == 216
    # 10.5 steps a radius builds 22 points an axis, 10,648 > 21^3: refused, as 11 steps was.
    with pytest.raises(ValueError, match=r"grid of 1.065e\+04 rotations per hypothesis"):
        search_grid_size(10.5, 1.0, "x")


def test_the_default_grid_has_no_zero_point_and_the_identity_takes_the_nearest_ones_place():
    """What RegisterConfig's 37.5 / 15 searches (its docstring said 81 rotations): the points
    +-7.5 and +-22.5 degrees an axis inside the ball, the identity in place of the first."""
    grid = local_rotations(REGISTER_DEFAULTS.search_radius_deg, REGISTER_DEFAULTS.search_step_deg)
    assert len(grid) == 56
    np.testing.assert_array_equal(grid[0], np.eye(3))
    angles = angles_deg(grid[1:])
    # The seven other corners of the innermost cube (|w| = 7.5 sqrt 3 = 13.0 degrees) come next.
    np.testing.assert_allclose(angles[:7], 7.5 * np.sqrt(3), atol=1e-9)
    assert angles[7] > 20.0


def test_a_sweep_over_agreement_kappa_does_not_keep_every_smoothing():
    """Each (kappa, bins) kept its (cells, cells) smoothing for the life of the process: 2 MB
    at the default 512 cells, 128 MB at the 4,096 RegisterConfig allows (12 kappas: 1.7 GB)."""
    s = surfelcore.make_surfels(synthetic_scan(seed=0, azimuth_steps=128))
    turn = np.eye(3)[None]
    configs = [RegisterConfig(agreement_kappa=k) for k in np.linspace(3.0, 47.0, 16)]
    first = normal_agreement(s, s, turn, configs[0])
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for config in configs[1:]:
            normal_agreement(s, s, turn, config)
        kept = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert kept < 12e6, f"{kept / 1e6:.1f} MB kept by 15 smoothings of 2 MB"
    # The first one, rebuilt, scores as it did.
    np.testing.assert_array_equal(normal_agreement(s, s, turn, configs[0]), first)


def test_coordinates_past_a_float64_square_are_far_without_a_warning():
    """Ranges past ~1e154 m overflowed the squared norm: right answers, with NumPy's "overflow
    encountered in multiply" RuntimeWarning (an error under -W error) naming nothing."""
    g = np.arange(-3.0, 3.05, 0.1)
    y, z = np.meshgrid(g, g)
    wall = np.column_stack([np.full(y.size, 10.0), y.ravel(), z.ravel()])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        space = FreeSpace(np.vstack([wall, [[1e200, 0.0, 0.0]]]), bin_deg=1.0)
        far = space.seen_through([[5.0, 0.0, 0.0], [1e200, 1e200, 0.0]], 0.5, 0.02)
        np.testing.assert_array_equal(far, [True, False])  # beyond every surfel: not seen
        s = surfelcore.make_surfels(np.random.default_rng(0).uniform(-5, 5, (500, 3)))
        verifier = PoseVerifier(s, s, REGISTER_DEFAULTS)
        away = np.eye(4)
        away[0, 3] = 1e200  # every surfel out of the other scan's range: nothing contradicts
        assert verifier.contradiction(away) == 0.0
        assert verifier.score(0.4, away) == 0.4
