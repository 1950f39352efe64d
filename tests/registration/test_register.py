"""surfelcore.register: API, errors, network-only and refined paths on real scans."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

import surfelcore
from surfelcore.geometry import rotation_angle_deg, rotation_error_deg
from surfelcore.nn import LayerConfig, ModelConfig, SurfelRegNet, network_input

STAGES = {"surfels", "encoder", "attention", "decoder", "refinement", "total"}
REFINEMENT_STEPS = {"starts", "first_pass", "polish", "final_refinement"}


def assert_rigid(T: np.ndarray) -> None:
    assert T.shape == (4, 4) and T.dtype == np.float64 and np.all(np.isfinite(T))
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-5)
    assert np.linalg.det(T[:3, :3]) > 0
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])


def small_net() -> SurfelRegNet:
    layers = (LayerConfig(8, 2, 0.2, 16), LayerConfig(16, 2, 0.35, 16), LayerConfig(32, 2, 0.5, 16))
    cfg = ModelConfig(
        num_points=256, layers=layers, descriptor_channels=32, attention_channels=32, head_hidden=16
    )
    return SurfelRegNet(cfg)


def test_import_surfelcore_does_not_import_torch():
    code = (
        "import sys, surfelcore; surfelcore.RegistrationResult; "
        "assert 'torch' not in sys.modules, 'torch was imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_without_weights_register_refuses_clearly(hdl32_pair, monkeypatch):
    import surfelcore.nn._checkpoint as io

    monkeypatch.setattr(
        io, "bundled_weights_name", lambda version=None: "surfelregnet-v0-missing.pt"
    )
    src, tgt, _ = hdl32_pair
    with pytest.raises(RuntimeError, match="no trained weights were found") as info:
        surfelcore.register(src, tgt)
    assert "model=" in str(info.value)


def test_the_bundled_model_is_loaded_once_per_process(hdl32_pair):
    from surfelcore.registration._register import _bundled_model

    src, tgt, _ = hdl32_pair
    first = surfelcore.register(src, tgt, refine=False, num_threads=2)
    before = _bundled_model.cache_info()
    again = surfelcore.register(src, tgt, refine=False, num_threads=2)
    after = _bundled_model.cache_info()
    assert (after.hits, after.misses) == (before.hits + 1, before.misses)
    np.testing.assert_array_equal(first.transformation, again.transformation)
    # The kept copy gives what a freshly loaded network gives, and load_model stays fresh.
    fresh = surfelcore.load_model()
    assert fresh is not surfelcore.load_model()
    alone = surfelcore.register(src, tgt, model=fresh, refine=False, num_threads=2)
    np.testing.assert_array_equal(first.transformation, alone.transformation)


def test_concurrent_calls_share_the_bundled_model_safely(hdl32_pair):
    """Threads that call register at once use the one kept network: each gets what a call
    alone gets (its weight caches are filled by whichever thread comes first)."""
    from concurrent.futures import ThreadPoolExecutor

    src, tgt, _ = hdl32_pair
    alone = surfelcore.register(src, tgt, num_threads=1)
    with ThreadPoolExecutor(max_workers=3) as pool:
        results = list(pool.map(lambda _: surfelcore.register(src, tgt, num_threads=1), range(3)))
    for r in results:
        np.testing.assert_array_equal(r.transformation, alone.transformation)
        np.testing.assert_array_equal(r.network_transformation, alone.network_transformation)


def test_register_from_raw_points_is_the_same_for_every_thread_count(hdl32_pair):
    """With two or more threads the two clouds' surfels are extracted side by side (half the
    threads each) and each cloud is encoded on its own thread: the poses stay bitwise those of
    one thread, and a bad cloud is still named (the source first when both are bad)."""
    src, tgt, _ = hdl32_pair
    runs = [surfelcore.register(src, tgt, num_threads=n) for n in (1, 2, 3)]
    for r in runs[1:]:
        np.testing.assert_array_equal(r.transformation, runs[0].transformation)
        np.testing.assert_array_equal(r.network_transformation, runs[0].network_transformation)
    ragged = tgt[:, :3].tolist() + [[1.0]]  # fails inside make_surfels, on its thread
    with pytest.raises(TypeError, match="^target"):
        surfelcore.register(src, ragged, num_threads=2)
    with pytest.raises(TypeError, match="^source"):
        surfelcore.register(ragged, ragged, num_threads=2)


def test_network_samples_pool_two_samples_for_the_network_pose(hdl32_pair):
    """RegisterConfig.network_samples = 2: a second farthest-point sample of each cloud is
    matched too and the network's pose is refined on both samples' matches; bitwise the same
    for every thread count, and the library call's (predict with samples=)."""
    from surfelcore.config import RegisterConfig
    from surfelcore.nn import SurfelBatch

    src, tgt, T_gt = hdl32_pair
    two = RegisterConfig(network_samples=2)
    runs = [surfelcore.register(src, tgt, refine=False, config=two, num_threads=n) for n in (1, 2)]
    np.testing.assert_array_equal(runs[0].transformation, runs[1].transformation)
    one = surfelcore.register(src, tgt, refine=False)
    assert not np.array_equal(runs[0].transformation, one.transformation)
    np.testing.assert_array_equal(runs[0].hypotheses[1:], one.hypotheses[1:])  # sample 0's
    assert "pooling" in runs[0].timings
    assert rotation_error_deg(runs[0].transformation[:3, :3], T_gt[:3, :3]) < 2.0
    net = surfelcore.load_model()
    s, t = (surfelcore.make_surfels(x, cameras="scan") for x in (src, tgt))
    batches = [
        [SurfelBatch.from_surfels(x, num_points=1024, seed=seed) for seed in (0, 1)] for x in (s, t)
    ]
    pred = net.predict(
        batches[0][0],
        batches[1][0],
        samples=[(batches[0][1], batches[1][1])],
        precision=RegisterConfig().network_precision,  # as register multiplies
        upsample=RegisterConfig().network_matches == "upsampled",  # and refines
        residual=RegisterConfig().network_residual,
        window=RegisterConfig().network_window,
    )
    np.testing.assert_array_equal(pred.transformation, runs[0].transformation)
    with pytest.raises(TypeError, match=r"samples\[0\] must be a \(source, target\) pair"):
        net.predict(s, t, samples=[s])
    with pytest.raises(TypeError, match="samples must be a sequence of"):
        net.predict(s, t, samples=None)
    v1 = surfelcore.load_model(version="v1")  # the global head: no matches to pool
    with pytest.raises(ValueError, match="network_samples = 2 pools the matches"):
        surfelcore.register(src, tgt, model=v1, config=two)
    with pytest.raises(ValueError, match="network_samples is at most 8"):
        RegisterConfig(network_samples=9)
    with pytest.raises(ValueError, match="network_samples must be at least 1"):
        RegisterConfig(network_samples=0)


