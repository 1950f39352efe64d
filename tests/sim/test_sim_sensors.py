"""Every named sensor: beam geometry, columns, point counts, names and noise profile."""

from __future__ import annotations

import numpy as np
import pytest

from surfelcore.sim import (
    HDL64E,
    OS0_128,
    OS1_64,
    OS1_64_2048,
    SENSOR_NAMES,
    VLP16,
    cast_scan,
    get_sensor,
    make_pair,
    make_scene,
)


@pytest.fixture(scope="module")
def scene():
    return make_scene(11)


def _elevations_deg(points: np.ndarray) -> np.ndarray:
    p = points[:, :3].astype(np.float64)
    return np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))


def test_sensor_names_are_public_and_resolve():
    assert SENSOR_NAMES == ("hdl64", "hdl32", "vlp16", "os1_64", "os1_64_2048", "os0_128")
    for name in SENSOR_NAMES:
        assert get_sensor(name).name == name
    assert get_sensor("OS0-128") is OS0_128 and get_sensor("os1-64") is OS1_64
    assert get_sensor("VLP-16") is VLP16 and get_sensor("hdl64e") is HDL64E
    with pytest.raises(ValueError, match="os0_128"):  # the message lists the names
        get_sensor("os2_128")


@pytest.mark.parametrize(
    "name, beams, top, bottom, columns, max_range",
    [
        ("vlp16", 16, 15.0, -15.0, 1800, 100.0),
        ("os1_64", 64, 22.5, -22.5, 1024, 120.0),
        ("os1_64_2048", 64, 22.5, -22.5, 2048, 120.0),
        ("os0_128", 128, 45.0, -45.0, 1024, 50.0),
        ("hdl32", 32, 10.67, -30.67, 2250, 100.0),
        ("hdl64", 64, 2.0, -24.8, 2083, 120.0),
    ],
)
def test_datasheet_geometry(name, beams, top, bottom, columns, max_range):
    s = get_sensor(name)
    el = np.asarray(s.elevations_deg)
    assert s.num_beams == beams and s.num_azimuths == columns and s.max_range == max_range
    assert el[0] == pytest.approx(top) and el[-1] == pytest.approx(bottom)
    assert np.all(np.diff(el) < 0)  # ring 0 is the highest beam
    if name != "hdl64":  # uniform spacing (the HDL-64E has two blocks)
        assert np.ptp(np.diff(el)) < 1e-3
    d = s.ray_directions()
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)


@pytest.mark.parametrize(
    "sensor, lo, hi",
    [
        # full resolution in the street canyon of scene 11; measured ~25k / 56k / 112k / 100k
        (VLP16, 20_000, 28_800),
        (OS1_64, 45_000, 65_536),
        (OS1_64_2048, 90_000, 131_072),
        (OS0_128, 80_000, 131_072),
    ],
)
def test_point_counts_and_one_peak_per_beam(scene, sensor, lo, hi):
    pose = scene.trajectory.pose(60.0, sensor.mount_height)
    r = cast_scan(scene, pose, sensor, seed=1)
    assert lo < len(r.points) < hi
    el = _elevations_deg(r.points)
    beams = np.asarray(sensor.elevations_deg)
    # every point sits on its beam's elevation (the range noise is along the ray)
    assert np.abs(el - beams[r.ring]).max() < 0.01
    hist, _ = np.histogram(el, bins=np.arange(-46.0, 46.0, 0.05))
    seen = np.unique(r.ring)
    runs = int(np.sum((hist[1:] > 0) & (hist[:-1] == 0)) + (hist[0] > 0))
    assert runs == len(seen)
    # the up-looking beams of the wide sensors see the sky between buildings: some rings of
    # the OS0 may stay empty, but most beams return
    assert len(seen) >= 0.75 * sensor.num_beams
    rng = np.linalg.norm(r.points[:, :3], axis=1)
    assert rng.max() <= sensor.max_range + 0.2 and rng.min() >= sensor.min_range - 0.2


def test_make_pair_takes_a_sensor_name():
    s, t, T = make_pair(seed=3, sensor="vlp16")
    assert s.shape[1] == 4 and np.linalg.norm(T[:3, 3]) >= 10.0
    el = _elevations_deg(s)
    assert el.max() < 15.01 and el.min() > -15.01
    assert len(s) < VLP16.num_rays


@pytest.mark.parametrize("change", [{"falloff_range": 1e-9}, {"intensity_gain": 1e-12}])
def test_a_sensor_that_could_never_detect_a_return_is_refused(change):
    """falloff_range=1e-9 or intensity_gain=1e-12 were accepted and every scan came out empty:
    even a white surface head-on at min_range returned less than min_return."""
    with pytest.raises(
        ValueError, match=r"intensity_gain, falloff_range and min_range .*min_return"
    ):
        HDL64E.replace(**change)
    # the bound is the strongest return itself: gain / (1 + (min_range / r0)^2) >= min_return
    s = HDL64E.replace(min_range=1.0, falloff_range=1.0, intensity_gain=2 * HDL64E.min_return)
    assert s.intensity_gain / 2 == s.min_return
    with pytest.raises(ValueError, match="below min_return"):
        s.replace(intensity_gain=np.nextafter(s.intensity_gain, 0.0))
    assert HDL64E.replace(min_return=0.0, **change).min_return == 0.0  # every return detected


@pytest.mark.parametrize(
    ("offset", "error", "words"),
    [
        (float("nan"), ValueError, "azimuth_offset_deg must be finite"),
        (float("inf"), ValueError, "azimuth_offset_deg must be finite"),
        ("10", TypeError, "azimuth_offset_deg must be a number"),
        (True, TypeError, "azimuth_offset_deg must be a number"),
        (1j, TypeError, "azimuth_offset_deg must be a number"),
    ],
)
def test_ray_directions_names_a_bad_azimuth_offset(offset, error, words):
    """NaN and Inf gave NaN directions silently, a string NumPy's UFuncTypeError."""
    with pytest.raises(error, match=words):
        VLP16.ray_directions(offset)


def test_ray_directions_of_a_huge_azimuth_offset_stay_distinct():
    """1e20 degrees rounded every firing of a ring to one angle (float64 steps of 16384 there)."""
    d = VLP16.ray_directions(1e20)
    assert len(np.unique(d.round(9), axis=0)) == VLP16.num_rays
    assert np.allclose(VLP16.ray_directions(12.5 + 720.0), VLP16.ray_directions(12.5))
