"""``surfelcore train`` (and ``python -m surfelcore.train`` for torchrun)."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from .._settings_file import read_table
from ._args import (
    CliError,
    check_settings,
    field_checks,
    file_in_the_way,
    non_negative_int,
    path,
    path_type,
    positive_int,
    same_file,
    seed_int,
)

_log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="a .toml or .json file of TrainConfig fields")
    p.add_argument(
        "--out-dir", dest="out_dir", type=path, help="run folder (checkpoints, metrics, card)"
    )
    p.add_argument("--steps", type=positive_int)
    p.add_argument("--seed", type=seed_int)
    p.add_argument("--train-pairs", dest="train_pairs", type=positive_int)
    # type=path: "" passed the folder check as "." and then searched the current folder
    p.add_argument(
        "--kitti-root", dest="kitti_root", type=path, help="also train on real KITTI pairs"
    )
    p.add_argument("--device", help="torch device of the network: cpu (default), cuda, cuda:N")
    p.add_argument(
        "--cache-workers",
        dest="cache_workers",
        type=non_negative_int,
        help="build every missing cached pair first, in this many processes (0: as steps draw)",
    )
    p.add_argument(
        "--no-resume",
        action="store_true",
        help="ignore an existing checkpoint and start over (the correspondence head cannot "
        "resume: it needs this to train again in a folder that holds a run)",
    )
    p.add_argument("--export", type=path_type, help="copy the final weights + card to this folder")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the registration network (resumable)")
    add_arguments(p)
    p.set_defaults(func=run)


def _read_config(file: Path) -> dict[str, Any]:
    """The TrainConfig fields of a settings file, keys and types checked, naming the file."""
    from surfelcore.train import TrainConfig

    data = check_settings(read_table(file), field_checks(TrainConfig), str(file))
    model = data.get("model")
    if model is not None:
        if not isinstance(model, dict):
            raise TypeError(f"{file}: key 'model' must be a table of ModelConfig fields")
        from surfelcore.nn import ModelConfig  # torch: only when the file sets the model

        check_settings(model, field_checks(ModelConfig), f"{file}: table 'model'")
    return data


def _check_config_paths(data: dict[str, Any], file: Path, kitti_root_given: bool) -> None:
    """The settings file's ``kitti_root`` (unless ``--kitti-root`` overrides it) and
    ``init_weights`` must point somewhere, checked before any work as ``--kitti-root`` is: they
    failed once the run folder was made, as "root: no KITTI sequence ..." and "no checkpoint
    at ...", naming neither the key nor the file."""
    # Strings only: another type is the settings check's error, which names its key.
    paths = {k: v for k, v in data.items() if k in ("kitti_root", "init_weights")}
    paths = {k: v for k, v in paths.items() if isinstance(v, str)}
    if kitti_root_given:
        paths.pop("kitti_root", None)
    for key, value in paths.items():
        # "" is Path("."): the current folder, as --kitti-root "" was before it was refused
        if not value.strip():
            raise CliError(f"{file}: key {key!r} must not be empty (a path)")
    root = paths.get("kitti_root")
    if root is not None and not Path(root).expanduser().is_dir():
        raise CliError(f"{file}: key 'kitti_root' {root!r}: no such folder")
    weights = paths.get("init_weights")
    if weights is not None and weights != "bundled" and not Path(weights).is_file():
        why = "is a folder, not a weights file" if Path(weights).is_dir() else "no such file"
        raise CliError(
            f"{file}: key 'init_weights' {weights!r}: {why} (init_weights: a file written by "
            'surfelcore.save_model, or "bundled")'
        )


def _export_name(correspondence: bool) -> str:
    """File name of the exported weights: that of the bundled weights of the same head (the
    default version for the correspondence head, v1 for the global ones), so the folder can
    stand in for them."""
    from surfelcore.nn._checkpoint import bundled_weights_name

    return bundled_weights_name(None if correspondence else "v1")


# What train_correspondence writes in its out_dir (model_card.json: the global loop's too).
CORRESPONDENCE_RUN_FILES = ("surfelregnet-corr.pt", "model_card.json", "metrics.jsonl")


