"""Registration pairs and datasets: simulated KITTI-like splits, KITTI odometry, perturbations,
the shared real scans, and a torch Dataset of fixed-size surfel pairs.

Everything here is NumPy-only except :class:`SurfelPairDataset`, which imports torch on first
access.
"""

from __future__ import annotations

from typing import Any

from ..geometry import transform_points
from ._kitti import (
    ICP_REFINE_DISTANCE,
    ICP_REFINE_ITERATIONS,
    ICP_REFINE_VOXEL,
    KITTI_SPLITS,
    KittiPairs,
    fcgf_pairs,
    read_kitti_calib,
    read_kitti_poses,
    refine_pose_icp,
)
from ._pair import SCALES, Pair
from ._paths import CACHE_DIR_ENV, SHARED_DATA_ENV, default_cache_dir, shared_data_dir
from ._perturb import (
    PERTURBATION_LEVELS,
    PerturbedPairs,
    axis_angle_matrix,
    perturb_pair,
    random_perturbation,
)
from ._shared import SHARED_PAIRS, SharedPairSpec, load_shared_pair, shared_pairs
from ._sim import SIM_SPLIT_SCENES, SIM_SPLIT_SEEDS, SimKittiPairs, SimMixedPairs

__all__ = [
    "CACHE_DIR_ENV",
    "ICP_REFINE_DISTANCE",
    "ICP_REFINE_ITERATIONS",
    "ICP_REFINE_VOXEL",
    "KITTI_SPLITS",
    "PERTURBATION_LEVELS",
    "SCALES",
    "SHARED_DATA_ENV",
    "SHARED_PAIRS",
    "SIM_SPLIT_SCENES",
    "SIM_SPLIT_SEEDS",
    "KittiPairs",
    "Pair",
    "PerturbedPairs",
    "SharedPairSpec",
    "SimKittiPairs",
    "SimMixedPairs",
    "SurfelPairDataset",
    "axis_angle_matrix",
    "default_cache_dir",
    "fcgf_pairs",
    "load_shared_pair",
    "perturb_pair",
    "random_perturbation",
    "read_kitti_calib",
    "read_kitti_poses",
    "refine_pose_icp",
    "shared_data_dir",
    "shared_pairs",
    "transform_points",
]


def __getattr__(name: str) -> Any:
    if name == "SurfelPairDataset":  # needs torch
        from .._extras import require

        require("torch", feature="surfelcore.data.SurfelPairDataset")
        from ._dataset import SurfelPairDataset

        globals()[name] = SurfelPairDataset
        return SurfelPairDataset
    raise AttributeError(f"module 'surfelcore.data' has no attribute {name!r}")
