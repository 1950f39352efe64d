"""The training loop: seeded, resumable, optionally data-parallel (torchrun + gloo)."""

from __future__ import annotations

import contextlib
import json
import math
import numbers
import os
import platform
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from .._atomic import atomic_output
from ..eval import rotation_error_deg
from ..surfels._validation import boolean, integer
from ._config import TrainConfig
from ._data import TrainingPairs, cache_root, prefill

__all__ = ["TrainResult", "train", "training_device", "validate"]


@dataclass(frozen=True)
class TrainResult:
    """What a run produced."""

    out_dir: Path
    steps: int
    seconds: float
    final_loss: float
    val_metrics: dict[str, float]
    weights: Path | None
    parameters_digest: str
    """SHA-256 of this process's final weights (equal on every rank of a data-parallel run)."""
    batch_wait_s: float = 0.0
    """Seconds the loop waited for its batches (:func:`step_batches`' ``stats``): their whole
    preparation without prefetching, what the device did not hide with it."""
    start_step: int = 0
    """The step the run resumed from (0: a new run). Equal to ``steps``: the checkpoint was
    already there, nothing was trained and nothing in ``out_dir`` was rewritten."""


def parameters_digest(model: torch.nn.Module) -> str:
    import hashlib

    h = hashlib.sha256()
    for name, value in sorted(model.state_dict().items()):
        h.update(name.encode())
        h.update(value.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def _world() -> tuple[int, int]:
    """(rank, world size); torchrun sets WORLD_SIZE, a plain call is a world of one."""
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        if not dist.is_initialized():
            dist.init_process_group("gloo")
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def training_device(config: TrainConfig, world: int = 1) -> torch.device:
    """The torch device ``config.device`` names, once this process can use it.

    Raises
    ------
    ValueError
        The device is CUDA and this torch has no CUDA device (the CPU build, or no GPU), its
        index is out of range, or the run is data-parallel (gloo reduces CPU tensors only).
    """
    # By name: "cpu" was "'str' object has no attribute 'device'", and world 0, -3 or 2.5
    # were taken (2.5 > 1: refused as data-parallel only on CUDA).
    if not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    world = integer(world, "world", 1, 1 << 20)
    device = torch.device(config.device)
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ValueError(
                f"TrainConfig.device is {config.device!r} but torch {torch.__version__} sees "
                "no CUDA device"
            )
        if device.index is not None and device.index >= count:
            raise ValueError(
                f"TrainConfig.device is {config.device!r} but torch sees {count} CUDA device(s)"
            )
        if world > 1:
            raise ValueError(
                "TrainConfig.device must be 'cpu' in a data-parallel run (torchrun + gloo)"
            )
    return device


def _lr_factor(step: int, config: TrainConfig) -> float:
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
    return 0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def _batch(
    pairs: TrainingPairs,
    indices: list[int],
    rng: np.random.Generator,
    num_points: int,
    augment: bool = True,
    device: torch.device | None = None,
):  # noqa: ANN202
    from ..nn import SurfelBatch

    items = [pairs.augmented(i, rng, num_points, augment) for i in indices]
    # augmented() samples with the core's farthest-point sampler, so each cloud already is in
    # farthest-point order from its first surfel: re-deriving the order in torch (what
    # ordered=False does) returned it unchanged on every sample checked and took ~90 % of a
    # batch's preparation (~0.85 of 0.95 s for 8 pairs on the 2-core VM).
    src, tgt = (
        SurfelBatch.from_surfels(
            [item[side] for item in items], num_points=num_points, ordered=True, device=device
        )
        for side in (0, 1)
    )
    T = torch.as_tensor(np.stack([T for _, _, T in items]), dtype=torch.float32, device=device)
    return src, tgt, T


def step_batches(
    pairs: TrainingPairs,
    config: TrainConfig,
    steps: range,
    num_points: int,
    device: torch.device,
    *,
    rank: int = 0,
    prefetch: int | None = None,
    stats: dict[str, float] | None = None,
) -> Iterator[tuple[int, tuple[Any, Any, torch.Tensor]]]:
    """(step, (source batch, target batch, poses)) for every step of ``steps``.

    Step ``s`` draws ``config.batch_size`` pairs and their augmentation from a generator seeded
    by (seed, rank, s), so a resumed run sees exactly the pairs the uninterrupted run would
    have. ``prefetch`` batches (default: none on the CPU, :func:`prefetch_depth` elsewhere) are
    built ahead in as many background threads while the caller trains on this one:
    augmentation and sampling are CPU work (~30 ms a pair on the 2-core VM, ~0.2 s a batch of
    8), which a GPU step of a few tenths of a second would otherwise wait for; the core's sampler
    releases the GIL. The batches are the same for every ``prefetch`` (tested). On the CPU
    torch's threads already use every core: a fine-tune of 4 pairs a step took 3.9-4.6 s a step
    without and 3.9-4.4 s with one batch ahead on the 2-core VM, the same weights.
    ``stats["wait_s"]`` (when given) adds up the seconds the caller waited for its batches.
    """
    if prefetch is None:
        depth = prefetch_depth(device)
    else:  # True / False: one batch ahead or none, as before counts were taken
        depth = integer(int(prefetch) if isinstance(prefetch, bool) else prefetch, "prefetch", 0)

    def make(step: int) -> tuple[Any, Any, torch.Tensor]:
        rng = np.random.default_rng([config.seed, rank, step])
        indices = [int(i) for i in rng.integers(len(pairs), size=config.batch_size)]
        return _batch(pairs, indices, rng, num_points, device=device)

    waited = stats if stats is not None else {}
    waited.setdefault("wait_s", 0.0)

    def wait(get: Callable[[], Any]) -> Any:
        t0 = time.perf_counter()
        value = get()
        waited["wait_s"] += time.perf_counter() - t0
        return value

    if depth == 0:
        for step in steps:
            yield step, wait(lambda s=step: make(s))
        return
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    # Leaving early (a time limit, an error) cancels what has not started and waits for the
    # batches in flight (at most `depth`).
    with ThreadPoolExecutor(depth, thread_name_prefix="surfelcore-batch") as pool:
        ahead = deque(pool.submit(make, step) for step in steps[:depth])
        try:
            for i, step in enumerate(steps):
                batch = wait(ahead.popleft().result)
                if i + depth < len(steps):
                    ahead.append(pool.submit(make, steps[i + depth]))
                yield step, batch
        finally:
            for future in ahead:
                future.cancel()


def prefetch_depth(device: torch.device, processes: int = 1, cores: int | None = None) -> int:
    """Batches :func:`step_batches` builds ahead by default: none on the CPU (torch's threads
    use every core there), elsewhere a quarter of each of ``processes`` training processes' share
    of the cores, 1 to 4 (the rest stay with the processes themselves and their validation)."""
    if device.type == "cpu":
        return 0
    cores = (os.cpu_count() or 1) if cores is None else cores
    return max(1, min(4, cores // (4 * max(1, processes))))


def validate(model, pairs: TrainingPairs, config: TrainConfig) -> dict[str, float]:  # noqa: ANN001
    """Network-only RE/TE/RR on the validation pairs, each under a fixed random rotation; the
    model is left in the mode it came in."""
    from ..nn import SurfelRegNet

    # By name: None or a dict was an AttributeError inside, no pairs all-NaN metrics with
    # NumPy's "Mean of empty slice" RuntimeWarning.
    if not isinstance(model, SurfelRegNet):
        raise TypeError(f"model must be a SurfelRegNet, got {type(model).__name__}")
    if not isinstance(pairs, TrainingPairs):
        raise TypeError(f"pairs must be TrainingPairs, got {type(pairs).__name__}")
    if not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    if len(pairs) == 0:
        raise ValueError("pairs is empty: validation needs at least one pair")
    was_training = model.training
    model.eval()
    re, te = [], []
    num_points = model.config.num_points
    for i in range(len(pairs)):
        rng = np.random.default_rng([config.seed, 0x5A1, i])  # the same draws every validation
        src, tgt, T = pairs.augmented(i, rng, num_points, augment=False)
        pred = model.predict(src, tgt, top_k=1)
        re.append(rotation_error_deg(pred.transformation[:3, :3], T[:3, :3]))
        te.append(float(np.linalg.norm(pred.transformation[:3, 3] - T[:3, 3])))
    model.train(was_training)  # train mode set unconditionally put an eval model in training
    re_a, te_a = np.array(re), np.array(te)
    return {
        "val_re_median_deg": float(np.median(re_a)),
        "val_te_median_cm": float(np.median(te_a) * 100),
        "val_rr": float(np.mean((re_a < 5.0) & (te_a < 0.6))),
        "val_rot_within_30deg": float(np.mean(re_a < 30.0)),
    }


def _save_checkpoint(path: Path, model, optimizer, step: int, config: TrainConfig) -> None:  # noqa: ANN001
    with atomic_output(path) as tmp:
        torch.save(
            {
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "step": step,
                "config": json.dumps(config.to_dict()),
            },
            tmp,
        )


def _keep_metrics(path: Path, step: int) -> None:
    """Cut ``path`` (a run's metrics.jsonl) back to its records of steps <= ``step``: records
    were appended to whatever the folder held, so a run started over (resume=False, another
    seed) followed the first run's records, and a resume repeated the steps logged after its
    checkpoint. Half a line (a run killed while writing it) goes too."""
    if not path.is_file():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if isinstance(record, dict) and isinstance(record.get("step"), int):
            if record["step"] <= step:
                kept.append(line + "\n")
    with atomic_output(path) as tmp:
        tmp.write_text("".join(kept))


def _outputs_are(out: Path, model, steps: int) -> bool:  # noqa: ANN001
    """Whether ``out`` holds ``model``'s exported weights and the card written with them, at
    ``steps``. A run stopped after its last checkpoint but before (or while) writing them kept
    the files of the run it resumed (fewer steps), or half a file, which a rerun took as this
    run's ("nothing to train")."""
    from ..nn._checkpoint import load_model, metadata_path

    weights = out / "surfelregnet.pt"
    try:
        exported = load_model(weights)  # checked against its .json's SHA-256: no half file
        sidecar = json.loads(metadata_path(weights).read_text())["metadata"]
        card = json.loads((out / "model_card.json").read_text())  # written last
    except (OSError, ValueError, KeyError, TypeError):
        return False
    if card != sidecar or not isinstance(card, dict) or card.get("steps") != steps:
        return False
    return parameters_digest(exported) == parameters_digest(model)


def _initial_weights(name: str, model):  # noqa: ANN001, ANN202 (SurfelRegNet in, out)
    from ..nn._checkpoint import load_model

    start = load_model(None if name == "bundled" else name)
    if start.config.digest() != model.config.digest():
        raise ValueError(
            f"init_weights {name!r} were trained for another architecture than TrainConfig.model"
        )
    return start


# Fields a resumed run may change: where and how fast it runs (TrainConfig's placement fields),
# the step budget (resuming with more steps is how a run is extended) and how often it logs,
# validates and saves (none of which changes its weights). Any other field would make the
# checkpoint's weights those of another run than the config (and the model card) describe.
_RESUMABLE_FIELDS = frozenset(
    {"out_dir", "cache_dir", "device", "threads", "cache_workers", "steps"}
    | {"val_every", "checkpoint_every", "log_every"}
)


def _resume_differences(saved: dict[str, Any], config: TrainConfig) -> list[tuple[str, Any, Any]]:
    """(field, checkpoint's value, ``config``'s value) of every field a resume may not change
    that differs from the checkpoint's (``saved``); a field the checkpoint predates counts as
    its default (and the message shows that default, the value compared)."""
    from ..sim import get_sensor

    defaults = TrainConfig().to_dict()
    differ = []
    for name, value in config.to_dict().items():
        before = saved.get(name, defaults[name])
        if name == "sensor":
            # A checkpoint before 0.7.9 kept the sensor as spelled ("HDL-64E"), a config now
            # keeps its one name ("hdl64"): the same sensor, not a change
            with contextlib.suppress(TypeError, ValueError):
                before = get_sensor(before).name
        if name not in _RESUMABLE_FIELDS and before != value:
            differ.append((name, before, value))
    return differ


def _resume_checkpoint(path: Path) -> tuple[dict, dict]:
    """The resume checkpoint a run left in its out_dir and its parsed config, or ValueError
    naming it (a corrupt file raised torch's unpickling error, which named no file and advised
    weights_only=False)."""

    def not_ours(why: str) -> ValueError:
        return ValueError(
            f"{path} is not a checkpoint this trainer wrote ({why}); move it away or use a new "
            "out_dir (resume=False starts over)"
        )

    # Each cause named by this code, or by the exception's type: a KeyError raised inside
    # torch.load for some corrupt files carried a bare number as its message.
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise not_ours(type(exc).__name__) from None
    if not isinstance(ckpt, dict):
        raise not_ours(f"a {type(ckpt).__name__}, not a dict")
    missing = {"config", "step", "model", "optimizer"} - set(ckpt)
    if missing:
        raise not_ours(f"no {', '.join(sorted(missing))}")
    try:
        saved = json.loads(ckpt["config"])
        int(ckpt["step"])
    except Exception as exc:
        raise not_ours(f"config or step unreadable: {type(exc).__name__}") from None
    return ckpt, saved


def train(config: TrainConfig, *, resume: bool = True, progress: bool = True) -> TrainResult:
    """Train :class:`surfelcore.nn.SurfelRegNet` as ``config`` says; resume from ``out_dir``.

    Each step draws ``batch_size`` pairs per process from a generator seeded by
    (seed, rank, step), so a resumed run sees exactly the pairs the uninterrupted run would have.
    Under ``torchrun`` the model is wrapped in DistributedDataParallel (gloo, CPU); rank 0 writes
    checkpoints, metrics and the model card. The network trains on ``config.device``
    (:func:`training_device`).

    A resume (``resume=True`` and ``out_dir/checkpoint.pt``) may change only ``steps`` (to go
    on), ``val_every``, ``checkpoint_every``, ``log_every`` and the placement fields
    (``out_dir``, ``cache_dir``, ``device``, ``threads``, ``cache_workers``); any other
    difference from the checkpoint's config is a ValueError naming the fields, as is a
    checkpoint past ``steps``. A checkpoint already at ``steps`` trains nothing and rewrites
    nothing (``TrainResult.start_step == steps``) once the folder holds its weights and card.
    ``metrics.jsonl`` keeps only the records of the steps up to the one the run starts from. A
    step whose gradient is not finite is not taken (counted: the records' ``skipped``, the
    card's ``skipped_steps``).
    """
    from tqdm import tqdm

    from ..nn import ModelConfig, RegistrationLoss, SurfelRegNet
    from ..nn._checkpoint import save_model

    if not isinstance(config, TrainConfig):  # a dict: "no attribute 'correspondence_head'"
        raise TypeError(
            f"config must be a TrainConfig (see load_config), got {type(config).__name__}"
        )
    # A truthy string (a checkpoint's path, even) resumed from out_dir's checkpoint, or
    # trained from scratch when there was none; None started over.
    resume, progress = boolean(resume, "resume"), boolean(progress, "progress")
    if config.correspondence_head:
        # This loop's loss is the global heads' (rotation cell + pose of one hypothesis): it
        # would run, and train the correspondence head with the wrong objective.
        raise ValueError(
            "TrainConfig.model.head='correspondence' trains with "
            "surfelcore.train._corr.train_correspondence (what `surfelcore train` runs for it); "
            "train() trains the global heads"
        )
    rank, world = _world()
    device = training_device(config, world)
    torch.set_num_threads(config.threads)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)  # identical initial weights on every rank
    model = SurfelRegNet(ModelConfig.from_dict(config.model) if config.model else None)
    model.to(device)  # before the optimiser, which holds these parameters
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    loss_fn = RegistrationLoss(
        delta=config.huber_delta,
        rotation_weight=config.rotation_weight,
        point_loss=config.point_loss,
        residual_weight=config.residual_weight,
    )
    ckpt_path = out / "checkpoint.pt"
    start = 0
    if resume and ckpt_path.is_file():
        ckpt, saved = _resume_checkpoint(ckpt_path)
        differ = _resume_differences(saved, config)
        if differ:
            # The weights would be the checkpoint's run's, the card and digest this config's.
            shown = ", ".join(f"{k} {before!r} -> {now!r}" for k, before, now in differ)
            raise ValueError(
                f"{ckpt_path} was trained with another TrainConfig ({shown}); resuming may "
                "change only steps, the log/val/checkpoint intervals and where the run runs: "
                "use a new out_dir, or resume=False (--no-resume) to start over"
            )
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        start = int(ckpt["step"])
        if start > config.steps:
            raise ValueError(
                f"{ckpt_path} is at step {start}, past TrainConfig.steps {config.steps}; give "
                f"steps >= {start} or a new out_dir"
            )
        if start == config.steps and _outputs_are(out, model, start):
            # Nothing to train: the run's files stay as they are (its card, its validation).
            # Without them, or with another run's (a run stopped after its last checkpoint)
            # they are written.
            return TrainResult(
                out,
                config.steps,
                0.0,
                float("nan"),
                {},
                out / "surfelregnet.pt",
                parameters_digest(model),
                start_step=start,
            )
    elif config.init_weights is not None:
        model.load_state_dict(_initial_weights(config.init_weights, model).state_dict())
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    cache = cache_root(config, out)
    train_pairs = TrainingPairs(config, "train", cache)
    val_pairs = TrainingPairs(config, "val", cache) if rank == 0 else None
    if rank == 0:
        prefill([train_pairs, val_pairs], config, progress)
    if world > 1:
        dist.barrier()  # every rank then finds the prefilled cache
    num_points = model.config.num_points
    metrics_file = out / "metrics.jsonl"
    if rank == 0:
        _keep_metrics(metrics_file, start)
    t0 = time.perf_counter()
    last_loss = float("nan")
    skipped = 0
    val: dict[str, float] = {}
    bar = tqdm(
        initial=start,
        total=config.steps,
        disable=not progress or rank != 0,
        desc="train",
    )
    model.train()
    waited: dict[str, float] = {}
    batches = step_batches(
        train_pairs,
        config,
        range(start, config.steps),
        num_points,
        device,
        rank=rank,
        prefetch=prefetch_depth(device, processes=world),
        stats=waited,
    )
    for step, (src, tgt, T) in batches:
        bar.update(1)
        for group in optimizer.param_groups:
            group["lr"] = config.lr * _lr_factor(step, config)
        output = net(src, tgt, rotation_index=None)
        loss = loss_fn(output, src, tgt, T)
        optimizer.zero_grad(set_to_none=True)
        loss.total.backward()
        norm = torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        # A non-finite loss or gradient (the norm of the gradients DDP averaged: every rank
        # skips alike) is not stepped: its NaN went into every weight, and the loop went on,
        # checkpointed them (what a resume loaded) and failed in the next validation.
        if torch.isfinite(norm):
            optimizer.step()
        else:
            skipped += 1
        last_loss = float(loss.total.detach())
        done = step + 1
        if rank == 0:
            point, ce = float(loss.point.detach()), float(loss.rotation.detach())
            residual = float(loss.residual.detach())
            bar.set_postfix(loss=f"{last_loss:.3f}", point=f"{point:.3f}", ce=f"{ce:.2f}")
            record: dict[str, Any] = {}
            if done % config.log_every == 0 or done == config.steps:
                record = {
                    "step": done,
                    "loss": last_loss,
                    "point": point,
                    "ce": ce,
                    "residual": residual,
                    "lr": optimizer.param_groups[0]["lr"],
                    "seconds": time.perf_counter() - t0,
                    "skipped": skipped,
                }
            if done % config.val_every == 0 or done == config.steps:
                val = validate(model, val_pairs, config)
                record.update({"step": done, **val})
                bar.write(f"step {done}: " + ", ".join(f"{k} {v:.3g}" for k, v in val.items()))
            if record:
                with metrics_file.open("a") as f:
                    f.write(json.dumps(record) + "\n")
            if done % config.checkpoint_every == 0 or done == config.steps:
                _save_checkpoint(ckpt_path, model, optimizer, done, config)
    bar.close()
    seconds = time.perf_counter() - t0
    weights = None
    if rank == 0:
        if not val:  # no step ran (the outputs of a finished run were missing): validate now
            val = validate(model, val_pairs, config)
        card = model_card(config, model, start, seconds, val, world, skipped=skipped)
        weights = save_model(model, out / "surfelregnet.pt", metadata=card)
        # model_card.json last: with the weights' metadata it says the outputs are complete.
        (out / "model_card.md").write_text(_card_markdown(card), encoding="utf-8")
        (out / "model_card.json").write_text(json.dumps(card, indent=2))
    if world > 1:
        dist.barrier()
    return TrainResult(
        out,
        config.steps,
        seconds,
        last_loss,
        val,
        weights,
        parameters_digest(model),
        waited.get("wait_s", 0.0),
        start_step=start,
    )


def device_name(device: torch.device) -> str:
    """The device as a model card records it: its type, and a CUDA device's index and name."""
    if device.type != "cuda":
        return device.type
    return f"{device} ({torch.cuda.get_device_name(device)})"


def model_card(
    config: TrainConfig,
    model,
    start: int,
    seconds: float,  # noqa: ANN001
    val: dict[str, float],
    world: int,
    *,
    skipped: int = 0,
) -> dict[str, Any]:
    """Training facts stored beside the weights (``skipped``: steps since the start or resume
    whose gradient was not finite, not stepped)."""
    from ..nn import SurfelRegNet
    from ..surfels._validation import number_in

    # Named here: seconds=None was round()'s "NoneType doesn't define __round__", a validation
    # value of "n/a" the markdown card's "Unknown format code 'g'".
    if not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    if not isinstance(model, SurfelRegNet):
        raise TypeError(f"model must be a SurfelRegNet, got {type(model).__name__}")
    start, world = integer(start, "start", 0, 2**62), integer(world, "world", 1, 1 << 20)
    skipped = integer(skipped, "skipped", 0, 2**62)
    seconds = number_in(seconds, "seconds", 0.0)
    if not isinstance(val, dict):
        raise TypeError(f"val must be a dict of validation figures, got {type(val).__name__}")
    for key, value in val.items():
        if not isinstance(key, str):
            raise TypeError(f"val's keys must be str, got {key!r}")
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise TypeError(f"val[{key!r}] must be a number, got {type(value).__name__}")
    return {
        "model": "surfelcore.nn.SurfelRegNet",
        "parameters": sum(p.numel() for p in model.parameters()),
        "model_config_digest": model.config.digest(),
        "train_config_digest": config.digest(),
        "train_config": config.to_dict(),
        "data": (
            f"KITTI train split at {config.kitti_root}"
            if config.kitti_root
            else f"{config.train_pairs} simulated {config.sensor} pairs (surfelcore.data."
            f"SimKittiPairs 'train' seeds), augmented: source rotation <= "
            f"{config.max_rotation_deg} deg, translation <= {config.max_translation} m, "
            f"target rotation {'uniform' if config.rotate_target else 'none'}, dropout "
            f"{config.dropout}, range noise {config.range_noise} m, crop {config.crop_prob}"
        ),
        "steps": config.steps,
        "resumed_from_step": start,
        "initialised_from": config.init_weights,
        "processes": world,
        "seconds_since_start_or_resume": round(seconds, 1),
        "machine": f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
        f"torch {torch.__version__}, {config.threads} threads per process",
        "device": device_name(next(model.parameters()).device),
        "validation": val,
        "skipped_steps": skipped,
    }


def _card_markdown(card: dict[str, Any]) -> str:
    lines = ["# SurfelRegNet model card", ""]
    for key in (
        "model",
        "parameters",
        "data",
        "steps",
        "initialised_from",
        "processes",
        "machine",
        "device",
        "seconds_since_start_or_resume",
        "model_config_digest",
        "train_config_digest",
    ):
        lines.append(f"- **{key}**: {card[key]}")
    lines += ["", "## Validation (network only, no refinement)", ""]
    lines += [f"- {k}: {v:.4g}" for k, v in card["validation"].items()]
    return "\n".join(lines) + "\n"
