"""Every rejected input: a TypeError/ValueError naming the argument, or a correct result."""

from __future__ import annotations

import numpy as np
import pytest

import surfelcore

RNG = np.random.default_rng(10)
GOOD = RNG.uniform(-10, 10, size=(2000, 3))


def test_empty_input():
    with pytest.raises(ValueError, match="points is empty"):
        surfelcore.make_surfels(np.zeros((0, 3)))


@pytest.mark.parametrize("shape", [(100,), (10, 10, 3)])
def test_wrong_ndim(shape):
    with pytest.raises(ValueError, match="points must be a 2-D array"):
        surfelcore.make_surfels(np.ones(shape))


@pytest.mark.parametrize("width", [2, 5])
def test_wrong_width(width):
    with pytest.raises(ValueError, match="points must have 3 or 4 columns"):
        surfelcore.make_surfels(np.ones((100, width)))


@pytest.mark.parametrize(
    "value",
    [
        np.array([["a", "b", "c"]] * 10),
        np.ones((10, 3), dtype=complex),
        np.ones((10, 3), dtype=bool),
        [[1, 2], [3]],
    ],
    ids=["str", "complex", "bool", "ragged"],
)
def test_non_numeric_dtype(value):
    with pytest.raises(TypeError, match="points"):
        surfelcore.make_surfels(value)


def test_integer_points_are_accepted_as_float64():
    s = surfelcore.make_surfels((GOOD * 10).astype(np.int32), voxel_size=3.0)
    assert len(s) > 0 and s.positions.dtype == np.float32


def test_intensity_of_the_wrong_length_or_type():
    with pytest.raises(ValueError, match="intensity must have shape"):
        surfelcore.make_surfels(GOOD, np.ones(len(GOOD) - 1))
    with pytest.raises(ValueError, match="intensity must have shape"):
        surfelcore.make_surfels(GOOD, np.ones((len(GOOD), 1)))
    with pytest.raises(TypeError, match="intensity"):
        surfelcore.make_surfels(GOOD, np.array(["x"] * len(GOOD)))


@pytest.mark.parametrize("voxel", [0.0, -0.3, np.nan, np.inf])
def test_bad_voxel_size(voxel):
    with pytest.raises(ValueError, match="voxel_size"):
        surfelcore.make_surfels(GOOD, voxel_size=voxel)
    with pytest.raises(TypeError, match="voxel_size"):
        surfelcore.make_surfels(GOOD, voxel_size="0.3")


def test_voxel_size_too_small_for_the_extent():
    pts = np.array([[0.0, 0.0, 1.0], [1e5, 0.0, 1.0], [0, 1e5, 1.0], [3, 3, 3.0]])
    with pytest.raises(ValueError, match="voxel_size is too small"):
        surfelcore.make_surfels(pts, voxel_size=0.001, k=3)


@pytest.mark.parametrize("k", [0, 2, -1])
def test_k_too_small(k):
    with pytest.raises(ValueError, match="k must be at least 3"):
        surfelcore.make_surfels(GOOD, k=k)


def test_k_larger_than_the_cloud():
    with pytest.raises(ValueError, match=r"k \(16\) is larger than the number of points"):
        surfelcore.make_surfels(GOOD[:10])
    with pytest.raises(TypeError, match="k must be an integer"):
        surfelcore.make_surfels(GOOD, k=16.0)
    pts = GOOD[:20].copy()
    pts[5:] = np.nan  # only 5 valid points left: the core counts valid rows
    with pytest.raises(ValueError, match="larger than the number of valid points"):
        surfelcore.make_surfels(pts, k=8)


@pytest.mark.parametrize("threads", [0, -2])
def test_bad_num_threads(threads):
    with pytest.raises(ValueError, match="num_threads"):
        surfelcore.make_surfels(GOOD, num_threads=threads)
    with pytest.raises(TypeError, match="num_threads"):
        surfelcore.make_surfels(GOOD, num_threads=1.5)


def test_bad_parameters_are_named():
    with pytest.raises(ValueError, match="radius_mode"):
        surfelcore.make_surfels(GOOD, radius_mode="magic")
    with pytest.raises(ValueError, match="min_range"):
        surfelcore.make_surfels(GOOD, min_range=50.0, max_range=10.0)
    with pytest.raises(ValueError, match="sensor_origin"):
        surfelcore.make_surfels(GOOD, sensor_origin=(0, 0))
    with pytest.raises(ValueError, match="num_surfels"):
        surfelcore.make_surfels(GOOD, num_surfels=0)
    with pytest.raises(TypeError, match="cameras"):
        surfelcore.make_surfels(GOOD, cameras=["front"])
    with pytest.raises(ValueError, match="fov_deg"):
        surfelcore.Camera((1, 0, 0), 180.0)
    with pytest.raises(ValueError, match="axis"):
        surfelcore.Camera((0, 0, 0), 90.0)


