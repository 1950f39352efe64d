"""Seconds a training batch takes to build, with 0, 1, 2... batches built ahead in threads.

What a fast device would wait for: ``train.step_batches`` draws, augments and samples each
step's pairs on the CPU (off the CPU, ``prefetch_depth(device)`` batches ahead in as many
threads). Every depth builds its own steps (none is served from another's work), ``--rounds``
times, alternating.
The pairs come from the config's cache (build them first, e.g. with ``device_training_run.py``
or ``surfelcore train --cache-workers N``).

    python benchmarks/bench_batches.py --cache-dir runs/cache-corr-v2 --train-pairs 1000
        [--config configs/train-corr-gpu.toml] [--steps 12] [--depths 0 1 2]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from surfelcore.train import load_config
from surfelcore.train._corr import correspondence_model_config
from surfelcore.train._data import TrainingPairs
from surfelcore.train._loop import step_batches

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "train-corr-gpu.toml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=CONFIG)
    parser.add_argument("--cache-dir", required=True)
    parser.add_argument("--train-pairs", type=int, default=None)
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--depths", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    config = load_config(args.config, cache_dir=args.cache_dir, train_pairs=args.train_pairs)
    pairs = TrainingPairs(config, "train", config.cache_dir)
    missing = len(pairs.missing())
    if missing:
        parser.error(
            f"{missing} of the {len(pairs)} train pairs are not cached in {args.cache_dir}"
        )
    num_points = correspondence_model_config(config).num_points
    torch.set_num_threads(1)
    cpu = torch.device("cpu")
    first = 0
    for _ in range(args.rounds):
        for depth in args.depths:
            steps = range(first, first + args.steps)
            first += args.steps
            t0 = time.perf_counter()
            for _ in step_batches(pairs, config, steps, num_points, cpu, prefetch=depth):
                pass
            seconds = (time.perf_counter() - t0) / args.steps
            print(f"{depth} ahead: {seconds:.3f} s a batch of {config.batch_size}", flush=True)


if __name__ == "__main__":
    main()
