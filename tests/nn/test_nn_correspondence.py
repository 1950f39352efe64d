"""Correspondence head: exact I-equivariance (float64), SO(3) tolerance, Procrustes, training.

Conventions checked here: ``perm[g, a] = b`` with ``G_g v_a = v_b``; a cloud rotated by ``G_h``
has features ``F'[perm[h, a]] = F[a]``; ``score[g] = sum_a <F_src[a], F_tgt[perm[g, a]]>``
peaks at ``g = h`` for ``target = G_h source``; poses map source to target.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

import surfelcore
from conftest import small_correspondence_config
from surfelcore.nn import (
    CorrespondenceLoss,
    LayerConfig,
    ModelConfig,
    SurfelBatch,
    SurfelRegNet,
    correspondence_labels,
    group_tables,
    interpolate_features,
    point_spacing,
    point_to_plane_step,
    soft_rotation_targets,
    symmetric_normals,
    weighted_procrustes,
)
from surfelcore.nn._levels import stack_levels

from .nn_helpers import random_rotations, rotate_batch, tie_free_cloud

T = group_tables()
PERM, MULT, INV = torch.tensor(T.perm), torch.tensor(T.mult), torch.tensor(T.inv)
G64 = torch.tensor(T.rotations)
SCALE = 20.0  # metres per normalised unit: the clouds look like a small scene


def corr_config(**kw) -> ModelConfig:
    return small_correspondence_config(**kw)


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread: these small tensors gain nothing from two, and on a busy 2-core
    machine two threads made a training step 10-50x slower (spinning OpenMP workers)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture
def f64():
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield torch.float64
    torch.set_default_dtype(previous)


def _net(cfg: ModelConfig | None = None) -> SurfelRegNet:
    torch.manual_seed(0)
    net = SurfelRegNet(cfg or corr_config()).eval()
    # Random (not zero-initialised) residual weights, so the residual path is exercised too.
    with torch.no_grad():
        for p in net.head.residual.parameters():
            p.normal_(0.0, 0.3)
        # Likewise the context: its output map and distance biases start at zero.
        if net.head.context is not None:
            for p in net.head.context.parameters():
                if p.dim() and not p.abs().sum():
                    p.normal_(0.0, 0.3)
    return net


def _cloud(cfg: ModelConfig, seed: int = 0):
    pos, nrm, w = tie_free_cloud(cfg.num_points, cfg, seed=seed)
    return pos * SCALE, nrm, w


def _batch(pos, nrm, w, count: int = 1) -> SurfelBatch:
    """A SurfelBatch in the default dtype; unbatched arrays are repeated ``count`` times."""
    dt = torch.get_default_dtype()
    p, n, c = (torch.as_tensor(np.asarray(a), dtype=dt) for a in (pos, nrm, w))
    if p.dim() == 2:
        p, n = p.expand(count, -1, -1), n.expand(count, -1, -1)
    if c.dim() == 1:
        c = c.expand(len(p), -1)
    return SurfelBatch(p.contiguous(), n.contiguous(), c.contiguous())


def _target_pose() -> tuple[np.ndarray, np.ndarray]:
    R = random_rotations(1, np.random.default_rng(11))[0]
    return R, np.array([3.0, -2.0, 0.5])


# -- the global path is untouched --------------------------------------------------------------


def test_encoder_levels_reproduce_the_global_path_bitwise():
    net = surfelcore.load_model(version="v1")
    pos, nrm, w = tie_free_cloud(net.config.num_points, net.config)
    x, n, c = (torch.tensor(a, dtype=torch.float32)[None] for a in (pos, nrm, w))
    with torch.no_grad():
        reference = net.encoder(x, n, c)
        levels = net.encoder.levels(x, n, c)
        pooled = net.encoder.pool_descriptors(levels[-1][3], levels[-1][0])
    assert torch.equal(reference, pooled)
    assert [lv[3].shape[1] for lv in levels] == [256, 128, 128, 64]


def test_bundled_v1_weights_give_their_recorded_outputs():
    """Numbers recorded from the unchanged code (before the correspondence head existed)."""
    net = surfelcore.load_model(version="v1")
    assert net.config.digest() == (
        "e5b2dfa3de399cd89b066483541287c86eb43aa11ee3cb0e09624754b8ff2629"
    )  # new ModelConfig fields do not change the digest of the shipped architecture
    pos, nrm, w = tie_free_cloud(512, net.config, seed=0)
    R = random_rotations(1, np.random.default_rng(3))[0]
    f32 = torch.float32
    src = SurfelBatch(*(torch.tensor(a, dtype=f32)[None] for a in (pos * 20, nrm, w)))
    tgt = SurfelBatch(
        torch.tensor(pos @ R.T * 20 + [1.0, 2.0, 0.5], dtype=f32)[None],
        torch.tensor(nrm @ R.T, dtype=f32)[None],
        torch.tensor(w, dtype=f32)[None],
    )
    with torch.no_grad():
        out = net(src, tgt, top_k=3)
    assert out.rotation_index.tolist() == [[5, 16, 44]]
    expected_r0 = [0.80883169, 0.50165331, 0.30681470, -0.49627969, 0.30245894, 0.81377208,
                   0.31543264, -0.81047058, 0.49359870]  # fmt: skip
    np.testing.assert_allclose(out.rotation[0, 0].flatten().numpy(), expected_r0, atol=2e-5)
    np.testing.assert_allclose(
        out.translation[0].numpy(),
        [[0.84893757, 2.48046637, 0.63746905], [1.67700195, 2.99223852, 0.92903745],
         [0.97900170, 3.42362690, 0.42702419]],
        atol=5e-4,  # 0.4.1 reordered the encoder's float32 sums: 1.8e-4 m moved here
    )  # fmt: skip


# -- configuration ------------------------------------------------------------------------------


def test_correspondence_config_and_parameter_budget():
    cfg = ModelConfig(head="correspondence")
    assert cfg.digest() != ModelConfig().digest()
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    net = SurfelRegNet(cfg)
    count = sum(p.numel() for p in net.parameters())
    assert 400_000 < count <= 980_000, count
    assert not hasattr(net, "attention")  # no global path in this model
    assert net.head.context is None  # v2's architecture: no context unless asked for
    # The context's fields keep v2's digest at their defaults (the bundled card records it).
    assert ModelConfig(head="correspondence", corr_context_layers=0).digest() == cfg.digest()
    with_context = SurfelRegNet(ModelConfig(head="correspondence", corr_context_layers=2))
    count = sum(p.numel() for p in with_context.parameters())
    assert count <= 980_000, count
    for bad, match in (
        ({"corr_level": 4}, "corr_level"),
        ({"corr_top_k": 0}, "corr_top_k"),
        ({"corr_inlier_ratio": 0.0}, "corr_inlier_ratio"),
        ({"corr_channels": True}, "corr_channels"),
        ({"corr_context_layers": -1}, "corr_context_layers"),
        ({"corr_context_heads": 0}, "corr_context_heads"),
        ({"corr_context_heads": 5}, "must divide corr_descriptor"),
        ({"corr_context_layers": 17}, "corr_context_layers"),  # a hostile checkpoint's config
        ({"corr_context_keys": True}, "corr_context_keys"),
        # a hostile checkpoint's config: 10**12 rounds hung predict, 10**6 channels meant 2e12
        # parameters
        ({"corr_refine_iterations": 10**12}, r"corr_refine_iterations must be at most 64"),
        ({"corr_plane_iterations": 65}, "corr_plane_iterations"),
        ({"corr_seed_rounds": 17}, "corr_seed_rounds"),
        ({"corr_channels": 10**6}, "corr_channels"),
        ({"corr_descriptor": 2048}, "corr_descriptor"),
        ({"corr_top_k": 10**6}, "corr_top_k"),
        ({"corr_inlier_ratio": float("inf")}, "corr_inlier_ratio"),
        ({"corr_residual": "no"}, "corr_residual must be a bool"),
    ):
        # A bool is no integer: TypeError, the rest ValueError (the package's validators).
        error = TypeError if any(isinstance(v, bool | str) for v in bad.values()) else ValueError
        with pytest.raises(error, match=match):
            ModelConfig(head="correspondence", **bad)
    # NumPy scalars pass and are stored as Python numbers: they broke to_dict, digest and
    # save_model (JSON) after training.
    cfg = ModelConfig(
        head="correspondence",
        num_points=np.int64(64),
        corr_top_k=np.int32(128),
        corr_inlier_ratio=np.float32(1.5),
        layers=[LayerConfig(np.int64(8), 1, np.float32(0.5), 8)],
    )
    assert type(cfg.num_points) is int and type(cfg.corr_top_k) is int
    assert type(cfg.corr_inlier_ratio) is float and type(cfg.layers[0].radius) is float
    assert ModelConfig.from_dict(cfg.to_dict()).digest() == cfg.digest()
    with pytest.raises(ValueError, match="head='correspondence'"):
        SurfelRegNet(ModelConfig(num_points=64)).correspond(*[_batch(*_cloud(corr_config()))] * 2)


# -- exact equivariance for the 60 group rotations (float64) -----------------------------------


def _rotated_level_features(net: SurfelRegNet):
    cfg = net.config
    pos, nrm, w = _cloud(cfg)
    p, q = rotate_batch(T.rotations, pos, nrm, torch.float64)
    batch = _batch(p.numpy(), q.numpy(), w)
    with torch.no_grad():
        feats, _ = net.level_features(batch, batch, net.frame(batch, batch))
    return feats


def test_descriptors_invariant_and_features_permute_for_all_60(f64):
    net = _net()
    feats = _rotated_level_features(net)
    desc, f = feats.descriptors, feats.features  # (60, M, D), (60, M, 12, C)
    assert desc.shape == (60, 64, 16) and f.shape == (60, 64, 12, 16)
    err = (desc - desc[:1]).abs().max()
    assert err <= 1e-10, f"descriptor invariance error {err:.2e}"
    # F_g[:, b] = F_0[:, perm[g^-1, b]]
    expected = f[0][:, PERM[INV]].movedim(1, 0)
    err = (f - expected).abs().max() / f.abs().max()
    assert err <= 1e-10, f"feature equivariance error {err:.2e}"
    assert desc.std(dim=1).min() > 1e-3  # surfels get distinct descriptors


def test_context_descriptors_invariant_for_all_60_rotations_of_either_cloud(f64):
    net = _net(corr_config(corr_context_layers=2))
    (pos, nrm, w), (tp, tn, tw), _ = _pair_for_pose_tests(net)
    p, q = rotate_batch(T.rotations, pos, nrm, torch.float64)
    src, tgt = _batch(p.numpy(), q.numpy(), w), _batch(tp, tn, tw, count=60)
    with torch.no_grad():
        fs, ft = net.level_features(src, tgt, net.frame(src, tgt))
        cs, ct = net.head.with_context(fs, ft)
    for plain, context in ((fs, cs), (ft, ct)):
        d = context.descriptors
        err = (d - d[:1]).abs().max()
        assert err <= 1e-10, f"context descriptor invariance error {err:.2e}"
        np.testing.assert_allclose(d.norm(dim=-1), 1.0, atol=1e-12)
        # Trained (here: random) context weights do change the descriptors.
        assert (d - plain.descriptors).abs().max() > 1e-2
    # Rotating the target instead: the source's descriptors stay those of the unrotated pair.
    with torch.no_grad():
        fs2, ft2 = net.level_features(tgt, src, net.frame(tgt, src))
        cs2, _ = net.head.with_context(fs2, ft2)
    err = (cs2.descriptors - cs2.descriptors[:1]).abs().max()
    assert err <= 1e-10, f"context descriptor invariance error {err:.2e}"


@pytest.mark.parametrize("keys", [0, 24])
def test_context_takes_clouds_of_different_sizes(keys):
    torch.manual_seed(0)
    net = _net(corr_config(corr_context_layers=1, corr_context_keys=keys))
    (pos, nrm, w), (tp, tn, tw), _ = _pair_for_pose_tests(net)
    w = np.array(w, copy=True)
    w[:5] = 0.0  # invalid surfels are not attended to
    src, tgt = _batch(pos[:96], nrm[:96], w[:96]), _batch(tp, tn, tw)
    with torch.no_grad():
        fs, ft = net.level_features(src, tgt, net.frame(src, tgt))
        cs, ct = net.head.with_context(fs, ft)
        out = net.correspond(src, tgt)
    assert cs.descriptors.shape[:2] == fs.descriptors.shape[:2] != ft.descriptors.shape[:2]
    assert ct.descriptors.shape == ft.descriptors.shape
    assert torch.isfinite(cs.descriptors).all() and torch.isfinite(ct.descriptors).all()
    assert torch.isfinite(out.rotation).all()


def test_an_untrained_context_passes_the_descriptors_through():
    torch.manual_seed(0)
    net = SurfelRegNet(corr_config(corr_context_layers=1)).eval()
    (pos, nrm, w), (tp, tn, tw), _ = _pair_for_pose_tests(net)
    src, tgt = _batch(pos, nrm, w), _batch(tp, tn, tw)
    with torch.no_grad():
        fs, ft = net.level_features(src, tgt, net.frame(src, tgt))
        cs, ct = net.head.with_context(fs, ft)
    torch.testing.assert_close(cs.descriptors, fs.descriptors, rtol=0, atol=1e-6)
    torch.testing.assert_close(ct.descriptors, ft.descriptors, rtol=0, atol=1e-6)


def test_geometric_embedding_classes(f64):
    from surfelcore.nn import geometric_embedding

    # Spacing 2 m: distances 0, 0.75, 2, 8 and 1000 spacings from the first point.
    pos = torch.tensor([[0, 0, 0], [1.5, 0, 0], [0, 4.0, 0], [0, 0, 16.0], [2000.0, 0, 0]])
    nrm = torch.tensor([[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0], [0, 0.6, 0.8], [0, 0, 1.0]])
    classes = geometric_embedding(pos[None], nrm[None], torch.tensor([2.0]), 16, 4)[0, 0]
    # Buckets: < 0.5 spacing -> 0; then half octaves from 0.5: 0.75 -> 2, 2 -> 5, 8 -> 9;
    # the last bucket takes everything beyond. Angle bins of |cos| in quarters.
    assert classes.tolist() == [0 * 4 + 3, 2 * 4 + 3, 5 * 4 + 0, 9 * 4 + 3, 15 * 4 + 3]
    cos_bin = geometric_embedding(pos[None], nrm[None], torch.tensor([2.0]), 16, 4)[0, 3, 0] % 4
    assert int(cos_bin) == 3  # |cos| = 0.8 -> bin 3


def test_rotation_scores_peak_at_h_for_target_rotated_by_h(f64):
    net = _net()
    f = _rotated_level_features(net).features  # cloud rotated by every h
    with torch.no_grad():
        logits = net.head.pair_logits(f[:1].expand_as(f), f)  # (60 h, M, 60 g)
    h = torch.arange(60)[:, None].expand(60, f.shape[1])
    assert torch.equal(logits.argmax(-1), h)
    # Source rotated by h moves the scores to g h^-1; target rotated by h to h g.
    with torch.no_grad():
        base = net.head.pair_logits(f[0], f[0])  # (M, 60)
        src_rot = net.head.pair_logits(f, f[:1].expand_as(f))  # source rotated by h
    for hh in (1, 7, 23, 42, 59):
        np.testing.assert_allclose(src_rot[hh], base[:, MULT[:, hh]], rtol=0, atol=1e-10)
        np.testing.assert_allclose(logits[hh], base[:, MULT[INV[hh]]], rtol=0, atol=1e-10)


POSE_CASES = pytest.mark.parametrize(
    ("plane", "seeds", "context"),
    [(0, 0, 0), (2, 3, 0), (2, 0, 2)],
    ids=["procrustes", "seeded+point-to-plane", "context"],
)
"""Head variants the pose equivariance tests run on: point-to-plane rounds, seed rounds, and
context blocks."""


def _pose_net(plane: int, seeds: int, context: int) -> SurfelRegNet:
    return _net(
        corr_config(
            corr_plane_iterations=plane, corr_seed_rounds=seeds, corr_context_layers=context
        )
    )


def _pair_for_pose_tests(net: SurfelRegNet):
    """Source cloud and a different, partially overlapping target (a real matching problem)."""
    cfg = net.config
    pos, nrm, w = _cloud(cfg, seed=0)
    R, t = _target_pose()
    # The target: the same surface rigidly moved, with its second half replaced by another
    # cloud (so about half the matches are wrong and verification has work to do).
    other, other_n, _ = _cloud(cfg, seed=3)
    tp = np.concatenate([pos[: len(pos) // 2], other[len(pos) // 2 :]]) @ R.T + t
    tn = np.concatenate([nrm[: len(pos) // 2], other_n[len(pos) // 2 :]]) @ R.T
    return (pos, nrm, w), (tp, tn, w), (R, t)


@POSE_CASES
def test_votes_hypotheses_and_pose_equivariant_under_source_rotation(f64, plane, seeds, context):
    net = _pose_net(plane, seeds, context)
    (pos, nrm, w), (tp, tn, tw), _ = _pair_for_pose_tests(net)
    p, q = rotate_batch(T.rotations, pos, nrm, torch.float64)
    src = _batch(p.numpy(), q.numpy(), w)
    tgt = _batch(tp, tn, tw, count=60)
    with torch.no_grad():
        out = net.correspond(src, tgt)
    assert torch.equal(out.source_index, out.source_index[:1].expand_as(out.source_index))
    assert torch.equal(out.target_index, out.target_index[:1].expand_as(out.target_index))
    # votes'[g] = votes[g h]
    np.testing.assert_allclose(out.votes, out.votes[0][MULT.T], rtol=0, atol=1e-10)
    # Verification: one-point scores unchanged, per-cell scores relabelled like the votes.
    k = out.source_index.shape[1]
    score = out.hypothesis_score
    np.testing.assert_allclose(score[:, :k], score[:1, :k].expand(60, k), rtol=0, atol=1e-10)
    np.testing.assert_allclose(score[:, k:], score[0, k:][MULT.T], rtol=0, atol=1e-10)
    # Pose: (R G_h^T, t) for source rotated by G_h.
    expected_r = out.rotation[0] @ G64.transpose(1, 2)
    np.testing.assert_allclose(out.rotation, expected_r, rtol=0, atol=1e-10)
    np.testing.assert_allclose(out.translation, out.translation[:1].expand(60, 3), atol=1e-9)
    # One-point hypotheses too.
    one = out.hypothesis_rotation[:, :k]
    # Seeded hypotheses are Kabsch fits on as few as 3 matches: ill-conditioned ones amplify
    # float64 rounding to ~1e-10 (not an equivariance error: the pose above is exact).
    tol = 1e-10 if seeds == 0 else 1e-7
    np.testing.assert_allclose(one, one[0] @ G64.transpose(1, 2)[:, None], rtol=0, atol=tol)


def test_pooled_samples_pose_is_equivariant_under_source_rotation(f64):
    """CorrespondenceHead.pool (register's network_samples): the first sample's pose refined on
    both samples' matches follows a group rotation of the source exactly, as each pose does."""
    net = _pose_net(2, 3, 0)
    (pos, nrm, w), (tp, tn, tw), _ = _pair_for_pose_tests(net)
    outs = []
    for shift in (0, 17):  # a rolled order: other points at every level, another sample
        p, q = rotate_batch(
            T.rotations, np.roll(pos, shift, 0), np.roll(nrm, shift, 0), torch.float64
        )
        src = _batch(p.numpy(), q.numpy(), np.roll(w, shift, 0))
        tgt = _batch(np.roll(tp, shift, 0), np.roll(tn, shift, 0), np.roll(tw, shift, 0), count=60)
        with torch.no_grad():
            outs.append(net.correspond(src, tgt))
    with torch.no_grad():
        rotation, translation = net.head.pool(outs)
    assert not torch.equal(rotation, outs[0].rotation)  # the second sample's matches count
    np.testing.assert_allclose(rotation, rotation[0] @ G64.transpose(1, 2), rtol=0, atol=1e-10)
    np.testing.assert_allclose(translation, translation[:1].expand(60, 3), rtol=0, atol=1e-9)


def _group_rotated_pair(net: SurfelRegNet, rotate: str) -> tuple[SurfelBatch, SurfelBatch]:
    """The pose tests' pair as batches of 60, the source (or target) turned by each group
    rotation, the other cloud repeated."""
    (pos, nrm, w), (tp, tn, tw), _ = _pair_for_pose_tests(net)
    if rotate == "source":
        p, q = rotate_batch(T.rotations, pos, nrm, torch.float64)
        return _batch(p.numpy(), q.numpy(), w), _batch(tp, tn, tw, count=60)
    p, q = rotate_batch(T.rotations, tp, tn, torch.float64)
    return _batch(pos, nrm, w, count=60), _batch(p.numpy(), q.numpy(), tw)


def _assert_pose_follows(out, rotate: str) -> None:
    """The 60 poses of one pair with the source (or target) turned by each group rotation
    G_h: (R G_h^T, t) (or (G_h R, G_h t)), in float64."""
    if rotate == "source":
        expected = out.rotation[0] @ G64.transpose(1, 2)
        np.testing.assert_allclose(out.translation, out.translation[:1].expand(60, 3), atol=1e-9)
    else:
        expected = G64 @ out.rotation[0]
        np.testing.assert_allclose(
            out.translation, out.translation[0] @ G64.transpose(1, 2), atol=1e-9
        )
    np.testing.assert_allclose(out.rotation, expected, rtol=0, atol=1e-10)


@pytest.mark.parametrize("rotate", ["source", "target"])
def test_upsampled_pose_is_equivariant(f64, rotate):
    """correspond(upsample=True) (register's network_matches="upsampled"): the rounds again on
    the matches of the input surfels, the features interpolated to them, follow a group
    rotation of either cloud exactly; the hypotheses are the matching level's."""
    net = _pose_net(2, 3, 2)
    src, tgt = _group_rotated_pair(net, rotate)
    with torch.no_grad():
        out = net.correspond(src, tgt, upsample=True)
        level = net.correspond(src, tgt)
    up = out.upsampled_matches
    assert up is not None and up[0].shape[1] == min(net.head.top_k, src.positions.shape[1])
    assert up[0].shape[1] > 0 and not torch.equal(out.rotation, level.rotation)
    torch.testing.assert_close(out.hypothesis_rotation, level.hypothesis_rotation, rtol=0, atol=0)
    _assert_pose_follows(out, rotate)
    with torch.no_grad():  # pool counts each output's upsampled matches with its own
        pooled, _ = net.head.pool([out])
    np.testing.assert_allclose(
        pooled,
        pooled[0] @ G64.transpose(1, 2) if rotate == "source" else G64 @ pooled[0],
        rtol=0,
        atol=1e-10,
    )


@pytest.mark.parametrize("rotate", ["source", "target"])
def test_symmetric_residual_and_inputs_window_pose_is_equivariant(f64, rotate):
    """residual="symmetric" and window="inputs" (register's network_residual and
    network_window): the rounds on the bisectors of the moved source normals and the target
    normals, the upsampled ones in the input surfels' window, follow a group rotation of either
    cloud exactly, and each moves the pose; the hypotheses stay."""
    net = _pose_net(2, 3, 2)
    src, tgt = _group_rotated_pair(net, rotate)
    with torch.no_grad():  # register's defaults: the symmetric residual, the inputs' window
        out = net.correspond(src, tgt, upsample=True, residual="symmetric", window="inputs")
        plane = net.correspond(src, tgt, upsample=True)
        level_window = net.correspond(src, tgt, upsample=True, residual="symmetric")
    assert not torch.equal(out.rotation, plane.rotation)
    assert not torch.equal(out.rotation, level_window.rotation)
    narrow, wide = (net.head.window(out.source, w) for w in ("inputs", "level"))
    assert torch.all(narrow < wide)  # the inputs are twice as dense
    torch.testing.assert_close(wide, out.inlier_threshold, rtol=0, atol=0)
    torch.testing.assert_close(out.hypothesis_rotation, plane.hypothesis_rotation, rtol=0, atol=0)
    _assert_pose_follows(out, rotate)
    with pytest.raises(ValueError, match="residual must be one of"):
        net.correspond(src, tgt, residual="plane")
    with pytest.raises(ValueError, match="needs the input surfels"):
        net.correspond(src, tgt, window="inputs")
    # pool too: an output without upsampled matches has no input surfels' window to take
    # (it used to take the level's window, a setting nobody asked for, without a word).
    with pytest.raises(ValueError, match="needs upsampled matches in every output"):
        net.head.pool([out, plane._replace(upsampled_matches=None)], window="inputs")
    pooled, _ = net.head.pool([out], "symmetric", "inputs")
    assert torch.isfinite(pooled).all()


def test_symmetric_normals_bisect_the_moved_source_normal_and_the_target_normal(f64):
    """The bisector of R n_p and n_q, the source normal's sign taken to the target's side
    first (normals are unoriented), unit length; exact target normals of a rigid copy give
    the target normals back."""
    rng = np.random.default_rng(4)
    R = torch.tensor(random_rotations(1, rng)[0])[None]
    n_p = F.normalize(torch.tensor(rng.normal(size=(1, 50, 3))), dim=-1)
    moved = (R[0] @ n_p[0].T).T[None]
    np.testing.assert_allclose(symmetric_normals(R, n_p, moved), moved, atol=1e-12)
    np.testing.assert_allclose(symmetric_normals(R, -n_p, moved), moved, atol=1e-12)
    n_q = F.normalize(torch.tensor(rng.normal(size=(1, 50, 3))), dim=-1)
    out = symmetric_normals(R, n_p, n_q)
    np.testing.assert_allclose(out.norm(dim=-1), 1.0, atol=1e-12)
    sign = torch.sign((moved * n_q).sum(-1, keepdim=True))
    expected = F.normalize(moved * sign + n_q, dim=-1)
    np.testing.assert_allclose(out, expected, atol=1e-12)
    # Equal angles to both normals: the bisector.
    np.testing.assert_allclose((out * moved * sign).sum(-1), (out * n_q).sum(-1), atol=1e-12)


@POSE_CASES
def test_votes_and_pose_equivariant_under_target_rotation(f64, plane, seeds, context):
    net = _pose_net(plane, seeds, context)
    (pos, nrm, w), (tp, tn, tw), _ = _pair_for_pose_tests(net)
    p, q = rotate_batch(T.rotations, tp, tn, torch.float64)
    src = _batch(pos, nrm, w, count=60)
    tgt = _batch(p.numpy(), q.numpy(), tw)
    with torch.no_grad():
        out = net.correspond(src, tgt)
    # votes'[g] = votes[h^-1 g]
    np.testing.assert_allclose(out.votes, out.votes[0][MULT[INV]], rtol=0, atol=1e-10)
    np.testing.assert_allclose(out.rotation, G64 @ out.rotation[0], rtol=0, atol=1e-10)
    expected_t = (G64 @ out.translation[0].view(3, 1)).squeeze(-1)
    np.testing.assert_allclose(out.translation, expected_t, rtol=0, atol=1e-9)


def test_pose_is_recovered_for_arbitrary_rotations_of_a_rigid_copy():
    """Off the group only approximate equivariance remains; a rigid copy must still register
    (untrained weights: the descriptors' invariant part already matches identical surfels)."""
    net = _net(corr_config(num_points=256, corr_top_k=64))
    pos, nrm, w = _cloud(net.config, seed=1)
    rots = random_rotations(4, np.random.default_rng(2))
    for R in rots:
        t = np.array([5.0, -1.0, 2.0])
        src = _batch(pos, nrm, w)
        tgt = _batch(pos @ R.T + t, nrm @ R.T, w)
        with torch.no_grad():
            out = net.correspond(src, tgt)
        r_err = np.degrees(
            np.arccos(np.clip((np.trace(out.rotation[0].double().numpy().T @ R) - 1) / 2, -1, 1))
        )
        t_err = np.linalg.norm(out.translation[0].double().numpy() - t)
        assert r_err < 0.2 and t_err < 0.05, (r_err, t_err)


# -- pieces -------------------------------------------------------------------------------------


def test_weighted_procrustes_recovers_a_known_pose(f64):
    rng = np.random.default_rng(0)
    p = torch.tensor(rng.normal(size=(2, 60, 3)) * 5)
    R = torch.tensor(random_rotations(2, rng))
    t = torch.tensor(rng.normal(size=(2, 3)))
    q = p @ R.transpose(1, 2) + t[:, None]
    q[:, 50:] += torch.tensor(rng.normal(size=(2, 10, 3)) * 10)  # outliers ...
    w = torch.ones(2, 60)
    w[:, 50:] = 0.0  # ... with no weight
    r_hat, t_hat = weighted_procrustes(p, q, w)
    np.testing.assert_allclose(r_hat, R, atol=1e-10)
    np.testing.assert_allclose(t_hat, t, atol=1e-10)
    assert torch.allclose(torch.linalg.det(r_hat), torch.ones(2))
    # A mirrored configuration still gives a proper rotation; zero weights give no NaN.
    r_m, _ = weighted_procrustes(p, q * torch.tensor([1.0, 1.0, -1.0]), w)
    assert torch.allclose(torch.linalg.det(r_m), torch.ones(2))
    r0, t0 = weighted_procrustes(p, q, torch.zeros(2, 60))
    assert torch.isfinite(r0).all() and torch.isfinite(t0).all()
    # Gradients reach the weights.
    wg = w.clone().requires_grad_()
    r_g, t_g = weighted_procrustes(p, q + 0.01 * torch.randn_like(q), wg)
    (r_g.sum() + t_g.sum()).backward()
    assert torch.isfinite(wg.grad).all() and wg.grad.abs().sum() > 0


def test_weighted_procrustes_degenerate_problems_pass_no_nan_gradient(f64):
    """Collinear points matched by a translation (two exactly equal singular values) leave the
    rotation about the line undetermined and made the SVD's gradient NaN for the whole batch,
    so one such pair skipped a training step. Now a degenerate problem passes no gradient
    through its rotation, and the sound problem beside it gets the gradient it gets alone."""
    rng = np.random.default_rng(5)
    sound = torch.tensor(rng.normal(size=(1, 20, 3)) * 5)
    line = torch.zeros(1, 20, 3)
    line[0, :, 0] = torch.arange(20.0)
    p = torch.cat([sound, line]).requires_grad_()
    turn = torch.stack([torch.tensor(random_rotations(1, rng))[0], torch.eye(3)])
    q = (p.detach() @ turn.transpose(1, 2) + 1.0).requires_grad_()
    w = torch.ones(2, 20, requires_grad=True)
    r, t = weighted_procrustes(p, q, w)
    (r.sum() + t.sum()).backward()
    for grad in (p.grad, q.grad, w.grad):
        assert torch.isfinite(grad).all()
    # The degenerate problem still gets its translation's gradient: t = q_mean - R p_mean.
    assert q.grad[1].abs().sum() > 0
    # The sound problem's gradients, bit for bit those of the problem alone.
    p1, q1, w1 = (x.detach()[:1].clone().requires_grad_() for x in (p, q, w))
    r1, t1 = weighted_procrustes(p1, q1, w1)
    (r1.sum() + t1.sum()).backward()
    for batched, alone in ((p.grad, p1.grad), (q.grad, q1.grad), (w.grad, w1.grad)):
        assert torch.equal(batched[:1], alone)
    # A single point (three equal singular values) as well.
    one = torch.ones(1, 1, 3, requires_grad=True)
    r, t = weighted_procrustes(one, one.detach() + 1.0, torch.ones(1, 1))
    (r.sum() + t.sum()).backward()
    assert torch.isfinite(one.grad).all()


def test_point_to_plane_step_removes_the_in_plane_sampling_offset(f64):
    """Matches on three planes, each target point slid along its plane: point-to-point
    Procrustes is biased by the slide, a few point-to-plane steps are not."""
    rng = np.random.default_rng(4)
    pts, nrm = [], []
    for axis in range(3):
        p = rng.uniform(-5, 5, size=(40, 3))
        p[:, axis] = rng.normal(0, 0.01, 40) + 3.0 * (axis - 1)
        n = np.zeros((40, 3))
        n[:, axis] = 1.0
        pts.append(p)
        nrm.append(n)
    p, n = np.concatenate(pts), np.concatenate(nrm)
    slide = rng.uniform(0, 1.0, size=p.shape) * (1 - n)  # in-plane, all one way (biased)
    R = random_rotations(1, rng)[0]
    t = np.array([1.0, -2.0, 0.3])
    q = (p + slide) @ R.T + t
    src, tgt = torch.tensor(p)[None], torch.tensor(q)[None]
    normals = torch.tensor(n @ R.T)[None]
    w = torch.ones(1, len(p))
    r0, t0 = weighted_procrustes(src, tgt, w)
    assert np.linalg.norm(t0[0].numpy() - t) > 0.2  # the bias
    r1, t1 = r0, t0
    for _ in range(4):
        r1, t1 = point_to_plane_step(r1, t1, src, tgt, normals, w)
    np.testing.assert_allclose(r1[0], R, atol=1e-6)
    np.testing.assert_allclose(t1[0], t, atol=1e-5)
    # Degenerate geometry (one plane) stays finite.
    r2, t2 = point_to_plane_step(r0, t0, src[:, :40], tgt[:, :40], normals[:, :40], w[:, :40])
    assert torch.isfinite(r2).all() and torch.isfinite(t2).all()
    # Bounds and shapes are checked (a negative angle flipped the step, NaN poisoned it).
    with pytest.raises(ValueError, match="max_angle must be a finite number > 0"):
        point_to_plane_step(r0, t0, src, tgt, normals, w, max_angle=-0.1)
    with pytest.raises(ValueError, match="damping must be a finite number >= 0"):
        point_to_plane_step(r0, t0, src, tgt, normals, w, damping=float("nan"))
    with pytest.raises(ValueError, match="needs rotation"):
        point_to_plane_step(r0, t0, src, tgt[:, :40], normals, w)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
def test_inference_interpolates_in_the_core_bitwise_as_torch(dtype):
    # Without autograd on the CPU the rows are summed in the core, in torch's order and rounding
    # (no fused multiply-add): bitwise the gathered product, two clouds in one batch.
    torch.manual_seed(4)
    fine = torch.randn(2, 70, 3, dtype=dtype)
    coarse = torch.randn(2, 33, 3, dtype=dtype)
    feats = torch.randn(2, 33, 24, 12, dtype=dtype).requires_grad_()
    tracked = interpolate_features(fine, coarse, feats)  # torch's gather and product
    assert tracked.requires_grad
    with torch.no_grad():
        core = interpolate_features(fine, coarse, feats)
    assert core.shape == (2, 70, 24, 12) and core.equal(tracked.detach())
    # The fusion's input: every level written into its place of one tensor, the same values as
    # torch's concatenation and transpose.
    levels = [(fine, None, None, torch.randn(2, 70, 8, 12, dtype=dtype))]
    for n, c in ((33, 24), (20, 16)):
        levels.append((torch.randn(2, n, 3, dtype=dtype), None, None, torch.randn(2, n, c, 12)))
    # A stride-1 level: the same points as the one before (one neighbour search for both).
    levels.append((levels[1][0], None, None, torch.randn(2, 33, 8, 12)))
    levels = [(p, nn, w, f.to(dtype)) for p, nn, w, f in levels]
    reference = stack_levels([(p, nn, w, f.requires_grad_()) for p, nn, w, f in levels])
    with torch.no_grad():
        stacked = stack_levels(levels)
    assert stacked.shape == (2, 70, 12, 56) and stacked.is_contiguous()
    assert stacked.equal(reference.detach())
    with pytest.raises(ValueError, match="index values"):
        surfelcore._core.interpolate_rows(
            np.zeros((4, 5), np.float32), np.full((3, 2), 4), np.ones((3, 2), np.float32), 1
        )
    with pytest.raises(ValueError, match="weights must have"):
        surfelcore._core.interpolate_rows(
            np.zeros((4, 5)), np.zeros((3, 2), np.int64), np.ones((3, 3)), 1
        )
    rows, index, weights = np.zeros((4, 2, 5)), np.zeros((3, 2), np.int64), np.ones((3, 2))
    wide = np.zeros((3, 2, 9))
    surfelcore._core.interpolate_rows(rows + 1.0, index, weights, 1, wide[:, :, 2:7])
    assert wide[:, :, 2:7].min() == wide[:, :, 2:7].max() == 2.0 and wide[:, :, 7:].max() == 0.0
    with pytest.raises(ValueError, match="out must be"):
        surfelcore._core.interpolate_rows(rows, index, weights, 1, wide[:, :, ::2])
    with pytest.raises(ValueError, match="out must be"):
        surfelcore._core.interpolate_rows(rows, index, weights, 1, np.zeros((3, 2, 5), np.float32))


def test_interpolation_soft_targets_and_labels(f64):
    rng = np.random.default_rng(1)
    coarse = torch.tensor(rng.normal(size=(1, 10, 3)))
    feats = torch.tensor(rng.normal(size=(1, 10, 4, 12)))
    # A fine point that is a coarse point gets its feature, up to the 1e-4 distance floor
    # (its neighbours are about 1 away here).
    out = interpolate_features(coarse[:, :3], coarse, feats)
    np.testing.assert_allclose(out, feats[:, :3], atol=1e-2)
    mid = interpolate_features(coarse[:, :2].mean(1, keepdim=True), coarse[:, :2], feats[:, :2])
    np.testing.assert_allclose(mid[0, 0], feats[0, :2].mean(0), atol=1e-10)  # equidistant
    targets = soft_rotation_targets(G64, G64, sigma=0.35)
    assert torch.equal(targets.argmax(-1), torch.arange(60))
    np.testing.assert_allclose(targets.sum(-1), torch.ones(60), atol=1e-12)
    # Labels: positives are mutual nearest neighbours under the true pose, within the radius.
    src = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [5, 0, 0]]])
    tgt = torch.tensor([[[0.1, 1, 0], [1.05, 1, 0], [9, 9, 9]]])
    pose = torch.eye(4)[None].clone()
    pose[0, 1, 3] = 1.0
    match, positive, ignore = correspondence_labels(
        src, tgt, pose, torch.tensor([0.2]), torch.tensor([1.5])
    )
    assert match.tolist() == [[0, 1, 1]] and positive.tolist() == [[True, True, False]]
    assert ignore[0, 0].tolist() == [False, True, False]  # the neighbour is not a negative


