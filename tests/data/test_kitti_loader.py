"""KITTI odometry loader on a tiny KITTI-layout folder written here from simulated scans."""

from __future__ import annotations

import os
import shutil
import warnings

import numpy as np
import pytest

from surfelcore.data import (
    KITTI_SPLITS,
    KittiPairs,
    fcgf_pairs,
    read_kitti_calib,
    read_kitti_poses,
)
from surfelcore.eval import registration_errors
from surfelcore.sim import HDL64E, cached_scene, relative_pose, simulate_scan

SENSOR = HDL64E.replace(azimuth_step_deg=0.4)
SEED = 21
SPACING = 2.0  # metres between frames
FRAMES = 14

# A KITTI-like velodyne -> cam0 extrinsic: velodyne (x fwd, y left, z up) to camera
# (x right, y down, z fwd), plus the usual small lever arm.
TR = np.array(
    [
        [0.0, -1.0, 0.0, -0.004],
        [0.0, 0.0, -1.0, -0.076],
        [1.0, 0.0, 0.0, -0.27],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
_rz = np.radians(0.6)
TR[:3, :3] = TR[:3, :3] @ np.array(
    [[np.cos(_rz), -np.sin(_rz), 0], [np.sin(_rz), np.cos(_rz), 0], [0, 0, 1]]
)


def _write_kitti(root, seq: str = "08") -> np.ndarray:
    """Write sequences/<seq>/{velodyne/*.bin, calib.txt} and poses/<seq>.txt by the KITTI
    conventions; return the velodyne poses V_i in the simulator's world."""
    scene = cached_scene(SEED)
    V = np.stack(
        [scene.trajectory.pose(5.0 + SPACING * i, SENSOR.mount_height) for i in range(FRAMES)]
    )
    vel = root / "sequences" / seq / "velodyne"
    vel.mkdir(parents=True)
    for i, Vi in enumerate(V):
        scan = simulate_scan(scene, Vi, SENSOR, seed=100 + i)
        scan.astype("<f4").tofile(vel / f"{i:06d}.bin")
    # KITTI's world is the cam0 frame of frame 0: P_i = inv(W) V_i inv(Tr), W = V_0 inv(Tr)
    Tr_inv = np.linalg.inv(TR)
    W_inv = np.linalg.inv(V[0] @ Tr_inv)
    P = np.stack([W_inv @ Vi @ Tr_inv for Vi in V])
    (root / "poses").mkdir()
    np.savetxt(root / "poses" / f"{seq}.txt", P[:, :3, :].reshape(len(P), 12), fmt="%.12e")
    lines = [f"P{k}: " + " ".join(["7.0e+02"] + ["0.0"] * 11) for k in range(4)]
    lines.append("Tr: " + " ".join(f"{v:.12e}" for v in TR[:3, :].ravel()))
    (root / "sequences" / seq / "calib.txt").write_text("\n".join(lines) + "\n")
    return V


@pytest.fixture(scope="module")
def kitti(tmp_path_factory):
    root = tmp_path_factory.mktemp("kitti")
    return root, _write_kitti(root)


def test_readers(kitti):
    root, V = kitti
    Tr = read_kitti_calib(root / "sequences" / "08" / "calib.txt")
    assert np.allclose(Tr, TR, atol=1e-12)
    P = read_kitti_poses(root / "poses" / "08.txt")
    assert P.shape == (FRAMES, 4, 4) and np.allclose(P[0], np.eye(4), atol=1e-12)


def test_readers_take_files_saved_with_a_byte_order_mark(kitti, tmp_path):
    """A UTF-8 byte-order mark (Windows editors) made the pose file's first number the word
    '\ufeff...' and hid a calib.txt's first line: "has no 'Tr:' line"."""
    root, _ = kitti
    calib = tmp_path / "calib.txt"
    tr_line = next(
        line
        for line in (root / "sequences" / "08" / "calib.txt").read_text().splitlines()
        if line.startswith("Tr:")
    )
    calib.write_text(tr_line + "\n", encoding="utf-8-sig")
    assert calib.read_bytes().startswith(b"\xef\xbb\xbf")
    np.testing.assert_allclose(read_kitti_calib(calib), TR, atol=1e-12)
    poses = tmp_path / "08.txt"
    poses.write_text((root / "poses" / "08.txt").read_text(), encoding="utf-8-sig")
    np.testing.assert_array_equal(
        read_kitti_poses(poses), read_kitti_poses(root / "poses" / "08.txt")
    )


def test_pairs_follow_the_protocol_and_pose_convention(kitti):
    root, V = kitti
    ds = KittiPairs(root, "test", refine="none")
    assert ds.sequences == ["08"] and ds.missing == ["09", "10"]
    assert len(ds) >= 2
    used: set[int] = set()
    for k, (seq, i, j) in enumerate(ds.pairs):
        assert seq == "08" and i < j
        assert np.linalg.norm(V[j, :3, 3] - V[i, :3, 3]) >= 10.0
        # the previous frame is still closer than 10 m: j is the first frame far enough
        assert np.linalg.norm(V[j - 1, :3, 3] - V[i, :3, 3]) < 10.0
        assert not ({i, j} & used)  # pairs do not share frames
        used |= {i, j}
        # source = frame i, target = frame j, p_j = T p_i with T = inv(V_j) V_i, independent of
        # Tr and of KITTI's world frame
        pair = ds[k]
        assert np.allclose(pair.T, relative_pose(V[i], V[j]), atol=1e-9)
        assert pair.name == f"kitti-08-{i:06d}-{j:06d}"
        assert np.array_equal(
            pair.source,
            np.fromfile(root / "sequences/08/velodyne" / f"{i:06d}.bin", "<f4").reshape(-1, 4),
        )


def test_icp_refinement_is_cached(kitti, tmp_path):
    pytest.importorskip("open3d", reason="ICP refinement needs the [bench] extra (open3d)")
    root, V = kitti
    cache = tmp_path / "cache"
    ds = KittiPairs(root, "test", refine="icp", cache_dir=cache)
    seq, i, j = ds.pairs[0]
    pair = ds[0]
    exact = relative_pose(V[i], V[j])
    re, te = registration_errors(pair.T, exact)
    assert re < 0.05 and te < 0.02  # ICP on noisy scans stays at the exact pose
    path = ds.cache_path(0)
    assert path.is_file() and path.is_relative_to(cache)
    assert np.array_equal(np.load(path), pair.T)
    # a new loader reads the cache (proved by planting a recognisable pose there)
    planted = exact.copy()
    planted[:3, 3] += 0.123
    np.save(path, planted)
    again = KittiPairs(root, "test", refine="icp", cache_dir=cache)
    assert again.cache_path(0) == path
    assert np.array_equal(again[0].T, planted)
    # the key depends on the data: edited poses never reuse a stale cache
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    before = KittiPairs(copy, "test", refine="icp", cache_dir=cache).cache_path(0)
    poses = copy / "poses" / "08.txt"
    poses.write_text(poses.read_text() + "")
    lines = poses.read_text().splitlines()
    lines[-1] = lines[-1].replace("e", "E", 1)  # same numbers, different bytes
    poses.write_text("\n".join(lines) + "\n")
    after = KittiPairs(copy, "test", refine="icp", cache_dir=cache).cache_path(0)
    assert before != after and before.name == after.name


def test_missing_and_bad_input(kitti, tmp_path):
    root, _ = kitti
    with pytest.raises(FileNotFoundError, match="root"):
        KittiPairs(root, "train")
    with pytest.raises(ValueError, match="split"):
        KittiPairs(root, "dev")
    with pytest.raises(ValueError, match="refine"):
        KittiPairs(root, "test", refine="gicp")
    assert KittiPairs(root, None, sequences=["8"], refine="none").sequences == ["08"]
    bad = tmp_path / "calib.txt"
    bad.write_text("P0: 1 2 3\n")
    with pytest.raises(ValueError, match="Tr"):
        read_kitti_calib(bad)
    # A FIFO blocked both readers forever; a path of another type got Python's own message.
    fifo = tmp_path / "fifo.txt"
    os.mkfifo(fifo)
    for reader in (read_kitti_calib, read_kitti_poses):
        with pytest.raises(ValueError, match="is not a regular file"):
            reader(fifo)
        with pytest.raises(TypeError, match="path must be a str or os.PathLike"):
            reader(None)
        with pytest.raises(IsADirectoryError, match="is a directory, not a KITTI"):
            reader(tmp_path)
        with pytest.raises(FileNotFoundError, match="no such file"):
            reader(tmp_path / "missing.txt")
    assert KITTI_SPLITS["test"] == ("08", "09", "10") and len(KITTI_SPLITS["train"]) == 6


def test_a_scan_that_is_a_fifo_is_refused_not_read_forever(kitti, tmp_path):
    """np.fromfile blocked forever on a FIFO in velodyne/ (its size, 0, passed the check)."""
    import shutil

    root, _ = kitti
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    pairs = KittiPairs(copy, "test", refine="none")
    scan = copy / "sequences" / "08" / "velodyne" / "000000.bin"
    scan.unlink()
    os.mkfifo(scan)
    with pytest.raises(ValueError, match="000000.bin is not a regular file"):
        pairs[0]


def test_broken_sequences_are_refused_not_an_empty_set(kitti, tmp_path):
    """NaN poses, an empty velodyne/ folder or no pair far enough apart gave an empty set
    (an evaluation of nothing), not the documented errors."""
    import shutil

    root, _ = kitti
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    with pytest.raises(ValueError, match="no two scans of sequences"):
        KittiPairs(copy, "test", refine="none", min_distance=1000.0)
    poses = copy / "poses" / "08.txt"
    lines = poses.read_text().splitlines()
    poses.write_text("\n".join([lines[0].replace(lines[0].split()[3], "nan", 1), *lines[1:]]))
    with pytest.raises(ValueError, match=r"08.txt line 1 must be finite"):
        KittiPairs(copy, "test", refine="none")
    poses.write_text("")
    with pytest.raises(ValueError, match="08.txt holds no pose"):
        KittiPairs(copy, "test", refine="none")
    scaled = np.eye(4)[:3] * 2.0
    poses.write_text(" ".join(f"{v:.6e}" for v in scaled.ravel()) + "\n")
    with pytest.raises(ValueError, match=r"08.txt line 1 must be a rigid pose"):
        KittiPairs(copy, "test", refine="none")
    shutil.copy(root / "poses" / "08.txt", poses)
    for scan in (copy / "sequences" / "08" / "velodyne").glob("*.bin"):
        scan.unlink()
    with pytest.raises(FileNotFoundError, match="velodyne/\\*.bin"):
        KittiPairs(copy, "test", refine="none")


def test_scans_beyond_the_pose_file_are_named_not_dropped_silently(kitti, tmp_path):
    """A pose file a line short (a truncated download) dropped the last scan from every pair
    without a word."""
    root, _ = kitti
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    poses = copy / "poses" / "08.txt"
    lines = poses.read_text().splitlines()
    poses.write_text("\n".join(lines[:-1]) + "\n")
    with pytest.warns(
        UserWarning,
        match=rf"1 of sequence 08's {FRAMES} scans \(from {FRAMES - 1:06d}.bin\) have no line",
    ):
        pairs = KittiPairs(copy, "test", refine="none")
    assert all(j < FRAMES - 1 for _, _, j in pairs.pairs)
    # The whole pose file: no warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        KittiPairs(root, "test", refine="none")


def test_fcgf_pairs_rule():
    pos = np.column_stack([np.arange(40.0), np.zeros(40), np.zeros(40)])  # 1 m apart
    assert fcgf_pairs(pos) == [(0, 10), (11, 21), (22, 32)]
    # a missing frame is skipped as a target and as a source
    frames = [f for f in range(40) if f not in (10, 11)]
    assert fcgf_pairs(pos, frames)[:2] == [(0, 12), (13, 23)]
    assert fcgf_pairs(pos, min_distance=50.0) == []
    with pytest.raises(ValueError, match="positions"):
        fcgf_pairs(np.zeros((5, 2)))


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        # the imaginary part was dropped with a ComplexWarning only; bool read as 0 / 1 m
        ({"positions": np.zeros((40, 3), complex)}, "positions must be a float32 or float64"),
        ({"positions": np.zeros((40, 3), bool)}, "positions must be a float32 or float64"),
        ({"positions": [["0", "0", "0"]] * 40}, "positions must be a float32 or float64"),
        # bool read as frame 1 (and complex) were the range error "frames must be integers in"
        ({"frames": [True, False]}, "frames must hold integers, got bool"),
        ({"frames": np.ones(40, bool)}, "frames must hold integers, got bool"),
        ({"frames": [1j, 2]}, "frames must hold integers, got complex"),
        ({"frames": "12"}, "frames must hold integers, got str"),
        ({"frames": 5}, "frames must be a sequence of frame indices"),  # "'int' not iterable"
        ({"min_distance": 10 + 0j}, "min_distance must be a number, got complex"),
        ({"min_distance": True}, "min_distance must be a number, got bool"),
        ({"window": np.bool_(True)}, "window must be an integer, got bool"),
        ({"window": 5j}, "window must be an integer, got complex"),
    ],
)
def test_fcgf_pairs_refuses_bool_and_complex_naming_the_argument(kwargs, words):
    pos = np.column_stack([np.arange(40.0), np.zeros(40), np.zeros(40)])
    kwargs = {"positions": pos, **kwargs}
    with pytest.raises(TypeError, match=words):
        fcgf_pairs(**kwargs)


