"""Hostile input to the public registration API that an earlier audit missed: a sensor origin
(or a local frame) that would move a scan's surfels beyond float32's range was refused by
Surfels.transform with a message about a "T" the caller never passed."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

import surfelcore  # noqa: E402
from surfelcore.config import RegisterConfig  # noqa: E402
from surfelcore.data._synthetic import synthetic_scan  # noqa: E402

CONFIG = RegisterConfig(network_precision="float32")


@pytest.fixture(scope="module")
def surfels() -> surfelcore.Surfels:
    return surfelcore.make_surfels(synthetic_scan(seed=0, azimuth_steps=256))


@pytest.mark.parametrize(
    ("origins", "named"),
    [
        ((np.array([1e300, 0.0, 0.0]), np.zeros(3)), r"sensor_origins\[0\] .* source's surfels"),
        ((np.zeros(3), np.array([0.0, 0.0, -1e200])), r"sensor_origins\[1\] .* target's surfels"),
    ],
)
def test_a_sensor_origin_beyond_float32_of_the_surfels_is_named(surfels, origins, named):
    with pytest.raises(ValueError, match=named) as info:
        surfelcore.register(surfels, surfels, config=CONFIG, sensor_origins=origins)
    assert "T:" not in str(info.value)


def test_scans_too_far_apart_for_one_local_frame_are_named(surfels):
    shift = np.eye(4)
    shift[0, 3] = 3e38
    with pytest.warns(UserWarning, match="coordinates reach"):
        source = surfels.transform(shift)
    shift[0, 3] = -3e38
    with pytest.warns(UserWarning, match="coordinates reach"):
        target = surfels.transform(shift)
    with pytest.raises(ValueError, match="source's surfels lie too far from the target's centre"):
        surfelcore.register(source, target, config=CONFIG)


def test_a_sensor_origin_within_range_still_registers(surfels):
    origin = np.array([40.0, -25.0, 1.5])
    moved = np.eye(4)
    moved[:3, 3] = origin
    placed = surfels.transform(moved)
    result = surfelcore.register(
        placed, placed, config=CONFIG, sensor_origins=(origin, origin), num_threads=1
    )
    assert np.allclose(result.transformation, np.eye(4), atol=1e-3)
