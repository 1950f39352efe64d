"""refine_pose: convergence on real and simulated pairs, determinism, degenerate and bad inputs.

The real pairs' reference poses are estimates themselves (see ../shared/data/README.md): the
HDL-32 reference sits ~0.3 deg from the GICP optimum of both small_gicp and this refinement,
so the 0.5 deg / 5 cm bound there is about the reference, not about the optimiser.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

import surfelcore
from conftest import load_bin, shared_file
from surfelcore import RefineResult, refine_pose
from surfelcore.data import random_perturbation
from surfelcore.data._synthetic import synthetic_scan
from surfelcore.eval import registration_errors
from surfelcore.geometry import axis_angle_matrix
from surfelcore.registration import PreparedTarget


def perturbed(T: np.ndarray, deg: float, metres: float, seed: int) -> np.ndarray:
    """T with an extra rotation of ``deg`` about a random axis and a shift of ``metres``."""
    return random_perturbation(deg, metres, np.random.default_rng(seed)) @ T


def real_pair(folder: str, source: str, target: str, pose: str):
    src = load_bin(shared_file(folder, source))
    tgt = load_bin(shared_file(folder, target))
    T = np.loadtxt(shared_file(folder, pose))
    return surfelcore.make_surfels(src), surfelcore.make_surfels(tgt), T


@pytest.fixture(scope="module")
def hdl32_pair():
    return real_pair("hdl32", "source.bin", "target.bin", "T_target_source.txt")


@pytest.fixture(scope="module")
def kitti_pair():
    return real_pair("kitti", "000049.bin", "000000.bin", "T_000000_000049.txt")


@pytest.fixture(scope="module")
def sim_pair():
    """A simulated street pair with an exact pose (surfelcore.sim), ~11 m apart."""
    sim = pytest.importorskip("surfelcore.sim", reason="surfelcore.sim needs trimesh + embreex")
    src, tgt, T = sim.make_pair(seed=0)
    return surfelcore.make_surfels(src), surfelcore.make_surfels(tgt), T


@pytest.fixture(scope="module")
def synthetic_pair():
    """Two noisy copies of the embedded street scan, the target rigidly moved (exact pose)."""
    T = np.eye(4)
    T[:3, :3] = axis_angle_matrix([0.1, -0.2, 1.0], 20.0)
    T[:3, 3] = [3.0, -1.0, 0.2]
    tgt = synthetic_scan(seed=1)
    tgt[:, :3] = (tgt[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    source = surfelcore.make_surfels(synthetic_scan(seed=0))
    target = surfelcore.make_surfels(tgt, sensor_origin=T[:3, 3])
    return source, target, T


# --- convergence from a pose 5 deg / 1 m off ------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hdl32_converges_from_5deg_1m(hdl32_pair, seed):
    source, target, T = hdl32_pair
    result = refine_pose(source, target, perturbed(T, 5.0, 1.0, seed))
    re, te = registration_errors(result.transformation, T)
    assert result.converged
    assert re < 0.5 and te < 0.05, (re, te)
    assert result.fitness > 0.7 and 0.0 < result.rmse < 0.1


@pytest.mark.parametrize("seed", [0, 1])
def test_kitti_converges_from_5deg_1m(kitti_pair, seed):
    source, target, T = kitti_pair
    result = refine_pose(source, target, perturbed(T, 5.0, 1.0, seed))
    re, te = registration_errors(result.transformation, T)
    assert result.converged
    assert re < 0.5 and te < 0.05, (re, te)
    assert result.fitness > 0.4  # the pair overlaps about half


@pytest.mark.parametrize("seed", [0, 1])
def test_simulated_pair_converges_to_the_exact_pose(sim_pair, seed):
    source, target, T = sim_pair
    result = refine_pose(source, target, perturbed(T, 5.0, 1.0, seed))
    re, te = registration_errors(result.transformation, T)
    assert result.converged
    # The exact pose is known here, so hold it to much less than the 0.5 deg / 5 cm goal.
    assert re < 0.05 and te < 0.01, (re, te)


def test_synthetic_scan_pair_converges_to_the_exact_pose(synthetic_pair):
    source, target, T = synthetic_pair
    result = refine_pose(source, target, perturbed(T, 5.0, 1.0, 3))
    re, te = registration_errors(result.transformation, T)
    assert result.converged
    assert re < 0.05 and te < 0.01, (re, te)


@pytest.mark.parametrize("residual", ["point_to_plane", "symmetric", "plane_to_plane"])
@pytest.mark.parametrize("kernel", ["huber", "geman_mcclure", "none"])
def test_every_residual_and_kernel_converges_from_a_small_offset(synthetic_pair, residual, kernel):
    source, target, T = synthetic_pair
    result = refine_pose(
        source, target, perturbed(T, 2.0, 0.3, 0), residual=residual, kernel=kernel
    )
    re, te = registration_errors(result.transformation, T)
    assert re < 0.05 and te < 0.01, (residual, kernel, re, te)


# --- determinism and invariants -----------------------------------------------------------


def test_one_and_two_threads_give_identical_results(kitti_pair):
    source, target, T = kitti_pair
    start = perturbed(T, 3.0, 0.5, 7)
    a = refine_pose(source, target, start, num_threads=1)
    b = refine_pose(source, target, start, num_threads=2)
    c = refine_pose(source, target, start, num_threads=3)  # more threads than cores
    for other in (b, c):
        np.testing.assert_array_equal(a.transformation, other.transformation)
        assert (a.fitness, a.rmse, a.iterations, a.converged, a.num_inliers) == (
            other.fitness,
            other.rmse,
            other.iterations,
            other.converged,
            other.num_inliers,
        )


def test_identity_on_identical_clouds_stays_identity(hdl32_pair):
    source, _, _ = hdl32_pair
    result = refine_pose(source, source)
    assert result.converged
    np.testing.assert_allclose(result.transformation, np.eye(4), atol=1e-9)
    assert result.fitness == 1.0 and result.rmse == 0.0
    assert result.num_inliers == len(source)


def test_result_type_and_dtypes(hdl32_pair):
    source, target, T = hdl32_pair
    result = refine_pose(source, target, T)
    assert isinstance(result, RefineResult)
    assert result.transformation.shape == (4, 4) and result.transformation.dtype == np.float64
    np.testing.assert_array_equal(result.transformation[3], [0, 0, 0, 1])
    R = result.transformation[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert isinstance(result.iterations, int) and isinstance(result.converged, bool)
    assert 0.0 <= result.fitness <= 1.0
    with pytest.raises(AttributeError):
        result.fitness = 0.0  # frozen


def test_a_stack_of_starts_equals_separate_calls(hdl32_pair):
    source, target, T = hdl32_pair
    offset = np.eye(4)
    offset[:3, 3] = [0.4, -0.3, 0.1]
    starts = np.stack([T, offset @ T, np.eye(4)])
    results = refine_pose(source, target, starts, max_iterations=12)
    assert isinstance(results, list) and len(results) == 3
    for start, stacked in zip(starts, results, strict=True):
        alone = refine_pose(source, target, start, max_iterations=12)
        np.testing.assert_array_equal(stacked.transformation, alone.transformation)
        assert (stacked.fitness, stacked.iterations) == (alone.fitness, alone.iterations)
    bad = starts.copy()
    bad[1, 0, 0] = 2.0
    with pytest.raises(ValueError, match=r"initial\[1\] must be a rigid"):
        refine_pose(source, target, bad)
    with pytest.raises(ValueError, match="non-empty"):
        refine_pose(source, target, np.zeros((0, 4, 4)))


def test_a_prepared_target_gives_bitwise_the_same_results(hdl32_pair):
    # The kd-tree is built once and reused; every result equals that of the surfels themselves.
    source, target, T = hdl32_pair
    prepared = PreparedTarget(target)
    assert len(prepared) == len(target) and "surfels" in repr(prepared)
    assert not prepared.surfels.positions.flags.writeable  # a copy the tree answers for
    assert not np.shares_memory(prepared.surfels.positions, target.positions)
    starts = np.stack([T, np.eye(4)])
    for initial in (T, starts):
        for kwargs in ({}, {"weighted": False, "residual": "plane_to_plane"}):
            a = refine_pose(source, prepared, initial, max_iterations=8, **kwargs)
            b = refine_pose(source, target, initial, max_iterations=8, **kwargs)
            for x, y in zip(np.atleast_1d(a), np.atleast_1d(b), strict=True):
                np.testing.assert_array_equal(x.transformation, y.transformation)
                assert (x.fitness, x.rmse, x.iterations) == (y.fitness, y.rmse, y.iterations)
    # It pickles (for worker processes: the compiled tree did not) and gives the same bits.
    import pickle

    again = pickle.loads(pickle.dumps(prepared))
    assert not again.surfels.positions.flags.writeable
    a = refine_pose(source, again, T, max_iterations=8)
    b = refine_pose(source, target, T, max_iterations=8)
    np.testing.assert_array_equal(a.transformation, b.transformation)
    # Raw points are turned into surfels first; an empty target and a tree of other
    # positions are refused.
    raw = PreparedTarget(load_bin(shared_file("hdl32", "target.bin")))
    assert len(raw) > 1000
    with pytest.raises(ValueError, match="at least one surfel"):
        PreparedTarget(target.select(np.arange(0)))
    tree = surfelcore._core.TargetTree(target.positions.copy())
    with pytest.raises(ValueError, match="other positions"):
        surfelcore._core.refine_pose(
            source.positions,
            source.normals,
            source.weights,
            target.positions,
            target.normals,
            target.weights,
            np.eye(4)[None],
            surfelcore._core.RefineParams(),
            tree,
        )


def test_a_prepared_targets_surfels_cannot_be_reassigned():
    """`prepared.surfels = None` was accepted and refine_pose then failed deep inside with a
    raw TypeError; other surfels left the kd-tree answering for the old ones. The surfels are
    fixed with the tree: reassigning or deleting them is refused, the target left as it was."""
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-10.0, 10.0, (2000, 3))
    cloud[:1000, 2] = 0.0  # a ground plane, for well-defined normals
    surfels = surfelcore.make_surfels(cloud, voxel_size=0.5)
    other = surfelcore.make_surfels(cloud[:1500], voxel_size=0.5)
    prepared = PreparedTarget(surfels)
    kept = prepared.surfels
    before = refine_pose(surfels, prepared, max_iterations=3)
    for value in (None, other, cloud, "surfels"):
        with pytest.raises(AttributeError, match=r"^PreparedTarget.surfels cannot be reassigned"):
            prepared.surfels = value
    with pytest.raises(AttributeError, match=r"^PreparedTarget.surfels cannot be deleted"):
        del prepared.surfels
    assert prepared.surfels is kept and len(prepared) == len(surfels)
    after = refine_pose(surfels, prepared, max_iterations=3)
    np.testing.assert_array_equal(after.transformation, before.transformation)
    assert (after.fitness, after.rmse) == (before.fitness, before.rmse)


def test_an_aligned_start_annealed_from_a_lower_scale_converges_sooner_to_the_same_pose(
    kitti_pair,
):
    """register's last refinement: a pose already refined on a stride of the source, on every
    surfel. Starting the kernel at the gate (the default, the same as passing the gate) spends
    updates annealing back down; from the final scale it stops sooner at the same optimum."""
    source, target, T = kitti_pair
    coarse = source.select(np.arange(0, len(source), 15))
    start = refine_pose(
        coarse, target, perturbed(T, 5.0, 1.0, 3), max_correspondence_distance=3.0
    ).transformation
    default = refine_pose(source, target, start)
    _same_result(default, refine_pose(source, target, start, kernel_scale_initial=1.0))
    low = refine_pose(source, target, start, kernel_scale_initial=0.1)
    assert default.converged and low.converged
    assert low.iterations < default.iterations
    re, te = registration_errors(low.transformation, default.transformation)
    assert re < 0.01 and te < 0.002, (re, te)
    assert abs(low.fitness - default.fitness) < 0.002


def test_zero_iterations_only_evaluates_the_initial_pose(hdl32_pair):
    source, target, T = hdl32_pair
    result = refine_pose(source, target, T, max_iterations=0)
    np.testing.assert_allclose(result.transformation, T, atol=1e-5)  # projected onto SO(3)
    assert result.iterations == 0 and not result.converged
    assert result.fitness > 0.7


def test_raw_point_arrays_are_turned_into_surfels(synthetic_pair):
    _, _, T = synthetic_pair
    scan = synthetic_scan(seed=0)
    moved = scan.copy()
    moved[:, :3] = (scan[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    result = refine_pose(scan, moved.astype(np.float64), perturbed(T, 2.0, 0.3, 1))
    re, te = registration_errors(result.transformation, T)
    assert result.converged and re < 0.05 and te < 0.01, (re, te)


def test_confidence_weights_matter_and_zero_weights_are_degenerate(synthetic_pair):
    source, target, T = synthetic_pair
    start = perturbed(T, 2.0, 0.3, 2)
    weighted = refine_pose(source, target, start)
    unweighted = refine_pose(source, target, start, weighted=False)
    assert not np.array_equal(weighted.transformation, unweighted.transformation)
    blind = surfelcore.Surfels(source.positions, source.normals, np.ones(len(source), np.float32))
    result = refine_pose(blind, target, start)  # radii 1: confidence 0 everywhere
    assert not result.converged and result.iterations == 0
    np.testing.assert_allclose(result.transformation, start, atol=1e-9)


# --- degenerate cases: converged=False, never NaN -------------------------------------------


def test_no_overlap_gives_converged_false_and_the_initial_pose(hdl32_pair):
    source, target, _ = hdl32_pair
    far = np.eye(4)
    far[:3, 3] = [500.0, 0.0, 0.0]
    result = refine_pose(source, target, far)
    assert not result.converged and result.iterations == 0
    np.testing.assert_array_equal(result.transformation, far)
    assert result.fitness == 0.0 and result.rmse == 0.0 and result.num_inliers == 0


def test_a_single_plane_stays_finite():
    # Three of six degrees of freedom are unobservable on a plane: LDLT must not give NaN.
    # Built by hand (a 0.3 m grid of upward surfels) so that only the refinement is tested.
    g = np.arange(-10.0, 10.0, 0.3)
    x, y = np.meshgrid(g + 12.0, g)
    positions = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, -1.7)])
    normals = np.tile([0.0, 0.0, 1.0], (len(positions), 1))
    s = surfelcore.Surfels(positions, normals, np.full(len(positions), 0.2))
    start = np.eye(4)
    start[:3, :3] = axis_angle_matrix([0.0, 0.0, 1.0], 3.0)  # in-plane: unobservable
    start[:3, 3] = [0.4, -0.3, 0.2]
    result = refine_pose(s, s, start)
    assert np.all(np.isfinite(result.transformation))
    assert abs(result.transformation[2, 3]) < 1e-3  # the observable offset is removed
    R = result.transformation[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)


@pytest.mark.parametrize("residual", ["point_to_plane", "symmetric", "plane_to_plane"])
def test_a_plane_constrains_three_directions_and_the_other_three_do_not_move(residual):
    """On a plane, translation along it and rotation about its normal are unconstrained. The
    symmetric residual's rounding left ~1e-30 pivots there, and dividing by them threw the pose
    ~5 km along the plane (fitness 0); now no step is taken along them."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(-10.0, 10.0, (3000, 2))
    plane = surfelcore.Surfels(
        np.c_[xy, np.zeros(3000)].astype(np.float32),
        np.tile(np.float32([0, 0, 1]), (3000, 1)),
        np.zeros(3000, np.float32),
    )
    start = np.eye(4)
    start[:3, 3] = [0.2, 0.3, 0.1]
    r = refine_pose(plane, plane, start, residual=residual)
    T = r.transformation
    assert np.all(np.isfinite(T))
    assert abs(T[2, 3]) < 1e-6  # the constrained offset is removed
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-9)
    assert np.linalg.norm(T[:2, 3]) <= np.linalg.norm(start[:2, 3]) + 1e-9  # no jump along it
    assert r.fitness > 0.8


