"""Odd arguments to the simulator's public API: each named, never silent garbage.

A sensor mounted out of reach of the scene, a trajectory swaying by NaN and a drawn pair gap
blamed on the wrong argument: each was accepted (or misreported) before.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from surfelcore.sim import (
    HDL64E,
    MixedDistribution,
    Mount,
    Trajectory,
    draw_pair_options,
    make_pair,
    simulate_pair,
)
from surfelcore.sim._lidar import _sector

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


@pytest.mark.parametrize(
    ("scenes", "error", "words"),
    [
        (["street"], TypeError, "scenes must be a dict mapping names to weights, got list"),
        ({"street": "1"}, TypeError, r"scenes\['street'\] must be a number, got str"),
        ({"street": None}, TypeError, r"scenes\['street'\] must be a number, got NoneType"),
        ({"street": True}, TypeError, r"scenes\['street'\] must be a number, got bool"),
        ({"street": 10**400}, ValueError, r"scenes\['street'\] must be a non-negative finite"),
        ({"street": 1.0, "park": -1.0}, ValueError, r"scenes\['park'\] must be a non-negative"),
    ],
)
def test_mixed_distribution_weights_are_checked_by_key(scenes, error, words):
    """A list was a bare AttributeError, "1", None and 10**400 NumPy's unnamed "ufunc
    'isfinite' not supported", and True was taken as a weight of 1."""
    with pytest.raises(error, match=words):
        MixedDistribution(scenes=scenes)
    # Ints, NumPy scalars and Fractions are numbers: normalised as before.
    d = MixedDistribution(scenes={"street": 1, "park": np.float64(2.0), "hall": Fraction(1)})
    assert d.scenes == {"street": 0.25, "park": 0.5, "hall": 0.25}


@pytest.mark.parametrize(
    ("min_overlap", "error", "words"),
    [
        ("0.1", TypeError, "min_overlap must be a number, got str"),  # taken as 0.1
        (True, TypeError, "min_overlap must be a number, got bool"),  # "overlap >= True"
        ("a", TypeError, "min_overlap must be a number, got str"),  # float()'s error
        ([0.1], TypeError, "min_overlap must be a number, got list"),
        (math.nan, ValueError, r"min_overlap must be a finite number in \[0, 1\]"),
        (1.5, ValueError, r"min_overlap must be a finite number in \[0, 1\]"),
    ],
)
def test_min_overlap_is_checked_by_name_before_any_scan(monkeypatch, min_overlap, error, words):
    import surfelcore.sim._pairs as pairs

    def no_scene(*args, **kwargs):
        raise AssertionError("a scene was built before min_overlap was checked")

    monkeypatch.setattr(pairs, "cached_scene", no_scene)
    with pytest.raises(error, match=words):
        simulate_pair(0, COARSE, min_overlap=min_overlap)


@pytest.mark.parametrize(
    ("change", "error", "words"),
    [
        ({"max_range": 10**400}, ValueError, "max_range must be positive and finite, got inf"),
        ({"falloff_range": -(2**70)}, ValueError, "falloff_range must be positive and finite"),
        ({"range_noise_std": -(10**400)}, ValueError, "range_noise_std must be non-negative"),
        ({"dropout": Fraction(3, 2)}, ValueError, r"dropout must lie in \[0, 1\), got 1.5"),
    ],
)
def test_huge_ints_and_fractions_in_sensor_fields_are_named(change, error, words):
    """NumPy's unnamed "ufunc 'isfinite' not supported" before, for any of them."""
    with pytest.raises(error, match=words):
        HDL64E.replace(**change)
    s = HDL64E.replace(max_range=Fraction(100), dropout=Fraction(1, 50), mount_height=2)
    assert (s.max_range, s.dropout, s.mount_height) == (100.0, 0.02, 2)
    assert type(s.max_range) is float and type(s.mount_height) is int  # small ints as given


@pytest.mark.parametrize(
    ("option", "value", "words"),
    [
        ("min_distance", 10**400, "min_distance must be a non-negative number, got an integer"),
        ("speed", 10**400, "speed must be a non-negative number, got an integer of about 401"),
        ("rate_hz", 10**5000, "rate_hz must be a non-negative number, got an integer of about"),
        ("max_distance", -(10**400), "max_distance must be a non-negative number, got an"),
    ],
    ids=["min_distance", "speed", "rate_hz", "max_distance"],  # str() refuses 10**5000
)
def test_huge_ints_in_pair_distances_are_named(option, value, words):
    """NumPy's unnamed "ufunc 'isfinite' not supported" before."""
    with pytest.raises(ValueError, match=words):
        simulate_pair(0, COARSE, **{option: value})


@pytest.mark.parametrize(
    ("attempt", "error", "words"),
    [
        (-1, ValueError, "attempt must be at least 0, got -1"),  # "expected non-negative"
        (1.5, TypeError, "attempt must be an integer, got float"),  # "seed must be integer"
        ("a", TypeError, "attempt must be an integer, got str"),  # "unrecognized seed string"
        (True, TypeError, "attempt must be an integer, got bool"),
    ],
)
def test_draw_pair_options_names_a_bad_attempt(attempt, error, words):
    with pytest.raises(error, match=words):
        draw_pair_options(0, attempt=attempt)
    assert draw_pair_options(0, attempt=np.int64(3)) == draw_pair_options(0, attempt=3)


@pytest.mark.parametrize(
    ("build", "words"),
    [
        (lambda: _sector({0: 90, 1: 30}), "blocked_sector_deg must be"),  # its keys: (0, 1)
        (lambda: _sector({90.0, 30.0}), "blocked_sector_deg must be"),  # no order
        (lambda: HDL64E.replace(elevations_deg={2.0, -24.0, 1.0}), "elevations_deg must be"),
        (lambda: Mount("m", height_range={2.0: "hi", 1.0: "lo"}), "height_range must be"),
        (lambda: _sector(("90", "30")), "blocked_sector_deg must be"),  # read as numbers
        (lambda: _sector((True, 30)), "blocked_sector_deg must be"),
    ],
    ids=["sector-dict", "sector-set", "elevations-set", "height-range-dict", "strs", "bool"],
)
def test_pairs_of_numbers_are_sequences_not_mappings_or_sets(build, words):
    """A mapping gave its keys (blocked_sector_deg={0: 90, 1: 30} blocked 1 degree around 0)
    and a set its own order (a sensor's beams, a sector's centre and width either way round)."""
    with pytest.raises(TypeError, match=words):
        build()


def test_pairs_of_numbers_take_tuples_lists_and_arrays():
    assert _sector([90, 30]) == _sector(np.array([90.0, 30.0])) == (90.0, 30.0)
    assert HDL64E.replace(elevations_deg=np.array([2.0, -24.0])).elevations_deg == (2.0, -24.0)


def test_pairs_of_numbers_name_huge_integers():
    """(1, 10**400) was float()'s unnamed OverflowError, and a message showing 10**5000 raised
    Python's digit-limit error."""
    with pytest.raises(ValueError, match=r"got \(1, an integer of about 5001 digits\)"):
        Mount("m", height_range=(1, 10**5000))
    with pytest.raises(ValueError, match="elevations_deg must be finite angles"):
        HDL64E.replace(elevations_deg=(10**400, 1.0))
    with pytest.raises(ValueError, match=r"got \(an integer of about 5001 digits, 30\)"):
        _sector((10**5000, 30))
