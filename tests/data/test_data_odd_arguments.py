"""Odd but plausible input to surfelcore.data that was read as something else, paired and then
failed, or failed with Python's own unnamed error: an empty KITTI sequence name, scans not named
by their frame's six digits, a pair perturbed twice, and a SurfelPairDataset of what is no Pair.
"""

from __future__ import annotations

import numpy as np
import pytest

from surfelcore.data import (
    KittiPairs,
    Pair,
    PerturbedPairs,
    perturb_pair,
    random_perturbation,
    shared_pairs,
    transform_points,
)

_TR = "Tr: 0 -1 0 0 0 0 -1 0 1 0 0 0"  # velodyne (x fwd, z up) -> cam0 (z fwd, y down)


def _kitti(root, seq: str = "08", frames: int = 24, name=lambda i: f"{i:06d}"):
    """A tiny KITTI odometry folder: random scans, the camera driving 1 m per frame."""
    vel = root / "sequences" / seq / "velodyne"
    vel.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(frames):
        rng.uniform(-5.0, 5.0, (64, 4)).astype("<f4").tofile(vel / f"{name(i)}.bin")
    P = np.tile(np.eye(4)[:3], (frames, 1, 1))
    P[:, 2, 3] = np.arange(frames, dtype=float)
    (root / "poses").mkdir()
    np.savetxt(root / "poses" / f"{seq}.txt", P.reshape(frames, 12), fmt="%.9e")
    (root / "sequences" / seq / "calib.txt").write_text(_TR + "\n")
    return root


def test_an_empty_sequence_name_is_refused_not_read_as_sequence_00(tmp_path):
    """ "".zfill(2) is "00": a trailing comma ("08,".split(",")) read sequence 00 as well."""
    root = _kitti(tmp_path, "00")
    pairs = KittiPairs(root, None, sequences=["0"], refine="none")
    assert pairs.sequences == ["00"] and pairs.pairs == [("00", 0, 10), ("00", 11, 21)]
    assert np.allclose(pairs[-1].T[:3, 3], [-10.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="sequences: an empty name"):
        KittiPairs(root, None, sequences=[""], refine="none")
    with pytest.raises(ValueError, match="sequences: an empty name"):
        KittiPairs(root, None, sequences="08,".split(","), refine="none")


@pytest.mark.parametrize("name", [str, lambda i: f"{i:010d}"], ids=["unpadded", "ten-digit"])
def test_scans_not_named_by_six_digits_are_refused_when_built(tmp_path, name):
    """0.bin or KITTI-360's 0000000000.bin were listed and paired, then every item failed on a
    000000.bin that the folder never held (in a DataLoader worker, at the first item)."""
    root = _kitti(tmp_path, name=name)
    with pytest.raises(ValueError, match=r"velodyne/0+\.bin is not named as KITTI's scans"):
        KittiPairs(root, None, sequences=["08"], refine="none")


def _pair(n: int = 300) -> Pair:
    pts = np.random.default_rng(1).uniform(-10.0, 10.0, (n, 3))
    return Pair("toy", pts, pts, np.eye(4))


def test_a_twice_perturbed_pair_records_the_whole_perturbation():
    """meta["perturbation"] (where SurfelPairDataset puts the source's sensor) was the last
    perturbation only: metres from where a PerturbedPairs of a PerturbedPairs moved it."""
    base = [_pair()]
    inner = PerturbedPairs(base, [(30.0, 1.0)], seed=1)
    outer = PerturbedPairs(inner, [(40.0, 2.0)], seed=2)
    p = outer[0]
    moved = transform_points(p.meta["perturbation"], base[0].source)
    assert np.allclose(moved, p.source, atol=1e-4)
    assert np.allclose(p.T @ p.meta["perturbation"], base[0].T, atol=1e-12)
    # one perturbation is recorded as it was, bitwise
    P = random_perturbation(25.0, 0.5, np.random.default_rng(3))
    assert np.array_equal(perturb_pair(base[0], P).meta["perturbation"], P)
    q = perturb_pair(perturb_pair(base[0], P), P)
    assert np.allclose(
        transform_points(q.meta["perturbation"], base[0].source), q.source, atol=1e-4
    )


def test_perturbing_a_pair_whose_meta_perturbation_is_no_pose_names_it():
    odd = Pair("toy", np.zeros((3, 3)), np.zeros((3, 3)), np.eye(4), meta={"perturbation": 0.1})
    with pytest.raises(ValueError, match=r'pair\.meta\["perturbation"\] must be a 4x4'):
        perturb_pair(odd, np.eye(4))


def test_surfel_dataset_refuses_what_is_no_pair_naming_pairs():
    """A str passed (len() and indexing) and a list of (source, target) tuples or a level in
    meta["perturbation"] failed at dataset[0] with "'tuple' object has no attribute 'scale'"
    or "'float' object is not subscriptable"."""
    pytest.importorskip("torch")
    from surfelcore.data import SurfelPairDataset

    for pairs in ("pairs.txt", b"pairs"):
        with pytest.raises(TypeError, match="pairs must be a sequence of Pair"):
            SurfelPairDataset(pairs, 16)
    pts = np.zeros((8, 3))
    with pytest.raises(TypeError, match="pairs must hold surfelcore.data.Pair, got tuple"):
        SurfelPairDataset([(pts, pts)], 16)[0]
    odd = Pair("toy", _pair().source, _pair().target, np.eye(4), meta={"perturbation": 0.1})
    with pytest.raises(ValueError, match=r'meta\["perturbation"\] must be a 4x4 matrix'):
        SurfelPairDataset([odd], 16)[0]


def test_a_pair_reads_masked_entries_as_missing_and_names_a_ragged_scan():
    """np.asarray dropped the mask (the hidden values became points), and a ragged list was
    NumPy's unnamed "inhomogeneous shape"."""
    cloud = np.random.default_rng(0).uniform(-20, 20, (50, 4))
    mask = np.zeros_like(cloud, dtype=bool)
    mask[3, 0] = True
    pair = Pair("m", np.ma.masked_array(cloud, mask), cloud, np.eye(4))
    assert np.isnan(pair.source[3, 0]) and np.isfinite(np.delete(pair.source, 3, axis=0)).all()
    np.testing.assert_array_equal(pair.target, cloud.astype(np.float32))
    with pytest.raises(TypeError, match=r"target must be an \(N, 3\) or \(N, 4\) array"):
        Pair("r", cloud, [[1.0, 2.0, 3.0], [1.0, 2.0]], np.eye(4))


def test_a_shared_pair_under_both_of_its_names_is_refused():
    """["real/ouster_tilted", "ouster_tilted"] loaded (and scored) one pair twice; refused
    before any file is read."""
    with pytest.raises(ValueError, match="duplicate pair name 'ouster_tilted'"):
        shared_pairs(["real/ouster_tilted", "ouster_tilted"])


def test_a_shared_root_under_home_is_expanded(tmp_path, monkeypatch):
    """root="~/data" was looked up as a folder named "~" (KittiPairs and $SURFELCORE_DATA
    expand it)."""
    from surfelcore.data import load_shared_pair

    monkeypatch.setenv("HOME", str(tmp_path))
    with pytest.raises(FileNotFoundError, match=f"missing {tmp_path}/nowhere/hdl32/source.bin"):
        load_shared_pair("hdl32", root="~/nowhere")