def test_too_few_surfels_give_converged_false():
    s = surfelcore.Surfels(
        np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]),
        np.tile([0, 0, 1.0], (3, 1)),
        np.zeros(3),
    )
    result = refine_pose(s, s)
    assert not result.converged and np.all(np.isfinite(result.transformation))


def test_a_python_thread_keeps_running_while_refine_pose_works(kitti_pair):
    source, target, T = kitti_pair
    ticks: list[float] = []
    done = threading.Event()

    def ticker() -> None:
        while not done.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    thread = threading.Thread(target=ticker)
    thread.start()
    try:
        start = time.perf_counter()
        refine_pose(source, target, perturbed(T, 5.0, 1.0, 0), num_threads=1)
        end = time.perf_counter()
    finally:
        done.set()
        thread.join()
    inside = [x for x in ticks if start < x < end]
    assert end - start > 0.02
    assert len(inside) >= 5, (len(inside), end - start)


# --- bad inputs ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small():
    return surfelcore.make_surfels(synthetic_scan(seed=0, azimuth_steps=256))


@pytest.mark.parametrize(
    "initial, match",
    [
        (np.eye(3), "initial must be a 4x4"),
        (np.full((4, 4), np.nan), "initial must be finite"),
        (np.diag([2.0, 1.0, 1.0, 1.0]), "rigid"),
        (np.diag([-1.0, 1.0, 1.0, 1.0]), "rigid"),
        (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 1.0]]), "last row"),
    ],
)
def test_bad_initial_pose_raises(small, initial, match):
    with pytest.raises(ValueError, match=match):
        refine_pose(small, small, initial)


