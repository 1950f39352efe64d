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
    load_shared_pair,
    perturb_pair,
    shared_data_dir,
    transform_points,
)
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