def _network_poses(pair, field: str, values: tuple[str, ...], **fields: object) -> dict:
    """register(refine=False) of ``pair`` for each value of the RegisterConfig ``field`` (the
    other ``fields`` fixed): value -> result, checked bitwise the same for 1 and 2 threads; the
    first two values' poses differ and their other hypotheses are the same."""
    from surfelcore.config import RegisterConfig

    src, tgt, _ = pair
    out = {}
    for value in values:
        config = RegisterConfig(**{field: value}, **fields)
        one, two = (
            surfelcore.register(src, tgt, refine=False, config=config, num_threads=n)
            for n in (1, 2)
        )
        np.testing.assert_array_equal(one.transformation, two.transformation)
        out[value] = one
    a, b = (out[v] for v in values[:2])
    assert not np.array_equal(a.transformation, b.transformation)
    np.testing.assert_array_equal(a.hypotheses[1:], b.hypotheses[1:])
    return out


def _predicted_as_register(net, pair, **fields: object) -> tuple:
    """The network's inputs as register makes them from ``pair``'s raw points (scan cameras,
    1,024 surfels) and ``predict``'s pose with ``RegisterConfig(**fields)``'s network settings
    (as register multiplies and refines): ``(source, target, pose)``."""
    from surfelcore.config import RegisterConfig
    from surfelcore.nn import SurfelBatch

    src, tgt, _ = pair
    s, t = (
        SurfelBatch.from_surfels(surfelcore.make_surfels(x, cameras="scan"), num_points=1024)
        for x in (src, tgt)
    )
    config = RegisterConfig(**fields)
    pred = net.predict(
        s,
        t,
        upsample=config.network_matches == "upsampled",
        precision=config.network_precision,
        residual=config.network_residual,
        window=config.network_window,
    )
    return s, t, pred.transformation


def _assert_global_head_ignores(pair, v1, field: str, values: tuple[str, ...]) -> None:
    """register leaves the global head's (v1's) own pose alone whatever ``field`` says."""
    from surfelcore.config import RegisterConfig

    src, tgt, _ = pair
    a, b = (
        surfelcore.register(src, tgt, model=v1, refine=False, config=RegisterConfig(**{field: v}))
        for v in values
    )
    np.testing.assert_array_equal(a.transformation, b.transformation)


def test_network_matches_upsampled_refines_on_the_input_surfels_too(hdl32_pair):
    """RegisterConfig.network_matches: "upsampled" refines the network's pose again on the
    matches of its input surfels too, "level" on the matching level's alone (0.7.4). Either is
    bitwise the same for every thread count and the library call's (predict with upsample=);
    the hypotheses are the matching level's either way."""
    from surfelcore.config import RegisterConfig

    src, tgt, T_gt = hdl32_pair
    runs = _network_poses(hdl32_pair, "network_matches", ("level", "upsampled"))
    up, level = runs["upsampled"], runs["level"]
    assert "upsampled" in up.timings and "upsampled" not in level.timings
    assert rotation_error_deg(up.transformation[:3, :3], T_gt[:3, :3]) < 2.0
    net = surfelcore.load_model()
    s, t, pose = _predicted_as_register(net, hdl32_pair)
    np.testing.assert_array_equal(pose, up.transformation)
    with pytest.raises(TypeError, match="upsample must be a bool"):
        net.predict(s, t, upsample="yes")
    v1 = surfelcore.load_model(version="v1")  # the global head: nothing to upsample
    with pytest.raises(ValueError, match="upsample refines on correspondences"):
        v1.predict(s, t, upsample=True)
    _assert_global_head_ignores(hdl32_pair, v1, "network_matches", ("level", "upsampled"))
    with pytest.raises(ValueError, match="network_matches"):
        RegisterConfig(network_matches="dense")