def test_ragged_initial_poses_name_initial(small):
    with pytest.raises(ValueError, match=r"^initial must be a \(4, 4\) or \(K, 4, 4\)"):
        refine_pose(small, small, [np.eye(4).tolist(), np.eye(3).tolist()])


def test_a_numpy_bool_is_a_bool(small):
    a = refine_pose(small, small, weighted=np.bool_(False), max_iterations=2)
    b = refine_pose(small, small, weighted=False, max_iterations=2)
    _same_result(a, b)


def test_bad_initial_dtype_raises(small):
    with pytest.raises(TypeError, match="initial"):
        refine_pose(small, small, np.eye(4, dtype=bool))


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(max_correspondence_distance=0.0), ValueError, "max_correspondence_distance"),
        (dict(max_correspondence_distance=float("inf")), ValueError, "max_correspondence"),
        (dict(max_correspondence_distance="1"), TypeError, "max_correspondence_distance"),
        (dict(max_iterations=-1), ValueError, "max_iterations"),
        (dict(max_iterations=2.5), TypeError, "max_iterations"),
        (dict(residual="point_to_point"), ValueError, "residual"),
        (dict(residual=3), TypeError, "residual"),
        (dict(kernel="cauchy"), ValueError, "kernel"),
        (dict(kernel_scale=-0.1), ValueError, "kernel_scale"),
        (dict(kernel_scale=2.0), ValueError, "kernel_scale"),
        (dict(kernel_anneal=1.5), ValueError, "kernel_anneal"),
        (dict(kernel_scale_initial=0.05), ValueError, "kernel_scale_initial"),
        (dict(kernel_scale_initial=1.5), ValueError, "kernel_scale_initial"),
        (dict(kernel_scale_initial=float("nan")), ValueError, "kernel_scale_initial"),
        (dict(kernel_scale_initial="0.5"), TypeError, "kernel_scale_initial"),
        (dict(kernel_scale=10**400), ValueError, "kernel_scale"),  # was an OverflowError
        (dict(max_normal_angle_deg=120.0), ValueError, "max_normal_angle_deg"),
        (dict(plane_epsilon=0.0), ValueError, "plane_epsilon"),
        (dict(plane_epsilon=2.0), ValueError, "plane_epsilon"),
        # a subnormal ratio overflowed the covariance inverse: the pose stayed, "converged"
        (dict(plane_epsilon=1e-320), ValueError, "plane_epsilon"),
        (dict(inlier_distance=0.0), ValueError, "inlier_distance"),
        (dict(rotation_epsilon_deg=-1.0), ValueError, "rotation_epsilon_deg"),
        (dict(translation_epsilon=float("nan")), ValueError, "translation_epsilon"),
        (dict(translation_epsilon="small"), TypeError, "translation_epsilon"),
        (dict(min_correspondences=3), ValueError, "min_correspondences"),
        (dict(weighted=1), TypeError, "weighted"),
        (dict(num_threads=0), ValueError, "num_threads"),
    ],
)
def test_bad_parameters_raise_naming_the_argument(small, kwargs, error, match):
    with pytest.raises(error, match=match):
        refine_pose(small, small, **kwargs)