def test_fcgf_pairs_takes_integer_positions_and_frame_arrays():
    pos = np.column_stack([np.arange(40), np.zeros(40, int), np.zeros(40, int)])
    assert fcgf_pairs(pos) == [(0, 10), (11, 21), (22, 32)]
    frames = np.array([f for f in range(40) if f not in (10, 11)], dtype=np.uint16)
    assert fcgf_pairs(pos, frames)[:2] == fcgf_pairs(pos, list(frames))[:2] == [(0, 12), (13, 23)]
    assert fcgf_pairs(pos, iter(range(40)))[0] == (0, 10) and fcgf_pairs(pos, []) == []
    # out of range, a float or 2**70 (which overflowed int64 unnamed) stay the range error
    for frames in ([-1], [0.5], [2**70]):
        with pytest.raises(ValueError, match=r"frames must be integers in \[0, 40\)"):
            fcgf_pairs(pos, frames)


def test_eval_cli_on_kitti_test(kitti, tmp_path, monkeypatch, capsys):
    pytest.importorskip("open3d", reason="ICP refinement needs the [bench] extra (open3d)")
    pytest.importorskip("small_gicp", reason="the gicp baseline needs the [bench] extra")
    from surfelcore.cli import main

    root, V = kitti
    monkeypatch.setenv("SURFELCORE_CACHE_DIR", str(tmp_path / "cache"))
    rc = main(
        [
            "eval",
            "--pairs",
            "kitti-test",
            "--kitti-root",
            str(root),
            "--num-pairs",
            "1",
            "--methods",
            "gicp",
            "--no-f1",
            "--no-progress",
            "--output-dir",
            str(tmp_path),
        ]
    )
    assert rc == 0
    assert "KITTI test (08-10): 1 of" in capsys.readouterr().out
    assert list((tmp_path / "cache" / "kitti_icp").glob("*/08_*.npy"))  # refined and cached
    assert (tmp_path / "eval_kitti-test.csv").is_file()


