"""Hostile input to the preprocessing core (issue 13: items 3, 5, 6, 9, 11, 12, 16).

Cases that used to kill the interpreter (segfault, std::terminate) run in a subprocess and
assert a clean Python exception and exit code 0.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

import surfelcore
from surfelcore import _core
from surfelcore.surfels._validation import _as_numeric_array, max_threads

RNG = np.random.default_rng(13)
CLOUD = np.column_stack([RNG.uniform(-5, 5, size=(3000, 2)), RNG.normal(0, 0.02, 3000)]) + [
    10.0,
    0.0,
    -1.7,
]
INTENSITY = RNG.uniform(0, 1, len(CLOUD))


def run_isolated(code: str, timeout: float = 60.0) -> str:
    """Runs ``code`` in a fresh interpreter; it must exit 0 (no crash) and print OK."""
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, f"rc={proc.returncode}\n{proc.stdout}\n{proc.stderr[-2000:]}"
    assert "OK" in proc.stdout, proc.stdout + proc.stderr
    return proc.stdout


# --- item 3: num_threads and every integer that reaches C++ ----------------------------------


def test_thread_cap_is_one_rule_in_both_layers():
    assert max_threads() == _core.max_threads() >= 256


def test_huge_num_threads_is_a_value_error_not_a_crash():
    # 10**6 threads segfaulted inside libgomp; 1,000 exited under an address-space cap.
    out = run_isolated(
        """
        import numpy as np, surfelcore
        p = np.random.default_rng(0).normal(size=(500, 3))
        calls = {
            "make_surfels": lambda t: surfelcore.make_surfels(p, num_threads=t),
            "voxel_downsample": lambda t: surfelcore.voxel_downsample(p, num_threads=t),
            "knn_search": lambda t: surfelcore.knn_search(p, 4, num_threads=t),
            "farthest_point_sampling": lambda t: surfelcore.farthest_point_sampling(
                p, 10, num_threads=t),
        }
        for name, call in calls.items():
            for t in (10**6, 1000, 2**31, 2**64):
                try:
                    call(t)
                except ValueError as exc:
                    assert "num_threads must be at most" in str(exc), (name, t, exc)
                else:
                    raise AssertionError((name, t))
        print("OK")
        """
    )
    assert "OK" in out


def test_the_core_refuses_huge_num_threads_itself():
    # The second guard: the compiled module called directly, past the Python validator.
    run_isolated(
        """
        import numpy as np
        from surfelcore import _core
        p = np.random.default_rng(0).normal(size=(500, 3))
        axes = np.eye(3); fov = np.full(3, 1.0)
        for call in (
            lambda: _core.voxel_downsample(p, None, 0.3, 10**6),
            lambda: _core.make_surfels(p, None, 0.3, 8, 0, 0, (0, 0, 0), axes, fov, 1.0, 100.0,
                                       "perspective", 1.0, 0.0, 10**6),
            lambda: _core.farthest_point_sampling(p.astype(np.float32), 10, 0, 10**6),
        ):
            try:
                call()
            except ValueError as exc:
                assert "num_threads" in str(exc), exc
            else:
                raise AssertionError("accepted")
        print("OK")
        """
    )


def test_num_threads_at_the_cap_works_and_changes_nothing():
    ref = surfelcore.make_surfels(CLOUD, INTENSITY, num_threads=1)
    top = surfelcore.make_surfels(CLOUD, INTENSITY, num_threads=max_threads())
    np.testing.assert_array_equal(ref.positions, top.positions)
    np.testing.assert_array_equal(ref.normals, top.normals)
    np.testing.assert_array_equal(ref.radii, top.radii)


@pytest.mark.parametrize(
    ("param", "value", "message"),
    [
        ("num_threads", 2**31, "num_threads must be at most"),
        ("num_threads", 2**64, "num_threads must be at most"),
        ("num_threads", -1, "num_threads must be at least 1"),
        ("num_surfels", 2**64, "num_surfels must be at most"),
        ("num_surfels", -1, "num_surfels must be at least 1"),
        ("seed", 2**64, "seed must be at most"),
        ("seed", -1, "seed must be at least 0"),
        ("k", 2**31, "k must be at most"),
        ("k", 2**64, "k must be at most"),
        ("k", -1, "k must be at least 3"),
    ],
)
def test_out_of_range_integers_name_the_argument(param, value, message):
    # Used to be pybind11's "incompatible function arguments" dump (a TypeError).
    with pytest.raises(ValueError, match=message):
        surfelcore.make_surfels(CLOUD, **{param: value})


def test_integers_at_the_limits_of_the_core_types_are_accepted():
    a = surfelcore.make_surfels(CLOUD, seed=2**64 - 1, num_surfels=2**63 - 1)
    b = surfelcore.make_surfels(CLOUD)
    np.testing.assert_array_equal(a.positions, b.positions)  # every surfel kept
    assert len(surfelcore.make_surfels(CLOUD, seed=2**64 - 1, num_surfels=50)) == 50


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: surfelcore.knn_search(CLOUD, 2**64), "k must be at most"),
        (lambda: surfelcore.knn_search(CLOUD, -1), "k must be at least 1"),
        (lambda: surfelcore.farthest_point_sampling(CLOUD, 2**64), "num_samples must be at most"),
        (lambda: surfelcore.farthest_point_sampling(CLOUD, 5, seed=2**64), "seed must be at most"),
        (lambda: surfelcore.farthest_point_sampling(CLOUD, 5, seed=-1), "seed must be at least"),
    ],
)
def test_other_entry_points_name_out_of_range_integers(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_farthest_point_sampling_refuses_coordinates_its_distances_overflow():
    """Beyond ~1e19 m the float32 squared distances overflow: 1e30-scaled points came back as
    [2535, -1, -1, ...] (NumPy reads -1 as the last row). Refused past knn_search's 1e17 m."""
    cloud = np.random.default_rng(0).normal(size=(5000, 3))
    with pytest.raises(ValueError, match=r"points: coordinates reach 4.02e\+30 m, beyond"):
        surfelcore.farthest_point_sampling(cloud * 1e30, 10)
    picks = surfelcore.farthest_point_sampling(cloud * 1e16, 10)
    assert picks.min() >= 0 and len(set(picks.tolist())) == 10