def test_bad_source_and_target_raise_naming_the_argument(small):
    with pytest.raises(TypeError, match="source"):
        refine_pose("scan.bin", small)
    with pytest.raises(TypeError, match="target"):
        refine_pose(small, {"positions": small.positions})
    with pytest.raises(ValueError, match="source"):
        refine_pose(np.zeros((10, 2)), small)
    with pytest.raises(ValueError, match="target"):
        refine_pose(small, np.zeros((0, 3)))
    empty = small.select(np.zeros(len(small), dtype=bool))
    with pytest.raises(ValueError, match="at least one surfel"):
        refine_pose(small, empty)


def test_non_unit_normals_are_rejected_by_the_core(small):
    with pytest.raises(ValueError, match="normals must be unit"):  # the constructor refuses
        surfelcore.Surfels(small.positions, small.normals * 2.0, small.radii)
    bad = surfelcore.Surfels(small.positions, small.normals, small.radii)
    with pytest.raises(dataclasses.FrozenInstanceError):
        bad.normals = small.normals * 2.0  # type: ignore[misc]
    object.__setattr__(bad, "normals", small.normals * 2.0)  # past Python: the core's own guard
    with pytest.raises(ValueError, match="source normals"):
        refine_pose(bad, small)


# --- thread invariance, the bound parameters, the exact 1-NN (rel-reg) ---------------------


