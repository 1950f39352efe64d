"""Odd input of the network's public entries that gave torch's own, unnamed errors.

``forward``/``correspond`` given a batch of another dtype than the weights (float64 surfels
into the float32 network) failed with "expected scalar type Float but found Double", given
``None`` or :class:`~surfelcore.Surfels` with "SurfelBatch() argument after * must be an
iterable"; ``rotation_index`` of K = 0 returned empty poses and its shape error quoted the
reshaped shape; ``nearest_group_element`` of a wrong shape was einsum's error; a sparse weight
in a checkpoint was torch's NotImplementedError; ``SurfelBatch.from_surfels(dtype=float8)``
was "isfinite not implemented".
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from surfelcore.nn import (
    SurfelBatch,
    SurfelRegNet,
    group_tables,
    load_model,
    nearest_group_element,
    save_model,
)
from surfelcore.nn._checkpoint import _sha256

from .nn_helpers import gaussian_surfels, small_config


def _batch(dtype: torch.dtype = torch.float32) -> SurfelBatch:
    return SurfelBatch.from_surfels(gaussian_surfels(), num_points=32, dtype=dtype)


@pytest.mark.parametrize("head", ["group", "correspondence"])
def test_a_batch_of_another_dtype_than_the_weights_is_named(head):
    torch.manual_seed(0)
    net = SurfelRegNet(small_config(head=head)).eval()
    b32, b64 = _batch(), _batch(torch.float64)
    with torch.no_grad():
        with pytest.raises(TypeError, match="^source must be torch.float32 like the model's"):
            net(b64, b32)
        with pytest.raises(TypeError, match="^target must be torch.float32 like the model's"):
            net(b32, b64)
        if head == "correspondence":
            with pytest.raises(TypeError, match="^source must be torch.float32"):
                net.correspond(b64, b64)
        net.double()
        with pytest.raises(TypeError, match="^source must be torch.float64 like the model's"):
            net(b32, b32)
        assert net(b64, b64).rotation.dtype == torch.float64  # matching dtypes run as before


@pytest.mark.parametrize("bad", [None, "batch", 3])
def test_forward_names_a_source_that_is_no_batch(bad):
    net = SurfelRegNet(small_config()).eval()
    batch = _batch()
    with torch.no_grad():
        with pytest.raises(TypeError, match="^source must be a SurfelBatch"):
            net(bad, batch)
        with pytest.raises(TypeError, match="^target must be a SurfelBatch"):
            net(batch, bad)
        with pytest.raises(TypeError, match="^source must be a SurfelBatch .*got Surfels"):
            net(gaussian_surfels(), batch)
        with pytest.raises(TypeError, match="^source must be a SurfelBatch .*got tuple"):
            net((batch.positions, batch.normals), batch)
        assert net(tuple(batch), batch).rotation.shape == (1, 1, 3, 3)  # a plain triple: fine


def test_rotation_index_of_no_cells_or_a_wrong_shape_is_named_as_given():
    net = SurfelRegNet(small_config()).eval()
    batch = _batch()
    with torch.no_grad():
        with pytest.raises(ValueError, match=r"K >= 1, got \(1, 0\)"):  # empty poses before
            net(batch, batch, rotation_index=torch.zeros(1, 0, dtype=torch.long))
        with pytest.raises(ValueError, match=r"with B = 1 and K >= 1, got \(2,\)$"):  # (2, 1)
            net(batch, batch, rotation_index=torch.zeros(2, dtype=torch.long))
        out = net(batch, batch, rotation_index=torch.tensor([[3, 7]]))
    assert out.rotation_index.tolist() == [[3, 7]]


def test_nearest_group_element_checks_shapes():
    group = torch.as_tensor(np.array(group_tables().rotations))
    eye = torch.eye(3, dtype=torch.float64)
    for bad in (torch.ones(3, dtype=torch.float64), torch.ones(2, 3, 4, dtype=torch.float64)):
        with pytest.raises(ValueError, match=r"^rotations must have shape \(\.\.\., 3, 3\)"):
            nearest_group_element(bad, group)
    with pytest.raises(ValueError, match=r"^group_rotations must have shape \(G, 3, 3\)"):
        nearest_group_element(eye, group.reshape(60, 9))
    with pytest.raises(ValueError, match="^group_rotations must hold at least one"):
        nearest_group_element(eye, group[:0])
    assert nearest_group_element(eye[None].repeat(4, 1, 1), group).tolist() == [0] * 4


def test_a_sparse_weight_in_a_checkpoint_is_named(tmp_path):
    path = save_model(SurfelRegNet(small_config()), tmp_path / "sparse.pt")
    ckpt = torch.load(path, weights_only=True)
    name = next(k for k, v in ckpt["state_dict"].items() if v.dim() == 2)
    ckpt["state_dict"][name] = ckpt["state_dict"][name].to_sparse()
    torch.save(ckpt, path)
    side = path.with_suffix(".json")
    info = json.loads(side.read_text())
    info["weights_sha256"] = _sha256(path)
    side.write_text(json.dumps(info))
    with pytest.raises(ValueError, match=f"weights must be dense tensors, {name} is"):
        load_model(path)


def test_from_surfels_refuses_float8():
    for bad in (torch.float8_e4m3fn, torch.float8_e5m2):
        with pytest.raises(TypeError, match="dtype must be float16, bfloat16, float32 or float64"):
            SurfelBatch.from_surfels(gaussian_surfels(), num_points=32, dtype=bad)
    assert _batch(torch.float16).positions.dtype == torch.float16


def test_pair_frame_and_load_model_name_odd_arguments():
    """pair_frame(None, b) was an AttributeError ("'NoneType' object has no attribute
    'weights'"); load_model("") read "" as the working directory: ". is not a file"."""
    from surfelcore.nn import SurfelBatch, load_model, pair_frame

    batch = SurfelBatch.from_surfels([gaussian_surfels(64, seed=0)], num_points=32)
    frame = pair_frame(batch, batch)
    assert torch.equal(frame.source_centroid, frame.target_centroid)
    for args, name in (((None, batch), "source"), ((batch, (1, 2, 3)), "target")):
        with pytest.raises(TypeError, match=rf"^{name} must be a SurfelBatch"):
            pair_frame(*args)
    with pytest.raises(ValueError, match="^path must not be empty"):
        load_model("")
