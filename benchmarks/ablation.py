"""Ablation in the spirit of the paper's Table 2: every variant trained with the same budget.

Variants (each a change of the default): no confidence weighting, points instead of surfels (no
normal branch), without attention (the plain descriptor correlation), L1 and L2 instead of the
Huber point loss, the flatten-MLP head instead of the group-correlation head. Each is
trained from scratch on the same cached simulated pairs with the same seed, steps and points,
and scored by the network alone on the validation split (rotation error of its best
hypothesis: median and the share within 30 degrees, which is what ``register`` needs).

    .venv/bin/python benchmarks/ablation.py --steps 300 --num-points 256 --out out/ablation

Writes ``out/ablation/ablation.json`` and prints a Markdown table. The first run simulates and
caches the 1,200 + 32 pairs of ``configs/train-v2.toml`` under ``--cache`` (~5 min here).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

VARIANTS: dict[str, tuple[dict, dict]] = {  # name: (ModelConfig overrides, TrainConfig overrides)
    "full (default)": ({}, {}),
    "no confidence weighting": ({"confidence_weighting": False}, {}),
    "points (no normal branch)": ({"normal_branch": False}, {}),
    "no attention": ({"attention": False}, {}),
    "L1 point loss": ({}, {"point_loss": "l1"}),
    "L2 point loss": ({}, {"point_loss": "l2"}),
    "flatten-MLP head": ({"head": "flatten"}, {}),
}


def main() -> int:
    from surfelcore.train import load_config, train

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--num-points", type=int, default=256)
    p.add_argument("--train-pairs", type=int, default=1200)
    p.add_argument("--val-pairs", type=int, default=32)
    p.add_argument("--cache", default="runs/cache", help="shared surfel cache (train-v2's)")
    p.add_argument("--out", type=Path, default=Path("out/ablation"))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--only", nargs="*", help="variant names to run (default: all)")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    results_file = args.out / "ablation.json"
    results = json.loads(results_file.read_text()) if results_file.is_file() else {}
    for name, (model, overrides) in VARIANTS.items():
        if args.only and name not in args.only:
            continue
        config = load_config(
            "configs/train-v2.toml",
            out_dir=str(args.out / name.split(" (")[0].replace(" ", "-")),
            cache_dir=args.cache,
            steps=args.steps,
            warmup_steps=max(1, args.steps // 20),
            val_every=args.steps,
            checkpoint_every=args.steps,
            lr=1e-3,
            train_pairs=args.train_pairs,
            val_pairs=args.val_pairs,
            threads=args.threads,
            model={"num_points": args.num_points, **model},
            **overrides,
        ).with_overrides(init_weights=None)  # from scratch (load_config skips None values)
        t0 = time.perf_counter()
        run = train(config, resume=False, progress=False)
        results[name] = {**run.val_metrics, "seconds": time.perf_counter() - t0}
        results_file.write_text(json.dumps(results, indent=2))
        print(name, results[name], flush=True)
    print(
        f"\n| variant ({args.steps} steps, {args.num_points} surfels/cloud) | val RE median (deg) "
        "| within 30 deg | val TE median (cm) |\n|---|---:|---:|---:|"
    )
    for name, r in results.items():
        print(
            f"| {name} | {r['val_re_median_deg']:.1f} | {r['val_rot_within_30deg']:.0%} "
            f"| {r['val_te_median_cm']:.0f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