def _refuse_correspondence_rerun(out_dir: Path) -> None:
    """The correspondence trainer cannot resume: a folder that holds a run is refused unless
    --no-resume says to start over. A second `surfelcore train` there (another seed, even)
    trained afresh without a word, replaced the first run's weights and card and appended its
    metrics to the first's, where the global head's loop resumes or refuses another config."""
    found = [name for name in CORRESPONDENCE_RUN_FILES if (out_dir / name).exists()]
    if found:
        raise CliError(
            f"out_dir {out_dir} already holds a run ({', '.join(found)}); the correspondence "
            "head's training cannot resume it and would start over, replacing it: give "
            "--no-resume to start over there, or another --out-dir"
        )


def _copy_export(source: Path, target: Path) -> None:
    """shutil.copy, except onto itself: ``--export`` the run folder put the correspondence
    head's model_card.json onto itself, and SameFileError failed the command after the
    training, half exported."""
    import shutil

    if same_file(source, target):
        return  # already in place
    shutil.copy(source, target)


def run(args: argparse.Namespace) -> int:
    import os

    from surfelcore.train import load_config, train, training_device

    data: dict[str, Any] = {}
    if args.config is not None:
        data = _read_config(args.config)
        _check_config_paths(data, args.config, args.kitti_root is not None)
    if args.kitti_root is not None and not Path(args.kitti_root).is_dir():
        raise CliError(f"--kitti-root {args.kitti_root}: no such folder")
    if args.export is not None:
        if args.export.exists() and not args.export.is_dir():
            raise CliError(f"--export {args.export} is a file; give a folder")
        # Made after the training: a file on the way to the folder failed mkdir only then.
        blocker = file_in_the_way(args.export)
        if blocker is not None:
            raise CliError(f"--export {args.export}: {blocker} is a file, not a folder")
    overrides = {
        k: getattr(args, k)
        for k in (
            "out_dir",
            "steps",
            "seed",
            "train_pairs",
            "kitti_root",
            "device",
            "cache_workers",
        )
    }
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        config = load_config(None, **data)
        # No CUDA device (or a data-parallel GPU run): refused before any pair is simulated.
        training_device(config, int(os.environ.get("WORLD_SIZE", "1")))
    except (ValueError, TypeError) as exc:
        where = f" (from {args.config} and the options)" if args.config else ""
        raise CliError(f"{exc}{where}") from exc
    correspondence = config.correspondence_head
    if correspondence and not args.no_resume:
        _refuse_correspondence_rerun(Path(config.out_dir))
    _log.info("training into %s (config digest %s)", config.out_dir, config.digest()[:12])
    progress = sys.stderr.isatty() and _log.isEnabledFor(logging.INFO)
    if correspondence:
        # Its own loop and losses (descriptors, rotations, pose through Procrustes); it starts
        # afresh (or from init_weights) rather than resuming (a folder with a run: refused
        # above, unless --no-resume).
        from surfelcore.train._corr import train_correspondence

        result = train_correspondence(config, progress=progress)
    else:
        result = train(config, resume=not args.no_resume, progress=progress)
    exported = None
    # The export before the summary: printed first, a closed stdout (`| head`) ended the
    # command after the training with nothing exported.
    if args.export and result.weights is not None:
        args.export.mkdir(parents=True, exist_ok=True)
        target = args.export / _export_name(correspondence)
        _copy_export(result.weights, target)
        _copy_export(result.weights.with_suffix(".json"), target.with_suffix(".json"))
        if correspondence:
            _copy_export(result.out_dir / "model_card.json", args.export / "model_card.json")
        else:
            _copy_export(result.out_dir / "model_card.md", args.export / "MODEL_CARD.md")
        exported = target
    if result.start_step >= result.steps:
        print(
            f"already at step {result.steps} in {result.out_dir}: nothing to train (give more "
            "--steps to go on)"
        )
    else:
        print(
            f"trained {result.steps} steps in {result.seconds:.0f} s, final loss "
            f"{result.final_loss:.4f}, validation {result.val_metrics}"
        )
    if exported is not None:
        print(f"exported {exported}")
    return 0
