"""KITTI odometry pairs under the FCGF / PointDSC registration protocol.

Layout (the official ``data_odometry_velodyne`` + ``data_odometry_poses`` + calib archives)::

    root/sequences/NN/velodyne/XXXXXX.bin   (N, 4) float32 x, y, z, reflectance
    root/sequences/NN/calib.txt             a "Tr:" line: 12 numbers, velodyne -> cam0
    root/poses/NN.txt                       one line per frame: 12 numbers, cam0 pose in world

Pose convention. ``poses/NN.txt`` gives ``P_i = T_world_cam0(i)``, so with ``Tr = T_cam0_velo``
the velodyne pose is ``V_i = P_i @ Tr``. A pair (i, j), i < j, has source = frame i, target =
frame j and ``T = inv(V_j) @ V_i`` (``p_j = T @ p_i``).
"""

from __future__ import annotations

import hashlib
import numbers
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import overload

import numpy as np

from .._atomic import atomic_output
from ..io import _read_kitti_bin, _regular_file
from ..surfels._validation import (
    _as_numeric_array,
    as_path,
    choice,
    integer,
    positive_float,
    rigid_pose,
)
from ._index import item_index
from ._pair import Pair
from ._paths import default_cache_dir

KITTI_SPLITS: dict[str, tuple[str, ...]] = {
    "train": ("00", "01", "02", "03", "04", "05"),
    "val": ("06", "07"),
    "test": ("08", "09", "10"),
}
"""Sequences per split in FCGF (Choy et al., 2019) and PointDSC (Bai et al., 2021)."""

ICP_REFINE_VOXEL = 0.05
"""Voxel (m) of the clouds in the ICP refinement, as FCGF's 5 cm quantisation."""
ICP_REFINE_DISTANCE = 0.2
"""Max correspondence distance (m) of the refinement ICP (FCGF)."""
ICP_REFINE_ITERATIONS = 200
"""Iterations of the refinement ICP (FCGF)."""


# KITTI's pose and calibration files print 6-12 significant digits: rigid to far better than
# this; a NaN, a scale or a transposed file is not.
_KITTI_POSE_TOLERANCE = 1e-4


def read_kitti_poses(path: str | os.PathLike[str]) -> np.ndarray:
    """Read ``poses/NN.txt``: (K, 4, 4) float64, one camera pose ``T_world_cam0`` per frame.

    ``ValueError`` naming the file and line for an empty file, a line of other than 12
    numbers, or a pose that is not rigid (NaN, a scale, a reflection)."""
    path = _regular_file(path, "a KITTI pose file")  # a FIFO would block np.loadtxt forever
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # numpy's "input contained no data"
        try:
            # utf-8-sig: a file saved with a byte-order mark (Windows editors) read as the
            # word '\ufeff1' on line 1
            raw = np.loadtxt(path, dtype=np.float64, ndmin=2, encoding="utf-8-sig")
        except (ValueError, UnicodeDecodeError) as exc:  # ragged lines, words, binary files
            raise ValueError(f"path: {path} is not a KITTI pose file: {exc}") from None
    if raw.size == 0:
        raise ValueError(f"path: {path} holds no pose")
    if raw.shape[1] != 12:
        raise ValueError(f"path: {path} must have 12 numbers per line, got {raw.shape[1]}")
    poses = np.tile(np.eye(4), (len(raw), 1, 1))
    poses[:, :3, :] = raw.reshape(-1, 3, 4)
    for k, T in enumerate(poses):
        rigid_pose(T, f"path: {path} line {k + 1}", _KITTI_POSE_TOLERANCE)
    return poses


