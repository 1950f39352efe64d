"""
surfelcore compiled core (private: use the surfelcore package)
"""
from __future__ import annotations
import collections.abc
import numpy
import numpy.typing
import typing
__all__: list[str] = ['RefineParams', 'TargetTree', 'aggregate_neighbours', 'build_info', 'dual_softmax_maxima', 'farthest_point_sampling', 'interpolate_rows', 'knn_search', 'make_surfels', 'max_threads', 'nearest_k', 'orbit_bins', 'refine_pose', 'voxel_downsample']
class TargetTree:
    """
    The exact nearest-neighbour tree of a target's (M, 3) float32 positions, built once for every refine_pose against that target (pass it as tree=, with the same positions array); the results are bitwise those of refine_pose building its own.
    """
    def __init__(self, positions: typing.Annotated[numpy.typing.ArrayLike, numpy.float32]) -> None:
        ...
    @property
    def size(self) -> int:
        ...
class RefineParams:
    """
    Every knob of the C++ refinement. The defaults are surfelcore.config.RefineConfig's; fields of the same name mean the same in the same units. Keywords set fields by name.
    """
    kernel: str
    residual: str
    def __init__(self, **kwargs) -> None:
        ...
    def __repr__(self) -> str:
        ...
    @property
    def inlier_distance(self) -> float:
        ...
    @inlier_distance.setter
    def inlier_distance(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def kernel_anneal(self) -> float:
        ...
    @kernel_anneal.setter
    def kernel_anneal(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def kernel_scale(self) -> float:
        ...
    @kernel_scale.setter
    def kernel_scale(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def kernel_scale_initial(self) -> float:
        ...
    @kernel_scale_initial.setter
    def kernel_scale_initial(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def max_correspondence_distance(self) -> float:
        ...
    @max_correspondence_distance.setter
    def max_correspondence_distance(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def max_iterations(self) -> int:
        ...
    @max_iterations.setter
    def max_iterations(self, arg1: typing.Any) -> None:
        ...
    @property
    def max_normal_angle_deg(self) -> float:
        ...
    @max_normal_angle_deg.setter
    def max_normal_angle_deg(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def min_correspondences(self) -> int:
        ...
    @min_correspondences.setter
    def min_correspondences(self, arg1: typing.Any) -> None:
        ...
    @property
    def num_threads(self) -> int:
        ...
    @num_threads.setter
    def num_threads(self, arg1: typing.Any) -> None:
        ...
    @property
    def plane_epsilon(self) -> float:
        ...
    @plane_epsilon.setter
    def plane_epsilon(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def rotation_epsilon_deg(self) -> float:
        ...
    @rotation_epsilon_deg.setter
    def rotation_epsilon_deg(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def translation_epsilon(self) -> float:
        ...
    @translation_epsilon.setter
    def translation_epsilon(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
@typing.overload
def aggregate_neighbours(features: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], index: typing.Annotated[numpy.typing.ArrayLike, numpy.int64], weights: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], num_threads: typing.SupportsInt | typing.SupportsIndex) -> numpy.typing.NDArray[numpy.float32]:
    """
    Neighbour features summed onto kernel points: out[m, k] = sum over j of weights[m, k, j] * features[index[m, j]] (features (R, ...), index (M, n) int64 in [0, R), weights (M, K, n); out (M, K, ...)), neighbours added in order.
    """
@typing.overload
def aggregate_neighbours(features: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], index: typing.Annotated[numpy.typing.ArrayLike, numpy.int64], weights: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], num_threads: typing.SupportsInt | typing.SupportsIndex) -> numpy.typing.NDArray[numpy.float64]:
    """
    Neighbour features summed onto kernel points: out[m, k] = sum over j of weights[m, k, j] * features[index[m, j]] (features (R, ...), index (M, n) int64 in [0, R), weights (M, K, n); out (M, K, ...)), neighbours added in order.
    """
def build_info() -> dict:
    ...
@typing.overload
def dual_softmax_maxima(scores: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], num_threads: typing.SupportsInt | typing.SupportsIndex) -> tuple:
    """
    The dual softmax P = softmax(S, rows) * softmax(S, columns) of scores S (B, M, N) in the log domain, log P = 2 S - row_lse[:, :, None] - col_lse[:, None, :]: (row_lse (B, M), col_lse (B, N), best_col (B, M) = argmax_j P, best_row (B, N) = argmax_i P; int64, the first index on ties). The same values for any num_threads.
    """
@typing.overload
def dual_softmax_maxima(scores: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], num_threads: typing.SupportsInt | typing.SupportsIndex) -> tuple:
    """
    The dual softmax P = softmax(S, rows) * softmax(S, columns) of scores S (B, M, N) in the log domain, log P = 2 S - row_lse[:, :, None] - col_lse[:, None, :]: (row_lse (B, M), col_lse (B, N), best_col (B, M) = argmax_j P, best_row (B, N) = argmax_i P; int64, the first index on ties). The same values for any num_threads.
    """
def farthest_point_sampling(points: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], num_samples: typing.SupportsInt | typing.SupportsIndex, seed: typing.SupportsInt | typing.SupportsIndex, num_threads: typing.SupportsInt | typing.SupportsIndex) -> numpy.typing.NDArray[numpy.int64]:
    ...
@typing.overload
def interpolate_rows(features: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], index: typing.Annotated[numpy.typing.ArrayLike, numpy.int64], weights: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], num_threads: typing.SupportsInt | typing.SupportsIndex, out: typing.Any = None) -> numpy.typing.NDArray[numpy.float32]:
    """
    Weighted sums of indexed rows: out[m] = sum over j of weights[m, j] * features[index[m, j]] (features (R, ...), index (M, k) int64 in [0, R), weights (M, k); out (M, ...)), each product rounded before its add, in order: bitwise torch's (weights[..., None] * features[index]).sum(1). out: an optional (M, S, C) array to write into for features (R, S, C), its last axis contiguous (e.g. a slice of a wider array).
    """
