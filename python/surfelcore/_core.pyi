# Type stubs of the private compiled module (use the surfelcore package instead).
from typing import Any

import numpy as np
import numpy.typing as npt

def build_info() -> dict[str, Any]: ...
def max_threads() -> int: ...
def voxel_downsample(
    points: npt.NDArray[np.floating],
    intensity: npt.NDArray[np.floating] | None,
    voxel_size: float,
    num_threads: int,
) -> tuple[
    npt.NDArray[np.float32], npt.NDArray[np.float32] | None, npt.NDArray[np.uint32], int
]: ...
def knn_search(
    points: npt.NDArray[np.float32], queries: npt.NDArray[np.float32], k: int, num_threads: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]: ...
def farthest_point_sampling(
    points: npt.NDArray[np.float32], num_samples: int, seed: int, num_threads: int
) -> npt.NDArray[np.int64]: ...
def make_surfels(
    points: npt.NDArray[np.floating],
    intensity: npt.NDArray[np.floating] | None,
    voxel_size: float,
    k: int,
    num_surfels: int,
    seed: int,
    sensor_origin: tuple[float, float, float],
    camera_axes: npt.NDArray[np.float64],
    camera_half_fov: npt.NDArray[np.float64],
    min_range: float,
    max_range: float,
    radius_mode: str,
    density_scale: float,
    intensity_scale: float,
    num_threads: int,
) -> dict[str, Any]: ...

class RefineParams:
    residual: str
    kernel: str
    max_correspondence_distance: float
    kernel_scale: float
    kernel_scale_initial: float
    kernel_anneal: float
    max_normal_angle_deg: float
    plane_epsilon: float
    inlier_distance: float
    max_iterations: int
    rotation_epsilon_deg: float
    translation_epsilon: float
    min_correspondences: int
    num_threads: int
    def __init__(self, **kwargs: Any) -> None: ...

def refine_pose(
    src_positions: npt.NDArray[np.float32],
    src_normals: npt.NDArray[np.float32],
    src_weights: npt.NDArray[np.float32],
    tgt_positions: npt.NDArray[np.float32],
    tgt_normals: npt.NDArray[np.float32],
    tgt_weights: npt.NDArray[np.float32],
    initials: npt.NDArray[np.float64],
    params: RefineParams,
) -> list[dict[str, Any]]: ...