def test_knn_search_refuses_what_the_float32_search_cannot_answer():
    """A NaN query came back as index 0 at distance 0, a NaN point changed the answers of most
    other queries, and finite float32 coordinates near 2e38 crashed FLANN (squared distances
    overflow): each is now a ValueError naming the array. The crash runs isolated."""
    out = run_isolated(
        """
        import numpy as np, surfelcore
        huge = np.random.default_rng(0).uniform(1.5e38, 2.4e38, (13, 3)).astype(np.float32)
        for args in ((huge, 3), (huge.astype(np.float64) * 10.0, 3)):
            try:
                surfelcore.knn_search(*args, num_threads=1)
            except ValueError as exc:
                assert str(exc).startswith("points: coordinates reach"), exc
            else:
                raise AssertionError("no error")
        from surfelcore import _core  # the core itself refuses, whoever calls it
        nan_query = np.zeros((1, 3), np.float32)
        nan_query[0, 0] = np.nan
        for points, queries, name in (
            (huge, np.zeros((1, 3), np.float32), "points"),
            (np.zeros((4, 3), np.float32), nan_query, "queries"),
        ):
            try:
                _core.knn_search(points, queries, 1, 1)
            except ValueError as exc:
                assert str(exc).startswith(name + ": every coordinate must be finite"), exc
            else:
                raise AssertionError("no error from the core")
        print("OK")
        """
    )
    assert "OK" in out
    pts = RNG.normal(size=(500, 3)).astype(np.float32)
    nan_row = pts.copy()
    nan_row[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"^points must be finite: row 7"):
        surfelcore.knn_search(nan_row, 4)
    with pytest.raises(ValueError, match=r"^queries must be finite: row 7"):
        surfelcore.knn_search(pts, 4, nan_row)
    inf_row = pts.copy()
    inf_row[0, 0] = np.inf
    with pytest.raises(ValueError, match="queries must be finite"):
        surfelcore.knn_search(pts, 4, inf_row)
    with pytest.warns(UserWarning, match="knn_search: coordinates reach"):
        index, _ = surfelcore.knn_search(pts.astype(np.float64) + 2e5, 4)
    assert index.shape == (500, 4)
    idx, d2 = surfelcore.knn_search(pts, 4)  # finite and near: the exact answer, itself first
    np.testing.assert_array_equal(idx[:, 0], np.arange(500))
    assert np.all(d2[:, 0] == 0)


