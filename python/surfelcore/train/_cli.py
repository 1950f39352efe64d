"""``surfelcore train`` (and ``python -m surfelcore.train`` for torchrun)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="TOML or JSON file of TrainConfig fields")
    p.add_argument("--out-dir", dest="out_dir", help="run folder (checkpoints, metrics, card)")
    p.add_argument("--steps", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--train-pairs", dest="train_pairs", type=int)
    p.add_argument("--kitti-root", dest="kitti_root", help="also train on real KITTI pairs")
    p.add_argument("--no-resume", action="store_true", help="ignore an existing checkpoint")
    p.add_argument("--export", type=Path, help="copy the final weights + card to this folder")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the registration network (resumable)")
    add_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import shutil

    from . import load_config, train

    overrides = {
        k: getattr(args, k) for k in ("out_dir", "steps", "seed", "train_pairs", "kitti_root")
    }
    config = load_config(args.config, **overrides)
    result = train(config, resume=not args.no_resume)
    print(
        f"trained {result.steps} steps in {result.seconds:.0f} s, final loss "
        f"{result.final_loss:.4f}, validation {result.val_metrics}"
    )
    if args.export and result.weights is not None:
        from .._model_io import bundled_weights_name

        args.export.mkdir(parents=True, exist_ok=True)
        target = args.export / bundled_weights_name()
        shutil.copy(result.weights, target)
        shutil.copy(result.weights.with_suffix(".json"), target.with_suffix(".json"))
        shutil.copy(result.out_dir / "model_card.md", args.export / "MODEL_CARD.md")
        print(f"exported {target}")
    return 0
