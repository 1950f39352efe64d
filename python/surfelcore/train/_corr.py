"""Training of the correspondence head (``ModelConfig(head="correspondence")``) on simulated pairs.

The same data as :func:`surfelcore.train.train` (cached simulated surfels, both clouds rotated
uniformly, dropout, crops, range noise) and the same validation (network alone, fixed draws);
the loss is :class:`surfelcore.nn.CorrespondenceLoss`.

Run: ``python -m surfelcore.train._corr configs/train-corr.toml [--minutes M] [--out-dir D]``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import torch

from ._config import TrainConfig, add_run_arguments, config_from_arguments
from ._data import TrainingPairs, cache_root, prefill
from ._loop import (
    TrainResult,
    _initial_weights,
    _keep_metrics,
    _lr_factor,
    device_name,
    parameters_digest,
    step_batches,
    training_device,
    validate,
)

__all__ = ["correspondence_model_config", "train_correspondence"]


def correspondence_model_config(config: TrainConfig):  # noqa: ANN201 (a ModelConfig)
    """``config.model`` with ``head="correspondence"`` (the only head this loop trains)."""
    from ..nn import ModelConfig

    return ModelConfig.from_dict({**config.model, "head": "correspondence"})


def train_correspondence(
    config: TrainConfig,
    *,
    loss_weights: dict[str, float] | None = None,
    time_limit_s: float | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train a correspondence-head :class:`surfelcore.nn.SurfelRegNet` (single process).

    Parameters
    ----------
    config : TrainConfig
        Data, optimiser and schedule; ``config.model`` gives the architecture (its ``head`` is
        forced to "correspondence"); ``huber_delta`` is the pose loss' threshold.
    loss_weights : dict, optional
        Keyword arguments of :class:`surfelcore.nn.CorrespondenceLoss` (weights, radii).
    time_limit_s : float, optional
        Stop (and validate, save) after this many seconds of training, even before
        ``config.steps``.
    progress : bool
        Print one line per ``log_every`` steps.

    Returns
    -------
    TrainResult
    """
    from collections.abc import Mapping

    from ..nn import CorrespondenceLoss, SurfelRegNet, save_model
    from ..surfels._validation import boolean, number_in

    device = training_device(config)
    # Before any work, by name: time_limit_s="5" was an unnamed TypeError once the pairs were
    # built, loss_weights=[1] "'list' object is not a mapping".
    if time_limit_s is not None:
        time_limit_s = number_in(time_limit_s, "time_limit_s", 0.0, low_included=False)
    if loss_weights is not None and not isinstance(loss_weights, Mapping):
        raise TypeError(
            f"loss_weights must be a dict of CorrespondenceLoss arguments, got "
            f"{type(loss_weights).__name__}"
        )
    progress = boolean(progress, "progress")
    torch.set_num_threads(config.threads)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    model = SurfelRegNet(correspondence_model_config(config))
    if config.init_weights is not None:  # fine-tune (same architecture, checked)
        model.load_state_dict(_initial_weights(config.init_weights, model).state_dict())
    model.to(device)  # before the optimiser, which holds these parameters
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    loss_fn = CorrespondenceLoss(**{"delta": config.huber_delta, **(loss_weights or {})})
    cache = cache_root(config, out)
    train_pairs = TrainingPairs(config, "train", cache)
    val_pairs = TrainingPairs(config, "val", cache)
    prefill([train_pairs, val_pairs], config, progress)
    num_points = model.config.num_points
    metrics_file = out / "metrics.jsonl"
    # This loop always starts afresh: appended, its records followed the folder's last run's
    # (what `surfelcore train --no-resume` there did).
    _keep_metrics(metrics_file, 0)
    t0 = time.perf_counter()
    last = float("nan")
    skipped = 0
    done = 0
    model.train()
    waited: dict[str, float] = {}
    batches = step_batches(
        train_pairs, config, range(config.steps), num_points, device, stats=waited
    )
    for step, (src, tgt, T) in batches:
        if time_limit_s is not None and time.perf_counter() - t0 > time_limit_s:
            break
        for group in optimizer.param_groups:
            group["lr"] = config.lr * _lr_factor(step, config)
        output = model.correspond(src, tgt)
        loss = loss_fn(model.head, output, T)
        optimizer.zero_grad(set_to_none=True)
        loss.total.backward()
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        if not torch.isfinite(loss.total) or not all(torch.isfinite(g).all() for g in grads):
            skipped += 1  # a degenerate pair (e.g. no overlap left after a crop): skip it
            continue
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        last = float(loss.total.detach())
        done = step + 1
        if done % config.log_every == 0:
            record: dict[str, Any] = {
                "step": done,
                "loss": last,
                "descriptor": float(loss.descriptor.detach()),
                "rotation": float(loss.rotation.detach()),
                "residual": float(loss.residual.detach()),
                "pose": float(loss.pose.detach()),
                "positives": loss.positives,
                "lr": optimizer.param_groups[0]["lr"],
                "seconds": time.perf_counter() - t0,
                "batch_wait_s": waited["wait_s"],
                "skipped": skipped,
            }
            with metrics_file.open("a") as f:
                f.write(json.dumps(record) + "\n")
            if progress:
                print(" ".join(f"{k} {v:.4g}" for k, v in record.items()), flush=True)
        if done % config.val_every == 0:
            val = validate(model, val_pairs, config)
            with metrics_file.open("a") as f:
                f.write(json.dumps({"step": done, **val}) + "\n")
            if progress:
                print(f"step {done} validation: {val}", flush=True)
    seconds = time.perf_counter() - t0
    val = validate(model, val_pairs, config)
    with metrics_file.open("a") as f:
        f.write(json.dumps({"step": done, "final": True, **val}) + "\n")
    card = {
        "model": "surfelcore.nn.SurfelRegNet (head='correspondence')",
        "parameters": sum(p.numel() for p in model.parameters()),
        "model_config_digest": model.config.digest(),
        "train_config": config.to_dict(),
        "initialised_from": config.init_weights,
        # What the loss really used (TrainConfig's rotation/residual weights belong to the
        # global head's RegistrationLoss and are not read here).
        "loss": {
            "descriptor_weight": loss_fn.weights[0],
            "rotation_weight": loss_fn.weights[1],
            "residual_weight": loss_fn.weights[2],
            "pose_weight": loss_fn.weights[3],
            "positive_ratio": loss_fn.positive_ratio,
            "negative_ratio": loss_fn.negative_ratio,
            "rotation_sigma": loss_fn.rotation_sigma,
            "delta": loss_fn.delta,
        },
        "steps": done,
        "skipped_steps": skipped,
        "seconds": round(seconds, 1),
        "batch_wait_s": round(waited["wait_s"], 1),
        "threads": config.threads,
        "device": device_name(device),
        "validation": val,
    }
    weights = save_model(model, out / "surfelregnet-corr.pt", metadata=card)
    (out / "model_card.json").write_text(json.dumps(card, indent=2))
    return TrainResult(
        out, done, seconds, last, val, weights, parameters_digest(model), waited["wait_s"]
    )


def main(argv: list[str] | None = None) -> int:
    """``python -m surfelcore.train._corr CONFIG [--minutes M]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(parser)
    parser.add_argument("--minutes", type=float, default=None, help="wall-clock training limit")
    args = parser.parse_args(argv)
    config = config_from_arguments(args)
    limit = None if args.minutes is None else args.minutes * 60.0
    result = train_correspondence(config, time_limit_s=limit)
    print(
        json.dumps(
            {"steps": result.steps, "seconds": round(result.seconds, 1), **result.val_metrics}
        )
    )
    return 0 if math.isfinite(result.final_loss) else 1


if __name__ == "__main__":
    raise SystemExit(main())
