"""Probe: do the v1 model's anchor descriptors hold the rotation inside a group cell?

The v1 weights (the group head, bundled at 0.1.0) are the network probed: their best rotation
is essentially the nearest of the 60 group elements (its residual stays below ~2 degrees). This
fine-tunes only its group head (encoder and attention frozen) with the ground-truth group cell
decoded and a direct rotation loss (chordal distance to the truth), then measures the rotation
error of that decoded hypothesis:

- on a fixed set of ``--fixed N`` training pairs (can the head fit the residual at all?), or
- trained on every cached training pair and scored on the validation pairs (does it generalise?).

    .venv/bin/python benchmarks/residual_probe.py --fixed 16 --steps 200   # ~30 s here
    .venv/bin/python benchmarks/residual_probe.py --steps 1500             # ~4 min here

Uses the surfel cache of ``configs/train-v2.toml`` (``--cache``, default runs/cache; the first
run simulates it, ~5 min). Prints medians in degrees.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

import surfelcore
from surfelcore.nn._loss import rotation_labels
from surfelcore.train import load_config
from surfelcore.train._data import TrainingPairs
from surfelcore.train._loop import _batch


def angle_deg(R: torch.Tensor, R_gt: torch.Tensor) -> torch.Tensor:
    cos = ((R.transpose(-1, -2) @ R_gt).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.arccos(cos.clamp(-1, 1)))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--fixed", type=int, default=0, help="fit these many training pairs only")
    p.add_argument("--cache", default="runs/cache")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    config = load_config("configs/train-v2.toml", cache_dir=args.cache)
    train = TrainingPairs(config, "train", Path(args.cache))
    # v1: the group head, which decodes forced cells (a correspondence head, the bundled
    # default since v2, refuses rotation_index; it used to ignore it).
    net = surfelcore.load_model(version="v1").train()
    for param in net.parameters():
        param.requires_grad_(False)
    for param in net.head.parameters():
        param.requires_grad_(True)
    optimizer = torch.optim.Adam(net.head.parameters(), lr=args.lr)
    group = net.head.group.rotations
    n = net.config.num_points
    if args.fixed:
        scored = [_batch(train, [i], np.random.default_rng([7, i]), n) for i in range(args.fixed)]
        label = f"{args.fixed} fixed training pairs"
    else:
        val = TrainingPairs(config, "val", Path(args.cache))
        rngs = [np.random.default_rng([0, 0x5A1, i]) for i in range(len(val))]
        scored = [_batch(val, [i], rngs[i], n, augment=False) for i in range(len(val))]
        label = f"{len(val)} validation pairs"

    def evaluate() -> tuple[float, float]:
        errors, nearest = [], []
        with torch.no_grad():
            for src, tgt, T in scored:
                cell = rotation_labels(T[:, :3, :3], group)
                out = net(src, tgt, rotation_index=cell)
                errors.append(float(angle_deg(out.rotation[:, 0], T[:, :3, :3])[0]))
                nearest.append(float(angle_deg(group[cell], T[:, :3, :3])[0]))
        return float(np.median(errors)), float(np.median(nearest))

    err, nearest = evaluate()
    print(f"{label}: nearest group element {nearest:.1f}; decoded with its residual {err:.1f}")
    t0 = time.perf_counter()
    for step in range(args.steps):
        if args.fixed:
            src, tgt, T = scored[step % args.fixed]
        else:
            rng = np.random.default_rng([11, step])
            src, tgt, T = _batch(train, [int(rng.integers(len(train)))], rng, n)
        out = net(src, tgt, rotation_index=rotation_labels(T[:, :3, :3], group))
        loss = (out.rotation[:, 0] - T[:, :3, :3]).square().sum((-1, -2)).add(1e-9).sqrt().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if (step + 1) % max(1, args.steps // 5) == 0:
            err, _ = evaluate()
            print(f"step {step + 1}: decoded {err:.1f} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