@pytest.mark.parametrize(
    ("param", "value", "message"),
    [
        ("max_iterations", 2**31, "max_iterations must be at most"),
        ("min_correspondences", 2**64, "min_correspondences must be at most"),
        ("num_threads", 10**6, "num_threads must be at most"),
    ],
)
def test_refine_pose_integers_are_bounded_by_the_shared_validator(param, value, message):
    # refine_pose (another module) validates with _validation.integer / num_threads.
    s = surfelcore.make_surfels(CLOUD, voxel_size=0.5)
    with pytest.raises(ValueError, match=message):
        surfelcore.refine_pose(s, s, np.eye(4), **{param: value})


# --- item 5: no exception leaves an OpenMP region ---------------------------------------------


def test_bad_alloc_inside_a_parallel_region_is_a_memory_error():
    # knn_search allocates 256 * k indices per thread inside its parallel region; under an
    # address-space cap that allocation fails there. It used to call std::terminate (SIGABRT).
    run_isolated(
        """
        import resource
        import numpy as np, surfelcore
        n = 300_000
        pts = np.random.default_rng(0).uniform(-50, 50, size=(n, 3)).astype(np.float32)
        with open("/proc/self/status") as f:
            vm = next(int(l.split()[1]) for l in f if l.startswith("VmSize")) * 1024
        # Room for the index and the outputs, not for 256 * n * 12 bytes per thread (~920 MB).
        resource.setrlimit(resource.RLIMIT_AS, (vm + 400 * 2**20, resource.RLIM_INFINITY))
        try:
            surfelcore.knn_search(pts, n, pts[:1], num_threads=2)
        except MemoryError:
            print("OK")
        """,
        timeout=120,
    )


# --- item 6: pickled, byte-swapped and longdouble arrays -------------------------------------


def _variants(base: np.ndarray) -> dict[str, np.ndarray]:
    return {
        "pickled": pickle.loads(pickle.dumps(base)),
        "big-endian": base.astype(base.dtype.newbyteorder(">")),
        "little-endian": base.astype(base.dtype.newbyteorder("<")),
    }


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_pickled_and_byte_swapped_arrays_give_the_native_result(dtype):
    pts = CLOUD.astype(dtype)
    inten = INTENSITY.astype(dtype)
    ref = surfelcore.make_surfels(pts, inten, num_surfels=500)
    ref_vox = surfelcore.voxel_downsample(pts, inten)
    ref_knn = surfelcore.knn_search(pts, 8)
    ref_fps = surfelcore.farthest_point_sampling(pts, 100)
    for label, p in _variants(pts).items():
        i = _variants(inten)[label]
        s = surfelcore.make_surfels(p, i, num_surfels=500)
        for field in ("positions", "normals", "radii", "valid", "intensity"):
            np.testing.assert_array_equal(getattr(s, field), getattr(ref, field), err_msg=label)
        for got, want in zip(surfelcore.voxel_downsample(p, i), ref_vox, strict=True):
            np.testing.assert_array_equal(got, want, err_msg=label)
        for got, want in zip(surfelcore.knn_search(p, 8), ref_knn, strict=True):
            np.testing.assert_array_equal(got, want, err_msg=label)
        np.testing.assert_array_equal(surfelcore.farthest_point_sampling(p, 100), ref_fps)