def _same_result(a: RefineResult, b: RefineResult) -> None:
    np.testing.assert_array_equal(a.transformation, b.transformation)
    assert (a.fitness, a.rmse, a.iterations, a.converged, a.num_inliers) == (
        b.fitness,
        b.rmse,
        b.iterations,
        b.converged,
        b.num_inliers,
    )


def test_hdl32_one_two_three_threads_are_bitwise_equal(hdl32_pair):
    source, target, T = hdl32_pair
    starts = np.stack([perturbed(T, 4.0, 0.8, 11), np.eye(4)])
    runs = [refine_pose(source, target, starts, num_threads=nt) for nt in (1, 2, 3)]
    assert runs[0][0].converged  # a real refinement, not a trivial early stop
    for other in runs[1:]:
        for a, b in zip(runs[0], other, strict=True):
            _same_result(a, b)


def _core_params():
    from surfelcore import _core

    return _core.RefineParams


def test_refine_params_defaults_are_refine_config():
    from dataclasses import fields

    from surfelcore.config import RefineConfig

    params = _core_params()()
    config = RefineConfig()
    for f in fields(RefineConfig):  # every config field has a C++ field of the same meaning
        if f.name != "kernel_scale_initial":
            assert getattr(params, f.name) == getattr(config, f.name), f.name
    # The annealing starts at the pair gate (refine_pose passes it for None), so the core's
    # default is the gate's.
    assert config.kernel_scale_initial is None
    assert params.kernel_scale_initial == config.max_correspondence_distance
    assert params.num_threads == 0  # every core


