"""save_model / load_model: round trip, bundled weights, and clear errors for bad files."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

import surfelcore
from surfelcore.nn import LayerConfig, ModelConfig, SurfelBatch, SurfelRegNet
from surfelcore.nn._checkpoint import bundled_weights_name, load_model, save_model


def small_net() -> SurfelRegNet:
    cfg = ModelConfig(
        num_points=32,
        layers=(LayerConfig(8, 2, 0.4, 8),),
        descriptor_channels=16,
        attention_channels=16,
        head_hidden=8,
    )
    net = SurfelRegNet(cfg)
    with torch.no_grad():
        net.head.out.weight.normal_()  # something a fresh model would not reproduce
    return net


def test_save_load_round_trip(tmp_path, dtype):
    net = small_net()
    path = save_model(net, tmp_path / "ckpt" / "mine.pth", {"steps": 10, "data": "toy"})
    assert path.suffix == ".pt" and path.is_file()
    info = json.loads(path.with_suffix(".json").read_text())
    assert info["config"] == net.config.to_dict() and info["metadata"] == {
        "steps": 10,
        "data": "toy",
    }
    assert info["config_digest"] == net.config.digest() and len(info["weights_sha256"]) == 64
    loaded = load_model(path)
    assert loaded.config == net.config and not loaded.training
    x = torch.randn(1, 32, 3, dtype=torch.float32)
    n = torch.nn.functional.normalize(torch.randn(1, 32, 3, dtype=torch.float32), dim=-1)
    batch = SurfelBatch(x, n, torch.ones(1, 32, dtype=torch.float32))
    net, loaded = net.float().eval(), loaded.float()
    with torch.no_grad():
        a, b = net(batch, batch, top_k=2), loaded(batch, batch, top_k=2)
    torch.testing.assert_close(a.transformation, b.transformation, rtol=0, atol=0)
    # The public lazy export is the same function.
    assert surfelcore.load_model is load_model


def test_missing_bundled_weights_say_so(monkeypatch):
    import surfelcore.nn._checkpoint as io

    monkeypatch.setattr(
        io, "bundled_weights_name", lambda version=None: "surfelregnet-v0-missing.pt"
    )
    with pytest.raises(FileNotFoundError, match="has no bundled registration weights"):
        load_model()
    assert bundled_weights_name() == f"surfelregnet-{io.WEIGHTS_VERSION}.pt"


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.pt"):
        load_model(tmp_path / "nothere.pt")
    with pytest.raises(ValueError, match="is not a file"):
        load_model(tmp_path)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(ValueError, match="junk.pt"):
        load_model(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ValueError, match="not a surfelcore checkpoint"):
        load_model(other)
    with pytest.raises(TypeError, match="path"):
        load_model(3)  # type: ignore[arg-type]


def test_tampered_checkpoint_is_rejected(tmp_path):
    net = small_net()
    path = save_model(net, tmp_path / "a.pt")
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="a.pt"):
        load_model(path)
    # Weights that do not fit the stored config.
    path = save_model(net, tmp_path / "b.pt")
    ckpt = torch.load(path, weights_only=True)
    ckpt["state_dict"].pop(next(iter(ckpt["state_dict"])))
    torch.save(ckpt, path)
    path.with_suffix(".json").unlink()
    with pytest.raises(ValueError, match="verify=False"):  # no .json: unverifiable
        load_model(path)
    with pytest.raises(ValueError, match="do not fit"):
        load_model(path, verify=False)


def test_save_rejects_bad_arguments(tmp_path):
    with pytest.raises(TypeError, match="model"):
        save_model(torch.nn.Linear(2, 2), tmp_path / "x.pt")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="metadata"):
        save_model(small_net(), tmp_path / "x.pt", {"bad": object()})
    with pytest.raises(TypeError, match="metadata"):  # NaN is no JSON
        save_model(small_net(), tmp_path / "x.pt", {"loss": float("nan")})
    with pytest.raises(ValueError, match="is a folder"):  # wrote "<folder>.pt" beside it
        save_model(small_net(), tmp_path)
    (tmp_path / "w.pt").mkdir()
    with pytest.raises(ValueError, match="is a folder"):  # torch's "Is a directory" before
        save_model(small_net(), tmp_path / "w")
    with pytest.raises(ValueError, match="must name a file"):
        save_model(small_net(), "")


def test_weights_with_nan_are_refused_when_loaded(tmp_path):
    """A diverged run's weights loaded, and predict returned NaN poses. save_model refuses to
    write them now; a file written some other way is still refused on load."""
    path = save_model(small_net(), tmp_path / "diverged.pt")
    ckpt = torch.load(path, weights_only=True)
    next(iter(ckpt["state_dict"].values())).fill_(float("nan"))
    torch.save(ckpt, path)
    path.with_suffix(".json").unlink()  # its digest no longer matches; verify=False reads the .pt
    with pytest.raises(ValueError, match="weights hold NaN or Inf"):
        load_model(path, verify=False)


def test_save_keeps_dotted_names(tmp_path):
    """ "model.v1" and "model.v2" both became model.pt, the second overwriting the first."""
    net = small_net()
    names = {save_model(net, tmp_path / n).name for n in ("model.v1", "model.v2", "v-0.6.3")}
    assert names == {"model.v1.pt", "model.v2.pt", "v-0.6.3.pt"}
    for name in names:
        loaded = load_model(tmp_path / name)  # each with its own sidecar
        assert loaded.config.digest() == net.config.digest()
    assert save_model(net, tmp_path / "m.PTH").name == "m.pt"


def test_bundled_weights_are_looked_up_as_package_resources(monkeypatch):
    """With a file present under surfelcore/nn/weights/ it is read (here the README, so it fails
    as a checkpoint); no weights are ever put there by the tests."""
    import surfelcore.nn._checkpoint as io

    monkeypatch.setattr(io, "bundled_weights_name", lambda version=None: "README.md")
    with pytest.raises(ValueError, match="README.md"):
        load_model()


@pytest.mark.parametrize("version", ["v1", "v2", "v3"])
def test_bundled_model_config_keeps_the_digest_its_card_records(version):
    """Fields added to ModelConfig after a version shipped (at their defaults) leave its digest
    as the model card recorded it at training time."""
    from importlib.resources import files

    weights = files("surfelcore.nn") / "weights"
    name = bundled_weights_name(version).replace(".pt", ".json")
    info = json.loads((weights / name).read_text())
    card = json.loads((weights / f"model_card-{version}.json").read_text())
    config = load_model(version=version).config
    assert config.digest() == info["config_digest"] == card["model_config_digest"]
    assert ModelConfig.from_dict(info["config"]) == config
    # Inference settings changed after training are recorded with the digest they replaced,
    # and they are all that changed: the weights were trained with the recorded values.
    changed = card.get("inference_settings")
    if changed is not None:
        assert changed == info["metadata"]["inference_settings"]
        trained = dataclasses.replace(
            config, **{k: old for k, (old, new) in changed["fields"].items()}
        )
        assert all(getattr(config, k) == new for k, (_, new) in changed["fields"].items())
        assert trained.digest() == changed["trained_config_digest"]
