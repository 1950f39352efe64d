"""The exported losses, layers and heads check their hyper-parameters when built.

Before, nonsense was stored as given and failed later: a NaN or infinite loss weight gave a NaN
total (inf * 0), heads=0 a ZeroDivisionError, a zero channel count an empty layer or torch's
error from deep inside, 10**12 refinement rounds a hang, ``point_loss=3`` a ValueError that
called it an unknown name.
"""

from __future__ import annotations

import math

import pytest
import torch

from surfelcore.nn import (
    CorrespondenceHead,
    CorrespondenceLoss,
    CrossAttention,
    E2PNBlock,
    E2PNEncoder,
    FlattenHead,
    GeometricContext,
    GroupCorrelationHead,
    KernelConv,
    RegistrationLoss,
    group_tables,
)

NAN, INF = math.nan, math.inf
BLOCK = {"radius": 0.4, "neighbours": 8, "stride": 1}
LEVELS = (8, 16)

CASES = [
    # losses: weights finite and >= 0, delta / sigma / positive_ratio finite and > 0
    (lambda: RegistrationLoss(delta=INF), ValueError, "delta must be a finite number > 0"),
    (lambda: RegistrationLoss(delta=0.0), ValueError, "delta must be a finite number > 0"),
    (lambda: RegistrationLoss(delta=True), TypeError, "delta must be a number"),
    (lambda: RegistrationLoss(rotation_weight=NAN), ValueError, "rotation_weight must be"),
    (lambda: RegistrationLoss(rotation_weight=-1.0), ValueError, "rotation_weight must be"),
    (lambda: RegistrationLoss(residual_weight=INF), ValueError, "residual_weight must be"),
    (lambda: RegistrationLoss(confidence_weighted="no"), TypeError, "confidence_weighted"),
    (lambda: RegistrationLoss(point_loss=3), TypeError, "point_loss must be a string"),
    (lambda: CorrespondenceLoss(descriptor_weight=NAN), ValueError, "descriptor_weight must"),
    (lambda: CorrespondenceLoss(rotation_weight=-1.0), ValueError, "rotation_weight must"),
    (lambda: CorrespondenceLoss(residual_weight=INF), ValueError, "residual_weight must"),
    (lambda: CorrespondenceLoss(pose_weight="1"), TypeError, "pose_weight must be a number"),
    (lambda: CorrespondenceLoss(positive_ratio=0.0), ValueError, "positive_ratio must"),
    (lambda: CorrespondenceLoss(negative_ratio=-0.5), ValueError, "negative_ratio must"),
    (lambda: CorrespondenceLoss(rotation_sigma=0.0), ValueError, "rotation_sigma must"),
    (lambda: CorrespondenceLoss(rotation_sigma=NAN), ValueError, "rotation_sigma must"),
    (lambda: CorrespondenceLoss(delta=-1.0), ValueError, "delta must be a finite number > 0"),
    # attention and context: positive integer widths and heads, bool refused
    (lambda: CrossAttention(0, 4), ValueError, "in_channels must be at least 1"),
    (lambda: CrossAttention(4, -1), ValueError, "channels must be at least 1"),
    (lambda: CrossAttention(4.0, 4), TypeError, "in_channels must be an integer"),
    (lambda: CrossAttention(True, 4), TypeError, "in_channels must be an integer"),
    (lambda: GeometricContext(16, heads=0), ValueError, "heads must be at least 1"),
    (lambda: GeometricContext(0), ValueError, "channels must be at least 1"),
    (lambda: GeometricContext(16, layers=-1), ValueError, "layers must be at least 0"),
    (lambda: GeometricContext(16, layers=2.5), TypeError, "layers must be an integer"),
    (lambda: GeometricContext(16, keys=0), ValueError, "keys must be at least 1"),
    (lambda: GeometricContext(16, hidden=0), ValueError, "hidden must be at least 1"),
    (lambda: GeometricContext(16, buckets=0), ValueError, "buckets must be at least 1"),
    (lambda: GeometricContext(16, angle_bins=0), ValueError, "angle_bins must be at least 1"),
    # layers
    (lambda: KernelConv(0, 4, group_tables().perm), ValueError, "in_channels must be at least"),
    (lambda: KernelConv(4, 0, group_tables().perm), ValueError, "out_channels must be at least"),
    (lambda: E2PNBlock(0, 8, **BLOCK), ValueError, "in_channels must be at least 1"),
    (lambda: E2PNBlock(4, 1, **BLOCK), ValueError, "out_channels must be at least 2"),
    (lambda: E2PNBlock(4, 8, **{**BLOCK, "radius": -1.0}), ValueError, "radius must be"),
    (lambda: E2PNBlock(4, 8, **{**BLOCK, "radius": NAN}), ValueError, "radius must be"),
    (lambda: E2PNBlock(4, 8, **{**BLOCK, "neighbours": 0}), ValueError, "neighbours must be"),
    (lambda: E2PNBlock(4, 8, **{**BLOCK, "stride": 0}), ValueError, "stride must be"),
    (lambda: E2PNBlock(4, 8, **BLOCK, kernel_ratio=0.0), ValueError, "kernel_ratio must be"),
    (lambda: E2PNBlock(4, 8, **BLOCK, sigma_ratio=NAN), ValueError, "sigma_ratio must be"),
    (lambda: E2PNBlock(4, 8, **BLOCK, normal_sigma=-1.0), ValueError, "normal_sigma must be"),
    (lambda: E2PNBlock(4, 8, **BLOCK, leaky_slope=NAN), ValueError, "leaky_slope must be"),
    (lambda: E2PNBlock(4, 8, **BLOCK, normal_branch="yes"), TypeError, "normal_branch must"),
    (lambda: E2PNBlock(4, 8, **BLOCK, oriented_normals=1), TypeError, "oriented_normals must"),
    (lambda: E2PNEncoder("small"), TypeError, "config must be a ModelConfig"),
    # heads
    (lambda: GroupCorrelationHead(0), ValueError, "channels must be at least 1"),
    (lambda: GroupCorrelationHead(16, hidden=0), ValueError, "hidden must be at least 1"),
    (lambda: GroupCorrelationHead(16, max_angle=0.0), ValueError, "max_angle must be"),
    (lambda: GroupCorrelationHead(16, max_angle=NAN), ValueError, "max_angle must be"),
    (lambda: GroupCorrelationHead(16, leaky_slope=1.5), ValueError, "leaky_slope must be"),
    (lambda: FlattenHead(0), ValueError, "channels must be at least 1"),
    (lambda: FlattenHead(16, (8, 0)), ValueError, r"hidden\[1\] must be at least 1"),
    (lambda: FlattenHead(16, 8), TypeError, "hidden must be a tuple of integers"),
    (lambda: FlattenHead(16, leaky_slope=NAN), ValueError, "leaky_slope must be"),
    (lambda: CorrespondenceHead(()), ValueError, "level_channels must hold at least 1"),
    (lambda: CorrespondenceHead((8, 0)), ValueError, r"level_channels\[1\] must be at least"),
    (lambda: CorrespondenceHead(LEVELS, channels=0), ValueError, "channels must be at least"),
    (lambda: CorrespondenceHead(LEVELS, descriptor=0), ValueError, "descriptor must be"),
    (lambda: CorrespondenceHead(LEVELS, top_k=0), ValueError, "top_k must be at least 1"),
    (lambda: CorrespondenceHead(LEVELS, hidden=0), ValueError, "hidden must be at least 1"),
    (lambda: CorrespondenceHead(LEVELS, max_angle=-0.1), ValueError, "max_angle must be"),
    (lambda: CorrespondenceHead(LEVELS, inlier_ratio=NAN), ValueError, "inlier_ratio must"),
    (lambda: CorrespondenceHead(LEVELS, inlier_ratio=0.0), ValueError, "inlier_ratio must"),
    (lambda: CorrespondenceHead(LEVELS, refine_iterations=0), ValueError, "refine_iterations"),
    (lambda: CorrespondenceHead(LEVELS, refine_iterations=10**12), ValueError, "at most 64"),
    (lambda: CorrespondenceHead(LEVELS, plane_iterations=-1), ValueError, "plane_iterations"),
    (lambda: CorrespondenceHead(LEVELS, seed_rounds=10**6), ValueError, "seed_rounds must be"),
    (lambda: CorrespondenceHead(LEVELS, residual="no"), TypeError, "residual must be a bool"),
    (lambda: CorrespondenceHead(LEVELS, context_layers=-1), ValueError, "context_layers must"),
    (lambda: CorrespondenceHead(LEVELS, context_heads=0), ValueError, "context_heads must"),
    (lambda: CorrespondenceHead(LEVELS, context_keys=-1), ValueError, "context_keys must be"),
    (lambda: CorrespondenceHead(LEVELS, leaky_slope=-0.1), ValueError, "leaky_slope must be"),
]