@pytest.mark.parametrize(
    ("change", "error", "words"),
    [
        ({"max_iterations": -1}, ValueError, "max_iterations must be at least 0"),
        ({"max_iterations": 2.5}, TypeError, "max_iterations must be an integer"),
        ({"kernel_scale": 5.0}, ValueError, "must not exceed max_correspondence_distance"),
        ({"residual": "icp"}, ValueError, "residual must be one of"),
        ({"kernel_scale_initial": 0.01}, ValueError, "kernel_scale_initial .* must lie between"),
        ({"translation_epsilon": float("nan")}, ValueError, "translation_epsilon must be a finite"),
        ({"min_correspondences": 3}, ValueError, "min_correspondences must be at least 6"),
    ],
)
def test_refine_config_is_checked_when_built(hdl32_pair, change, error, words):
    """RefineConfig checked nothing when built (refine_pose did, at call time); one check now
    serves both, so the keyword of the same name gets the same message."""
    import dataclasses

    from surfelcore.config import REFINE_DEFAULTS, RefineConfig

    with pytest.raises(error, match=words):
        RefineConfig(**change)
    with pytest.raises(error, match=words):
        dataclasses.replace(REFINE_DEFAULTS, **change)
    src, tgt, _ = hdl32_pair
    with pytest.raises(error, match=words):
        surfelcore.refine_pose(src, tgt, **change)