@pytest.mark.parametrize(
    ("kwargs", "error", "words"),
    [
        # every pair of 08 was evaluated twice
        ({"sequences": ["08", "08"]}, ValueError, "sequences: duplicate sequence '08'"),
        ({"sequences": ["8", 8]}, ValueError, "sequences: duplicate sequence '08'"),
        ({"sequences": 8}, TypeError, "sequences must be a sequence of names, got int"),
        ({"sequences": [True]}, TypeError, r"sequences must hold names \(str\), got bool"),
        ({"sequences": [8.0]}, TypeError, r"sequences must hold names \(str\), got float"),
        ({"split": ["test"]}, TypeError, "split must be a string, got list"),  # unhashable
        ({"refine": ["none"]}, TypeError, "refine must be a string, got list"),
        ({"cache_dir": 5}, TypeError, "cache_dir must be a str or os.PathLike, got int"),
        ({"cache_dir": b"/tmp"}, TypeError, "cache_dir must be a str or os.PathLike, got bytes"),
    ],
)
def test_kitti_pairs_refuse_bad_arguments_naming_them(kitti, kwargs, error, words):
    root, _ = kitti
    with pytest.raises(error, match=words):
        KittiPairs(root, **{"refine": "none", **kwargs})


@pytest.mark.parametrize("root", [5, b"/tmp", None])
def test_kitti_pairs_refuse_a_root_that_is_no_path(root):
    with pytest.raises(TypeError, match="root must be a str or os.PathLike"):  # pathlib's error
        KittiPairs(root)