@typing.overload
def interpolate_rows(features: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], index: typing.Annotated[numpy.typing.ArrayLike, numpy.int64], weights: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], num_threads: typing.SupportsInt | typing.SupportsIndex, out: typing.Any = None) -> numpy.typing.NDArray[numpy.float64]:
    """
    Weighted sums of indexed rows: out[m] = sum over j of weights[m, j] * features[index[m, j]] (features (R, ...), index (M, k) int64 in [0, R), weights (M, k); out (M, ...)), each product rounded before its add, in order: bitwise torch's (weights[..., None] * features[index]).sum(1). out: an optional (M, S, C) array to write into for features (R, S, C), its last axis contiguous (e.g. a slice of a wider array).
    """
def knn_search(points: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], queries: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], k: typing.SupportsInt | typing.SupportsIndex, num_threads: typing.SupportsInt | typing.SupportsIndex) -> tuple[numpy.typing.NDArray[numpy.int64], numpy.typing.NDArray[numpy.float32]]:
    ...
def make_surfels(points: numpy.ndarray, intensity: typing.Any, voxel_size: typing.SupportsFloat | typing.SupportsIndex, k: typing.SupportsInt | typing.SupportsIndex, num_surfels: typing.SupportsInt | typing.SupportsIndex, seed: typing.SupportsInt | typing.SupportsIndex, sensor_origin: typing.Annotated[collections.abc.Sequence[typing.SupportsFloat | typing.SupportsIndex], "FixedSize(3)"], camera_axes: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], camera_half_fov: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], min_range: typing.SupportsFloat | typing.SupportsIndex, max_range: typing.SupportsFloat | typing.SupportsIndex, radius_mode: str, density_scale: typing.SupportsFloat | typing.SupportsIndex, intensity_scale: typing.SupportsFloat | typing.SupportsIndex, num_threads: typing.SupportsInt | typing.SupportsIndex) -> dict:
    ...
def max_threads() -> int:
    """
    The largest num_threads accepted: max(256, omp_get_num_procs()).
    """
def nearest_k(points: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], queries: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], k: typing.SupportsInt | typing.SupportsIndex, radius: typing.SupportsFloat | typing.SupportsIndex, num_threads: typing.SupportsInt | typing.SupportsIndex) -> tuple[numpy.typing.NDArray[numpy.int64], numpy.typing.NDArray[numpy.float64]]:
    """
    Exact k nearest rows of points (B, N, 3) within radius (inf: any) of each of queries (B, M, 3), float64, ordered by (squared distance, index): (index (B, M, k) int64, squared distance (B, M, k)); unfilled slots hold index 0 and distance inf.
    """
@typing.overload
def orbit_bins(grouped: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], table: typing.Annotated[numpy.typing.ArrayLike, numpy.int64], orbits: typing.SupportsInt | typing.SupportsIndex, num_threads: typing.SupportsInt | typing.SupportsIndex, out: typing.Any = None) -> numpy.typing.NDArray[numpy.float32]:
    """
    Orbit sums of an anchor convolution's input: bins (P, R, O, C) with bins[p, r, o, c] the sum of grouped[p, k, c, a] (grouped (P, K, C, A), each row's block C-contiguous or the transpose of a C-contiguous (K, A, C) block, which is read in place) over the (k, a) with table[r, k, a] == o (table (R, K, A) int64, values in [0, orbits)); members added in (k, a) order. out: an optional C-contiguous buffer of that shape and grouped's dtype to write into (reused between calls).
    """
@typing.overload
def orbit_bins(grouped: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], table: typing.Annotated[numpy.typing.ArrayLike, numpy.int64], orbits: typing.SupportsInt | typing.SupportsIndex, num_threads: typing.SupportsInt | typing.SupportsIndex, out: typing.Any = None) -> numpy.typing.NDArray[numpy.float64]:
    """
    Orbit sums of an anchor convolution's input: bins (P, R, O, C) with bins[p, r, o, c] the sum of grouped[p, k, c, a] (grouped (P, K, C, A), each row's block C-contiguous or the transpose of a C-contiguous (K, A, C) block, which is read in place) over the (k, a) with table[r, k, a] == o (table (R, K, A) int64, values in [0, orbits)); members added in (k, a) order. out: an optional C-contiguous buffer of that shape and grouped's dtype to write into (reused between calls).
    """
def refine_pose(src_positions: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], src_normals: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], src_weights: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], tgt_positions: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], tgt_normals: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], tgt_weights: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], initials: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], params: RefineParams, tree: TargetTree = None) -> list:
    ...
def voxel_downsample(points: numpy.ndarray, intensity: typing.Any, voxel_size: typing.SupportsFloat | typing.SupportsIndex, num_threads: typing.SupportsInt | typing.SupportsIndex) -> tuple[numpy.typing.NDArray[numpy.float32], typing.Any, numpy.typing.NDArray[numpy.uint32], int]:
    ...
