"""Odd arguments to the simulator's public API: each named, never silent garbage.

A sensor mounted out of reach of the scene, a trajectory swaying by NaN and a drawn pair gap
blamed on the wrong argument: each was accepted (or misreported) before.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from surfelcore.sim import HDL64E, Mount, Trajectory, make_pair

COARSE = HDL64E.replace(azimuth_step_deg=2.0)


def test_a_sensor_mounted_higher_than_a_mount_may_be_is_refused():
    """mount_height=173 (centimetres for metres) was accepted, and every scan of the "vehicle"
    mount, which takes the sensor's height, came out empty; Mount(height=173) was refused."""
    with pytest.raises(ValueError, match="mount_height must be at most 100 m, got 173"):
        COARSE.replace(mount_height=173.0)
    with pytest.raises(ValueError, match="height must be in"):
        Mount("x", height=173.0)  # the mount's own bound, the same 100 m
    assert COARSE.replace(mount_height=100.0).mount_height == 100.0
    assert HDL64E.mount_height == 1.73


def test_a_gap_drawn_up_to_max_distance_names_max_distance():
    """max_distance=1e6 on a 199 m path said "min_distance (10.0 m) is too long", naming the
    argument the caller had left at its default."""
    with pytest.raises(ValueError, match=r"max_distance \(1000000.0 m\) is too long for a"):
        make_pair(0, COARSE, max_distance=1e6)
    with pytest.raises(ValueError, match=r"min_distance \(500.0 m\) is too long for a"):
        make_pair(0, COARSE, min_distance=500.0, max_distance=600.0)  # min_distance it is


def _line() -> tuple[np.ndarray, object]:
    xy = np.column_stack([np.linspace(0.0, 10.0, 50), np.zeros(50)])
    return xy, lambda x, y: np.zeros_like(np.asarray(x, dtype=np.float64))


@pytest.mark.parametrize(
    ("change", "error", "words"),
    [
        ({"sway_deg": (math.nan, 0.0)}, ValueError, "sway_deg must be finite"),  # NaN poses
        ({"sway_phase": (math.inf, 0.0)}, ValueError, "sway_phase must be finite"),  # NaN too
        ({"sway_deg": 5.0}, ValueError, r"sway_deg must be two numbers .* shape \(\)"),  # Index
        ({"sway_deg": (1.0, 2.0, 3.0)}, ValueError, "sway_deg must be two numbers"),  # dropped
        ({"sway_deg": "ab"}, TypeError, "sway_deg must be two numbers"),  # "could not convert"
        ({"sway_wavelength": "1"}, TypeError, "sway_wavelength must be a number"),
    ],
)
def test_trajectory_sway_is_checked_by_name(change, error, words):
    xy, ground = _line()
    with pytest.raises(error, match=words):
        Trajectory(xy, ground, **change)


def test_a_valid_sway_gives_finite_rigid_poses():
    xy, ground = _line()
    T = Trajectory(xy, ground, sway_deg=[0.2, np.float32(0.1)], sway_phase=(1, 2)).pose(3.0)
    assert np.all(np.isfinite(T))
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