def test_all_points_in_one_voxel():
    pts = RNG.uniform(0, 0.05, size=(500, 3)) + [5, 5, 0]
    s = surfelcore.make_surfels(pts, voxel_size=1.0)
    assert len(s) == 1 and not s.valid[0]
    assert np.all(np.isfinite(s.normals)) and 0 <= s.radii[0] <= 1


def test_all_points_identical():
    s = surfelcore.make_surfels(np.tile([[1.0, 2.0, 3.0]], (100, 1)))
    assert len(s) == 1 and not s.valid[0]
    np.testing.assert_allclose(s.positions[0], [1, 2, 3])
    np.testing.assert_allclose(s.normals[0], -np.array([1, 2, 3]) / np.sqrt(14), atol=1e-6)


def test_nan_and_inf_rows_are_ignored_and_all_invalid_is_an_error():
    pts = GOOD.copy()
    pts[::3] = np.nan
    pts[1::3, 2] = -np.inf
    s = surfelcore.make_surfels(pts, voxel_size=2.0, k=4)
    assert s.num_skipped == len(range(0, 2000, 3)) + len(range(1, 2000, 3))
    assert np.all(np.isfinite(s.positions)) and np.all(np.isfinite(s.radii))
    with pytest.raises(ValueError, match="no valid point"):
        surfelcore.make_surfels(np.full((100, 3), np.nan), k=3)
    with pytest.raises(ValueError, match="no valid point"):
        surfelcore.make_surfels(GOOD, np.full(len(GOOD), np.nan), k=3)


def test_zero_placeholders_are_ignored():
    pts = np.vstack([GOOD, np.zeros((5000, 3))])
    a = surfelcore.make_surfels(pts, voxel_size=1.0)
    b = surfelcore.make_surfels(GOOD, voxel_size=1.0)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.num_skipped == 5000


def test_coordinates_of_1e7_metres_keep_their_normals():
    rng = np.random.default_rng(11)
    offset = np.array([1e7, -1e7, 1e7])
    ab = rng.uniform(-10, 10, size=(20000, 2))
    plane = np.column_stack([ab, 0.3 * ab[:, 0] + rng.normal(0, 0.002, len(ab))])
    # float32 positions are 1 m apart there: the call says so (docs/guide.md), normals stay
    # exact; the plane lies below the default ring's cones, which it says too.
    with pytest.warns(UserWarning) as caught:
        s = surfelcore.make_surfels(
            plane + offset, voxel_size=0.5, sensor_origin=offset + [0, 0, 20]
        )
    messages = [str(w.message) for w in caught]
    assert any("coordinates reach 1e+07 m" in m for m in messages)
    assert any("outside every virtual camera" in m for m in messages)
    n = np.array([-0.3, 0.0, 1.0]) / np.sqrt(1.09)
    assert s.valid.mean() > 0.98
    assert (
        np.percentile(np.degrees(np.arccos(np.clip(np.abs(s.normals[s.valid] @ n), 0, 1))), 95)
        < 1.0
    )
    assert np.all(np.isfinite(s.radii)) and np.all((s.radii >= 0) & (s.radii <= 1))


def test_surfels_constructor_validates():
    with pytest.raises(ValueError, match="normals has"):
        surfelcore.Surfels(np.zeros((3, 3)), np.zeros((2, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="radii must lie"):
        surfelcore.Surfels(np.zeros((3, 3)), np.zeros((3, 3)), np.full(3, 2.0))
    with pytest.raises(ValueError, match="positions must have shape"):
        surfelcore.Surfels(np.zeros((3, 2)), np.zeros((3, 3)), np.zeros(3))


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int32])
def test_masked_entries_are_missing_not_data(dtype):
    """np.asarray dropped the mask: masked rows counted as points."""
    rng = np.random.default_rng(0)
    pts = (rng.uniform(0, 5, (500, 3)) * (100 if dtype == np.int32 else 1)).astype(dtype)
    mask = np.zeros(pts.shape, bool)
    mask[:100, 0] = True
    voxel = 30.0 if dtype == np.int32 else 0.3
    got = surfelcore.make_surfels(np.ma.masked_array(pts, mask=mask), voxel_size=voxel)
    assert (got.num_input, got.num_skipped) == (500, 100)
    want = surfelcore.make_surfels(pts[100:], voxel_size=voxel)
    assert np.array_equal(np.sort(got.positions, axis=0), np.sort(want.positions, axis=0))


