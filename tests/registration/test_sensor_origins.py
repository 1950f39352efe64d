"""register(sensor_origins=...): scans in a map frame, each registered in its sensor's frame."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

import surfelcore  # noqa: E402
from surfelcore.config import RegisterConfig  # noqa: E402
from surfelcore.eval import registration_errors  # noqa: E402
from surfelcore.geometry import axis_angle_matrix  # noqa: E402

# float32 products everywhere: the same pose on any CPU (bfloat16 only where AMX multiplies it)
CONFIG = RegisterConfig(network_precision="float32")


def shift(origin: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = origin
    return T


@pytest.fixture(scope="module")
def hdl32():
    from surfelcore.data import load_shared_pair

    try:
        pair = load_shared_pair("hdl32")
    except FileNotFoundError as exc:
        pytest.skip(f"../shared/data is missing: {exc}")
    # float64 from the start: x + o - o is then exactly x (float32 coordinates, o of a few
    # hundred thousand metres at most), so a moved scan's sensor frame is the scan itself.
    source, target = (np.asarray(x, dtype=np.float64) for x in (pair.source, pair.target))
    result = surfelcore.register(source, target, config=CONFIG, num_threads=2)
    return pair, source, target, result


def in_map(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    out = points.copy()
    out[:, :3] += origin
    return out


@pytest.mark.parametrize("distance", [150.0, 4e5])
def test_scans_in_a_map_frame_register_as_in_their_sensor_frames(hdl32, distance):
    """Both scans moved to their map positions (150 m: the caller's frame is used as given
    without sensor_origins; 400 km: georeferenced, a local frame of unknown sensors): with
    the sensors' positions as ``sensor_origins`` every pose (the refined one, the network's,
    the hypotheses) is the sensor-frame call's, mapped to the map frame exactly, and so is the
    score, free-space check included."""
    pair, source, target, expected = hdl32
    o_s, o_t = np.array([distance, 20.0, 3.0]), np.array([distance - 8.0, 31.0, 2.5])
    result = surfelcore.register(
        in_map(source, o_s),
        in_map(target, o_t),
        sensor_origins=(o_s, o_t),
        config=CONFIG,
        num_threads=2,
    )
    to_map = lambda T: shift(o_t) @ T @ shift(-o_s)  # noqa: E731
    np.testing.assert_allclose(result.transformation, to_map(expected.transformation), atol=1e-9)
    np.testing.assert_allclose(
        result.network_transformation, to_map(expected.network_transformation), atol=1e-9
    )
    np.testing.assert_allclose(result.hypotheses, to_map(expected.hypotheses), atol=1e-9)
    assert result.score == expected.score and result.fitness == expected.fitness
    re, te = registration_errors(
        shift(-o_t) @ result.transformation @ shift(o_s), pair.T
    )  # errors in the sensor frames: the map's lever arm is no error
    assert re < 0.5 and te < 0.1, (re, te)


def test_georeferenced_scans_without_sensors_lose_the_free_space_check(hdl32):
    """The default for far clouds: one local frame at the target's centroid, where neither
    sensor is known, so the score is the fitness alone (what sensor_origins gives back)."""
    _, source, target, expected = hdl32
    o_s, o_t = np.array([4e5, 20.0, 3.0]), np.array([4e5 - 8.0, 31.0, 2.5])
    result = surfelcore.register(
        in_map(source, o_s), in_map(target, o_t), config=CONFIG, num_threads=2
    )
    assert result.score == pytest.approx(result.fitness, abs=1e-12)
    assert expected.score < expected.fitness  # the sensor frames' score counts free space


def test_zero_sensor_origins_change_nothing(hdl32):
    """Sensors at the frames' origins (the default, said explicitly): the same bits."""
    _, source, target, expected = hdl32
    result = surfelcore.register(
        source, target, sensor_origins=((0, 0, 0), np.zeros(3)), config=CONFIG, num_threads=2
    )
    np.testing.assert_array_equal(result.transformation, expected.transformation)
    np.testing.assert_array_equal(result.hypotheses, expected.hypotheses)


