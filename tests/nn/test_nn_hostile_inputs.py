"""Hostile inputs of the network's public entries that slipped past earlier checks.

A checkpoint whose weights are finite in the file but not in the network (float64 beyond
float32, complex) loaded and gave NaN poses; ``rotation_index`` was ignored by the
correspondence head; a batch of zero pairs reached torch.quantile; a seed was checked only when
the cloud was large enough to be sampled; ``correspond(timings=[])`` failed on ``.get``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from surfelcore.nn import (
    SurfelBatch,
    SurfelRegNet,
    load_model,
    network_input,
    save_model,
)
from surfelcore.nn._checkpoint import _sha256

from .nn_helpers import gaussian_surfels, small_config


def _rewrite(path, change) -> str:
    """Change the first weight of the checkpoint at ``path`` and re-sign its sidecar (as a
    hostile or hand-converted file would be); returns the weight's name."""
    ckpt = torch.load(path, weights_only=True)
    name = next(iter(ckpt["state_dict"]))
    ckpt["state_dict"][name] = change(ckpt["state_dict"][name])
    torch.save(ckpt, path)
    side = path.with_suffix(".json")
    info = json.loads(side.read_text())
    info["weights_sha256"] = _sha256(path)
    side.write_text(json.dumps(info))
    return name


def test_weights_finite_in_the_file_but_not_in_the_network_are_refused(tmp_path):
    """A float64 weight of 1e300 became Inf in the float32 network, a complex NaN weight passed
    the check (not is_floating_point) and kept its NaN real part: predict gave NaN poses."""
    net = SurfelRegNet(small_config())
    far = save_model(net, tmp_path / "far.pt")
    name = _rewrite(far, lambda w: torch.full_like(w, 1e300, dtype=torch.float64))
    with pytest.raises(ValueError, match=f"weights hold NaN or Inf as the .*float32.*{name}"):
        load_model(far)
    unreal = save_model(net, tmp_path / "complex.pt")
    name = _rewrite(unreal, lambda w: torch.full_like(w, complex(float("nan"), 0.0)).cfloat())
    with pytest.raises(ValueError, match=f"weights must be real tensors, {name}"):
        load_model(unreal)
    # float64 weights within float32's range still load (into the float32 network, as before).
    fine = save_model(net.double(), tmp_path / "double.pt")
    loaded = load_model(fine)
    s = gaussian_surfels()
    assert np.isfinite(loaded.predict(s, s).transformation).all()


def test_the_correspondence_head_refuses_rotation_index_it_would_ignore():
    """It returned the net's own pose for forced cells (benchmarks/residual_probe.py forces
    ground-truth cells on load_model(), a correspondence net since v2)."""
    net = SurfelRegNet(small_config(head="correspondence")).eval()
    batch = SurfelBatch.from_surfels(gaussian_surfels(), num_points=32)
    with torch.no_grad(), pytest.raises(ValueError, match="rotation_index forces group cells"):
        net(batch, batch, rotation_index=torch.tensor([3]))
    with torch.no_grad():
        assert net(batch, batch).rotation.shape[:2] == (1, 1)


@pytest.mark.parametrize("head", ["group", "correspondence"])
def test_a_batch_of_no_pairs_is_named(head):
    """B = 0 passed the batch check and failed in torch.quantile: "input tensor must be
    non-empty"."""
    net = SurfelRegNet(small_config(head=head)).eval()
    batch = SurfelBatch.from_surfels(gaussian_surfels(), num_points=32)
    empty = SurfelBatch(*(t[:0] for t in batch))
    with torch.no_grad(), pytest.raises(ValueError, match=r"source.positions must have shape"):
        net(empty, empty)


def test_the_seed_is_checked_also_when_no_sample_is_drawn():
    """With no more surfels than num_points seed="1", -1 and 1.5 were accepted (unused), and
    the same call failed on a larger cloud."""
    few = gaussian_surfels(20)
    for bad, error in (("1", TypeError), (1.5, TypeError), (-1, ValueError), (2**64, ValueError)):
        with pytest.raises(error, match="seed must be"):
            network_input(few, 32, seed=bad)
        with pytest.raises(error, match="seed must be"):
            SurfelBatch.from_surfels(few, num_points=32, seed=bad)
    # Valid seeds keep their meaning: ignored for a small cloud, a start point for a large one.
    assert np.array_equal(
        network_input(few, 32, seed=np.uint64(7)).positions, network_input(few, 32).positions
    )
    big = gaussian_surfels(80)
    assert len(network_input(big, 32, seed=3)) == 32


def test_correspond_names_timings_that_are_no_dict():
    net = SurfelRegNet(small_config(head="correspondence")).eval()
    batch = SurfelBatch.from_surfels(gaussian_surfels(), num_points=32)
    for bad in ([], 1, "encoder"):
        with torch.no_grad(), pytest.raises(TypeError, match="timings must be a dict"):
            net.correspond(batch, batch, timings=bad)
    timings: dict[str, float] = {}
    with torch.no_grad():
        net.correspond(batch, batch, timings=timings)
    assert timings["encoder"] >= 0.0
