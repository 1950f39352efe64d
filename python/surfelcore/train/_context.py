"""Training of the descriptor context (``ModelConfig.corr_context_layers``) on a frozen encoder.

The context (:class:`surfelcore.nn.GeometricContext`) only changes the descriptors that are
matched, so it trains on cached encoder features: each simulated train pair is augmented
``augmentations`` times (the augmentation of :func:`surfelcore.train.train`), its two clouds
run once through the frozen encoder and the head's fusion, and the context, the descriptor MLP
and the match temperature then train on the descriptor dual-softmax loss of
:class:`surfelcore.nn.CorrespondenceLoss` (~0.15 s a step of 4 pairs on one thread, instead of
~1.4 s through the encoder). Everything else keeps the initial weights bit for bit.

Run: ``python -m surfelcore.train._context configs/train-context-v3.toml [--out-dir D]``.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ._config import TrainConfig, add_run_arguments, config_from_arguments
from ._data import TrainingPairs, cache_root, prefill
from ._loop import _batch, device_name, parameters_digest, training_device

__all__ = ["cached_context_features", "context_descriptor_loss", "train_context"]


def _initial_model(name: str | None):  # noqa: ANN202 (a SurfelRegNet)
    from ..nn._checkpoint import BUNDLED_VERSIONS, load_model

    if name is None or name in BUNDLED_VERSIONS:
        return load_model(version=name)
    return load_model(name)


def cached_context_features(
    model,  # noqa: ANN001 (SurfelRegNet)
    pairs: TrainingPairs,
    augmentation: int,
    seed: int,
    cache_file: Path | None = None,
) -> list[tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], torch.Tensor]]:
    """Frozen matching-level features of every train pair under one seeded augmentation.

    Returns one ``(source, target, T)`` per pair; each cloud is a dict of ``pos``, ``nrm``,
    ``w`` (the level's surfels) and ``pooled``: the fused features' mean and max over the 12
    anchors, the input of the descriptor MLP.
    """
    from ..nn._correspondence import anchor_pool

    if cache_file is not None and cache_file.exists():
        return torch.load(cache_file, weights_only=True)
    rows = []
    for i in range(len(pairs)):
        rng = np.random.default_rng([seed + 7, augmentation, i])
        device = next(model.parameters()).device
        src, tgt, T = _batch(pairs, [i], rng, model.config.num_points, device=device)
        src, tgt = model._weighted(src), model._weighted(tgt)
        with torch.no_grad():
            clouds = model.level_features(src, tgt, model.frame(src, tgt))

        def pack(f) -> dict[str, torch.Tensor]:  # noqa: ANN001 (LevelFeatures)
            # Cached on the CPU whatever the device (the cache file is portable).
            return {
                "pos": f.positions[0].cpu().clone(),
                "nrm": f.normals[0].cpu().clone(),
                "w": f.weights[0].cpu().clone(),
                "pooled": anchor_pool(f.features[0]).cpu().clone(),
            }

        rows.append((pack(clouds[0]), pack(clouds[1]), T[0].cpu().clone()))
    if cache_file is not None:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        torch.save(rows, cache_file)
    return rows


def context_descriptor_loss(head, source: dict, target: dict, T: torch.Tensor) -> torch.Tensor:  # noqa: ANN001
    """Dual-softmax NLL of the true matches (CorrespondenceLoss' descriptor term) with context.

    ``source``/``target``: batched dicts of :func:`cached_context_features`; ``T`` (B, 4, 4).
    Returns NaN-free zero when the batch has no positive.
    """
    from ..nn._correspondence_loss import descriptor_targets, dual_softmax_nll
    from ..nn._levels import point_spacing

    ds, dt = head.context(
        (source["pos"], source["nrm"], source["w"], head.describe_pooled(source["pooled"])),
        (target["pos"], target["nrm"], target["w"], head.describe_pooled(target["pooled"])),
        point_spacing(source["pos"], source["w"]),
        point_spacing(target["pos"], target["w"]),
    )
    bi, si, ti, ignore = descriptor_targets(source["pos"], target["pos"], target["w"], T, 0.5, 1.5)
    if len(bi) == 0:
        return ds.sum() * 0.0
    return dual_softmax_nll(head.match_logits(ds, dt), ignore, bi, si, ti)


def train_context(
    config: TrainConfig, *, augmentations: int = 3, progress: bool = True
) -> dict[str, Any]:
    """Train the context of ``config.model`` on top of ``config.init_weights`` (frozen encoder).

    Parameters
    ----------
    config : TrainConfig
        ``init_weights``: a bundled version ("v2") or a checkpoint with the same architecture
        but no context; ``model``: the fields that differ from it (``corr_context_*``);
        ``train_pairs``/``pairs``/``voxel_size``: the simulated train split; ``steps``,
        ``batch_size``, ``lr`` (warm-up ``warmup_steps``, then cosine to 0), ``weight_decay``
        (AdamW), ``grad_clip``, ``seed``, ``threads``.
    augmentations : int
        Augmented copies of each train pair (each a separate encoder pass).
    progress : bool
        Print the mean loss every ``log_every`` steps.

    Returns
    -------
    dict
        The model card (also written to ``out_dir/model_card.json`` beside the checkpoint
        ``out_dir/surfelregnet-context.pt``).
    """
    from ..nn import SurfelRegNet, save_model
    from ..surfels._validation import boolean, integer

    device = training_device(config)
    # Before any work, by name: 0 or -1 was NumPy's "high <= 0" and 1.5 "'float' object cannot
    # be interpreted as an integer", after the pairs were simulated.
    augmentations = integer(augmentations, "augmentations", 1, 1000)
    progress = boolean(progress, "progress")
    torch.set_num_threads(config.threads)
    out = Path(config.out_dir)
    start = _initial_model(config.init_weights).eval()
    model_config = dataclasses.replace(start.config, **config.model)
    if model_config.head != "correspondence":
        # v1's group head was an AttributeError ("no attribute 'level_features'") in the
        # feature pass, after the pairs were simulated
        raise ValueError(
            "train_context trains the context of a correspondence head: init_weights must be "
            f"a correspondence network (v2, v3), got head {model_config.head!r}"
        )
    if not model_config.corr_context_layers:
        raise ValueError("TrainConfig.model must set corr_context_layers >= 1")
    out.mkdir(parents=True, exist_ok=True)
    model = SurfelRegNet(model_config)
    missing, unexpected = model.load_state_dict(start.state_dict(), strict=False)
    if unexpected or not all(k.startswith("head.context.") for k in missing):
        raise ValueError("init_weights must be the same architecture without a context")
    model.eval()
    cache = cache_root(config, out)
    pairs = TrainingPairs(config, "train", cache)
    prefill([pairs], config, progress)
    t0 = time.perf_counter()
    # The features depend on the pairs, the augmentation seed and the frozen weights.
    tag = f"context-{pairs.cache_tag()}-{len(pairs)}-seed{config.seed}-"
    tag += parameters_digest(start)[:12]
    if device.type != "cpu":  # another device's rounding: features of their own
        tag += f"-{device.type}"
    start.to(device)
    rows = [
        r
        for a in range(augmentations)
        for r in cached_context_features(start, pairs, a, config.seed, cache / f"{tag}-aug{a}.pt")
    ]
    feature_seconds = time.perf_counter() - t0

    head = model.head
    torch.manual_seed(config.seed)
    # A fresh context (seeded) whose output map is zero: training starts at init_weights' model.
    head.context = type(head.context)(
        model_config.corr_descriptor,
        model_config.corr_context_layers,
        model_config.corr_context_heads,
        keys=model_config.corr_context_keys or None,
    )
    model.to(device)  # the fresh context too; before the optimiser, which holds its parameters
    trained = [*head.context.parameters(), head.match_log_scale]
    trained += [*head.describe.parameters(), *head.describe2.parameters()]
    frozen = copy.deepcopy({k: v for k, v in model.state_dict().items()})
    optimizer = torch.optim.AdamW(trained, lr=config.lr, weight_decay=config.weight_decay)
    rng = np.random.default_rng(config.seed)
    losses: list[float] = []
    t1 = time.perf_counter()
    for step in range(config.steps):
        warm = min(1.0, (step + 1) / max(1, config.warmup_steps))
        lr = config.lr * warm * 0.5 * (1.0 + math.cos(math.pi * step / config.steps))
        for group in optimizer.param_groups:
            group["lr"] = lr
        idx = rng.integers(len(rows), size=config.batch_size)
        src = {k: torch.stack([rows[i][0][k] for i in idx]).to(device) for k in rows[0][0]}
        tgt = {k: torch.stack([rows[i][1][k] for i in idx]).to(device) for k in rows[0][1]}
        T = torch.stack([rows[i][2] for i in idx]).to(device)
        loss = context_descriptor_loss(head, src, tgt, T)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trained, config.grad_clip)
        optimizer.step()
        losses.append(float(loss.detach()))
        if progress and (step + 1) % config.log_every == 0:
            mean = float(np.mean(losses[-config.log_every :]))
            print(f"step {step + 1} loss {mean:.4f} seconds {time.perf_counter() - t1:.0f}")
    seconds = time.perf_counter() - t1
    # Nothing outside the context, the descriptor MLP and the match scale moved.
    changed = {
        k for k, v in model.state_dict().items() if k in frozen and not torch.equal(v, frozen[k])
    }
    allowed = ("head.context.", "head.describe.", "head.describe2.", "head.match_log_scale")
    assert all(k.startswith(allowed) for k in changed), sorted(changed)
    card = {
        "model": "surfelcore.nn.SurfelRegNet (head='correspondence', descriptor context)",
        "parameters": sum(p.numel() for p in model.parameters()),
        "model_config_digest": model.config.digest(),
        "initialised_from": config.init_weights,
        "train_config": config.to_dict(),
        "augmentations": augmentations,
        "samples": len(rows),
        "steps": config.steps,
        "feature_seconds": round(feature_seconds, 1),
        "seconds": round(seconds, 1),
        "threads": config.threads,
        "device": device_name(device),
        "final_loss_mean_last_log": float(np.mean(losses[-config.log_every :])),
    }
    save_model(model.eval(), out / "surfelregnet-context.pt", metadata=card)
    (out / "model_card.json").write_text(json.dumps(card, indent=2))
    return card


def main(argv: list[str] | None = None) -> int:
    """``python -m surfelcore.train._context CONFIG [--out-dir D] [--augmentations A]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(parser)
    parser.add_argument("--augmentations", type=int, default=3)
    args = parser.parse_args(argv)
    config = config_from_arguments(args)
    card = train_context(config, augmentations=args.augmentations)
    print(json.dumps({k: card[k] for k in ("steps", "seconds", "final_loss_mean_last_log")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