def test_kitti_pairs_take_integer_sequence_names(kitti):
    root, _ = kitti
    ds = KittiPairs(root, None, sequences=[np.int64(8), "09"], refine="none")
    assert ds.sequences == ["08"] and ds.missing == ["09"]


@pytest.mark.parametrize(
    ("index", "error", "words"),
    [
        (True, TypeError, "index must be an integer.*, got bool"),  # was pair 1
        (-99, IndexError, r"index -99 out of range for \d+ pairs"),
    ],
)
@pytest.mark.parametrize("method", ["__getitem__", "gt_pose", "pose", "cache_path"])
def test_kitti_pairs_refuse_bad_indices_naming_them(kitti, method, index, error, words):
    root, _ = kitti
    ds = KittiPairs(root, "test", refine="none")
    with pytest.raises(error, match=words):
        getattr(ds, method)(index)


def test_kitti_pairs_take_numpy_and_negative_indices(kitti):
    root, _ = kitti
    ds = KittiPairs(root, "test", refine="none")
    last = len(ds) - 1
    assert np.array_equal(ds.gt_pose(np.int64(-1)), ds.gt_pose(last))
    assert np.array_equal(ds.pose(np.uint8(0)), ds.gt_pose(0))
    assert ds.cache_path(-1) == ds.cache_path(np.int32(last))
    assert ds[np.int64(0)].name == ds[0].name