def test_refine_config_stores_plain_numbers_and_keywords_override_it(hdl32_pair):
    import numpy as np

    from surfelcore.config import RefineConfig

    c = RefineConfig(max_iterations=np.int64(5), kernel_scale=np.float32(0.25))
    assert type(c.max_iterations) is int and type(c.kernel_scale) is float
    src, tgt, T = hdl32_pair
    a = surfelcore.refine_pose(src, tgt, T, config=c, max_iterations=2)
    b = surfelcore.refine_pose(
        src, tgt, T, config=RefineConfig(max_iterations=2, kernel_scale=0.25)
    )
    assert a.iterations <= 2 and np.array_equal(a.transformation, b.transformation)


def test_refine_params_repr_and_keywords():
    RefineParams = _core_params()
    p = RefineParams(residual="symmetric", kernel="none", max_iterations=7, num_threads=2)
    assert (p.residual, p.kernel, p.max_iterations, p.num_threads) == ("symmetric", "none", 7, 2)
    text = repr(p)
    assert text.startswith("RefineParams(residual='symmetric', kernel='none',")
    for name in ("max_correspondence_distance", "max_normal_angle_deg", "min_correspondences"):
        assert f"{name}=" in text
    assert "max_iterations=7" in text


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(max_iterations=2**31), ValueError, "max_iterations"),
        (dict(min_correspondences=2**64), ValueError, "min_correspondences"),
        (dict(num_threads=-1), ValueError, "num_threads"),
        (dict(max_iterations=1.0), TypeError, "max_iterations"),
        (dict(min_correspondences=True), TypeError, "min_correspondences"),
        (dict(residual="point_to_point"), ValueError, "residual"),
        (dict(kernel="cauchy"), ValueError, "kernel"),
        (dict(max_iteration=3), TypeError, "max_iteration"),
    ],
)
def test_refine_params_refuse_bad_fields_naming_them(kwargs, error, match):
    with pytest.raises(error, match=match):
        _core_params()(**kwargs)


def test_refine_pose_defaults_equal_the_core_defaults(hdl32_pair):
    """refine_pose's Python defaults and a default RefineParams give the same bits."""
    from surfelcore import _core
    from surfelcore.registration._refine import _weights

    source, target, T = hdl32_pair
    start = perturbed(T, 3.0, 0.5, 5)
    py = refine_pose(source, target, start)
    (core,) = _core.refine_pose(
        source.positions,
        source.normals,
        _weights(source, True),
        target.positions,
        target.normals,
        _weights(target, True),
        start[None],
        _core_params()(),
    )
    np.testing.assert_array_equal(py.transformation, core["transformation"])
    assert (py.iterations, py.num_inliers) == (core["iterations"], core["num_inliers"])


@pytest.mark.parametrize("name", ["max_iterations", "min_correspondences", "num_threads"])
@pytest.mark.parametrize("value", [2**31, 2**64, -1])
def test_out_of_range_integers_raise_naming_the_argument(small, name, value):
    # 2**31 and 2**64 used to reach pybind11 and give its "incompatible function arguments" dump.
    with pytest.raises(ValueError, match=name):
        refine_pose(small, small, **{name: value})


def test_equidistant_targets_pair_with_the_smallest_index(hdl32_pair):
    """Exact 1-NN, ties to the smallest target index: a duplicate of every target surfel
    appended as invalid (weight 0) changes nothing; prepended, it takes every pair."""
    source, target, T = hdl32_pair
    start = perturbed(T, 2.0, 0.3, 2)
    dead = surfelcore.Surfels(
        target.positions, target.normals, target.radii, valid=np.zeros(len(target), dtype=bool)
    )

    def joined(a, b):
        return surfelcore.Surfels(
            np.concatenate([a.positions, b.positions]),
            np.concatenate([a.normals, b.normals]),
            np.concatenate([a.radii, b.radii]),
            valid=np.concatenate([a.valid, b.valid]),
        )

    _same_result(
        refine_pose(source, target, start), refine_pose(source, joined(target, dead), start)
    )
    shadowed = refine_pose(source, joined(dead, target), start)
    assert not shadowed.converged and shadowed.iterations == 0