def test_masked_entries_of_a_pose_or_rotation_are_refused_not_used():
    """np.asarray dropped the mask: a pose whose diagonal was masked out was applied, graded
    and refined from as the identity hidden under the mask."""
    from surfelcore.eval import registration_errors, rotation_error_deg
    from surfelcore.geometry import check_pose

    s = surfelcore.make_surfels(GOOD)
    T = np.ma.masked_array(np.eye(4), mask=np.eye(4, dtype=bool))
    R = np.ma.masked_array(np.eye(3), mask=np.eye(3, dtype=bool))
    with pytest.raises(ValueError, match="T has masked entries"):
        s.transform(T)
    with pytest.raises(ValueError, match="T_est has masked entries"):
        registration_errors(T, np.eye(4))
    with pytest.raises(ValueError, match="R_gt has masked entries"):
        rotation_error_deg(np.eye(3), R)
    with pytest.raises(ValueError, match="initial has masked entries"):
        surfelcore.refine_pose(s, s, T)
    with pytest.raises(ValueError, match="pose has masked entries"):
        check_pose(T, "pose")
    # One masked entry in the second of a stack of starts names that start.
    stack = np.ma.masked_array(np.stack([np.eye(4)] * 2), mask=np.zeros((2, 4, 4), bool))
    stack.mask[1, 0, 0] = True
    with pytest.raises(ValueError, match=r"initial\[1\] has masked entries"):
        surfelcore.refine_pose(s, s, stack)
    # Nothing masked: the array as it is.
    unmasked = np.ma.masked_array(np.eye(4))
    assert registration_errors(unmasked, np.eye(4)) == (0.0, 0.0)
    assert np.array_equal(s.transform(unmasked).positions, s.positions)


def test_a_ragged_or_masked_valid_mask_is_named():
    """A ragged ``valid`` raised NumPy's "inhomogeneous shape" naming nothing; a masked one
    kept the flags hidden under its mask."""
    args = (np.ones((3, 3)), np.tile([0.0, 0.0, 1.0], (3, 1)), np.zeros(3))
    with pytest.raises(TypeError, match="valid must be a boolean"):
        surfelcore.Surfels(*args, valid=[True, False, [1]])
    masked = np.ma.masked_array([True, True, True], mask=[True, False, False])
    with pytest.raises(ValueError, match="valid has masked entries"):
        surfelcore.Surfels(*args, valid=masked)
    kept = surfelcore.Surfels(*args, valid=np.ma.masked_array([True, False, True]))
    assert kept.valid.tolist() == [True, False, True]


def test_an_integer_of_thousands_of_digits_is_named_not_printed():
    """str() refuses ints of more than 4,300 digits: make_surfels(num_surfels=10**5000) raised
    Python's "Exceeds the limit (4300 digits)" naming no argument."""
    for value, words in ((10**5000, "at most"), (-(10**5000), "at least")):
        with pytest.raises(ValueError, match=rf"^num_surfels must be {words} .*, got an integer "):
            surfelcore.make_surfels(GOOD, num_surfels=value)
    with pytest.raises(ValueError, match=r"got 1180591620717411303424$"):  # 2**70: printed
        surfelcore.make_surfels(GOOD, num_surfels=2**70)
    # the range check of floats too: repr(10**5000) raised the same "Exceeds the limit"
    from surfelcore.registration import local_rotations

    with pytest.raises(ValueError, match=r"^radius_deg must be .*, got an integer of about 5001"):
        local_rotations(10**5000, 1.0)


def test_an_integer_beyond_every_float_keeps_its_sign():
    """-10**5000 read as +inf: positive_float said "got inf" for a negative number."""
    from surfelcore.surfels._validation import _real

    assert _real(-(10**5000), "x") == -np.inf and _real(10**5000, "x") == np.inf
    with pytest.raises(
        ValueError, match=r"^voxel_size must be positive .*, got an integer of about 5001"
    ):
        surfelcore.make_surfels(GOOD, voxel_size=-(10**5000))