def test_surfels_in_a_map_frame_register_with_their_sensors(hdl32):
    """Surfels made in the map frame with their sensor (make_surfels' sensor_origin) and
    registered with the same positions: the pose between the sensor frames is the pair's.
    (A rotated map frame, so the surfels' rings turn with the scans.)"""
    pair, source, target, _ = hdl32
    M = shift([150.0, 20.0, 3.0])
    M[:3, :3] = axis_angle_matrix([0.0, 0.0, 1.0], 70.0)
    o_t = np.array([141.0, 31.0, 2.5])
    moved = source.copy()
    moved[:, :3] = source[:, :3] @ M[:3, :3].T + M[:3, 3]
    s = surfelcore.make_surfels(moved, sensor_origin=M[:3, 3], cameras="scan")
    t = surfelcore.make_surfels(in_map(target, o_t), sensor_origin=o_t)
    result = surfelcore.register(s, t, sensor_origins=(M[:3, 3], o_t), config=CONFIG, num_threads=2)
    # the pose between the sensor frames (a map 150 m away adds a lever arm to the translation)
    sensor_pose = shift(-o_t) @ result.transformation @ shift(M[:3, 3])
    re, te = registration_errors(sensor_pose, pair.T @ np.linalg.inv(M) @ shift(M[:3, 3]))
    assert re < 0.5 and te < 0.1, (re, te)


@pytest.mark.parametrize(
    ("value", "error", "words"),
    [
        ("sensors", TypeError, "sensor_origins must be a pair"),
        (3.0, TypeError, "sensor_origins must be a pair"),
        (((0.0, 0.0, 0.0),), ValueError, "got 1 items"),
        (np.zeros((3, 3)), ValueError, "got 3 items"),
        (((0.0, 0.0), (0.0, 0.0, 0.0)), ValueError, r"sensor_origins\[0\] must be 3 numbers"),
        (((0.0, 0.0, 0.0), (0.0, np.nan, 0.0)), ValueError, r"sensor_origins\[1\] must be finite"),
        (((0.0, 0.0, 0.0), ("a", "b", "c")), TypeError, r"sensor_origins\[1\]"),
    ],
)
def test_bad_sensor_origins_are_named(value, error, words):
    cloud = np.random.default_rng(0).uniform(-20, 20, (2000, 3))
    with pytest.raises(error, match=words):
        surfelcore.register(cloud, cloud, sensor_origins=value)


def test_stray_returns_do_not_move_the_frame(hdl32):
    """The local frame follows where a scan is (its points' median), not its mean: 2.5 %
    of garbage returns 50 km out (a sensor glitch) took the target's mean past 1 km, into
    a local frame there, far from every real point. Now the scan stays in its sensor frame and
    registers as without them (they make one invalid surfel of their own, far from
    everything)."""
    from surfelcore.registration._frames import local_origin, valid_xyz

    pair, source, target, expected = hdl32
    glitch = np.tile([5e4, 0.0, 0.0, 0.0], (len(target) // 40 + 1, 1))
    stray = np.vstack([target, glitch])
    assert np.linalg.norm(stray[:, :3].mean(axis=0)) > CONFIG.local_frame_distance
    assert local_origin(valid_xyz(source), valid_xyz(stray), CONFIG) is None
    result = surfelcore.register(source, stray, config=CONFIG, num_threads=2)
    re, te = registration_errors(result.transformation, expected.transformation)
    assert re < 0.05 and te < 0.02, (re, te)
    # A georeferenced target's frame stays on the scan too, its glitches or not.
    o_t = np.array([4e5, 31.0, 2.5])
    far = np.vstack([in_map(target, o_t), glitch + [4e5, 0.0, 0.0, 0.0]])
    origin = local_origin(None, valid_xyz(far), CONFIG)
    assert origin is not None and np.linalg.norm(origin - o_t) < 100.0, origin
