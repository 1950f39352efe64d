"""Odd arguments to the trainer's pair cache: an index outside the split is named.

Before, ``TrainingPairs.surfels(-1)`` built the pair source's last pair (beyond the split's
count) and cached it as ``...--0001.npz``, an index past the count built a pair outside the
split, and ``surfels(1.0)`` failed in a format string ("Unknown format code 'd'").
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("embreex")

from conftest import TINY_TRAINING  # noqa: E402
from surfelcore.train import TrainConfig, TrainingPairs  # noqa: E402


@pytest.fixture
def pairs(tmp_path):
    config = TrainConfig(train_pairs=2, val_pairs=1, azimuth_step_deg=2.0, threads=1)
    return TrainingPairs(config, "train", tmp_path)


@pytest.mark.parametrize(
    ("index", "error", "words"),
    [
        (-1, ValueError, "index must be at least 0, got -1"),
        (2, ValueError, "index must be at most 1, got 2"),
        (1.0, TypeError, "index must be an integer, got float"),
        (True, TypeError, "index must be an integer, got bool"),
    ],
)
def test_an_index_outside_the_split_is_refused_before_anything_is_built(
    pairs, tmp_path, index, error, words
):
    rng = np.random.default_rng(0)
    for build in (
        lambda: pairs.surfels(index),
        lambda: pairs.scans(index),
        lambda: pairs.cached(index),
        lambda: pairs.augmented(index, rng, 64),
    ):
        with pytest.raises(error, match=words):
            build()
    assert not (tmp_path / "train").exists()  # nothing simulated, nothing cached
    assert pairs.missing() == [0, 1]


@pytest.mark.parametrize("cache_dir", [None, 3, b"/tmp/cache"])
def test_a_cache_dir_that_is_no_path_is_named(cache_dir):
    """None was pathlib's "expected str, bytes or os.PathLike object", naming nothing."""
    config = TrainConfig(train_pairs=2, val_pairs=1, azimuth_step_deg=2.0, threads=1)
    with pytest.raises(TypeError, match="cache_dir must be a str or os.PathLike"):
        TrainingPairs(config, "train", cache_dir)


@pytest.mark.parametrize("name", ["cache_dir", "kitti_root", "init_weights"])
def test_an_empty_optional_path_is_refused_by_name(name):
    """cache_dir = "" put the training cache in the working directory; kitti_root and
    init_weights = "" read as unset (None) in some places and as paths in others."""
    with pytest.raises(
        ValueError, match=rf"^TrainConfig.{name} must be a non-empty string or None"
    ):
        TrainConfig(**{name: ""})
    assert getattr(TrainConfig(**{name: None}), name) is None


def test_a_sensor_is_stored_by_its_one_name():
    """ "HDL-64E" and "hdl64" trained the same pairs under two digests: two caches, and a resume
    refused across the spellings."""
    spelled = TrainConfig(sensor="HDL-64E")
    assert spelled.sensor == "hdl64" and spelled.digest() == TrainConfig(sensor="hdl64").digest()
    assert TrainConfig(sensor="OS0-128").sensor == "os0_128"


# The training loop itself: odd arguments to train(), and runs interrupted or diverging.

TINY_RUN = {**TINY_TRAINING, "azimuth_step_deg": 2.0}


@pytest.fixture(scope="module")
def run_cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("odd-train-cache"))