def read_kitti_calib(path: str | os.PathLike[str]) -> np.ndarray:
    """Read ``Tr`` (velodyne -> cam0, (4, 4) float64) from a KITTI odometry ``calib.txt``."""
    path = _regular_file(path, "a KITTI calib.txt")  # a FIFO would block read_text forever
    try:
        # utf-8-sig: a byte-order mark hid a first 'Tr:' line ("has no 'Tr:' line")
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError:
        raise ValueError(f"path: {path} is not a KITTI calib.txt (not text)") from None
    for line in lines:
        key, _, values = line.partition(":")
        if key.strip() in ("Tr", "Tr_velo_to_cam", "Tr_velo_cam"):
            try:
                nums = np.array(values.split(), dtype=np.float64)
            except ValueError:
                raise ValueError(f"path: {path}: the Tr line must hold 12 numbers") from None
            if nums.size != 12:
                raise ValueError(f"path: {path}: the Tr line must hold 12 numbers, got {nums.size}")
            T = np.eye(4)
            T[:3, :] = nums.reshape(3, 4)
            return rigid_pose(T, f"path: {path}: the Tr line", _KITTI_POSE_TOLERANCE)
    raise ValueError(f"path: {path} has no 'Tr:' line")


def fcgf_pairs(
    positions: np.ndarray,
    frames: Sequence[int] | None = None,
    min_distance: float = 10.0,
    window: int = 100,
) -> list[tuple[int, int]]:
    """Non-overlapping frame pairs at least ``min_distance`` apart, FCGF's greedy rule.

    Starting at the first frame ``i``, the target is the first later frame ``j`` (within
    ``window`` frames) whose sensor is at least ``min_distance`` metres away; the next source is
    ``j + 1``. (FCGF's reference code takes ``j - 1``, which is just under 10 m; we keep the
    stated ">= 10 m" rule.)

    Parameters
    ----------
    positions : (K, 3) float
        Sensor positions of every frame (metres).
    frames : sequence of int, optional
        The frame indices that exist (default: all ``K``).
    min_distance : float
    window : int

    Returns
    -------
    list of (i, j)
        Frame indices, ``i < j``.
    """
    # complex positions lost their imaginary part with a ComplexWarning only, bool ones read as
    # 0 / 1 m and strings were parsed: refused, naming the argument
    pos = _as_numeric_array(positions, "positions").astype(np.float64, copy=False)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions must have shape (K, 3), got {pos.shape}")
    if not np.all(np.isfinite(pos)):
        raise ValueError("positions must be finite")
    # Checked, not coerced: -1 wrapped to the last frame, 0.7 became 0, window=-5 slid through a
    # negative slice, min_distance=-1 paired every neighbour and NaN none.
    positive_float(min_distance, "min_distance")
    window = integer(window, "window", 1, 2**63 - 1)
    index = np.arange(len(pos)) if frames is None else _frame_indices(frames, len(pos))
    have = np.zeros(len(pos), dtype=bool)
    have[index] = True
    pairs: list[tuple[int, int]] = []
    i = int(np.argmax(have)) if have.any() else len(pos)
    while i < len(pos):
        if have[i]:
            hi = min(len(pos), i + window + 1)
            d = np.linalg.norm(pos[i + 1 : hi] - pos[i], axis=1)
            cand = np.nonzero((d >= min_distance) & have[i + 1 : hi])[0]
            if len(cand):
                j = i + 1 + int(cand[0])
                pairs.append((i, j))
                i = j + 1
                continue
        i += 1
    return pairs


def _frame_indices(frames: object, count: int) -> np.ndarray:
    """``frames`` as int64 indices in ``[0, count)``, or ``TypeError`` / ``ValueError`` naming
    it. bool is no index (True read as frame 1) and complex or str no number: ``TypeError``, as
    :func:`integer` says; they raised the range error before. A bare int ("'int' object is not
    iterable") is no sequence. A float stays the range error (it is the wrong value of a
    number, as before)."""
    if isinstance(frames, np.ndarray) and frames.ndim == 1 and frames.dtype.kind in "iu":
        items = frames.tolist()  # Python ints: no per-element NumPy scalar checks
    else:
        try:
            items = list(frames)  # type: ignore[call-overload]
        except TypeError:
            raise TypeError(
                f"frames must be a sequence of frame indices, got {type(frames).__name__}"
            ) from None
        for item in items:
            if isinstance(item, bool | np.bool_) or not isinstance(item, numbers.Real):
                raise TypeError(f"frames must hold integers, got {type(item).__name__} {item!r}")
    # checked as Python numbers: 2**70 overflowed int64 before it could be named
    bad = [k for k in items if not (isinstance(k, numbers.Integral) and 0 <= int(k) < count)]
    if bad:
        raise ValueError(f"frames must be integers in [0, {count}), got {bad[:5]}")
    return np.asarray(items, dtype=np.int64)