def test_longdouble_converts_to_float64_not_float32():
    assert _as_numeric_array(np.ones((4, 3), np.longdouble), "points").dtype == np.float64
    assert _as_numeric_array(np.ones((4, 3), np.float16), "points").dtype == np.float32
    ld = CLOUD.astype(np.longdouble)
    a = surfelcore.make_surfels(ld, INTENSITY.astype(np.longdouble))
    b = surfelcore.make_surfels(CLOUD, INTENSITY)
    for field in ("positions", "normals", "radii", "valid", "intensity"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    np.testing.assert_array_equal(
        surfelcore.voxel_downsample(ld)[0], surfelcore.voxel_downsample(CLOUD)[0]
    )
    np.testing.assert_array_equal(
        surfelcore.knn_search(ld, 8)[0], surfelcore.knn_search(CLOUD, 8)[0]
    )
    np.testing.assert_array_equal(
        surfelcore.farthest_point_sampling(ld, 50), surfelcore.farthest_point_sampling(CLOUD, 50)
    )


def test_the_core_compares_dtypes_by_kind_and_size():
    pickled = pickle.loads(pickle.dumps(CLOUD))
    assert pickled.dtype is not np.dtype(np.float64)  # an equal dtype, another object
    a = _core.voxel_downsample(pickled, None, 0.3, 1)
    b = _core.voxel_downsample(CLOUD, None, 0.3, 1)
    np.testing.assert_array_equal(a[0], b[0])
    # Byte-swapped data reaching the core directly is refused, never read as garbage.
    with pytest.raises(TypeError, match="native-endian float32 or float64"):
        _core.voxel_downsample(CLOUD.astype(">f8"), None, 0.3, 1)
    with pytest.raises(TypeError, match="intensity must have the points' dtype"):
        _core.voxel_downsample(CLOUD, INTENSITY.astype(np.float32), 0.3, 1)


# --- item 9: collinear points are invalid ----------------------------------------------------


@pytest.mark.parametrize(
    ("direction", "offset", "voxel", "k"),
    [
        ((1.0, 2.0, 3.0), (0.0, 0.0, 1.0), 0.3, 16),  # the (t, 2t, 3t + 1)
        ((1.0, 2.0, 3.0), (0.0, 0.0, 1.0), 0.1, 8),
        ((1.0, 2.0, 3.0), (0.0, 0.0, 1.0), 0.3, 40),
        ((-0.3, 0.7, 0.05), (250.0, -40.0, 3.0), 0.2, 16),
        ((1.0, 0.0, 0.0), (0.0, 5.0, -1.7), 0.3, 16),  # axis-aligned
    ],
)
def test_collinear_points_are_all_invalid(direction, offset, voxel, k):
    t = np.linspace(0.0, 100.0, 20000)
    pts = np.outer(t, direction) + offset
    s = surfelcore.make_surfels(pts, voxel_size=voxel, k=k)
    assert len(s) > 100
    assert not s.valid.any(), f"{int(s.valid.sum())} of {len(s)} collinear surfels valid"
    assert np.all(np.isfinite(s.normals))
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-6)


def test_planes_beside_the_line_stay_valid():
    # The fix must not touch real neighbourhoods: a noisy plane is valid almost everywhere.
    s = surfelcore.make_surfels(CLOUD, voxel_size=0.3)
    assert s.valid.mean() > 0.95
    assert np.all(s.normals[s.valid, 2] > 0.99)


# --- item 11: far coordinates ------------------------------------------------------------------


def test_far_coordinates_warn_and_stay_within_the_documented_resolution():
    far = CLOUD + [1e7, -2e6, 0.0]
    with pytest.warns(UserWarning, match=r"reach 1e\+07 m.*subtract an origin"):
        s = surfelcore.make_surfels(far, voxel_size=0.3)
    with pytest.warns(UserWarning, match="voxel_downsample: coordinates reach"):
        centroids, _, counts = surfelcore.voxel_downsample(far, voxel_size=0.3)
    # The documented limit: half of float32's spacing there (0.5 m at 1e7 m) per coordinate.
    cell = np.floor(far / 0.3).astype(np.int64)
    _, inverse = np.unique(cell[:, [2, 1, 0]], axis=0, return_inverse=True)
    inverse = inverse.ravel()
    exact = np.stack([np.bincount(inverse, far[:, a]) for a in range(3)], 1)
    exact /= np.bincount(inverse)[:, None]
    err = np.abs(centroids.astype(np.float64) - exact)
    assert np.all(err <= 0.5 * np.spacing(np.abs(exact).astype(np.float32)))
    # Normals are computed in a local frame: as good as near the origin.
    near = surfelcore.make_surfels(CLOUD - [0.0, 0.0, 0.0], voxel_size=0.3)
    assert s.valid.mean() > 0.95 and np.all(np.abs(s.normals[s.valid, 2]) > 0.99)
    assert abs(s.valid.mean() - near.valid.mean()) < 0.05
    assert "1e7" in surfelcore.make_surfels.__doc__