@pytest.mark.parametrize("context", [0, 1], ids=["v2", "context"])
def test_gradients_flow_through_every_stage(context):
    """End to end: with a context, the correspondence loss trains it too (and the encoder
    below it)."""
    net = _net(corr_config(corr_context_layers=context)).train()
    (pos, nrm, w), (tp, tn, tw), (R, t) = _pair_for_pose_tests(net)
    src, tgt = _batch(pos, nrm, w), _batch(tp, tn, tw)
    pose = torch.eye(4)[None].clone()
    pose[0, :3, :3], pose[0, :3, 3] = torch.tensor(R), torch.tensor(t)
    out = net.correspond(src, tgt)
    loss = CorrespondenceLoss()(net.head, out, pose)
    assert loss.positives > 0
    for term in (loss.descriptor, loss.rotation, loss.residual, loss.pose):
        assert torch.isfinite(term) and term > 0
    loss.total.backward()
    unused = {"encoder.pool.weight", "encoder.pool.bias"}  # the global pooling is not used
    for name, p in net.named_parameters():
        if name in unused:
            continue
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name
    # The pose loss alone reaches the descriptors (through the match weights).
    net.zero_grad()
    out = net.correspond(src, tgt)
    CorrespondenceLoss(0.0, 0.0, 0.0, 1.0)(net.head, out, pose).total.backward()
    assert net.head.describe.weight.grad.abs().sum() > 0