def test_network_residual_symmetric_moves_only_the_network_rounds(hdl32_pair):
    """RegisterConfig.network_residual: "symmetric" runs the head's point-to-plane rounds on
    the bisectors of the two normals, "point_to_plane" on the target normals (0.7.5's pose).
    Either is bitwise the same for every thread count and the library call's (predict with
    residual=); the hypotheses and the global head's pose are left alone."""
    from surfelcore.config import RegisterConfig

    src, tgt, T_gt = hdl32_pair
    sym = _network_poses(hdl32_pair, "network_residual", ("point_to_plane", "symmetric"))[
        "symmetric"
    ]
    assert rotation_error_deg(sym.transformation[:3, :3], T_gt[:3, :3]) < 2.0
    net = surfelcore.load_model()
    s, t, pose = _predicted_as_register(net, hdl32_pair, network_residual="symmetric")
    np.testing.assert_array_equal(pose, sym.transformation)
    with pytest.raises(ValueError, match="residual must be one of"):
        net.predict(s, t, residual="plane_to_plane")
    v1 = surfelcore.load_model(version="v1")  # the global head: no rounds
    with pytest.raises(ValueError, match="residual is the correspondence head's"):
        v1.predict(s, t, residual="symmetric")
    _assert_global_head_ignores(hdl32_pair, v1, "network_residual", ("point_to_plane", "symmetric"))
    with pytest.raises(ValueError, match="network_residual"):
        RegisterConfig(network_residual="plane_to_plane")


def test_network_window_inputs_narrows_only_the_upsampled_rounds(hdl32_pair):
    """RegisterConfig.network_window: "inputs" gives the upsampled rounds the input surfels'
    own window, "level" the matching level's (with network_residual="point_to_plane", 0.7.5's
    pose). Bitwise the same for 1 and 2 threads and as predict(window=); the hypotheses stay;
    "level" matches alone ignore it."""
    from surfelcore.config import RegisterConfig

    src, tgt, T_gt = hdl32_pair
    inputs = _network_poses(hdl32_pair, "network_window", ("level", "inputs"))["inputs"]
    assert rotation_error_deg(inputs.transformation[:3, :3], T_gt[:3, :3]) < 2.0
    a, b = (
        surfelcore.register(
            src,
            tgt,
            refine=False,
            config=RegisterConfig(network_matches="level", network_window=w),
        )
        for w in ("level", "inputs")
    )
    np.testing.assert_array_equal(a.transformation, b.transformation)
    net = surfelcore.load_model()
    s = surfelcore.make_surfels(src, cameras="scan")
    with pytest.raises(ValueError, match="window must be one of"):
        net.predict(s, s, upsample=True, window="target")
    with pytest.raises(ValueError, match="it needs upsample=True"):
        net.predict(s, s, window="inputs")
    with pytest.raises(ValueError, match="network_window"):
        RegisterConfig(network_window="target")


def test_register_warns_when_most_surfels_have_no_confidence(caplog):
    """Surfels outside every virtual camera get radius 1: make_surfels' default ring leaves
    nearly all of a 3DMatch fragment's surfels there (its z axis is no spin axis), and register
    used to run on the few left, silently, to a pose 121 degrees off. It now says so; with
    register's own cameras (cameras="scan") every surfel keeps a weight and nothing is said."""
    import logging

    from conftest import shared_file
    from surfelcore.data import load_shared_pair

    shared_file("3dmatch", "redkitchen_000.bin")  # skips without ../shared/data
    pair = load_shared_pair("3dmatch")
    kw = {"voxel_size": 0.05, "min_range": 0.2, "max_range": 10.0}
    with pytest.warns(UserWarning, match="lie outside every virtual camera"):  # make_surfels'
        ring = [surfelcore.make_surfels(x, **kw) for x in (pair.source, pair.target)]
    assert np.count_nonzero(ring[0].valid_weights > 0) < len(ring[0]) // 10
    scan = [surfelcore.make_surfels(x, cameras="scan", **kw) for x in (pair.source, pair.target)]
    with caplog.at_level(logging.WARNING, logger="surfelcore.registration._register"):
        surfelcore.register(*scan, refine=False)
        assert not caplog.records
        with pytest.raises(ValueError, match="too few to register"):  # 14 of 4,870 left
            surfelcore.register(*ring, refine=False)
        caplog.clear()
        surfelcore.register(scan[0], ring[1], refine=False)
    (record,) = caplog.records
    assert (
        record.getMessage().startswith("target: only ") and "cameras='scan'" in record.getMessage()
    )
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="surfelcore.registration._register"):
        # raw points get the LiDAR voxel: 167 surfels of the fragment, said (not refused)
        surfelcore.register(pair.source, scan[1], refine=False)
    (record,) = caplog.records
    assert record.getMessage().startswith("source: 167 surfels at make_surfels' default 0.3 m")


def test_network_pose_on_real_arrays_with_the_default_model(hdl32_pair):
    src, tgt, _ = hdl32_pair
    net = SurfelRegNet()
    result = surfelcore.register(src, tgt, model=net, refine=False, num_threads=2)
    assert_rigid(result.transformation)
    np.testing.assert_array_equal(result.transformation, result.network_transformation)
    assert result.rotation_scores.shape == (60,) and np.all(np.isfinite(result.rotation_scores))
    assert result.hypotheses.shape == (3, 4, 4) and result.fitness is None
    assert set(result.timings) == STAGES
    assert all(v >= 0 for v in result.timings.values()) and result.timings["refinement"] < 1e-3
    # register's network input is what make_surfels(num_surfels=1024) keeps, and the pose is
    # the model's own prediction on it.
    s = surfelcore.make_surfels(src, num_surfels=1024)
    np.testing.assert_array_equal(
        network_input(surfelcore.make_surfels(src), 1024).positions, s.positions
    )
    # (in the precision register multiplies in: bfloat16 and float32 scores differ by ~0.01,
    # enough to reorder an untrained network's near-tied hypotheses)
    precision = surfelcore.config.REGISTER_DEFAULTS.network_precision
    pred = net.predict(
        s, surfelcore.make_surfels(tgt, num_surfels=1024), top_k=3, precision=precision
    )
    np.testing.assert_allclose(pred.hypotheses, result.hypotheses, atol=1e-6)


