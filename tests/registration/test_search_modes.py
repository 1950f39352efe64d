"""RegisterConfig.search: the network's own pose refined, the rotation search as a fallback."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import surfelcore  # noqa: E402
from conftest import small_correspondence_config  # noqa: E402
from surfelcore.config import REGISTER_DEFAULTS, RegisterConfig  # noqa: E402
from surfelcore.eval import make_method  # noqa: E402
from surfelcore.geometry import rotation_error_deg  # noqa: E402
from surfelcore.nn import LayerConfig, ModelConfig, SurfelRegNet  # noqa: E402


def correspondence_net() -> SurfelRegNet:
    """A small untrained correspondence-head network (its pose comes from its verification)."""
    torch.manual_seed(0)
    cfg = small_correspondence_config()
    return SurfelRegNet(cfg).eval()


def test_never_refines_the_network_pose_and_skips_the_search(hdl32_surfels):
    src, tgt, T = hdl32_surfels
    net = correspondence_net()
    r = surfelcore.register(src, tgt, model=net, config=RegisterConfig(search="never"))
    assert r.searched is False
    assert "network_refinement" in r.timings and "starts" not in r.timings
    # the refined pose is refine_pose's from the network's pose: nothing else was tried
    direct = surfelcore.refine_pose(
        src.select(np.arange(0, len(src), max(1, len(src) // 2000))),
        tgt,
        r.network_transformation,
        max_correspondence_distance=3.0,
        max_iterations=15,
    )
    expected = surfelcore.refine_pose(
        src,
        tgt,
        direct.transformation,
        kernel_scale_initial=REGISTER_DEFAULTS.final_kernel_scale_initial,
    )
    np.testing.assert_array_equal(r.transformation, expected.transformation)


def test_fallback_runs_the_search_only_below_the_threshold(hdl32_surfels):
    src, tgt, T = hdl32_surfels
    net = correspondence_net()
    low = surfelcore.register(
        src, tgt, model=net, config=RegisterConfig(search="fallback", fallback_fitness=0.01)
    )
    high = surfelcore.register(
        src, tgt, model=net, config=RegisterConfig(search="fallback", fallback_fitness=1.0)
    )
    assert low.searched is False and "starts" not in low.timings
    assert high.searched is True and "starts" in high.timings
    # the search starts from the network's pose too, so here it ends at least as fit
    assert high.fitness >= low.fitness
    # the HDL-32 pair (0.5 m apart) is registered either way
    for r in (low, high):
        assert rotation_error_deg(r.transformation[:3, :3], T[:3, :3]) < 1.0


def test_fallback_searches_without_refining_a_hopeless_pose_on_every_surfel(
    hdl32_surfels, monkeypatch
):
    """A network pose whose first pass already scores below fallback_fitness goes straight to
    the search: its refinement on every surfel (a wrong pose runs to its last update) is
    skipped, and the result is the search's."""
    from surfelcore.registration import _hypotheses, _refine
    from surfelcore.registration._visibility import PoseVerifier

    src, tgt, _ = hdl32_surfels
    net = correspondence_net()
    # no pose scores 1; float32 products, as predict below uses (auto is bfloat16 on AMX CPUs)
    config = RegisterConfig(search="fallback", fallback_fitness=1.0, network_precision="float32")
    sizes: list[int] = []
    real_refine_pose = _refine.refine_pose

    def counting_refine_pose(source, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003
        sizes.append(len(source))
        return real_refine_pose(source, *args, **kwargs)

    monkeypatch.setattr(_refine, "refine_pose", counting_refine_pose)
    r = surfelcore.register(src, tgt, model=net, config=config)
    assert r.searched is True
    # every surfel is refined once: the search's winner, never the network's pose before it
    assert sizes.count(len(src)) == 1 and sizes[-1] == len(src)
    assert sizes[0] < len(src)  # the network pose's first pass (on the stride) came first

    # the same pose as the search alone, from the same inputs
    monkeypatch.setattr(_refine, "refine_pose", real_refine_pose)
    pred = net.predict(
        src,
        tgt,
        top_k=60,
        upsample=config.network_matches == "upsampled",
        residual=config.network_residual,
        window=config.network_window,
    )
    cells = net.group.rotations.double().numpy()[np.argsort(-pred.rotation_scores, kind="stable")]
    _, found = _hypotheses.refine_hypotheses(
        src,
        _hypotheses.coarse_subset(src, config),
        _refine.PreparedTarget(tgt),
        pred.hypotheses,
        cells,
        config,
        PoseVerifier(src, tgt, config),
        None,
        {},
    )
    np.testing.assert_array_equal(r.transformation, found.transformation)


def test_auto_searches_always_for_the_global_head(hdl32_surfels):
    src, tgt, _ = hdl32_surfels
    torch.manual_seed(0)
    layers = (LayerConfig(8, 2, 0.2, 16), LayerConfig(16, 2, 0.35, 16), LayerConfig(32, 2, 0.5, 16))
    cfg = ModelConfig(
        num_points=256, layers=layers, descriptor_channels=32, attention_channels=32, head_hidden=16
    )
    r = surfelcore.register(src, tgt, model=SurfelRegNet(cfg).eval())
    assert r.searched is True and "starts" in r.timings
    r = surfelcore.register(src, tgt, model=correspondence_net(), refine=False)
    assert r.searched is None and r.fitness is None


@pytest.mark.parametrize(
    ("bad", "error"), [("sometimes", ValueError), ("", ValueError), (None, TypeError)]
)
def test_search_mode_is_checked(bad, error):
    with pytest.raises(error, match="RegisterConfig.search must be"):
        RegisterConfig(search=bad)


def test_no_network_ablation_offers_every_group_cell_once():
    method = make_method("surfelcore_nonet")
    pred = method.model.predict(None, None)
    assert pred.hypotheses.shape == (60, 4, 4)
    assert sorted(pred.hypothesis_index.tolist()) == list(range(60))
    np.testing.assert_array_equal(pred.hypotheses[:, :3, 3], 0.0)
    angles = rotation_error_deg(pred.hypotheses[:, None, :3, :3], pred.hypotheses[None, :, :3, :3])
    assert np.all(angles[~np.eye(60, dtype=bool)] > 30.0)  # 60 distinct cells


@pytest.mark.parametrize("refine", [False, True])
def test_a_network_with_non_finite_weights_is_named_not_returned(hdl32_surfels, refine):
    """NaN weights gave a NaN pose with refine=False, and with refine=True an error about an
    "initial[0]" the caller never passed."""
    src, tgt, _ = hdl32_surfels
    net = correspondence_net()
    with torch.no_grad():
        for p in net.parameters():
            p.fill_(float("nan"))
    with pytest.raises(ValueError, match="^model gave a non-finite pose"):
        surfelcore.register(src, tgt, model=net, refine=refine)


@pytest.mark.parametrize("prefilter", [0, 48])
def test_the_overlap_ranks_every_grid_rotation_unless_a_prefilter_is_set(
    hdl32_surfels, monkeypatch, prefilter
):
    """search_prefilter=0 (the default since 0.7.10) sends every rotation of the search's
    grids to the occupancy correlation; N > 0 sends the N best by normal agreement."""
    from surfelcore.registration import _search
    from surfelcore.registration._search import local_rotations

    src, tgt, _ = hdl32_surfels
    seen: list[int] = []
    real = _search.correlation_peaks

    def counting(coarse, target, rotations, config, **kwargs):  # noqa: ANN001, ANN202
        seen.append(len(rotations))
        return real(coarse, target, rotations, config, **kwargs)

    monkeypatch.setattr(_search, "correlation_peaks", counting)
    config = RegisterConfig(search="always", search_prefilter=prefilter)
    result = surfelcore.register(src, tgt, model=correspondence_net(), config=config)
    assert result.searched is True
    grid = len(local_rotations(config.search_radius_deg, config.search_step_deg))
    balls = seen[0] - min(config.top_k, len(result.hypotheses))  # rotations beyond the top_k
    if prefilter == 0:
        assert REGISTER_DEFAULTS.search_prefilter == 0
        assert balls % grid == 0 and balls >= grid  # whole balls of 56
    else:
        assert balls <= prefilter