@pytest.fixture(scope="module")
def sim_pair():
    from surfelcore.sim import HDL64E, make_pair

    src, tgt, pose = make_pair(seed=3, sensor=HDL64E.replace(azimuth_step_deg=1.0))
    return (
        surfelcore.make_surfels(src, voxel_size=0.5),
        surfelcore.make_surfels(tgt, voxel_size=0.5),
        pose,
    )


def test_training_on_a_simulated_pair_reduces_the_loss(sim_pair):
    torch.manual_seed(0)
    cfg = corr_config()
    net = SurfelRegNet(cfg).train()
    src_s, tgt_s, pose = sim_pair
    src = SurfelBatch.from_surfels(src_s, num_points=cfg.num_points)
    tgt = SurfelBatch.from_surfels(tgt_s, num_points=cfg.num_points)
    T_gt = torch.tensor(pose, dtype=torch.float32)[None]
    loss_fn = CorrespondenceLoss()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(20):
        loss = loss_fn(net.head, net.correspond(src, tgt), T_gt)
        opt.zero_grad()
        loss.total.backward()
        opt.step()
        losses.append(float(loss.total.detach()))
    assert np.isfinite(losses).all()
    assert np.mean(losses[-3:]) < 0.8 * np.mean(losses[:3]), losses


def test_the_off_cpu_path_trains_and_predicts_as_the_cpu_path(sim_pair, monkeypatch):
    """Off the CPU (a GPU training run) the network takes torch's forms: the neighbour search's
    torch twin instead of ``_core.nearest_k`` and, at inference, torch's gathers instead of the
    compiled kernels. Emulated here on the CPU: a training step gives the same loss and
    gradients, and ``predict`` the same pose to rounding."""
    from surfelcore import _core
    from surfelcore.nn import _layers

    torch.manual_seed(0)
    cfg = corr_config(corr_context_layers=1)
    net = SurfelRegNet(cfg).train()
    src_s, tgt_s, pose = sim_pair
    src = SurfelBatch.from_surfels(src_s, num_points=cfg.num_points)
    tgt = SurfelBatch.from_surfels(tgt_s, num_points=cfg.num_points)
    T_gt = torch.tensor(pose, dtype=torch.float32)[None]

    def step():
        net.zero_grad()
        loss = CorrespondenceLoss()(net.head, net.correspond(src, tgt), T_gt)
        loss.total.backward()
        grads = {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None}
        return loss.total.detach(), grads, net.eval().predict(src_s, tgt_s).transformation

    cpu_loss, cpu_grads, cpu_pose = step()
    net.train()

    calls = []

    def torch_twin(points, queries, k, radius, threads):
        calls.append(k)
        index, d2 = _layers._k_nearest_torch(
            torch.from_numpy(queries), torch.from_numpy(points), k, radius
        )
        return index.numpy(), d2.numpy()

    monkeypatch.setattr(_core, "nearest_k", torch_twin)
    monkeypatch.setattr(_layers, "CORE_INFERENCE", False)
    off_loss, off_grads, off_pose = step()
    assert calls  # the search went through the torch twin
    torch.testing.assert_close(off_loss, cpu_loss, rtol=1e-5, atol=1e-6)
    assert off_grads.keys() == cpu_grads.keys()
    for name in cpu_grads:
        torch.testing.assert_close(off_grads[name], cpu_grads[name], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(off_pose, cpu_pose, atol=1e-4)


def test_forward_and_predict_use_the_correspondence_pose(sim_pair):
    cfg = corr_config()
    net = _net(cfg)
    src_s, tgt_s, _ = sim_pair
    pred = net.predict(src_s, tgt_s, top_k=5)
    assert pred.hypotheses.shape == (5, 4, 4) and pred.transformation.shape == (4, 4)
    assert np.allclose(pred.hypotheses[0], pred.transformation)
    assert np.allclose(
        pred.transformation[:3, :3] @ pred.transformation[:3, :3].T, np.eye(3), atol=1e-5
    )
    assert set(pred.timings) == {"encoder", "matching", "rotation", "hypotheses", "procrustes"}
    assert pred.rotation_scores.shape == (60,) and np.isfinite(pred.rotation_scores).all()
    src = SurfelBatch.from_surfels(src_s, num_points=cfg.num_points)
    tgt = SurfelBatch.from_surfels(tgt_s, num_points=cfg.num_points)
    with torch.no_grad():
        out = net(src, tgt, top_k=3)
        full = net.correspond(src, tgt)
    assert out.rotation.shape == (1, 3, 3, 3)
    assert torch.allclose(out.rotation[:, 0], full.rotation)
    with pytest.raises(ValueError, match="target.weights"):
        net.correspond(src, SurfelBatch(tgt.positions, tgt.normals, tgt.weights[:, :5]))


@pytest.mark.slow
def test_train_correspondence_runs_saves_and_reloads(tmp_path):
    from surfelcore.train import TrainConfig
    from surfelcore.train._corr import train_correspondence

    cfg = corr_config()
    model = {k: v for k, v in cfg.to_dict().items() if v != ModelConfig().to_dict()[k]}
    config = TrainConfig(
        out_dir=str(tmp_path / "run"),
        steps=4,
        train_pairs=1,
        val_pairs=1,
        azimuth_step_deg=1.0,
        voxel_size=0.5,
        log_every=2,
        val_every=100,
        threads=1,
        model=model,
    )
    result = train_correspondence(config, progress=False)
    assert result.steps == 4 and np.isfinite(result.final_loss)
    assert set(result.val_metrics) >= {"val_re_median_deg", "val_te_median_cm", "val_rr"}
    net = surfelcore.load_model(result.weights)
    assert net.config == cfg and net.config.head == "correspondence"
    lines = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 3  # two training records and the final validation


def test_correspondence_head_is_thread_independent_on_a_real_pair(hdl32_pair):
    """A real scan pair: ``register`` runs the correspondence head end to end, and the head
    (fusion, matching, votes, hypotheses, Procrustes) is bitwise the same for 1 and 2 threads.

    The E2PN blocks themselves are not (their dense matrix products split the reduction by
    thread count, ~1e-5 in float32, measured), so the whole pose is compared with a tolerance."""
    net = _net(corr_config(num_points=256, corr_top_k=64))
    src, tgt, _ = hdl32_pair
    poses = [
        surfelcore.register(
            src[:, :3], tgt[:, :3], model=net, refine=False, num_threads=n
        ).network_transformation
        for n in (1, 2)
    ]
    np.testing.assert_allclose(poses[0], poses[1], atol=1e-3)
    R = poses[0][:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
    a = SurfelBatch.from_surfels(surfelcore.make_surfels(src[:, :3]), num_points=256)
    b = SurfelBatch.from_surfels(surfelcore.make_surfels(tgt[:, :3]), num_points=256)
    with torch.no_grad():
        levels = [net.encoder.levels(x.positions / 30.0, x.normals, x.weights) for x in (a, b)]
    outs = []
    for n in (1, 2):
        torch.set_num_threads(n)
        with torch.no_grad():
            fs, ft = (
                net.head.level_features(lv, x.positions[:, :128], x.normals[:, :128],
                                        x.weights[:, :128])
                for lv, x in zip(levels, (a, b), strict=True)
            )  # fmt: skip
            outs.append(net.head(fs, ft))
    for name in ("match_weight", "rotation_logits", "votes", "hypothesis_score", "rotation"):
        assert torch.equal(getattr(outs[0], name), getattr(outs[1], name)), name
    assert torch.equal(outs[0].translation, outs[1].translation)


def test_two_encoder_workers_give_bitwise_the_same_prediction(hdl32_pair):
    """``predict(workers=2)`` encodes the clouds on two Python threads (what ``register`` does
    with two cores): every hypothesis, score and vote equals the one-after-the-other run, and
    the workers keep the caller's torch thread count and grad mode."""
    net = _net(corr_config(num_points=256, corr_top_k=64))
    src, tgt, _ = hdl32_pair
    a = SurfelBatch.from_surfels(surfelcore.make_surfels(src[:, :3]), num_points=256)
    b = SurfelBatch.from_surfels(surfelcore.make_surfels(tgt[:, :3]), num_points=256)
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        one, two = (net.predict(a, b, top_k=8, workers=w) for w in (1, 2))
        frame = net.frame(a, b)
        with torch.enable_grad():
            fs, _ = net.level_features(a, b, frame, workers=2)
        assert fs.descriptors.requires_grad
        with torch.no_grad():
            fs, _ = net.level_features(a, b, frame, workers=2)
        assert not fs.descriptors.requires_grad
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(previous)
    assert np.array_equal(one.hypotheses, two.hypotheses)
    assert np.array_equal(one.rotation_scores, two.rotation_scores)
    for bad, error in ((0, ValueError), (3, ValueError), (1.5, TypeError), (True, TypeError)):
        with pytest.raises(error, match="workers must be"):
            net.predict(a, b, workers=bad)
    with pytest.raises(TypeError, match="workers must be an integer"):
        net.level_features(a, b, frame, workers="2")


def test_point_spacing_is_the_median_nearest_other_point():
    """Brute force: the median distance to the nearest other point (a duplicate's is 0), over
    the points with weight > 0 (all when fewer than two have it); 1 for a lone point."""
    rng = np.random.default_rng(4)
    pts = rng.uniform(0, 10, (2, 80, 3))
    pts[0, 5] = pts[0, 9]  # a duplicate
    weights = (rng.random((2, 80)) > 0.3).astype(float)
    weights[1] = 0.0  # fewer than two weighted: every point counts
    x = torch.tensor(pts)
    got = point_spacing(x, torch.tensor(weights))
    d = np.linalg.norm(pts[:, :, None] - pts[:, None], axis=-1)
    d[:, np.arange(80), np.arange(80)] = np.inf
    nearest = d.min(-1)
    # torch's median of an even count is the lower middle value
    want = [np.sort(v)[(len(v) - 1) // 2] for v in (nearest[0][weights[0] > 0], nearest[1])]
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12)
    assert nearest[0][5] == 0.0
    assert point_spacing(x[:, :1]).tolist() == [1.0, 1.0]
    # no cloud at all: no spacing (torch.stack of nothing was a RuntimeError)
    assert point_spacing(x[:0]).shape == (0,) and point_spacing(x[:0]).dtype == x.dtype
