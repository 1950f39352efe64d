"""Simulated splits, perturbation pairs and the shared real pairs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from surfelcore.data import (
    PERTURBATION_LEVELS,
    SHARED_PAIRS,
    SIM_SPLIT_SEEDS,
    Pair,
    PerturbedPairs,
    SimKittiPairs,
    SimMixedPairs,
    load_shared_pair,
    perturb_pair,
    shared_data_dir,
    shared_pairs,
    transform_points,
)
from surfelcore.data._index import item_index
from surfelcore.eval import registration_errors, rotation_error_deg
from surfelcore.sim import HDL64E, make_trajectory, relative_pose

COARSE = HDL64E.replace(azimuth_step_deg=1.0)


def _pair(seed: int = 0, n: int = 500) -> Pair:
    rng = np.random.default_rng(seed)
    src = rng.uniform(-20, 20, (n, 4)).astype(np.float32)
    T = np.eye(4)
    T[:3, 3] = [10.0, 0.5, 0.0]
    return Pair("toy", src, transform_points(T, src), T)


def test_sim_splits_use_disjoint_scenes_and_the_protocol():
    splits = {s: SimKittiPairs(s, num_scenes=3, sensor=COARSE) for s in ("train", "val", "test")}
    seeds = {s: {p[0] for p in d.pairs} for s, d in splits.items()}
    assert not (seeds["train"] & seeds["val"]) and not (seeds["val"] & seeds["test"])
    assert not (seeds["train"] & seeds["test"])
    assert min(seeds["test"]) == SIM_SPLIT_SEEDS["test"]
    test = splits["test"]
    assert len(test) >= 6  # ~200 m drives, one pair per ~11 m
    for seed, _, _, si, sj in test.pairs[:6]:
        traj = make_trajectory(seed)
        Pi, Pj = traj.pose(si, COARSE.mount_height), traj.pose(sj, COARSE.mount_height)
        assert np.linalg.norm(Pj[:3, 3] - Pi[:3, 3]) >= 10.0
    pair = test[1]
    seed, i, j, si, sj = test.pairs[1]
    traj = make_trajectory(seed)
    exact = relative_pose(traj.pose(si, 1.73), traj.pose(sj, 1.73))
    assert np.allclose(pair.T, exact, atol=1e-12)
    again = SimKittiPairs("test", num_scenes=3, sensor=COARSE)[1]
    assert np.array_equal(pair.source, again.source) and np.array_equal(pair.target, again.target)
    assert pair.meta["pose"] == "exact" and pair.name.startswith("sim-test-")
    few = SimKittiPairs("val", num_scenes=2, pairs_per_scene=2, sensor=COARSE)
    assert len(few) == 4
    with pytest.raises(ValueError, match="split"):
        SimKittiPairs("dev")


def test_perturbation_is_exact_and_seeded():
    base = [_pair(0), _pair(1)]
    pp = PerturbedPairs(base, seed=3)
    assert len(pp) == 2 * len(PERTURBATION_LEVELS)
    assert PERTURBATION_LEVELS[:5] == (
        (5.0, 0.1),
        (25.0, 0.5),
        (50.0, 1.0),
        (75.0, 1.5),
        (100.0, 2.0),
    )
    assert PERTURBATION_LEVELS[-1][0] == 180.0
    axes = []
    for idx in range(len(pp)):
        p = pp[idx]
        b, k = divmod(idx, len(PERTURBATION_LEVELS))
        angle, dist = PERTURBATION_LEVELS[k]
        P = p.meta["perturbation"]
        assert abs(rotation_error_deg(P[:3, :3], np.eye(3)) - angle) < 1e-9
        assert abs(np.linalg.norm(P[:3, 3]) - dist) < 1e-12
        # the new source and pose describe the same alignment
        assert np.allclose(transform_points(p.T, p.source)[:, :3], base[b].target[:, :3], atol=1e-3)
        assert np.allclose(p.T @ P, base[b].T, atol=1e-12)
        re, te = registration_errors(np.eye(4), p.T @ P @ np.linalg.inv(base[b].T))
        assert re < 1e-9 and te < 1e-9
        if 0 < angle < 180:
            w, v = np.linalg.eig(P[:3, :3])
            axes.append(np.real(v[:, np.argmin(np.abs(w - 1))]))
    assert np.linalg.matrix_rank(np.array(axes), tol=0.1) == 3  # random, not one axis
    again = PerturbedPairs(base, seed=3)[5]
    assert np.array_equal(again.source, pp[5].source) and np.array_equal(again.T, pp[5].T)
    assert not np.allclose(PerturbedPairs(base, seed=4)[5].T, pp[5].T)
    with pytest.raises(ValueError, match="levels"):
        PerturbedPairs(base, levels=[(200.0, 1.0)])


def test_perturb_pair_keeps_the_target():
    p = _pair(2)
    P = np.eye(4)
    P[:3, 3] = [0.0, 0.0, 1.0]
    q = perturb_pair(p, P)
    assert np.array_equal(q.target, p.target)
    assert np.allclose(q.source[:, 2], p.source[:, 2] + 1.0, atol=1e-5)
    assert np.array_equal(q.source[:, 3], p.source[:, 3])  # intensity untouched


def test_pair_validates():
    src = np.zeros((5, 3))
    with pytest.raises(ValueError, match="T"):
        Pair("x", src, src, np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="source"):
        Pair("x", np.zeros((0, 3)), src, np.eye(4))
    with pytest.raises(ValueError, match="scale"):
        Pair("x", src, src, np.eye(4), scale="space")
    assert Pair("x", src, src, np.eye(4)).source.shape == (5, 4)


_HAVE_SHARED = all((shared_data_dir() / s.source).is_file() for s in SHARED_PAIRS.values())
needs_shared = pytest.mark.skipif(
    not _HAVE_SHARED,
    reason=f"shared real scans not found in {shared_data_dir()} "
    "(set SURFELCORE_DATA to the folder of ../shared/data)",
)


@needs_shared
@pytest.mark.parametrize(
    "name, n_src, n_tgt, scale",
    [
        ("kitti", 120_258, 123_389, "outdoor"),
        ("hdl32", 64_685, 64_056, "outdoor"),
        ("3dmatch", 277_550, 258_342, "indoor"),
    ],
)
def test_shared_pairs_load_by_name_and_align(name, n_src, n_tgt, scale):
    p = load_shared_pair(name)
    assert (len(p.source), len(p.target), p.scale) == (n_src, n_tgt, scale)
    assert p.meta["pose"] == "reference estimate"
    tree = cKDTree(p.target[:, :3])
    rng = np.random.default_rng(0)
    sample = p.source[rng.choice(len(p.source), 5000, replace=False)]
    near = 0.3 if scale == "outdoor" else 0.03  # metres
    ref = np.mean(tree.query(transform_points(p.T, sample)[:, :3])[0] < near)
    ident = np.mean(tree.query(sample[:, :3])[0] < near)
    assert ref > 0.4 and ref > ident + 0.1, (ref, ident)


def test_shared_pair_errors(tmp_path):
    with pytest.raises(ValueError, match="name"):
        load_shared_pair("nuscenes")
    with pytest.raises(FileNotFoundError, match="kitti"):
        load_shared_pair("kitti", root=tmp_path)


def test_sim_mixed_pairs_are_disjoint_per_split_and_reproducible():
    from surfelcore.data import SimMixedPairs
    from surfelcore.sim import draw_pair_options

    val = SimMixedPairs("val", 3)
    assert len(val) == 3
    p = val[1]
    seed = SIM_SPLIT_SEEDS["val"] + 1
    assert p.meta["dataset"] == "sim-mixed" and p.meta["scene_seed"] == seed
    assert p.meta["options"] == draw_pair_options(seed, attempt=p.meta["redraws"])
    assert p.meta["overlap"] >= 0.4 and p.name.startswith(f"sim-mixed-val-{seed}-")
    again = SimMixedPairs("val", 3)[1]
    assert np.array_equal(p.source, again.source) and np.array_equal(p.T, again.T)
    train = SimMixedPairs("train", 3)
    assert train.base != val.base and abs(train.base - val.base) >= 1_000_000
    with pytest.raises(IndexError):
        val[3]
    with pytest.raises(ValueError, match="num_pairs"):
        SimMixedPairs("val", 0)
    with pytest.raises(ValueError, match="split"):
        SimMixedPairs("dev", 2)


# --- bad input is refused naming the argument (audit findings) ---------------------------------


@pytest.mark.parametrize(
    ("levels", "words"),
    [
        ([("5", "0.1")], r"levels\[0\] degrees must be a number, got str"),  # parsed by float()
        ([(True, False)], r"levels\[0\] degrees must be a number, got bool"),  # read as (1, 0)
        ([(5.0, 0.1), (5.0, np.bool_(True))], r"levels\[1\] metres must be a number"),
        ([(1j, 0.1)], r"levels\[0\] degrees must be a number, got complex"),
        ([(5.0,)], r"levels must be a sequence of \(degrees, metres\) pairs"),
        ("51", r"levels must be a sequence of \(degrees, metres\) pairs"),
    ],
)
def test_perturbed_pairs_refuse_levels_that_are_not_numbers(levels, words):
    with pytest.raises(TypeError, match=words):
        PerturbedPairs([_pair()], levels=levels)


def test_perturbed_pairs_take_numpy_and_integer_levels():
    levels = [(np.float32(5.0), 1), (np.int64(25), np.float64(0.5))]
    assert PerturbedPairs([_pair()], levels=levels).levels == ((5.0, 1.0), (25.0, 0.5))


@pytest.mark.parametrize("base", [None, 5, "abc", b"ab"])
def test_perturbed_pairs_refuse_a_base_that_is_no_sequence_when_built(base):
    # None and 5 were accepted and failed in len(); a str is a sequence of str, not of Pair
    with pytest.raises(TypeError, match="base must be a sequence of Pair"):
        PerturbedPairs(base)


@pytest.mark.parametrize(
    ("index", "error", "words"),
    [
        (1.5, TypeError, "index must be an integer or a slice, got float"),
        ("1", TypeError, "index must be an integer or a slice, got str"),
        (np.array([1, 2]), TypeError, "index must be an integer or a slice, got ndarray"),
        (np.array([1]), TypeError, r"got ndarray of dtype int64, shape \(1,\)"),
        (np.array(1.0), TypeError, "index must be an integer or a slice, got ndarray of dtype"),
        (True, TypeError, "index must be an integer or a slice, got bool"),
        (np.True_, TypeError, "index must be an integer or a slice, got bool"),
        (np.array(True), TypeError, "got ndarray of dtype bool"),  # not item 1 either
        (None, TypeError, "index must be an integer or a slice, got NoneType"),
        (8, IndexError, "index 8 out of range for 8 pairs"),
        (-9, IndexError, "index -9 out of range for 8 pairs"),  # PerturbedPairs said "index -1"
    ],
)
def test_the_pair_sequences_index_check_names_the_index(index, error, words):
    """data._index.item_index, the one check behind every pair sequence's [] (the tests of
    each sequence below check that it is used)."""
    with pytest.raises(error, match=words):
        item_index(index, 8)
    assert item_index(np.int64(-1), 8) == item_index(7, 8) == 7
    assert item_index(np.array(-1), 8) == item_index(np.array(7, np.uint8), 8) == 7  # 0-d


@pytest.mark.parametrize(
    ("index", "error", "words"),
    [(True, TypeError, "got bool"), (-9, IndexError, "index -9 out of range for 8 pairs")],
)
def test_perturbed_pairs_refuse_bad_indices_naming_them(index, error, words):
    pp = PerturbedPairs([_pair()])
    assert len(pp) == 8
    with pytest.raises(error, match=words):
        pp[index]


def test_perturbed_pairs_take_numpy_and_negative_indices():
    pp = PerturbedPairs([_pair()], seed=1)
    assert pp[np.int64(-1)].name == pp[7].name == pp[-1].name
    assert np.array_equal(pp[np.uint8(3)].T, pp[3].T)
    assert [p.name for p in pp[-2:]] == [pp[6].name, pp[7].name]


@pytest.mark.parametrize(
    ("index", "error", "words"),
    [
        (1.5, TypeError, "index must be an integer, got float"),
        ("1", TypeError, "index must be an integer, got str"),
        (True, TypeError, "index must be an integer, got bool"),
        (8, IndexError, "index 8 out of range for 8 pairs"),  # was a ValueError
        (-9, IndexError, "index -9 out of range for 8 pairs"),  # was ValueError "at least 0"
    ],
)
def test_perturbation_takes_the_indices_of_the_pairs(index, error, words):
    """perturbation(i) has the rules of pp[i] (item_index): -1 was refused there."""
    pp = PerturbedPairs([_pair()], seed=1)
    with pytest.raises(error, match=words):
        pp.perturbation(index)
    last = pp[7].meta["perturbation"]
    assert np.array_equal(pp.perturbation(-1), last)
    assert np.array_equal(pp.perturbation(np.int64(7)), last)


def test_perturbed_pairs_take_a_0d_integer_seed_as_its_int():
    """A 0-d integer array or tensor (``torch.tensor(3)``, ``np.array(3)``) was refused as the
    seed ("seed must be an integer, got Tensor") while item_index took it as an index."""
    torch = pytest.importorskip("torch")
    want = PerturbedPairs([_pair()], seed=3)
    for seed in (torch.tensor(3), np.array(3), np.array(3, np.uint8), np.int64(3)):
        pp = PerturbedPairs([_pair()], seed=seed)
        assert type(pp.seed) is int and pp.seed == 3, seed
        assert np.array_equal(pp.perturbation(5), want.perturbation(5)), seed


@pytest.mark.parametrize(
    ("seed", "error", "words"),
    [
        (1.9, TypeError, "^seed must be an integer, got float$"),  # was seed 1
        (np.float64(3), TypeError, "^seed must be an integer, got float64$"),
        (True, TypeError, "^seed must be an integer, got bool$"),
        (np.array(True), TypeError, "^seed must be an integer, got ndarray of dtype bool$"),
        (np.array(3.0), TypeError, "^seed must be an integer, got ndarray of dtype float64$"),
        (np.array([3]), TypeError, r"^seed must be an integer, got ndarray .*, shape \(1,\)$"),
        (None, TypeError, "^seed must be an integer, got NoneType$"),
        (-1, ValueError, "^seed must be non-negative, got -1$"),
        (np.array(-1), ValueError, "^seed must be non-negative, got -1$"),
    ],
)
def test_perturbed_pairs_refuse_seeds_that_are_no_integer_naming_seed(seed, error, words):
    with pytest.raises(error, match=words):
        PerturbedPairs([_pair()], seed=seed)


def test_perturbed_pairs_refuse_tensor_seeds_that_are_no_integer_naming_seed():
    torch = pytest.importorskip("torch")
    for seed, error, words in [
        (
            torch.tensor(True),
            TypeError,
            "^seed must be an integer, got Tensor of dtype torch.bool$",
        ),
        (
            torch.tensor(3.0),
            TypeError,
            "^seed must be an integer, got Tensor of dtype torch.float32$",
        ),
        (torch.tensor([3]), TypeError, r"got Tensor of dtype torch.int64, shape \(1,\)$"),
        (torch.tensor(-1), ValueError, "^seed must be non-negative, got -1$"),
    ]:
        with pytest.raises(error, match=words):
            PerturbedPairs([_pair()], seed=seed)


@pytest.mark.parametrize(
    ("pair", "P", "error", "words"),
    [
        ("pair", 2 * np.eye(4), ValueError, "^P must be a rigid pose"),  # said "T must be"
        ("pair", "x", TypeError, "^P must be a 4x4 matrix of numbers"),  # float() conversion
        ("pair", np.eye(3), ValueError, "^P must be a 4x4 matrix"),
        (None, np.eye(4), TypeError, "pair must be a surfelcore.data.Pair, got NoneType"),
        ("source", np.eye(4), TypeError, "pair must be a surfelcore.data.Pair, got ndarray"),
    ],
)
def test_perturb_pair_names_its_arguments(pair, P, error, words):
    p = _pair()
    pair = {"pair": p, "source": p.source}.get(pair, pair)
    with pytest.raises(error, match=words):
        perturb_pair(pair, P)


@pytest.mark.parametrize(
    ("call", "error", "words"),
    [
        (lambda: load_shared_pair(["kitti"]), TypeError, "name must be a string, got list"),
        (lambda: load_shared_pair("kitti", root=5), TypeError, "root must be a str or os.Path"),
        (lambda: load_shared_pair("kitti", root=b"/tmp"), TypeError, "root must be a str or os"),
        (lambda: shared_pairs(5), TypeError, "names must be a list of pair names or one name"),
        (lambda: shared_pairs([5]), TypeError, r"names must hold pair names \(str\), got int"),
        (
            lambda: shared_pairs(["hdl32", "hdl32"]),
            ValueError,
            "names: duplicate pair name 'hdl32'",
        ),
        (lambda: shared_pairs(["kitti"], root=5), TypeError, "root must be a str or os.PathLike"),
        # an array of names was NumPy's "truth value of an array is ambiguous"
        (lambda: shared_pairs(np.array(["nuscenes", "kitti"])), ValueError, "name must be one"),
    ],
)
def test_shared_pairs_refuse_bad_arguments_naming_them(call, error, words):
    with pytest.raises(error, match=words):
        call()


@pytest.mark.parametrize(
    ("call", "words"),
    [
        (lambda: SimMixedPairs(["val"]), "split must be a string, got list"),  # unhashable
        (lambda: SimKittiPairs({}), "split must be a string, got dict"),
        (lambda: SimMixedPairs("val", 2.0), "num_pairs must be an integer, got float"),
        (lambda: SimMixedPairs("val", True), "num_pairs must be an integer, got bool"),
    ],
)
def test_sim_pairs_refuse_bad_arguments_naming_them(call, words):
    with pytest.raises(TypeError, match=words):
        call()


def test_sim_mixed_pairs_bound_num_pairs_to_what_len_returns():
    with pytest.raises(ValueError, match="num_pairs must be at most"):
        SimMixedPairs("val", 10**30)  # was built, and len() overflowed
    assert len(SimMixedPairs("val", np.int64(5))) == 5
    assert len(SimMixedPairs("val", 2**63 - 1)) == 2**63 - 1


@pytest.mark.parametrize(
    ("index", "error", "words"),
    [(True, TypeError, "got bool"), (-3, IndexError, "index -3 out of range for 2 pairs")],
)
def test_sim_kitti_pairs_refuse_bad_indices_naming_them(index, error, words):
    pairs = SimKittiPairs("val", num_scenes=1, pairs_per_scene=2, sensor=COARSE)
    assert len(pairs) == 2
    with pytest.raises(error, match=words):
        pairs[index]