def _steps_logged(out):
    import json

    return [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("resume", ["no", None, 1, "runs/a/checkpoint.pt"])
def test_resume_must_be_a_bool(tmp_path, run_cache, resume):
    """A truthy string (a checkpoint's path, even) resumed from out_dir's checkpoint, or
    trained from scratch when there was none; None started over."""
    from surfelcore.train import train

    config = TrainConfig(out_dir=str(tmp_path / "run"), cache_dir=run_cache, steps=1, **TINY_RUN)
    with pytest.raises(TypeError, match="resume must be a bool"):
        train(config, resume=resume, progress=False)
    with pytest.raises(TypeError, match="progress must be a bool"):
        train(config, progress="no")
    assert not (tmp_path / "run").exists()


def test_a_rerun_after_an_interrupted_export_writes_this_runs_weights(
    tmp_path, run_cache, monkeypatch
):
    """Stopped after its last checkpoint but before its weights and card were written, a run
    resumed to more steps left the shorter run's weights: the rerun said "nothing to train"
    and kept them (and their card) as this run's."""
    import json

    import surfelcore.nn._checkpoint as checkpoint
    from surfelcore import load_model
    from surfelcore.train import train
    from surfelcore.train._loop import parameters_digest

    out = tmp_path / "run"
    config = TrainConfig(out_dir=str(out), cache_dir=run_cache, steps=1, **TINY_RUN)
    train(config, progress=False)

    def interrupted(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(checkpoint, "save_model", interrupted)
        with pytest.raises(KeyboardInterrupt):
            train(config.with_overrides(steps=2), progress=False)
    torch = pytest.importorskip("torch")
    saved = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert saved["step"] == 2
    again = train(config.with_overrides(steps=2), progress=False)
    assert again.start_step == again.steps == 2
    assert again.parameters_digest == parameters_digest(load_model(out / "surfelregnet.pt"))
    card = json.loads((out / "model_card.json").read_text())
    assert card["steps"] == 2 and card["validation"]  # validated, though no step ran
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert train(config.with_overrides(steps=2), progress=False).start_step == 2
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


def test_metrics_hold_only_this_runs_steps(tmp_path, run_cache):
    """metrics.jsonl was appended to: a run started over (resume=False, another seed) followed
    the first run's records, and a resume repeated the steps logged after its checkpoint."""
    from surfelcore.train import train

    out = tmp_path / "run"
    config = TrainConfig(out_dir=str(out), cache_dir=run_cache, steps=2, **TINY_RUN)
    train(config, progress=False)
    train(config.with_overrides(seed=5), resume=False, progress=False)
    assert _steps_logged(out) == [1, 2]  # was [1, 2, 1, 2]
    # A run killed after logging step 3 (half a line of step 4) but before checkpointing it.
    with (out / "metrics.jsonl").open("a") as f:
        f.write('{"step": 3, "loss": 1.0}\n{"step": 4, "lo')
    train(config.with_overrides(seed=5, steps=3), progress=False)
    assert _steps_logged(out) == [1, 2, 3]


def test_a_non_finite_gradient_skips_its_step(tmp_path, run_cache, monkeypatch):
    """A NaN loss stepped NaN into every weight; the loop went on, checkpointed them (what a
    resume then loaded) and failed in the next validation ("R_est must be finite")."""
    import json

    torch = pytest.importorskip("torch")
    from surfelcore.nn import RegistrationLoss
    from surfelcore.train import train

    forward, calls = RegistrationLoss.forward, []

    def nan_at_step_two(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        loss = forward(self, *args, **kwargs)
        calls.append(1)
        return loss._replace(total=loss.total * float("nan")) if len(calls) == 2 else loss

    monkeypatch.setattr(RegistrationLoss, "forward", nan_at_step_two)
    out = tmp_path / "run"
    config = TrainConfig(out_dir=str(out), cache_dir=run_cache, steps=3, **TINY_RUN)
    result = train(config.with_overrides(checkpoint_every=1, val_every=10**9), progress=False)
    assert np.isfinite(result.final_loss) and result.val_metrics
    state = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=True)["model"]
    assert all(bool(torch.isfinite(v).all()) for v in state.values() if v.is_floating_point())
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["skipped"] for r in records] == [0, 1, 1]
    assert json.loads((out / "model_card.json").read_text())["skipped_steps"] == 1


def test_training_device_and_validate_name_their_arguments(tmp_path, run_cache):
    """training_device("cpu") was an AttributeError and world=0 or 2.5 were taken; validate of
    None was an AttributeError inside, of no pairs all-NaN metrics with NumPy's "Mean of empty
    slice", and it left an eval-mode model in training mode."""
    pytest.importorskip("torch")
    from surfelcore.nn import ModelConfig, SurfelRegNet
    from surfelcore.train import training_device, validate

    with pytest.raises(TypeError, match="config must be a TrainConfig, got str"):
        training_device("cpu")
    for world, error in ((0, ValueError), (2.5, TypeError), (True, TypeError)):
        with pytest.raises(error, match="world must"):
            training_device(TrainConfig(), world=world)
    config = TrainConfig(cache_dir=run_cache, **TINY_RUN)
    model = SurfelRegNet(ModelConfig(num_points=128)).eval()
    pairs = TrainingPairs(config, "val", run_cache)
    with pytest.raises(TypeError, match="model must be a SurfelRegNet, got NoneType"):
        validate(None, pairs, config)
    with pytest.raises(TypeError, match="pairs must be TrainingPairs, got list"):
        validate(model, [], config)
    metrics = validate(model, pairs, config)
    assert not model.training and all(np.isfinite(v) for v in metrics.values())
    model.train()
    validate(model, pairs, config)
    assert model.training


def test_the_stage_trainers_check_their_options_before_any_work(tmp_path, run_cache):
    """train_context(augmentations=0) was NumPy's "high <= 0" and 1.5 an unnamed TypeError,
    train_correspondence(time_limit_s="5") an unnamed TypeError and loss_weights=[1] "'list'
    object is not a mapping": each after the pairs were simulated."""
    pytest.importorskip("torch")
    from surfelcore.train._context import train_context
    from surfelcore.train._corr import train_correspondence

    out = tmp_path / "run"
    config = TrainConfig(out_dir=str(out), cache_dir=run_cache, **TINY_RUN)
    for value, error in ((0, ValueError), (-1, ValueError), (1.5, TypeError)):
        with pytest.raises(error, match="augmentations must"):
            train_context(config, augmentations=value)
    for kwargs, error, words in (
        ({"time_limit_s": "5"}, TypeError, "time_limit_s must be a number"),
        ({"time_limit_s": float("nan")}, ValueError, "time_limit_s must be a finite number"),
        ({"loss_weights": [1]}, TypeError, "loss_weights must be a dict"),
        ({"progress": "no"}, TypeError, "progress must be a bool"),
    ):
        with pytest.raises(error, match=words):
            train_correspondence(config, **kwargs)
    # The paper's group head (v1) has no context to train: that was an AttributeError in the
    # feature pass, after the pairs were simulated.
    from nn.nn_helpers import small_config
    from surfelcore.nn import SurfelRegNet, save_model

    group = save_model(SurfelRegNet(small_config(head="group")), tmp_path / "group.pt")
    v1_start = dataclasses.replace(
        config, init_weights=str(group), model={"corr_context_layers": 1}
    )
    with pytest.raises(ValueError, match="init_weights must be a correspondence network"):
        train_context(v1_start)
    assert not out.exists()  # nothing made, nothing simulated


def test_model_card_names_its_arguments():
    """seconds=None was round()'s "NoneType doesn't define __round__"; a validation value of
    "n/a" went into the card and failed its markdown ("Unknown format code 'g'")."""
    pytest.importorskip("torch")
    from nn.nn_helpers import small_config
    from surfelcore.nn import SurfelRegNet
    from surfelcore.train import model_card

    config, net = TrainConfig(**TINY_RUN), SurfelRegNet(small_config())
    card = model_card(config, net, 0, 12.5, {"val_rr": 0.5}, 1)
    assert card["seconds_since_start_or_resume"] == 12.5 and card["validation"] == {"val_rr": 0.5}
    for args, error, words in (
        ((config, net, 0, None, {}, 1), TypeError, "seconds must be a number"),
        ((config, net, 0, -1.0, {}, 1), ValueError, "seconds must be a finite number >= 0"),
        ((config, net, 0, 1.0, {"val_rr": "n/a"}, 1), TypeError, r"val\['val_rr'\] must be"),
        ((config, net, 0, 1.0, [0.5], 1), TypeError, "val must be a dict"),
        ((config, net, -1, 1.0, {}, 1), ValueError, "start must be"),
        ((config, net, 0, 1.0, {}, 0), ValueError, "world must be"),
        ((config.to_dict(), net, 0, 1.0, {}, 1), TypeError, "config must be a TrainConfig"),
        ((config, None, 0, 1.0, {}, 1), TypeError, "model must be a SurfelRegNet"),
    ):
        with pytest.raises(error, match=words):
            model_card(*args)


def test_a_checkpoint_keeping_a_sensors_other_spelling_resumes():
    """Before 0.7.9 a checkpoint kept the sensor as spelled ("HDL-64E"); a config now keeps its
    one name, and the resume check read the two as a change of sensor."""
    from surfelcore.train._loop import _resume_differences

    saved = {**TrainConfig().to_dict(), "sensor": "HDL-64E"}
    assert _resume_differences(saved, TrainConfig(sensor="HDL-64E")) == []
    assert _resume_differences({**saved, "sensor": "hdl32"}, TrainConfig()) == [
        ("sensor", "hdl32", "hdl64")
    ]