def refine_pose_icp(
    source: np.ndarray,
    target: np.ndarray,
    T_init: np.ndarray,
    *,
    voxel_size: float = ICP_REFINE_VOXEL,
    max_distance: float = ICP_REFINE_DISTANCE,
    iterations: int = ICP_REFINE_ITERATIONS,
) -> np.ndarray:
    """Refine a pose with Open3D point-to-point ICP, as FCGF refines KITTI's GPS/INS poses.

    Parameters
    ----------
    source, target : (N, 3+) float
        Points (metres); only xyz is used.
    T_init : (4, 4) float
        Initial ``p_target = T @ p_source``.
    voxel_size, max_distance, iterations
        Downsampling voxel, max correspondence distance (metres), ICP iterations.

    Returns
    -------
    (4, 4) float64
    """
    import open3d as o3d

    # Checked here: NaN or empty clouds came back as T_init unchanged, a scaled T_init scaled,
    # and Open3D's own errors (with colour codes) named nothing.
    clouds = {}
    for name, cloud_points in (("source", source), ("target", target)):
        xyz = _as_numeric_array(cloud_points, name)
        if xyz.ndim != 2 or xyz.shape[1] < 3 or len(xyz) < 3:
            raise ValueError(
                f"{name} must be an (N, 3+) array of 3 or more points, got {xyz.shape}"
            )
        if not np.isfinite(xyz[:, :3]).all():
            raise ValueError(f"{name} must be finite")
        clouds[name] = xyz[:, :3]
    T_init = rigid_pose(T_init, "T_init", _KITTI_POSE_TOLERANCE)
    voxel_size = positive_float(voxel_size, "voxel_size")
    max_distance = positive_float(max_distance, "max_distance")
    iterations = integer(iterations, "iterations", 1, 10_000)
    from ..eval._metrics import check_open3d_voxel  # here: only ICP refinement needs eval

    for name, xyz in clouds.items():  # the voxel's limit depends on each cloud's extent
        check_open3d_voxel(xyz, voxel_size, name)

    def cloud(xyz: np.ndarray) -> o3d.geometry.PointCloud:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, np.float64)))
        return pc.voxel_down_sample(voxel_size)

    reg = o3d.pipelines.registration.registration_icp(
        cloud(clouds["source"]),
        cloud(clouds["target"]),
        max_distance,
        np.asarray(T_init, dtype=np.float64),
        o3d.pipelines.registration.TransformationEstimationPointToPoint(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=iterations),
    )
    return np.asarray(reg.transformation, dtype=np.float64).copy()


