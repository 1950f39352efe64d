"""SurfelRegNet: configuration, parameter budget, predict API, and overfitting one pair."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import surfelcore
from surfelcore.geometry import rotation_error_deg
from surfelcore.nn import (
    LayerConfig,
    ModelConfig,
    RegistrationLoss,
    SurfelBatch,
    SurfelRegNet,
    network_input,
    rotation_labels,
)

from .nn_helpers import random_rotations, tie_free_cloud


def tiny_config(**kw) -> ModelConfig:
    layers = (LayerConfig(8, 2, 0.25, 16), LayerConfig(16, 2, 0.4, 16), LayerConfig(32, 2, 0.6, 16))
    return ModelConfig(
        num_points=64,
        layers=layers,
        descriptor_channels=32,
        attention_channels=32,
        head_hidden=16,
        flatten_hidden=(16,),
        **kw,
    )


def test_config_is_frozen_and_round_trips():
    cfg = ModelConfig()
    assert cfg.num_points == 1024 and [layer.channels for layer in cfg.layers] == [32, 64, 64, 128]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.num_points = 5  # type: ignore[misc]
    again = ModelConfig.from_dict(cfg.to_dict())
    assert again == cfg and again.digest() == cfg.digest()
    assert ModelConfig(head="flatten").digest() != cfg.digest()
    with pytest.raises(ValueError, match="unknown ModelConfig keys"):
        ModelConfig.from_dict({**cfg.to_dict(), "bogus": 1})
    with pytest.raises(ValueError, match="head"):
        ModelConfig(head="mlp")
    with pytest.raises(ValueError, match="channels"):
        LayerConfig(0, 1, 0.2, 8)
    with pytest.raises(TypeError, match="config"):
        SurfelRegNet({"head": "group"})  # type: ignore[arg-type]


def test_parameter_budget():
    counts = {}
    for head in ("group", "flatten"):
        net = SurfelRegNet(ModelConfig(head=head))
        counts[head] = sum(p.numel() for p in net.parameters())
    assert counts["group"] <= 980_000 and counts["flatten"] <= 980_000, counts
    assert counts["group"] > 500_000  # the small configuration, not a toy


@pytest.mark.parametrize("head", ["group", "flatten", "correspondence", "bundled"])
def test_every_tensor_of_the_network_follows_module_to(head):
    """Index tables kept as plain attributes stay behind on ``.to(device)`` (KernelConv's fold
    tables did): on a GPU they would be CPU tensors indexing CUDA ones. "meta" stands in for a
    device this machine lacks."""
    config = surfelcore.load_model().config if head == "bundled" else ModelConfig(head=head)
    net = SurfelRegNet(config).to("meta")
    left = [
        f"{name}.{attr}"
        for name, module in net.named_modules()
        for attr, value in vars(module).items()
        if isinstance(value, torch.Tensor)
    ]
    assert not left, left
    tensors = [*net.parameters(), *net.buffers()]
    assert tensors and all(t.device.type == "meta" for t in tensors)


def test_forward_shapes_and_input_checks(dtype):
    net = SurfelRegNet(tiny_config()).eval()
    pos, nrm, w = tie_free_cloud(64, net.config)
    batch = SurfelBatch(*(torch.tensor(a, dtype=dtype)[None] for a in (pos, nrm, w)))
    out = net(batch, batch, top_k=4)
    assert out.rotation.shape == (1, 4, 3, 3) and out.translation.shape == (1, 4, 3)
    assert out.rotation_scores.shape == (1, 60) and out.attention.shape == (1, 12, 12)
    assert out.transformation.shape == (1, 4, 4, 4) and out.rotation.dtype == dtype
    assert torch.all(out.rotation_scores[0, out.rotation_index[0]].diff() <= 0)  # best first
    with pytest.raises(ValueError, match="source.positions"):
        net(SurfelBatch(batch.positions[0], batch.normals, batch.weights), batch)
    with pytest.raises(ValueError, match="target.weights"):
        net(batch, SurfelBatch(batch.positions, batch.normals, batch.weights[:, :5]))
    with pytest.raises(ValueError, match="batch size"):
        net(batch, SurfelBatch(*(torch.cat([x, x]) for x in batch)))


def test_without_confidence_weighting_only_validity_counts(dtype):
    torch.manual_seed(0)
    net = SurfelRegNet(tiny_config(confidence_weighting=False)).eval()
    pos, nrm, w = tie_free_cloud(64, net.config)
    w = np.linspace(0.0, 1.0, len(w))  # one invalid surfel (weight 0), the rest in (0, 1]
    graded = SurfelBatch(*(torch.tensor(a, dtype=dtype)[None] for a in (pos, nrm, w)))
    binary = graded._replace(weights=(graded.weights > 0).to(dtype))
    a, b = net(graded, graded), net(binary, binary)
    torch.testing.assert_close(a.rotation_scores, b.rotation_scores)
    weighted = SurfelRegNet(tiny_config())
    weighted.load_state_dict(net.state_dict())  # same parameters, confidence weighting on
    c = weighted.eval()(graded, graded)
    assert not torch.allclose(a.rotation_scores, c.rotation_scores)


def test_flatten_head_model_runs(dtype):
    net = SurfelRegNet(tiny_config(head="flatten")).eval()
    pos, nrm, w = tie_free_cloud(64, net.config)
    batch = SurfelBatch(*(torch.tensor(a, dtype=dtype)[None] for a in (pos, nrm, w)))
    out = net(batch, batch, top_k=3)
    assert out.rotation.shape == (1, 1, 3, 3)
    torch.testing.assert_close(out.rotation[0, 0], torch.eye(3))  # untrained: identity


def test_predict_on_surfels_gives_float64_rigid_poses():
    from surfelcore.data._synthetic import synthetic_scan

    s = surfelcore.make_surfels(synthetic_scan(seed=0, azimuth_steps=256))
    net = SurfelRegNet(tiny_config())
    pred = net.predict(s, s.transform(np.diag([1.0, 1.0, 1.0, 1.0])), top_k=5)
    assert pred.transformation.shape == (4, 4) and pred.transformation.dtype == np.float64
    assert pred.hypotheses.shape == (5, 4, 4) and pred.rotation_scores.shape == (60,)
    for H in pred.hypotheses:
        np.testing.assert_allclose(H[:3, :3] @ H[:3, :3].T, np.eye(3), atol=1e-5)
        assert np.linalg.det(H[:3, :3]) > 0 and np.array_equal(H[3], [0, 0, 0, 1])
    assert set(pred.timings) == {"encoder", "attention", "decoder"}
    # The network input is the C++ farthest-point sample (make_surfels' num_surfels).
    chosen = network_input(s, 64)
    np.testing.assert_array_equal(
        chosen.positions,
        surfelcore.make_surfels(
            synthetic_scan(seed=0, azimuth_steps=256), num_surfels=64
        ).positions,
    )
    with pytest.raises(TypeError, match="source"):
        net.predict(np.zeros((10, 3)), s)  # type: ignore[arg-type]
    # Fewer surfels than num_points: reordered into a farthest-point order unless told it is one.
    few = s.select(np.arange(50))
    reordered = network_input(few, 64)
    assert sorted(map(tuple, reordered.positions)) == sorted(map(tuple, few.positions))
    assert network_input(few, 64, ordered=True) is few
    batch = SurfelBatch.from_surfels([reordered, reordered], num_points=64)
    assert batch.positions.shape == (2, 50, 3)
    with pytest.raises(ValueError, match="different counts"):
        SurfelBatch.from_surfels([reordered, s], num_points=64)


def test_predict_and_batches_refuse_what_they_used_to_clamp_or_truncate():
    from surfelcore.data._synthetic import synthetic_scan

    s = surfelcore.make_surfels(synthetic_scan(seed=0, azimuth_steps=256))
    net = SurfelRegNet(tiny_config())
    for bad in (0, -5):  # became 1
        with pytest.raises(ValueError, match="top_k must be at least 1"):
            net.predict(s, s, top_k=bad)
    for bad in (True, "3", 2.7):  # 2.7 became 2, "3" was read; the type, as register says it
        with pytest.raises(TypeError, match="top_k must be an integer"):
            net.predict(s, s, top_k=bad)
    assert len(net.predict(s, s, top_k=100).hypotheses) <= 60  # above 60: clipped, as documented
    for bad, error in ((0, ValueError), (3, ValueError), ("x", TypeError), (1.5, TypeError)):
        with pytest.raises(error, match="workers must be"):
            net.predict(s, s, workers=bad)
    with pytest.raises(TypeError, match="dtype must be a floating"):  # int64 truncated positions
        SurfelBatch.from_surfels(s, num_points=64, dtype=torch.int64)
    with pytest.raises(TypeError, match="surfels must be a Surfels"):
        SurfelBatch.from_surfels(5, num_points=64)  # type: ignore[arg-type]
    batch = SurfelBatch.from_surfels(s, num_points=64)
    with pytest.raises(TypeError, match=r"source must be torch.float32"):
        net.predict(SurfelBatch(*(t.double() for t in batch)), batch)  # torch's RuntimeError
    nan = batch.positions.clone()
    nan[0, 3] = float("nan")
    with pytest.raises(ValueError, match="target must be finite"):
        net.predict(batch, batch._replace(positions=nan))
    with pytest.raises(ValueError, match=r"source.weights must lie in \[0, 1\]"):
        net.predict(batch._replace(weights=-batch.weights), batch)
    # one or two surfels gave a finite, meaningless pose
    for m in (1, 2):
        with pytest.raises(ValueError, match=f"source has {m} surfels with a positive weight"):
            net.predict(s.select(np.arange(m)), s)
    assert np.isfinite(net.predict(s.select(np.arange(3)), s).transformation).all()


@pytest.mark.parametrize("head", ["group", "correspondence"])
def test_forward_and_correspond_check_their_batches_as_predict_does(head):
    """The training entries skipped predict's content checks: NaN positions gave a NaN pose,
    negative weights a pose from nothing."""
    from surfelcore.data._synthetic import synthetic_scan

    s = surfelcore.make_surfels(synthetic_scan(seed=0, azimuth_steps=256))
    net = SurfelRegNet(tiny_config(head=head))
    batch = SurfelBatch.from_surfels(s, num_points=64)
    nan = batch.normals.clone()
    nan[0, 5, 1] = float("inf")
    entries = [net.forward] + ([net.correspond] if head == "correspondence" else [])
    for entry in entries:
        with pytest.raises(ValueError, match="target must be finite"):
            entry(batch, batch._replace(normals=nan))
        with pytest.raises(ValueError, match=r"source.weights must lie in \[0, 1\]"):
            entry(batch._replace(weights=batch.weights * 2), batch)
        # zero and doubled normals fed the normal branch what it never saw, silently
        zero = batch.normals.clone()
        zero[0, batch.weights[0].argmax()] = 0.0
        for normals in (zero, batch.normals * 2):
            with pytest.raises(ValueError, match="source.normals must be unit vectors"):
                entry(batch._replace(normals=normals), batch)
        # a weightless surfel's normal is not used: any length passes
        unused = batch.normals.clone()
        unused[0, 0] = 0.0
        entry(
            batch._replace(
                normals=unused, weights=batch.weights.index_fill(1, torch.tensor([0]), 0.0)
            ),
            batch,
        )
        entry(batch, batch)  # the checks pass what they should


@pytest.mark.slow
def test_overfit_one_pair(dtype):
    if dtype != torch.float32:
        pytest.skip("training runs in float32")
    # Tiny tensors: one thread avoids intra-op synchronisation, which dominates on a busy CPU
    # (this test takes a few seconds on an idle 2-core machine).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _overfit()
    finally:
        torch.set_num_threads(threads)


def _overfit() -> None:
    net = SurfelRegNet(tiny_config())
    pos, nrm, w = tie_free_cloud(64, net.config)
    pos = 5.0 * pos  # metres: a 10 m object, so the Huber loss sees both regimes
    R = random_rotations(1, np.random.default_rng(3))[0]  # not a group element
    t = np.array([1.0, 2.0, -0.5])
    T_gt = np.eye(4)
    T_gt[:3, :3], T_gt[:3, 3] = R, t

    def as_batch(*arrays: np.ndarray) -> SurfelBatch:
        return SurfelBatch(*(torch.tensor(a, dtype=torch.float32)[None] for a in arrays))

    src = as_batch(pos, nrm, w)
    tgt = as_batch(pos @ R.T + t, nrm @ R.T, w)
    truth = torch.tensor(T_gt, dtype=torch.float32)[None]
    criterion = RegistrationLoss()
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(150):
        loss = criterion(net(src, tgt), src, tgt, truth)
        optimiser.zero_grad()
        loss.total.backward()
        optimiser.step()
        losses.append(float(loss.total.detach()))
    assert losses[-1] < 0.1 * losses[0], (losses[0], losses[-1])
    with torch.no_grad():
        out = net(src, tgt)
    label = rotation_labels(truth[:, :3, :3], criterion.group.rotations)
    assert int(out.rotation_index[0, 0]) == int(label)
    err = rotation_error_deg(out.rotation[0, 0].double().numpy(), R)
    assert err < 5.0, f"rotation error {err:.2f} deg after overfitting"


def test_batch_weights_are_confidences_and_zero_for_invalid_surfels(dtype):
    rng = np.random.default_rng(0)
    valid = rng.uniform(size=40) > 0.3
    s = surfelcore.Surfels(
        rng.normal(size=(40, 3)),
        np.tile([0.0, 0.0, 1.0], (40, 1)),
        rng.uniform(size=40),
        valid=valid,
    )
    batch = SurfelBatch.from_surfels(s, num_points=40, ordered=True, dtype=dtype)
    expected = np.where(valid, 1.0 - s.radii, 0.0)
    np.testing.assert_allclose(batch.weights[0].numpy(), expected, rtol=1e-6)
    assert batch.positions.dtype == dtype


def test_network_input_of_read_only_surfels_warns_nothing_and_keeps_them():
    """Read-only positions (a PreparedTarget's) made torch warn "not writable" on every call."""
    import warnings

    rng = np.random.default_rng(1)
    s = surfelcore.Surfels(
        rng.normal(size=(50, 3)), np.tile([0.0, 0.0, 1.0], (50, 1)), np.full(50, 0.2)
    )
    s.positions.flags.writeable = False
    before = s.positions.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        picked = network_input(s, 64)
    assert len(picked) == 50 and not s.positions.flags.writeable
    np.testing.assert_array_equal(s.positions, before)
    assert sorted(map(tuple, picked.positions)) == sorted(map(tuple, before))


def test_from_surfels_refuses_positions_a_narrow_dtype_turns_into_inf():
    """1e5 m in float16 (at most 65504) came out as Inf silently, and 3.4e38 m in bfloat16."""
    rng = np.random.default_rng(0)
    normals = np.tile([0.0, 0.0, 1.0], (40, 1))
    far = surfelcore.Surfels(rng.normal(size=(40, 3)) * 1e5, normals, rng.uniform(size=40))
    with pytest.raises(ValueError, match=r"surfels.positions: .* dtype=torch.float16"):
        SurfelBatch.from_surfels(far, num_points=40, ordered=True, dtype=torch.float16)
    huge = rng.normal(size=(40, 3))
    huge[7] = [3.4e38, 0.0, 0.0]  # finite in float32, beyond bfloat16's 3.39e38
    huge = surfelcore.Surfels(huge, normals, rng.uniform(size=40))
    with pytest.raises(ValueError, match=r"surfels.positions: .* dtype=torch.bfloat16"):
        SurfelBatch.from_surfels(huge, num_points=40, ordered=True, dtype=torch.bfloat16)
    # Within range: torch's cast, as before; wider dtypes never overflow.
    for dtype in (torch.bfloat16, torch.float32, torch.float64):
        batch = SurfelBatch.from_surfels(far, num_points=40, ordered=True, dtype=dtype)
        assert torch.equal(batch.positions[0], torch.as_tensor(far.positions, dtype=dtype))


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16], ids=["float16", "bfloat16"])
@pytest.mark.parametrize("head", ["group", "correspondence"])
def test_half_precision_models_and_batches_are_refused_early(head, dtype):
    """model.half() (or bfloat16) crashed inside torch.quantile, "quantile() input tensor must
    be either float or double dtype"; past it float16 gave a NaN pose."""
    from surfelcore.data._synthetic import synthetic_scan

    s = surfelcore.make_surfels(synthetic_scan(seed=0, azimuth_steps=256))
    net = SurfelRegNet(tiny_config(head=head))
    batch = SurfelBatch.from_surfels(s, num_points=64)
    half = SurfelBatch(*(t.to(dtype) for t in batch))
    with pytest.raises(TypeError, match="source must be float32 or float64"):
        net(half, batch)  # a float32 model given half batches
    net.to(dtype)
    with pytest.raises(TypeError, match=f"runs in float32 or float64, .* {dtype}"):
        net.predict(s, s)
    with pytest.raises(TypeError, match="runs in float32 or float64"):
        net(half, half)
    net.float()  # back to float32: runs as before
    assert np.isfinite(net.predict(s, s).transformation).all()
