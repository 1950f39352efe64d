"""The SE(3)-equivariant surfel registration network (imports torch).

The icosahedral group, E2PN layers, encoder, cross-attention, pose heads, loss and the full
:class:`SurfelRegNet`. Shapes are in the docstrings; device and dtype follow the inputs.
"""

from .._extras import require

require("torch", feature="surfelcore.nn")

from ._attention import AttentionOutput, CrossAttention, DescriptorCorrelation, cross_attention
from ._checkpoint import BUNDLED_VERSIONS, WEIGHTS_VERSION, load_model, save_model
from ._config import LayerConfig, ModelConfig
from ._context import GeometricContext, geometric_embedding
from ._correspondence import CorrespondenceHead, CorrespondenceOutput, InputSurfels, LevelFeatures
from ._correspondence_loss import (
    CorrespondenceLoss,
    CorrespondenceLossOutput,
    correspondence_labels,
    soft_rotation_targets,
)
from ._decoder import FlattenHead, GroupCorrelationHead, HeadOutput, PairFrame, rotation_scores
from ._encoder import E2PNEncoder
from ._geometry import (
    bound_rotation_vector,
    pose_matrix,
    quaternion_to_matrix,
    rotation_angle,
    so3_exp,
)
from ._group import GroupTables, IcosahedralGroup, group_tables, nearest_group_element
from ._layers import (
    E2PNBlock,
    KernelConv,
    aggregate,
    ball_neighbours,
    direction_kernel_weights,
    equivariant_instance_norm,
    farthest_point_order,
    gather_points,
    k_nearest,
    kernel_orbits,
    position_kernel_weights,
)
from ._levels import interpolate_features, point_spacing
from ._loss import (
    LossOutput,
    RegistrationLoss,
    huber_point_loss,
    nearest_neighbours,
    rotation_labels,
)
from ._model import (
    Prediction,
    RegistrationOutput,
    SurfelBatch,
    SurfelRegNet,
    network_input,
    pair_frame,
)
from ._precision import PRECISIONS, matmul_dtype, native_bfloat16
from ._solvers import point_to_plane_step, symmetric_normals, weighted_procrustes

__all__ = [
    "BUNDLED_VERSIONS",
    "WEIGHTS_VERSION",
    "AttentionOutput",
    "CorrespondenceHead",
    "CorrespondenceLoss",
    "CorrespondenceLossOutput",
    "CorrespondenceOutput",
    "InputSurfels",
    "LevelFeatures",
    "correspondence_labels",
    "interpolate_features",
    "point_spacing",
    "point_to_plane_step",
    "soft_rotation_targets",
    "symmetric_normals",
    "weighted_procrustes",
    "CrossAttention",
    "E2PNBlock",
    "E2PNEncoder",
    "FlattenHead",
    "GeometricContext",
    "GroupCorrelationHead",
    "GroupTables",
    "HeadOutput",
    "IcosahedralGroup",
    "KernelConv",
    "LayerConfig",
    "LossOutput",
    "ModelConfig",
    "PRECISIONS",
    "PairFrame",
    "Prediction",
    "RegistrationLoss",
    "RegistrationOutput",
    "SurfelBatch",
    "SurfelRegNet",
    "aggregate",
    "ball_neighbours",
    "bound_rotation_vector",
    "cross_attention",
    "DescriptorCorrelation",
    "direction_kernel_weights",
    "equivariant_instance_norm",
    "farthest_point_order",
    "gather_points",
    "geometric_embedding",
    "group_tables",
    "huber_point_loss",
    "k_nearest",
    "kernel_orbits",
    "load_model",
    "matmul_dtype",
    "native_bfloat16",
    "nearest_group_element",
    "nearest_neighbours",
    "network_input",
    "pair_frame",
    "pose_matrix",
    "position_kernel_weights",
    "quaternion_to_matrix",
    "rotation_angle",
    "rotation_labels",
    "rotation_scores",
    "save_model",
    "so3_exp",
]