class KittiPairs(Sequence[Pair]):
    """KITTI odometry registration pairs (FCGF / PointDSC protocol), loaded lazily.

    Parameters
    ----------
    root : path
        The KITTI odometry folder holding ``sequences/`` and ``poses/``.
    split : {"train", "val", "test"}, optional
        Sequences 00-05, 06-07 or 08-10 (:data:`KITTI_SPLITS`); ignored if ``sequences`` given.
    sequences : sequence of str, optional
        Explicit sequence names (e.g. ``["08"]``).
    min_distance : float
        Pairs at least this far apart (metres), see :func:`fcgf_pairs`.
    refine : {"icp", "none"}
        "icp": the ground-truth pose is refined by :func:`refine_pose_icp` on first access and
        cached as ``<cache_dir>/kitti_icp/<key>/<seq>_<i>_<j>.npy``, where ``key`` hashes the
        resolved root, the sequence's poses and calib files and the ICP parameters (so edited
        data or parameters never reuse a stale cache). Writes are atomic, so DataLoader
        workers may share the cache. "none": the raw GPS/INS relative pose.
    cache_dir : path, optional
        Default :func:`surfelcore.data.default_cache_dir`.

    Raises
    ------
    FileNotFoundError
        When none of the requested sequences has both scans and poses.
    ValueError
        A pose or calibration file that holds no rigid pose, a scan not named by its frame's six
        digits (``velodyne/000042.bin``), or no pair ``min_distance`` apart.
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        split: str | None = "test",
        *,
        sequences: Sequence[str] | None = None,
        min_distance: float = 10.0,
        refine: str = "icp",
        cache_dir: str | os.PathLike[str] | None = None,
    ) -> None:
        # Checked by name: 5 or b"/x" got pathlib's errors, a list as split "unhashable type".
        self.root = as_path(root, "root").expanduser().resolve()
        if sequences is None:
            sequences = KITTI_SPLITS[choice(split, "split", tuple(sorted(KITTI_SPLITS)))]
        sequences = _sequence_names(sequences)
        self.split = split
        self.refine = choice(refine, "refine", ("icp", "none"))
        self.min_distance = positive_float(min_distance, "min_distance")
        if cache_dir is None:
            self.cache_dir = default_cache_dir()
        else:
            self.cache_dir = as_path(cache_dir, "cache_dir")
            if not os.fspath(cache_dir):  # "" was the working directory
                raise ValueError("cache_dir must not be empty (a path, or None for the default)")
        self.sequences: list[str] = []
        self.missing: list[str] = []
        self._poses: dict[str, np.ndarray] = {}
        self._keys: dict[str, str] = {}
        self.pairs: list[tuple[str, int, int]] = []
        for seq in sequences:
            vel = self.root / "sequences" / seq / "velodyne"
            pose_file = self.root / "poses" / f"{seq}.txt"
            calib_file = self.root / "sequences" / seq / "calib.txt"
            if not (vel.is_dir() and pose_file.is_file() and calib_file.is_file()):
                self.missing.append(seq)
                continue
            Tr = read_kitti_calib(calib_file)
            V = read_kitti_poses(pose_file) @ Tr
            stems = sorted(p.stem for p in vel.glob("*.bin") if p.stem.isdigit())
            for stem in stems:
                # _scan reads the frame's six-digit name: 0.bin or KITTI-360's 0000000000.bin
                # were paired, then their items failed on a 000000.bin that is not there
                if stem != f"{int(stem):06d}":
                    raise ValueError(
                        f"root: {vel / stem}.bin is not named as KITTI's scans are (its "
                        f"frame's six digits: {int(stem):06d}.bin)"
                    )
            frames = sorted(int(stem) for stem in stems)
            unposed = [f for f in frames if f >= len(V)]
            if unposed:
                # A pose file a line short (a truncated download, another sequence's file)
                # silently dropped the last scans: say so, they are not in any pair.
                warnings.warn(
                    f"root: {len(unposed)} of sequence {seq}'s {len(frames)} scans (from "
                    f"{unposed[0]:06d}.bin) have no line in {pose_file} ({len(V)} poses) and "
                    "are left out",
                    stacklevel=2,
                )
            frames = [f for f in frames if f < len(V)]
            if not frames:  # an empty velodyne/ (or scans beyond the poses): no scans
                self.missing.append(seq)
                continue
            self.sequences.append(seq)
            self._poses[seq] = V
            digest = hashlib.sha1()
            digest.update(str(self.root).encode())
            digest.update(pose_file.read_bytes())
            digest.update(calib_file.read_bytes())
            digest.update(
                f"{ICP_REFINE_VOXEL}/{ICP_REFINE_DISTANCE}/{ICP_REFINE_ITERATIONS}".encode()
            )
            self._keys[seq] = digest.hexdigest()[:16]
            for i, j in fcgf_pairs(V[:, :3, 3], frames, self.min_distance):
                self.pairs.append((seq, i, j))
        if not self.sequences:
            raise FileNotFoundError(
                f"root: no KITTI sequence of {list(sequences)} under {self.root} has "
                "sequences/NN/velodyne/*.bin, sequences/NN/calib.txt and poses/NN.txt"
            )
        if not self.pairs:
            raise ValueError(
                f"no two scans of sequences {self.sequences} are min_distance "
                f"({self.min_distance} m) apart: no pair"
            )

    def __len__(self) -> int:
        return len(self.pairs)

    @overload
    def __getitem__(self, index: int) -> Pair: ...
    @overload
    def __getitem__(self, index: slice) -> list[Pair]: ...

    def __getitem__(self, index: int | slice) -> Pair | list[Pair]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        index = item_index(index, len(self))  # True was pair 1; 1.5 got the list's error
        seq, i, j = self.pairs[index]
        source = self._scan(seq, i)
        target = self._scan(seq, j)
        return Pair(
            f"kitti-{seq}-{i:06d}-{j:06d}",
            source,
            target,
            self.pose(index, source=source, target=target),
            meta={
                "dataset": "kitti",
                "sequence": seq,
                "frames": (i, j),
                "pose": "gps/ins + icp" if self.refine == "icp" else "gps/ins",
            },
        )

    def _scan(self, seq: str, frame: int) -> np.ndarray:
        return _read_kitti_bin(self.root / "sequences" / seq / "velodyne" / f"{frame:06d}.bin")

    def gt_pose(self, index: int) -> np.ndarray:
        """The raw relative pose ``inv(V_j) @ V_i`` of pair ``index`` (no refinement)."""
        seq, i, j = self.pairs[item_index(index, len(self), "an integer")]
        V = self._poses[seq]
        return np.linalg.inv(V[j]) @ V[i]

    def cache_path(self, index: int) -> Path:
        """Where the refined pose of pair ``index`` is cached."""
        seq, i, j = self.pairs[item_index(index, len(self), "an integer")]
        return self.cache_dir / "kitti_icp" / self._keys[seq] / f"{seq}_{i:06d}_{j:06d}.npy"

    def pose(
        self, index: int, *, source: np.ndarray | None = None, target: np.ndarray | None = None
    ) -> np.ndarray:
        """The reference pose of pair ``index``: ICP-refined (cached) or raw, per ``refine``."""
        index = item_index(index, len(self), "an integer")
        T = self.gt_pose(index)
        if self.refine == "none":
            return T
        path = self.cache_path(index)
        if path.is_file():
            return np.load(path)
        seq, i, j = self.pairs[index]
        src = self._scan(seq, i) if source is None else source
        tgt = self._scan(seq, j) if target is None else target
        refined = refine_pose_icp(src, tgt, T)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(path) as tmp:  # a concurrent reader never loads half a pose
            np.save(tmp, refined)
        return refined


def _sequence_names(sequences: object) -> list[str]:
    """``sequences`` as two-digit names (``"8"`` and ``8`` are ``"08"``), or ``TypeError`` /
    ``ValueError`` naming it."""
    if isinstance(sequences, str):  # "08" was read as "0", "8": sequences 00 and 08
        sequences = [sequences]
    try:
        items = list(sequences)  # type: ignore[call-overload]
    except TypeError:  # 5: "'int' object is not iterable"
        raise TypeError(
            f"sequences must be a sequence of names, got {type(sequences).__name__}"
        ) from None
    names: list[str] = []
    for seq in items:
        # a str or an integer, as before (8 is "08"); True was read as the sequence "True"
        if isinstance(seq, bool) or not isinstance(seq, str | numbers.Integral):
            raise TypeError(f"sequences must hold names (str), got {type(seq).__name__} {seq!r}")
        # zfill made "" the sequence "00": "08,".split(",") read sequence 00 as well
        if isinstance(seq, str) and not seq:
            raise ValueError("sequences: an empty name is no sequence")
        name = str(seq).zfill(2)
        if name in names:  # every pair of it was evaluated twice
            raise ValueError(f"sequences: duplicate sequence {name!r}")
        names.append(name)
    return names