def test_registration_returns_a_converged_full_refinement(hdl32_surfels):
    from surfelcore.registration._refine import refine_pose

    src, tgt, _ = hdl32_surfels
    net = small_net()
    # Both modes (starts on a stride of the source, or on all of it) end with a refinement on
    # every surfel (the scan has fewer than final_surfels): refining the result again leaves it
    # in place.
    for coarse_surfels in (0, 2000):
        result = surfelcore.register(src, tgt, model=net, top_k=3, coarse_surfels=coarse_surfels)
        assert_rigid(result.transformation)
        assert set(result.timings) == STAGES | REFINEMENT_STEPS
        steps = sum(result.timings[k] for k in REFINEMENT_STEPS)
        assert 0 < steps <= result.timings["refinement"]
        assert (
            0.0 <= result.fitness <= 1.0
            and result.rmse >= 0.0
            and (result.hypothesis is None or 0 <= result.hypothesis < len(result.hypotheses))
        )
        again = refine_pose(src, tgt, result.transformation)
        R = again.transformation[:3, :3].T @ result.transformation[:3, :3]
        assert rotation_angle_deg(R) < 0.05
        assert np.linalg.norm(again.transformation[:3, 3] - result.transformation[:3, 3]) < 0.01
        assert again.fitness == pytest.approx(result.fitness, abs=0.005)


def test_the_last_refinement_uses_final_surfels_spread_over_the_scan(hdl32_surfels):
    """RegisterConfig.final_surfels: the kept pose's last refinement on exactly that many
    source surfels, evenly through the scan (0, or at least the scan's count: every surfel)."""
    import dataclasses

    from surfelcore.config import REGISTER_DEFAULTS
    from surfelcore.registration._hypotheses import refine_every_surfel
    from surfelcore.registration._refine import PreparedTarget, refine_pose

    src, tgt, T = hdl32_surfels
    target = PreparedTarget(tgt)
    n = len(src)

    def last(count: int) -> np.ndarray:
        config = dataclasses.replace(REGISTER_DEFAULTS, final_surfels=count)
        return refine_every_surfel(src, target, T, config, 2).transformation

    every = refine_pose(src, target, T, kernel_scale_initial=0.1, num_threads=2).transformation
    np.testing.assert_array_equal(last(0), every)
    np.testing.assert_array_equal(last(n), every)
    picked = np.arange(1000) * n // 1000
    assert len(np.unique(picked)) == 1000 and picked[-1] > 0.99 * n  # the whole scan
    subset = refine_pose(src.select(picked), target, T, kernel_scale_initial=0.1, num_threads=2)
    np.testing.assert_array_equal(last(1000), subset.transformation)
    assert not np.array_equal(last(1000), every)
    assert REGISTER_DEFAULTS.final_surfels == 6000  # chosen on val (config's docstring)


def test_refinement_recovers_the_pose_from_a_good_hypothesis(hdl32_surfels):
    """End to end with a network whose best hypothesis is the identity rotation.

    The HDL-32 pair overlaps at the identity; with the attention map forced to the identity
    permutation the group head proposes R = I and the refinement must reach the reference.
    """
    src, tgt, T_ref = hdl32_surfels
    net = small_net()
    with torch.no_grad():  # q = k = identity-like maps: S[a, b] = <f_a, f_b>, peaks on a == b
        for lin in (net.attention.query, net.attention.key):
            lin.weight.copy_(torch.eye(lin.weight.shape[0]))
            lin.bias.zero_()
    result = surfelcore.register(src, tgt, model=net, top_k=1)
    R = result.transformation[:3, :3].T @ T_ref[:3, :3]
    angle = rotation_angle_deg(R)
    shift = np.linalg.norm(result.transformation[:3, 3] - T_ref[:3, 3])
    assert angle < 0.5 and shift < 0.05, (angle, shift, result.hypotheses[0])


def test_register_with_the_flatten_head(hdl32_surfels):
    """One hypothesis (the untrained flatten head says identity, where the HDL-32 pair already
    overlaps) with the default top_k of 3: the search and refinement still reach the reference."""
    src, tgt, T_ref = hdl32_surfels
    layers = (LayerConfig(8, 2, 0.2, 16), LayerConfig(16, 2, 0.35, 16))
    net = SurfelRegNet(
        ModelConfig(
            num_points=128,
            layers=layers,
            descriptor_channels=16,
            attention_channels=16,
            head="flatten",
            flatten_hidden=(16,),
        )
    )
    result = surfelcore.register(src, tgt, model=net)
    assert result.hypotheses.shape == (1, 4, 4) and result.hypothesis == 0
    R = result.transformation[:3, :3].T @ T_ref[:3, :3]
    assert rotation_angle_deg(R) < 1.0
    assert np.linalg.norm(result.transformation[:3, 3] - T_ref[:3, 3]) < 0.1