def test_coordinates_near_the_origin_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        surfelcore.make_surfels(CLOUD + [5e4, 0.0, 0.0])
        surfelcore.voxel_downsample(CLOUD)


# --- item 12 (first half): intensity beyond float32 ------------------------------------------


@pytest.mark.parametrize("value", [1e300, -1e300, 3.5e38])
def test_intensity_beyond_float32_is_refused(value):
    inten = INTENSITY.copy()
    inten[17] = value
    with pytest.raises(ValueError, match="intensity: values beyond the float32 range"):
        surfelcore.make_surfels(CLOUD, inten)
    with pytest.raises(ValueError, match="intensity"):
        surfelcore.voxel_downsample(CLOUD, inten)


def test_float64_intensity_beyond_float32_with_float32_points_is_refused():
    # The intensity is cast to the points' dtype: 1e300 became Inf and its row was dropped.
    inten = INTENSITY.copy()
    inten[3] = 1e300
    with pytest.raises(ValueError, match="intensity: values beyond the float32 range"):
        surfelcore.make_surfels(CLOUD.astype(np.float32), inten)
    inten[3] = np.inf  # an Inf that was there already is a skipped row, as documented
    s = surfelcore.make_surfels(CLOUD.astype(np.float32), inten)
    assert s.num_skipped == 1


def test_astronomical_extents_are_refused_not_a_hang():
    # A cloud spanning ~1e37 m on a 1e36 m grid passed the voxel grid, then the neighbour
    # search's float32 squared distances overflowed and its widening loop never ended.
    run_isolated(
        """
        import numpy as np, surfelcore
        p = np.random.default_rng(0).normal(size=(2000, 3)) * 1e37
        try:
            surfelcore.make_surfels(p, voxel_size=1e36, k=3)
        except ValueError as exc:
            assert "beyond 1e17 m" in str(exc), exc
            print("OK")
        """,
        timeout=30,
    )


def test_large_intensity_within_float32_is_kept():
    inten = np.full(len(CLOUD), 1e38)
    s = surfelcore.make_surfels(CLOUD, inten, voxel_size=0.3)
    assert np.all(np.isfinite(s.intensity)) and np.all(s.intensity > 9e37)


# --- item 16: messages name the real cause ---------------------------------------------------


def test_tiny_voxel_size_names_voxel_size():
    with pytest.raises(ValueError, match=r"voxel_size is too small for the coordinates.*1e-300"):
        surfelcore.make_surfels(CLOUD, voxel_size=1e-300)
    with pytest.raises(ValueError, match="voxel_size is too small"):
        surfelcore.voxel_downsample(CLOUD, voxel_size=1e-300)


def test_huge_coordinates_name_the_coordinates():
    with pytest.raises(
        ValueError, match=r"points: coordinates are too large.*largest \|coordinate\| 1\.\d+e\+31 m"
    ):
        surfelcore.make_surfels(CLOUD * 1e30)
    # One such row among good ones is an error too, not a silently dropped row.
    pts = CLOUD.copy()
    pts[5] = (1e30, 0.0, 0.0)
    with pytest.raises(ValueError, match="coordinates are too large"):
        surfelcore.make_surfels(pts)


def test_all_nan_intensity_names_intensity():
    with pytest.raises(ValueError, match="intensity: no valid point.*NaN/Inf intensity"):
        surfelcore.make_surfels(CLOUD, np.full(len(CLOUD), np.nan))
    # All-NaN points still say so, without blaming intensity.
    with pytest.raises(ValueError, match=r"^points: no valid point"):
        surfelcore.make_surfels(np.full((100, 3), np.nan), np.full(100, np.nan), k=3)
