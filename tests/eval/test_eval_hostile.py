"""Baselines given a cloud their library cannot take: a ValueError naming the cloud, not the
library's own error (Open3D's colour-coded RuntimeError, SciPy's unnamed ValueError)."""

from __future__ import annotations

import numpy as np
import pytest

from surfelcore.eval import make_method


def _method(name: str):  # noqa: ANN202
    try:
        return make_method(name)
    except ImportError as exc:
        pytest.skip(f"{name} is not installed: {exc}")


def _cloud() -> np.ndarray:
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-20, 20, (3000, 3))
    xyz[:, 2] = rng.normal(0.0, 0.02, 3000) - 1.5
    return xyz


@pytest.mark.parametrize(
    ("name", "message"),
    [
        # Open3D raised "[Open3D Error] ... voxel_size is too small." in colour codes, naming
        # neither cloud.
        ("icp", "voxel_size .* is too small for {}'s extent"),
        ("fpfh_ransac", "voxel_size .* is too small for {}'s extent"),
        # KISS-Matcher takes float32: 1e300 m became Inf, and SciPy's kd-tree of the feature
        # check said "data must be finite, check for nan or inf values", naming no argument.
        ("kiss_matcher", "{}: values beyond the float32 range"),
        ("kiss_matcher_gicp", "{}: values beyond the float32 range"),
    ],
)
def test_baselines_name_a_cloud_with_a_point_1e300_m_out(name, message):
    """One point 1e300 m out, in either cloud: a ValueError naming that cloud."""
    method = _method(name)
    far = np.vstack([_cloud(), [[1e300, 0.0, 0.0]]])
    with pytest.raises(ValueError, match=message.format("source_points")):
        method(far, _cloud())
    with pytest.raises(ValueError, match=message.format("target_points")):
        method(_cloud(), far)


@pytest.mark.parametrize("name", ["kiss_matcher", "kiss_matcher_gicp"])
@pytest.mark.parametrize("how", ["scaled", "one_point"])
def test_kiss_matcher_names_a_cloud_too_far_for_its_voxel_keys(name, how):
    """Finite in float32 but 1e30 m out: the feature check's int64 voxel keys overflowed
    ("RuntimeWarning: invalid value encountered in cast") and the message then blamed a cloud
    "too sparse or degenerate"; now a ValueError naming the cloud and its extent, no warning."""
    import warnings

    method = _method(name)
    far = _cloud() * 1e30 if how == "scaled" else np.vstack([_cloud(), [[1e30, 0.0, 0.0]]])
    for args, which in (((far, _cloud()), "source_points"), ((_cloud(), far), "target_points")):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with pytest.raises(ValueError, match=rf"^{which}: coordinates reach .* \(extent ") as e:
                method(*args)
        assert "too far for KISS-Matcher's voxel grid" in str(e.value)
        assert "sparse" not in str(e.value)


@pytest.mark.parametrize(
    ("params", "field", "error"),
    [
        # Open3D raised "voxel_size <= 0." in colour codes, inside the call.
        (lambda m: m.IcpParams(voxel_size=0.0), "IcpParams.voxel_size", ValueError),
        (lambda m: m.IcpParams(max_distance=float("nan")), "IcpParams.max_distance", ValueError),
        (lambda m: m.IcpParams(max_iterations=0), "IcpParams.max_iterations", ValueError),
        (lambda m: m.IcpParams(max_iterations=2.5), "IcpParams.max_iterations", TypeError),
        (
            lambda m: m.FpfhRansacParams(ransac_confidence=1.0),
            "FpfhRansacParams.ransac_confidence",
            ValueError,
        ),
        (lambda m: m.FpfhRansacParams(seed=-1), "FpfhRansacParams.seed", ValueError),
        # Open3D takes a C int: 2**40 iterations was pybind's TypeError inside the call.
        (
            lambda m: m.FpfhRansacParams(ransac_iterations=2**40),
            "FpfhRansacParams.ransac_iterations",
            ValueError,
        ),
        (lambda m: m.GicpParams(num_neighbors=True), "GicpParams.num_neighbors", TypeError),
        (
            lambda m: m.KissMatcherParams(voxel_size=-0.3),
            "KissMatcherParams.voxel_size",
            ValueError,
        ),
        (lambda m: m.KissMatcherParams(use_quatro="no"), "KissMatcherParams.use_quatro", TypeError),
        (lambda m: m.KissMatcherGicpParams(kiss=0.3), "KissMatcherGicpParams.kiss", TypeError),
        (
            lambda m: m.KissMatcherGicpParams(max_distance=float("inf")),
            "KissMatcherGicpParams.max_distance",
            ValueError,
        ),
    ],
)
def test_baseline_parameters_are_checked_when_made(params, field, error):
    """A baseline's parameters are refused where they are made, naming the field, not inside
    its library's call (or, for NaN, never: a NaN distance matched nothing)."""
    from surfelcore.eval import _baselines

    with pytest.raises(error, match=rf"^{field} must be"):
        params(_baselines)


def test_baseline_default_and_indoor_parameters_pass_their_check():
    from surfelcore.eval import _baselines

    tables = [
        _baselines.ICP_PARAMS,
        _baselines.FPFH_RANSAC_PARAMS,
        _baselines.GICP_PARAMS,
        _baselines.KISS_MATCHER_PARAMS,
        _baselines.KISS_MATCHER_GICP_PARAMS,
    ]
    assert all(len(t) == 2 for t in tables)  # outdoor and indoor, made at import
    assert _baselines.FpfhRansacParams(seed=0).seed == 0  # a seed may be 0
