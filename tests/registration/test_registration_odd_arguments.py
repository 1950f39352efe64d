"""Odd but plausible arguments to register and RegisterConfig: masked arrays and inputs that are
no points where register moves scans to a sensor or local frame, NumPy integers as config
fields, and search separations past 180 degrees. Each used to be taken differently from the
rest of the API (silently wrong, or an error from NumPy naming nothing)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("torch")

import surfelcore  # noqa: E402
from surfelcore.config import RegisterConfig  # noqa: E402
from surfelcore.data._synthetic import synthetic_scan  # noqa: E402
from surfelcore.geometry import axis_angle_matrix  # noqa: E402

# float32 products everywhere: the same pose on any CPU (bfloat16 only where AMX multiplies it)
CONFIG = RegisterConfig(network_precision="float32")
# A map frame: each scan's sensor somewhere in it (metres).
SENSORS = (np.array([40.0, -25.0, 1.5]), np.array([35.0, -20.0, 1.5]))
# Georeferenced: both scans far beyond local_frame_distance, no sensors given.
FAR = np.array([4000.0, -2500.0, 30.0])


@pytest.fixture(scope="module")
def pair() -> tuple[np.ndarray, np.ndarray]:
    """A small synthetic scan and the same scan turned by 10 degrees and moved (float64)."""
    source = synthetic_scan(seed=0, azimuth_steps=256).astype(np.float64)
    T = np.eye(4)
    T[:3, :3] = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), 10.0)
    T[:3, 3] = [1.0, 0.5, 0.0]
    target = source.copy()
    target[:, :3] = source[:, :3] @ T[:3, :3].T + T[:3, 3]
    return source, target


def _moved(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    out = points.copy()
    out[:, :3] += origin
    return out


def _frames(pair: tuple[np.ndarray, np.ndarray], frame: str) -> tuple[np.ndarray, ...]:
    """(source, target, register's keywords) of ``pair`` in a map or a georeferenced frame."""
    source, target = pair
    if frame == "sensor_origins":
        return _moved(source, SENSORS[0]), _moved(target, SENSORS[1]), {"sensor_origins": SENSORS}
    return _moved(source, FAR), _moved(target, FAR), {}


@pytest.mark.parametrize("frame", ["sensor_origins", "georeferenced"])
def test_masked_points_are_missing_in_a_sensor_or_local_frame(pair, frame):
    """register's move to the sensor's (or a local) frame copied the points with np.array,
    which drops the mask: the masked returns (here those beyond 15 m) were registered as points
    (behind a mask of 20 % random garbage, this pair's fitness fell from 1.0 to 0.65). In the
    caller's frame make_surfels already read them as missing, NaN."""
    source, target, keywords = _frames(pair, frame)
    far = np.linalg.norm(pair[0][:, :3], axis=1) > 15.0
    assert 0 < far.sum() < len(far) // 2
    masked = np.ma.masked_where(np.repeat(far[:, None], 4, axis=1), source)
    missing = source.copy()
    missing[far] = np.nan
    a = surfelcore.register(masked, target, config=CONFIG, num_threads=1, **keywords)
    b = surfelcore.register(missing, target, config=CONFIG, num_threads=1, **keywords)
    np.testing.assert_array_equal(a.transformation, b.transformation)
    assert a.fitness == b.fitness
    assert np.ma.getmaskarray(masked)[far].all()  # the caller's array is as it was


@pytest.mark.parametrize(
    ("bad", "error", "words"),
    [
        (lambda p: "scan.bin", TypeError, r"^source must be surfelcore.Surfels"),
        (lambda p: p[:, 0], ValueError, r"^source: .*must be a 2-D array"),
        (lambda p: p[:, :2], ValueError, r"^source: .*must have 3 or 4 columns"),
        (lambda p: p[None], ValueError, r"^source: .*must be a 2-D array"),
        (lambda p: [[1.0, 2.0, 3.0], [1.0, 2.0]], TypeError, r"^source: .*array of numbers"),
        # registered as coordinates (0 and 1; the real parts) where the caller's frame refused
        (lambda p: p > 0, TypeError, r"^source: .*got dtype bool"),
        (lambda p: p.astype(complex), TypeError, r"^source: .*got dtype complex128"),
    ],
    ids=["str", "1-D", "(N, 2)", "3-D", "ragged", "bool", "complex"],
)
@pytest.mark.parametrize("frame", ["sensor_origins", "georeferenced"])
def test_inputs_that_are_no_points_are_named_in_a_sensor_or_local_frame(
    pair, frame, bad, error, words
):
    """The same move came before the input checks: a string, a 1-D, (N, 2) or ragged input got
    NumPy's own errors ("could not convert string to float", "too many indices", "operands
    could not be broadcast"), and bool or complex arrays were registered as coordinates."""
    source, target, keywords = _frames(pair, frame)
    with pytest.raises(error, match=words):
        surfelcore.register(bad(source), target, config=CONFIG, num_threads=1, **keywords)


def test_numpy_integers_in_the_config_are_stored_as_ints_and_register_as_ints(pair):
    """RegisterConfig kept NumPy integers as given: uint64 counts failed deep inside register
    (coarse_surfels and final_surfels: Surfels.select's "index must hold integers ... got
    float64"; top_k: NumPy's IndexError), an int8 correlation_chunk raised OverflowError when
    the config was built, and int16 / int32 fields wrapped in the size checks' products (a
    65,536-cell normal-agreement grid, a 32 GiB matrix, passed with a RuntimeWarning)."""
    always = dataclasses.replace(CONFIG, search="always")
    numpy_ints = dataclasses.replace(
        always,
        top_k=np.uint64(3),
        coarse_surfels=np.uint64(2000),
        final_surfels=np.uint64(6000),
        correlation_chunk=np.int8(16),
    )
    for f in dataclasses.fields(RegisterConfig):
        if f.type == "int":
            assert type(getattr(numpy_ints, f.name)) is int, f.name
    source, target = pair
    a = surfelcore.register(source, target, config=numpy_ints, num_threads=1)
    b = surfelcore.register(source, target, config=always, num_threads=1)
    assert a.searched and b.searched  # top_k is read by the search's starts
    np.testing.assert_array_equal(a.transformation, b.transformation)
    with pytest.raises(ValueError, match="azimuth_bins must be at most 4096, got 65536"):
        RegisterConfig(agreement_z_bins=np.int16(256), agreement_azimuth_bins=np.int16(256))
    with pytest.raises(ValueError, match="in one batch"):
        RegisterConfig(correlation_cell=0.46, correlation_chunk=np.int32(1_000_000))


@pytest.mark.parametrize("name", ["search_hypothesis_separation_deg", "search_min_separation_deg"])
def test_search_separations_past_180_degrees_are_refused(name):
    """Two rotations are at most 180 degrees apart and the suppression compares cosines: 360
    kept every near-copy of a hypothesis (as 0 would), 359 those 1 degree apart, 1e9 one."""
    for angle in (360.0, 180.5, 1e9):
        with pytest.raises(ValueError, match=rf"^RegisterConfig.{name} must be .* \(0, 180\]"):
            RegisterConfig(**{name: angle})
    assert getattr(RegisterConfig(**{name: 180.0}), name) == 180.0


def test_results_compare_by_identity_and_hash(pair):
    """The generated == of RefineResult and RegistrationResult compared their pose arrays as a
    whole ("The truth value of an array with more than one element is ambiguous") and hash()
    of a RefineResult raised "unhashable type: 'numpy.ndarray'"; they compare as Open3D's do."""
    from surfelcore.registration import refine_pose

    source, target = pair
    s, t = surfelcore.make_surfels(source), surfelcore.make_surfels(target)
    a = refine_pose(s, t, np.eye(4))
    b = refine_pose(s, t, np.eye(4))
    np.testing.assert_array_equal(a.transformation, b.transformation)
    assert a == a and a != b and len({a, b}) == 2
    r = surfelcore.register(source, target, config=CONFIG, num_threads=1)
    assert r == r and r != surfelcore.register(source, target, config=CONFIG, num_threads=1)
    assert {r: 1}[r] == 1


def test_a_float16_correlation_cell_too_fine_is_named():
    """np.float16(1e-4) overflowed in float16 inside the grid-size check: "cannot convert float
    infinity to integer", naming nothing, after two RuntimeWarnings."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="the correlation grid would have"):
            RegisterConfig(correlation_cell=np.float16(1e-4))
        cell = RegisterConfig(correlation_cell=np.float16(0.5)).correlation_cell
    assert cell == np.float16(0.5)  # a float field keeps what the caller gave