@pytest.mark.parametrize(("build", "error", "match"), CASES, ids=range(len(CASES)))
def test_constructors_refuse_nonsense_hyper_parameters_by_name(build, error, match):
    with pytest.raises(error, match=match):
        build()


def test_constructors_keep_what_they_accepted():
    """The checks return the values as before (Python floats and ints), the edges included."""
    loss = RegistrationLoss(delta=1, rotation_weight=0, residual_weight=2)
    assert (loss.delta, loss.rotation_weight, loss.residual_weight) == (1.0, 0.0, 2.0)
    assert isinstance(loss.delta, float)
    corr = CorrespondenceLoss(0.0, 0.0, 0.0, 1.0, negative_ratio=0.0)
    assert corr.weights == (0.0, 0.0, 0.0, 1.0) and corr.negative_ratio == 0.0
    block = E2PNBlock(1, 8, radius=0.4, neighbours=16, stride=2)
    assert (block.radius, block.neighbours, block.sigma) == (0.4, 16, 0.5 * 0.4**2)
    assert E2PNBlock(4, 1, **BLOCK, normal_branch=False).normal_conv is None
    assert GeometricContext(16, layers=0).keys is None
    head = CorrespondenceHead(LEVELS, plane_iterations=0, context_layers=1, context_keys=0)
    assert head.context is not None and head.context.keys is None
    assert FlattenHead(16, ()).mlp[0].in_features == 2 * 12 * 16
    assert CrossAttention(torch.tensor(3).item(), 5).query.out_features == 5