def test_register_accepts_surfels_and_validates_arguments(hdl32_surfels):
    src, tgt, _ = hdl32_surfels
    net = small_net()
    threads = torch.get_num_threads()
    out = surfelcore.register(src, tgt.positions, model=net, refine=False, top_k=2, num_threads=1)
    assert out.hypotheses.shape == (2, 4, 4)
    assert torch.get_num_threads() == threads  # restored
    with pytest.raises(TypeError, match="source"):
        surfelcore.register("scan.bin", tgt, model=net)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="target"):
        surfelcore.register(src, np.zeros((5, 2)), model=net)
    with pytest.raises(TypeError, match="model"):
        surfelcore.register(src, tgt, model=torch.nn.Linear(2, 2))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="top_k"):
        surfelcore.register(src, tgt, model=net, top_k=0)
    with pytest.raises(TypeError, match="refine"):
        surfelcore.register(src, tgt, model=net, refine="yes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="num_threads"):
        surfelcore.register(src, tgt, model=net, num_threads=0)


def test_correlation_translation_finds_a_large_shift(hdl32_surfels):
    """The coarse search recovers a 12 m shift (which no refinement basin covers) to a cell."""
    from surfelcore.registration._search import correlation_peaks

    src, tgt, T_ref = hdl32_surfels
    shifted = tgt.transform(
        np.array([[1, 0, 0, 12.0], [0, 1, 0, -5.0], [0, 0, 1, 0], [0, 0, 0, 1]])
    )
    t = correlation_peaks(src, shifted, T_ref[None, :3, :3])[0][0]  # REGISTER_DEFAULTS: 2 m cells
    np.testing.assert_allclose(t, T_ref[:3, 3] + [12.0, -5.0, 0.0], atol=1.5)


@pytest.mark.parametrize(
    ("name", "max_re_deg", "max_te_cm"),
    [
        ("kitti", 0.25, 7.0),
        ("hdl32", 0.5, 5.0),
        ("ouster_tilted", 0.5, 5.0),
        ("kitti07_sparse", 0.5, 5.0),
        ("eth_rotating_laser", 0.5, 10.0),
    ],
)
def test_bundled_model_registers_the_real_pairs(name, max_re_deg, max_te_cm):
    """The shipped weights + refinement register a real pair of every LiDAR folder of
    ../shared/data (against reference poses that are themselves estimates; 3DMatch, an indoor
    RGB-D fragment pair, is not a LiDAR scan and not a target)."""
    from surfelcore.data import load_shared_pair

    try:
        pair = load_shared_pair(name)
    except FileNotFoundError as exc:
        pytest.skip(f"../shared/data is missing: {exc}")
    result = surfelcore.register(pair.source, pair.target, num_threads=2)
    re = rotation_error_deg(result.transformation[:3, :3], pair.T[:3, :3])
    te = 100 * np.linalg.norm(result.transformation[:3, 3] - pair.T[:3, 3])
    assert re < max_re_deg and te < max_te_cm, (re, te)
    assert result.score is not None and np.isfinite(result.score)


def test_score_is_the_verifiers_score_of_the_returned_pose(hdl32_pair, kitti_scan):
    """``result.score`` is what the fallback compared with ``fallback_fitness``: the kept pose's
    fitness minus the weighted free-space contradiction, recomputed here from its parts; two
    different places (an HDL-32E street, a KITTI one) score below the threshold after the
    search, the true pair above it without one; None where nothing was scored."""
    import dataclasses

    from surfelcore.config import REGISTER_DEFAULTS
    from surfelcore.registration._visibility import PoseVerifier

    src, tgt, _ = hdl32_pair
    good = surfelcore.register(src, tgt, num_threads=2)
    assert good.searched is False and good.score >= REGISTER_DEFAULTS.fallback_fitness
    elsewhere = surfelcore.register(src, kitti_scan, num_threads=2)
    assert elsewhere.searched is True and elsewhere.score < REGISTER_DEFAULTS.fallback_fitness
    verifier = PoseVerifier(
        surfelcore.make_surfels(src), surfelcore.make_surfels(kitti_scan), REGISTER_DEFAULTS
    )
    contradiction = verifier.contradiction(elsewhere.transformation)
    assert contradiction > 0
    expected = elsewhere.fitness - REGISTER_DEFAULTS.visibility_weight * contradiction
    assert elsewhere.score == pytest.approx(expected, abs=1e-9)
    never = dataclasses.replace(REGISTER_DEFAULTS, search="never")
    for result in (
        surfelcore.register(src, tgt, config=never, num_threads=2),
        surfelcore.register(src, tgt, refine=False, num_threads=2),
    ):
        assert result.score is None


def test_rotation_search_grid_and_overlap_ranking(hdl32_surfels):
    """The local grid covers the 30-degree ball; the overlap score prefers the right rotation."""
    from surfelcore.data import axis_angle_matrix
    from surfelcore.registration._search import correlation_peaks, local_rotations

    grid = local_rotations(30.0, 15.0)
    assert grid.shape == (33, 3, 3)
    np.testing.assert_allclose(grid[0], np.eye(3))
    np.testing.assert_allclose(
        grid @ grid.transpose(0, 2, 1), np.broadcast_to(np.eye(3), grid.shape), atol=1e-12
    )
    angles = rotation_angle_deg(grid)
    assert angles.max() <= 30.0 + 1e-9 and np.all(np.diff(angles) >= -1e-9)  # nearest first
    src, tgt, T_ref = hdl32_surfels
    R = T_ref[:3, :3]
    off = [axis_angle_matrix(axis, 30.0) @ R for axis in np.eye(3)]
    shifts, scores = correlation_peaks(src, tgt, np.stack([R, *off]))
    np.testing.assert_allclose(shifts[0], T_ref[:3, 3], atol=2.0)  # within a cell or so
    assert scores[0] > scores[1:].max()


def test_correlation_peak_equals_brute_force_inside_the_shift_window():
    """The padded FFT grid gives the linear correlation for every shift in the window (no
    wrap-around), and shifts outside it are never returned."""
    import dataclasses

    from surfelcore import Surfels
    from surfelcore.config import REGISTER_DEFAULTS
    from surfelcore.registration._search import _occupancy, correlation_peaks

    rng = np.random.default_rng(3)

    def surfels(points):
        n = len(points)
        normals = np.tile([0.0, 0.0, 1.0], (n, 1))
        return Surfels(points, normals, np.zeros(n), np.zeros(n), np.ones(n, bool))

    src_points = rng.uniform([-8, -8, -4], [8, 8, 4], (300, 3))
    true_shift = np.array([3.0, -4.0, 1.0])
    tgt_points = np.concatenate([src_points + true_shift, rng.uniform(-8, 8, (100, 3)) * 0.5])
    cfg = dataclasses.replace(
        REGISTER_DEFAULTS,
        correlation_cell=1.0,
        correlation_extent=8.0,
        correlation_height=4.0,
        correlation_max_shift=5.0,
        correlation_max_vertical_shift=3.0,
        correlation_plane_angle_deg=None,  # every surfel (this test checks the FFT, not the filter)
    )
    shifts, overlaps = correlation_peaks(
        surfels(src_points), surfels(tgt_points), np.eye(3)[None], cfg
    )
    lo, box = np.array([-8.0, -8.0, -4.0]), np.array([16, 16, 8])
    s_grid = _occupancy(src_points, lo, 1.0, box)
    t_grid = _occupancy(tgt_points, lo, 1.0, box)
    best, best_shift = -1.0, None
    for d in np.ndindex(11, 11, 7):
        d = np.array(d) - [5, 5, 3]
        moved = np.zeros_like(t_grid)
        dst = tuple(slice(max(0, k), min(n, n + k)) for k, n in zip(d, box, strict=True))
        src_sl = tuple(slice(max(0, -k), min(n, n - k)) for k, n in zip(d, box, strict=True))
        moved[dst] = s_grid[src_sl]
        value = float((moved * t_grid).sum())
        if value > best:
            best, best_shift = value, d
    assert overlaps[0] == pytest.approx(best / s_grid.sum())
    np.testing.assert_array_equal(shifts[0], best_shift)
    np.testing.assert_array_equal(shifts[0], true_shift)
    # A true shift beyond the window is not found; the answer stays inside it.
    far = surfels(src_points + [7.0, 0.0, 0.0])
    shifts, _ = correlation_peaks(surfels(src_points), far, np.eye(3)[None], cfg)
    assert np.all(np.abs(shifts[0]) <= [5, 5, 3])


def test_correlation_ignores_the_ground_disks():
    """Two sensor-centred ground disks overlap best at zero shift; without them the walls give
    the true 12 m shift."""
    import dataclasses

    from surfelcore import Surfels
    from surfelcore.config import REGISTER_DEFAULTS
    from surfelcore.registration._search import correlation_peaks, dominant_normal

    rng = np.random.default_rng(5)
    r, phi = 40 * np.sqrt(rng.uniform(size=20000)), rng.uniform(0, 2 * np.pi, 20000)
    ground = np.stack([r * np.cos(phi), r * np.sin(phi), np.full_like(r, -1.7)], 1)
    walls = np.concatenate(
        [rng.uniform([-20, y, -1.7], [25, y + 0.2, 4], (1500, 3)) for y in (-9.0, 11.0)]
        + [rng.uniform([x, -9, -1.7], [x + 0.2, 11, 4], (400, 3)) for x in (-14.0, 3.0, 17.0)]
    )
    wall_normals = np.where(
        np.abs(walls[:, 1:2] + 9) < 0.5,
        [[0, 1, 0]],
        np.where(np.abs(walls[:, 1:2] - 11) < 0.5, [[0, 1, 0]], [[1, 0, 0]]),
    )

    def scan(shift):
        points = np.concatenate([ground, walls - shift])
        normals = np.concatenate([np.tile([0.0, 0.0, 1.0], (len(ground), 1)), wall_normals])
        n = len(points)
        return Surfels(points, normals, np.zeros(n), np.zeros(n), np.ones(n, bool))

    src, tgt = scan(np.zeros(3)), scan(np.array([12.0, 0.0, 0.0]))  # p_tgt = p_src - 12 x
    np.testing.assert_allclose(np.abs(dominant_normal(tgt)), [0, 0, 1], atol=1e-9)
    keep_ground = dataclasses.replace(REGISTER_DEFAULTS, correlation_plane_angle_deg=None)
    with_ground, _ = correlation_peaks(src, tgt, np.eye(3)[None], keep_ground)
    without, _ = correlation_peaks(src, tgt, np.eye(3)[None])
    assert np.linalg.norm(with_ground[0]) < 2.0  # the disks win
    np.testing.assert_allclose(without[0], [-12.0, 0.0, 0.0], atol=2.0)


def test_normal_agreement_prefers_the_true_rotation_and_ignores_translation(hdl32_surfels):
    """Translation-free: moving the source changes nothing; rotating it away from the reference
    lowers the score; rotating both clouds together leaves the ranking (equivariance)."""
    from surfelcore.data import axis_angle_matrix
    from surfelcore.registration._search import normal_agreement

    src, tgt, T_ref = hdl32_surfels
    R = T_ref[:3, :3]
    off = np.stack([R] + [axis_angle_matrix(a, 20.0) @ R for a in np.eye(3)])
    scores = normal_agreement(src, tgt, off)
    assert scores.shape == (4,) and np.all(np.isfinite(scores))
    assert scores[0] > scores[1:].max()
    moved = src.transform(np.array([[1, 0, 0, 7.0], [0, 1, 0, -3.0], [0, 0, 1, 1.0], [0, 0, 0, 1]]))
    np.testing.assert_allclose(normal_agreement(moved, tgt, off), scores, rtol=1e-12)
    # Turn the target by Q: the true rotation becomes Q R and should still win.
    Q = np.eye(4)
    Q[:3, :3] = axis_angle_matrix(np.array([1.0, 2.0, 3.0]), 70.0)
    turned = normal_agreement(src, tgt.transform(Q), Q[:3, :3] @ off)
    assert turned[0] > turned[1:].max()


def test_distinct_keeps_the_best_rotations_apart():
    from surfelcore.registration._hypotheses import distinct_rotations
    from surfelcore.registration._search import local_rotations

    grid = local_rotations(30.0, 5.0)  # ~900 rotations 5 degrees apart
    order = np.arange(len(grid))  # nearest to the identity first
    kept = distinct_rotations(grid, order, 10, 12.0)
    assert len(kept) == 10 and kept[0] == 0
    for i, a in enumerate(kept):
        for b in kept[:i]:
            cos = (np.trace(grid[a].T @ grid[b]) - 1) / 2
            assert np.degrees(np.arccos(np.clip(cos, -1, 1))) >= 12.0 - 1e-9
    assert distinct_rotations(grid, order, 10, 0.0) == list(range(10))


def refine_hypotheses(src, tgt, hypotheses, cfg, cells=None):  # noqa: ANN001, ANN201
    """``register``'s search step (``_refine_hypotheses``) alone, set up as ``register`` sets it
    up: the target's kd-tree, the coarse source subset and the free-space verifier."""
    from surfelcore.registration import PoseVerifier, PreparedTarget, _hypotheses

    subset = _hypotheses.coarse_subset(src, cfg)
    verifier = PoseVerifier(src, tgt, cfg)
    return _hypotheses.refine_hypotheses(
        src, subset, PreparedTarget(tgt), hypotheses, cells, cfg, verifier, None, {}
    )


def near_copies_of_a_wrong_rotation(count, rng):  # noqa: ANN001, ANN201
    """(12, 4, 4) hypotheses: the first ``count`` within 2 degrees of one rotation 120 degrees
    off the HDL-32 pair's (a correspondence head's best-verified hypotheses mostly repeat its
    pose), the rest the identity; ``rng`` draws the jitters."""
    from surfelcore.data import axis_angle_matrix

    wrong = axis_angle_matrix(np.array([0.3, -0.2, 1.0]), 120.0)
    hypotheses = np.tile(np.eye(4), (12, 1, 1))
    for i in range(count):
        hypotheses[i, :3, :3] = axis_angle_matrix(rng.standard_normal(3), 2.0) @ wrong
    return hypotheses


@pytest.mark.parametrize("screen", [0, 5])
def test_first_pass_screening_keeps_the_good_start(hdl32_surfels, screen):
    """Ten hypotheses, only the eighth near the truth (the HDL-32 pair overlaps at the identity),
    no rotation search: with or without screening (after 5 updates the best 4 of the 20 starts
    go on) the pose reaches the reference (from the eighth, or from a start that was turned far
    off and still converged to it)."""
    import dataclasses

    from surfelcore import config
    from surfelcore.data import axis_angle_matrix

    cfg = dataclasses.replace(
        config.REGISTER_DEFAULTS,
        top_k=10,
        coarse_surfels=2000,
        coarse_screen_iterations=screen,
        search_starts=0,
    )
    src, tgt, T_ref = hdl32_surfels
    rng = np.random.default_rng(0)
    hypotheses = np.tile(np.eye(4), (10, 1, 1))
    for i in range(10):
        if i != 7:
            hypotheses[i, :3, :3] = axis_angle_matrix(rng.standard_normal(3), 90.0)
    kept, refined = refine_hypotheses(src, tgt, hypotheses, cfg)
    assert 0 <= kept < 10
    R = refined.transformation[:3, :3].T @ T_ref[:3, :3]
    assert rotation_angle_deg(R) < 1.0
    assert np.linalg.norm(refined.transformation[:3, 3] - T_ref[:3, 3]) < 0.1


def test_the_search_looks_around_distinct_hypotheses(hdl32_surfels):
    """Eleven near-copies of a wrong rotation (a correspondence head's best-verified
    hypotheses mostly repeat its pose) and, last, one near the truth; one direct start and two
    searched hypotheses. The search picks its hypotheses at least
    ``search_hypothesis_separation_deg`` apart, so the second one it looks around is the last
    row, and its ball holds the truth: the kept start comes from hypothesis 11."""
    import dataclasses

    from surfelcore import config
    from surfelcore.data import axis_angle_matrix
    from surfelcore.registration import _hypotheses

    cfg = dataclasses.replace(config.REGISTER_DEFAULTS, top_k=1, search_hypotheses=2)
    src, tgt, T_ref = hdl32_surfels
    rng = np.random.default_rng(1)
    hypotheses = near_copies_of_a_wrong_rotation(11, rng)
    hypotheses[11, :3, :3] = axis_angle_matrix(rng.standard_normal(3), 20.0)
    assert _hypotheses.distinct_rotations(hypotheses[:, :3, :3], np.arange(12), 2, 37.5) == [0, 11]
    assert _hypotheses.distinct_rotations(hypotheses[:, :3, :3], np.arange(12), 0, 37.5) == []
    kept, refined = refine_hypotheses(src, tgt, hypotheses, cfg)
    assert kept == 11
    R = refined.transformation[:3, :3].T @ T_ref[:3, :3]
    assert rotation_angle_deg(R) < 1.0
    assert np.linalg.norm(refined.transformation[:3, 3] - T_ref[:3, 3]) < 0.1


def test_the_search_completes_its_regions_from_the_cell_votes(hdl32_surfels):
    """Twelve near-copies of one wrong rotation: a single distinct region, where two are
    searched. The second comes from the group rotations in the network's vote order: with the
    identity's cell voted first, the search reaches the reference (the HDL-32 pair overlaps at
    the identity) from a start that no hypothesis gave (kept is None); without the cells it
    stays 120 degrees off."""
    import dataclasses

    from surfelcore import config
    from surfelcore.nn import IcosahedralGroup

    cfg = dataclasses.replace(config.REGISTER_DEFAULTS, top_k=1, search_hypotheses=2)
    src, tgt, T_ref = hdl32_surfels
    hypotheses = near_copies_of_a_wrong_rotation(12, np.random.default_rng(1))
    group = IcosahedralGroup().rotations.double().numpy()
    identity = int(np.argmin([rotation_angle_deg(g) for g in group]))
    cells = group[[identity, *(i for i in range(60) if i != identity)]]

    kept, refined = refine_hypotheses(src, tgt, hypotheses, cfg, cells)
    assert kept is None
    R = refined.transformation[:3, :3].T @ T_ref[:3, :3]
    assert rotation_angle_deg(R) < 1.0
    assert np.linalg.norm(refined.transformation[:3, 3] - T_ref[:3, 3]) < 0.1

    kept, refined = refine_hypotheses(src, tgt, hypotheses, cfg)
    assert kept is not None
    assert rotation_angle_deg(refined.transformation[:3, :3].T @ T_ref[:3, :3]) > 60.0


def test_register_searches_around_the_cells_the_network_voted_for():
    """The real KITTI pair turned by 125 degrees (and moved 2.5 m), the search on: ``register``'s
    pose is the search's with the group rotations in the order of its ``rotation_scores``, and
    here it comes from one of those cells (hypothesis None), registered, where the search
    around the hypotheses' own distinct regions alone ends elsewhere."""
    import dataclasses

    from conftest import shared_file
    from surfelcore import config
    from surfelcore.data import PerturbedPairs, load_shared_pair
    from surfelcore.eval import is_success, registration_errors
    from surfelcore.nn import IcosahedralGroup

    shared_file("kitti", "000000.bin")  # skips without ../shared/data
    pair = load_shared_pair("kitti")
    trial = PerturbedPairs([pair] * 5, seed=0)[4 * 8 + 5]  # the seed-0 draw of base 4, 125 deg
    # 0.7.4's network pose (its matching level alone, the rounds on the target normals):
    # from later poses the hypotheses' own regions already reach the truth on this trial,
    # and the case is here for the cells. So is 0.7.9's normal-agreement prefilter: with every
    # grid rotation ranked by overlap (0.7.10's default) the regions reach it too.
    cfg = dataclasses.replace(
        config.REGISTER_DEFAULTS,
        search="always",
        network_precision="float32",
        network_matches="level",
        network_residual="point_to_plane",
        search_prefilter=48,
    )
    src, tgt = surfelcore.make_surfels(trial.source), surfelcore.make_surfels(trial.target)
    result = surfelcore.register(src, tgt, config=cfg)
    order = np.argsort(-result.rotation_scores, kind="stable")
    cells = IcosahedralGroup().rotations.double().numpy()[order]
    kept, searched = refine_hypotheses(src, tgt, result.hypotheses, cfg, cells)
    assert kept is None and result.hypothesis is None
    assert np.array_equal(searched.transformation, result.transformation)
    assert is_success(*registration_errors(result.transformation, trial.T), 5.0, 0.6)
    _, alone = refine_hypotheses(src, tgt, result.hypotheses, cfg)
    assert not np.array_equal(alone.transformation, result.transformation)


@pytest.mark.parametrize(("level", "seed"), [(4, 0), (7, 1)])
def test_bundled_model_registers_perturbed_kitti(level, seed):
    """Table 3 on a real scan: the KITTI pair with an extra 100-degree / 2 m (level 4, seed 0)
    and 180-degree / 3.6 m (level 7, seed 1) perturbation, both failures before the rotation
    search covered the ten best group cells."""
    from surfelcore.data import PERTURBATION_LEVELS, PerturbedPairs, shared_pairs

    try:
        base = shared_pairs(["kitti"])
    except FileNotFoundError as exc:
        pytest.skip(f"../shared/data is missing: {exc}")
    pair = PerturbedPairs(base, PERTURBATION_LEVELS, seed=seed)[level]
    result = surfelcore.register(pair.source, pair.target, num_threads=2)
    R = result.transformation[:3, :3].T @ pair.T[:3, :3]
    re = rotation_angle_deg(R)
    te = np.linalg.norm(result.transformation[:3, 3] - pair.T[:3, 3])
    assert re < 1.0 and te < 0.1, (re, te)
