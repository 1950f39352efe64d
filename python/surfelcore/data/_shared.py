"""The real scan pairs in ``../shared/data`` (see its README), loaded by name."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..io import _read_kitti_bin, _regular_file
from ..surfels._validation import as_path, choice, rigid_pose
from ._pair import Pair
from ._paths import shared_data_dir


@dataclass(frozen=True)
class SharedPairSpec:
    """Files and provenance of one shared pair (paths relative to the shared data folder)."""

    source: str
    target: str
    pose: str
    scale: str
    note: str


SHARED_PAIRS: dict[str, SharedPairSpec] = {
    "kitti": SharedPairSpec(
        "kitti/000049.bin",
        "kitti/000000.bin",
        "kitti/T_000000_000049.txt",
        "outdoor",
        "KITTI HDL-64E scans 16.2 m / 5.2 deg apart; reference = ICP-refined estimate",
    ),
    "hdl32": SharedPairSpec(
        "hdl32/source.bin",
        "hdl32/target.bin",
        "hdl32/T_target_source.txt",
        "outdoor",
        "outdoor HDL-32E scans 0.5 m apart; reference = small_gicp GICP result",
    ),
    "3dmatch": SharedPairSpec(
        "3dmatch/redkitchen_010.bin",
        "3dmatch/redkitchen_000.bin",
        "3dmatch/T_000_010.txt",
        "indoor",
        "3DMatch redkitchen fragments 010 -> 000; reference = benchmark gt.log",
    ),
    # The real/ pairs are test pairs only (their README): other sensors than KITTI's, never
    # used to choose a setting.
    "ouster_tilted": SharedPairSpec(
        "real/ouster_tilted/source.bin",
        "real/ouster_tilted/target.bin",
        "real/ouster_tilted/T_target_source.txt",
        "outdoor",
        "tilted OS0-class LiDAR (90 deg vertical FoV), 0.73 m / 42.7 deg apart; reference = ICP"
        " optimum from LiDAR-inertial odometry",
    ),
    "kitti07_sparse": SharedPairSpec(
        "real/kitti07_sparse/source.bin",
        "real/kitti07_sparse/target.bin",
        "real/kitti07_sparse/T_target_source.txt",
        "outdoor",
        "KITTI 07 HDL-64E scans downsampled to 17k / 25k points, 8.9 m / 7.1 deg apart;"
        " reference = ICP optimum from a pose-graph prior",
    ),
    "eth_rotating_laser": SharedPairSpec(
        "real/eth_rotating_laser/source.bin",
        "real/eth_rotating_laser/target.bin",
        "real/eth_rotating_laser/T_target_source.txt",
        "outdoor",
        "ETH rotating 2D laser scanner, 0.26 m / 14.8 deg apart; reference = ICP optimum from"
        " the shipped pose",
    ),
}
"""Name -> files. ``T`` maps the source into the target frame, as every ``T_*.txt`` there."""


# 3DMatch's gt.log rotations are orthonormal to ~1e-4 only; a scale or a reflection is far
# beyond this (they were once "repaired" into some rotation). The last row is written exactly.
_POSE_FILE_TOLERANCE = 1e-2


def _orthonormalised(T: np.ndarray, path: object = "pose file") -> np.ndarray:
    """The pose of a shared pair's file (refused, naming ``path``, unless rigid to
    :data:`_POSE_FILE_TOLERANCE`), its rotation block projected onto SO(3) by an SVD."""
    T = rigid_pose(T, str(path), _POSE_FILE_TOLERANCE, last_row_atol=1e-6)
    R = T[:3, :3]
    U, _, Vt = np.linalg.svd(R)
    out = T.copy()
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def load_shared_pair(name: str, root: str | os.PathLike[str] | None = None) -> Pair:
    """Load a shared real pair by name (a key of :data:`SHARED_PAIRS`).

    ``"kitti"``, ``"hdl32"``, ``"3dmatch"``, and the ``real/`` test pairs ``"ouster_tilted"``,
    ``"kitti07_sparse"``, ``"eth_rotating_laser"`` (``"real/ouster_tilted"`` etc. work too).

    Parameters
    ----------
    name : str
    root : path, optional
        Default :func:`surfelcore.data.shared_data_dir` (``$SURFELCORE_SHARED_DATA`` or the
        repository's ``../shared/data``).

    Returns
    -------
    Pair
        With ``meta["pose"] = "reference estimate"``: these poses are estimates, not ground truth.
        The rotation is projected onto SO(3) (3DMatch's file is orthonormal to only ~1e-4).

    Raises
    ------
    ValueError
        Unknown name.
    FileNotFoundError
        The files are not there (the folder is not redistributed with the package).
    """
    if isinstance(name, str) and name.startswith("real/"):
        name = name[len("real/") :]  # the folder name, as ../shared/data/README.md spells it
    # by name: a list was "unhashable type", root=5 or b"/x" pathlib's own errors
    spec = SHARED_PAIRS[choice(name, "name", tuple(sorted(SHARED_PAIRS)))]
    # "~" expanded as $SURFELCORE_DATA and KittiPairs' root are ("~/data" was a folder "~")
    base = as_path(root, "root").expanduser() if root is not None else shared_data_dir()
    files = [base / spec.source, base / spec.target, base / spec.pose]
    for f in files:
        if not f.exists():
            raise FileNotFoundError(f"shared pair {name!r}: missing {f}")
    # The scans' reader refuses a FIFO itself; the pose file is checked here (np.loadtxt would
    # block on one).
    _regular_file(files[2], f"a file of shared pair {name!r}")
    src, tgt = (_read_kitti_bin(f) for f in files[:2])
    try:
        pose = np.loadtxt(files[2], comments="#", dtype=np.float64)
    except ValueError as exc:
        raise ValueError(f"{files[2]}: not a 4x4 matrix of numbers ({exc})") from None
    T = _orthonormalised(pose, files[2])
    return Pair(
        f"shared-{name}",
        src,
        tgt,
        T,
        spec.scale,
        {"dataset": "shared", "pose": "reference estimate", "note": spec.note},
    )


def repeated_pairs(names: list[object]) -> list[str]:
    """The shared pairs ``names`` gives more than once, by folder name, in the order of their
    repeats. "real/NAME" and "NAME" are one pair (load_shared_pair reads both): compared as
    given, ["real/ouster_tilted", "ouster_tilted"] loaded and scored it twice. Names that are
    not strings are left to the caller's type check."""
    bare = [n.removeprefix("real/") if isinstance(n, str) else n for n in names]
    return [n for k, n in enumerate(bare) if isinstance(n, str) and n in bare[:k]]


def shared_pairs(
    names: list[str] | None = None, root: str | os.PathLike[str] | None = None
) -> list[Pair]:
    """Every shared pair (or the named ones: a list, or one name); FileNotFoundError if any is
    missing."""
    if names is None:
        names = list(SHARED_PAIRS)
    elif isinstance(names, str):  # "kitti" was read as "k", "i", ...
        names = [names]
    try:
        names = list(names)
    except TypeError:  # 5: "'int' object is not iterable"
        raise TypeError(
            f"names must be a list of pair names or one name, got {type(names).__name__}"
        ) from None
    if not names:  # [] loaded every pair
        raise ValueError("names must name at least one pair (None: every pair)")
    for n in names:  # named as this function's argument, not load_shared_pair's "name"
        if not isinstance(n, str):
            raise TypeError(f"names must hold pair names (str), got {type(n).__name__} {n!r}")
    twice = sorted(set(repeated_pairs(names)))
    if twice:  # as KittiPairs' sequences: an evaluation would count the pair twice
        raise ValueError(f"names: duplicate pair name {twice[0]!r}")
    return [load_shared_pair(n, root) for n in names]
