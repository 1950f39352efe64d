"""Odd but plausible arguments of the network's public helpers that gave garbage or foreign errors.

``huber_point_loss(kind="Huber")`` (or "L1") computed the squared error silently and a bad
``delta`` was torch's own error; the losses' ground truth was unchecked (a NumPy pose:
"'numpy.ndarray' object has no attribute 'to'", an unbatched pose an IndexError, a NaN pose a
NaN loss); ``load_model`` given the name ``save_model`` was given ("best.pth", "model") said
only "no checkpoint", and given the ``.json`` "UnpicklingError"; ``farthest_point_order``
truncated ``num_samples=2.7`` to 2 and ``k_nearest(k=2.5)`` was the compiled core's
"incompatible function arguments".
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from surfelcore.nn import (
    CorrespondenceLoss,
    ModelConfig,
    RegistrationLoss,
    SurfelBatch,
    SurfelRegNet,
    ball_neighbours,
    bound_rotation_vector,
    farthest_point_order,
    group_tables,
    huber_point_loss,
    interpolate_features,
    k_nearest,
    load_model,
    nearest_group_element,
    pair_frame,
    pose_matrix,
    quaternion_to_matrix,
    rotation_angle,
    save_model,
    so3_exp,
)

from .nn_helpers import gaussian_surfels, small_config


def batches() -> tuple[SurfelBatch, SurfelBatch]:
    return (
        SurfelBatch.from_surfels(gaussian_surfels(80, 1), num_points=32),
        SurfelBatch.from_surfels(gaussian_surfels(80, 2), num_points=32),
    )


def test_huber_point_loss_refuses_an_unknown_kind_and_a_bad_delta():
    """kind="Huber" and "L1" fell through to the squared error (a typo trained another loss)."""
    source, target = batches()
    rotation = torch.eye(3)[None]
    translation = torch.full((1, 3), 0.5)
    truth = torch.eye(4, dtype=torch.float64)[None]
    args = (rotation, translation, source.positions, target.positions, truth)
    for bad in ("Huber", "L1", "l2 ", ""):
        with pytest.raises(ValueError, match="kind must be one of"):
            huber_point_loss(*args, kind=bad)
    with pytest.raises(TypeError, match="kind must be a string"):
        huber_point_loss(*args, kind=None)
    for bad in (0.0, -1.0, math.nan, math.inf):  # torch's "non-positive values for delta"
        with pytest.raises(ValueError, match="delta must be a finite number > 0"):
            huber_point_loss(*args, delta=bad)
    # The three penalties are still three different numbers.
    values = {kind: float(huber_point_loss(*args, kind=kind)[0]) for kind in ("huber", "l1", "l2")}
    assert len(set(values.values())) == 3


@pytest.mark.parametrize("head", ["group", "correspondence"])
def test_the_losses_check_their_ground_truth_poses(head):
    torch.manual_seed(0)
    net = SurfelRegNet(small_config(head=head))
    source, target = batches()
    if head == "group":
        loss, output = RegistrationLoss(), net(source, target, top_k=2)

        def run(transformation):
            return loss(output, source, target, transformation)
    else:
        loss, output = CorrespondenceLoss(), net.correspond(source, target)

        def run(transformation):
            return loss(net.head, output, transformation)

    truth = torch.eye(4, dtype=torch.float64)[None]
    with pytest.raises(TypeError, match="transformation must be a .* torch.Tensor, got ndarray"):
        run(np.eye(4)[None])
    for bad in (torch.eye(4), truth.repeat(2, 1, 1), truth[:, :3]):
        with pytest.raises(ValueError, match=r"transformation must have shape \(1, 4, 4\)"):
            run(bad)
    nan = truth.clone()
    nan[0, 0, 3] = math.nan  # the loss was NaN
    with pytest.raises(ValueError, match="transformation must hold finite"):
        run(nan)
    assert torch.isfinite(run(truth).total)
    if head == "group":  # two clouds for one output: torch's cross-entropy batch error
        two = SurfelBatch(*(torch.cat([t, t]) for t in source))
        with pytest.raises(ValueError, match="source must hold the output's 1 clouds, got 2"):
            loss(output, two, target, truth)


def test_the_correspondence_loss_takes_the_network_or_its_head_and_names_others():
    """The whole network was an AttributeError ("'SurfelRegNet' object has no attribute
    'pair_logits'") once the loss's targets were built."""
    torch.manual_seed(0)
    net = SurfelRegNet(small_config(head="correspondence"))
    source, target = batches()
    output, truth = net.correspond(source, target), torch.eye(4, dtype=torch.float64)[None]
    loss = CorrespondenceLoss()
    assert torch.equal(loss(net, output, truth).total, loss(net.head, output, truth).total)
    group = SurfelRegNet(small_config(head="group"))
    for other, words in ((group, "SurfelRegNet with a GroupCorrelationHead"), (None, "NoneType")):
        with pytest.raises(TypeError, match=rf"^head must be the CorrespondenceHead .*{words}"):
            loss(other, output, truth)


def test_load_model_points_at_the_file_save_model_wrote(tmp_path):
    net = SurfelRegNet(small_config())
    for name, written in (("best.pth", "best.pt"), ("model", "model.pt")):
        assert save_model(net, tmp_path / name) == tmp_path / written
        with pytest.raises(
            FileNotFoundError, match=f"save_model given that name wrote .*{written}"
        ):
            load_model(tmp_path / name)
        assert load_model(str(tmp_path / written)).config == net.config
    with pytest.raises(ValueError, match=r"best.json is the .json beside a checkpoint: pass"):
        load_model(tmp_path / "best.json")
    # A name with nothing behind it says only that.
    with pytest.raises(FileNotFoundError, match=r"no checkpoint at \S*other.pth$"):
        load_model(tmp_path / "other.pth")


def test_counts_of_points_and_neighbours_must_be_integers():
    torch.manual_seed(0)
    points = torch.randn(1, 10, 3, dtype=torch.float64)
    for bad in (2.7, True, "3"):  # 2.7 was truncated to 2, True taken as 1
        with pytest.raises(TypeError, match="num_samples must be an integer"):
            farthest_point_order(points, bad)
    assert torch.equal(farthest_point_order(points, np.int64(4)), farthest_point_order(points, 4))
    with pytest.raises(ValueError, match=r"num_samples must be in \[1, 10\]"):
        farthest_point_order(points, 11)
    queries = points[:, :4]
    for bad in (2.5, True):  # 2.5: the core's "incompatible function arguments"
        with pytest.raises(TypeError, match="k must be an integer"):
            k_nearest(queries, points, bad)
    for bad in (2.5, 10.5):  # min(10.5, 10) passed as 10
        with pytest.raises(TypeError, match="k must be an integer"):
            ball_neighbours(queries, points, 1.0, bad)
        with pytest.raises(TypeError, match="k must be an integer"):
            interpolate_features(queries, points, torch.randn(1, 10, 2, dtype=torch.float64), bad)
    for fn in (
        lambda k: k_nearest(queries, points, k),
        lambda k: ball_neighbours(queries, points, 1.0, k),
    ):
        assert all(torch.equal(a, b) for a, b in zip(fn(np.int32(3)), fn(3), strict=True))


@pytest.mark.parametrize("name", ["head", "conv_mode"])
def test_model_config_modes_must_be_strings(name):
    """np.array("group") compared equal to "group" and passed; to_dict, digest and save_model
    then failed with "Object of type ndarray is not JSON serializable"."""
    import dataclasses

    value = getattr(ModelConfig(), name)
    with pytest.raises(TypeError, match=f"ModelConfig.{name} must be a str, got ndarray"):
        dataclasses.replace(ModelConfig(), **{name: np.array(value)})
    kept = dataclasses.replace(ModelConfig(), **{name: np.str_(value)})
    assert type(getattr(kept, name)) is str and kept.digest() == ModelConfig().digest()


def test_predict_refuses_a_correspondence_level_of_fewer_than_3_surfels():
    """3 to 5 surfels passed the 3-weighted-surfels check, but the bundled head matches its
    level (every other surfel): 1 or 2 matches, and a pose came back without error."""
    net = load_model()  # the bundled correspondence model (corr_level 0, stride 2)
    for n in (3, 4, 5):
        surfels = gaussian_surfels(n, 1)
        with pytest.raises(ValueError, match="source has [12] surfels with a positive weight at"):
            net.predict(surfels, gaussian_surfels(8, 2))
        with pytest.raises(ValueError, match="target has [12] surfels with a positive weight at"):
            net.predict(gaussian_surfels(8, 2), surfels)
    pose = net.predict(gaussian_surfels(6, 1), gaussian_surfels(6, 2)).transformation
    assert np.isfinite(pose).all()  # 3 at the level: a pose, as before


def test_pair_frame_checks_its_quantile():
    source, target = batches()
    for bad in (1.5, math.nan, 0.0, -0.1):  # torch's "quantile() q must be in the range [0, 1]"
        with pytest.raises(ValueError, match=r"quantile must be a finite number in \(0, 1\]"):
            pair_frame(source, target, bad)
    with pytest.raises(TypeError, match="quantile must be a number"):
        pair_frame(source, target, "0.9")
    assert torch.equal(pair_frame(source, target, 1).scale, pair_frame(source, target, 1.0).scale)


def test_bound_rotation_vector_checks_max_angle():
    omega = torch.randn(4, 3, dtype=torch.float64)
    for bad in (0, 0.0, math.nan, -0.5, 4.0):  # 0 gave zeros and NaN NaN, silently
        with pytest.raises(ValueError, match=r"max_angle must be a finite number in \(0, 3.14"):
            bound_rotation_vector(omega, bad)
    bounded = bound_rotation_vector(omega, math.pi)
    assert bool((bounded.norm(dim=-1) < math.pi).all())


def test_geometry_helpers_need_floating_tensors():
    """NumPy arrays were torch's "'numpy.ndarray' object has no attribute ...", integer tensors
    its "Expected a floating point tensor" or a silent result (nearest_group_element cast the
    group's rotations to integers, so3_exp gave float32 whatever the rest)."""
    group = torch.as_tensor(np.array(group_tables().rotations))
    eye = torch.eye(3, dtype=torch.float64)
    calls = {  # name: (call, a valid float64 input)
        "rotations": (lambda x: nearest_group_element(x, group), eye),
        "group_rotations": (lambda x: nearest_group_element(eye, x), group),
        "rotation": (rotation_angle, eye),
        "omega": (so3_exp, torch.ones(2, 3, dtype=torch.float64)),
        "quaternion": (quaternion_to_matrix, torch.ones(2, 4, dtype=torch.float64)),
        "translation": (lambda x: pose_matrix(eye, x), torch.ones(3, dtype=torch.float64)),
        "positions": (farthest_point_order, torch.arange(30.0, dtype=torch.float64).view(10, 3)),
    }
    for name, (call, good) in calls.items():
        call(good)
        for bad, got in ((good.numpy(), "ndarray"), (good.long(), "torch.int64")):
            with pytest.raises(
                TypeError, match=f"^{name} must be a floating torch.Tensor, got {got}"
            ):
                call(bad)
    with pytest.raises(TypeError, match="^rotation must be a floating torch.Tensor"):
        pose_matrix(np.eye(3), torch.zeros(3))
    assert int(nearest_group_element(eye, group)) == 0 and float(rotation_angle(eye)) == 0.0
