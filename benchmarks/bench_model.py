"""Network benchmark: parameters, per-module latency and peak memory (like the paper's Table 5).

One pair of 1024 surfels (the HDL-32 scans from ../shared/data, or the embedded synthetic street
scan when they are missing) on ``--threads`` CPU threads, untrained weights (speed does not
depend on them), inference mode. Every stage is timed once per round, rounds interleaved, and the
table shows the median over ``--runs`` rounds after ``--warmup`` rounds, so a busy machine slows
all stages alike. Peak memory is the growth of the process's peak RSS over the first inference
and the first training step. Run from the repository root:

    .venv/bin/python benchmarks/bench_model.py
    .venv/bin/python benchmarks/bench_model.py --runs 15 --json out/bench_model.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

import surfelcore
from surfelcore.nn import ModelConfig, RegistrationLoss, SurfelBatch, SurfelRegNet, network_input

REPO = Path(__file__).resolve().parents[1]
SHARED = surfelcore.data.shared_data_dir()  # $SURFELCORE_DATA or ../shared/data


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def interleaved_medians(
    stages: dict[str, Callable[[], object]], runs: int, warmup: int
) -> dict[str, float]:
    """Median seconds per stage, timing each stage once per round."""
    times: dict[str, list[float]] = {name: [] for name in stages}
    for round_ in range(warmup + runs):
        for name, fn in stages.items():
            t0 = time.perf_counter()
            fn()
            if round_ >= warmup:
                times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(ts) for name, ts in times.items()}


def load_pair() -> tuple[str, np.ndarray, np.ndarray]:
    folder = SHARED / "hdl32"
    if (folder / "source.bin").is_file() and (folder / "target.bin").is_file():
        read = lambda name: np.fromfile(folder / name, np.float32).reshape(-1, 4)  # noqa: E731
        return "hdl32 (../shared/data)", read("source.bin"), read("target.bin")
    from surfelcore.data._synthetic import synthetic_scan

    scan = synthetic_scan(seed=0)
    moved = scan.copy()
    moved[:, 0] += 0.5
    return "synthetic street scan", scan, moved


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def model_stages(
    tag: str, net: SurfelRegNet, src: SurfelBatch, tgt: SurfelBatch
) -> dict[str, Callable[[], object]]:
    """Callables for the encoder (and each block), attention, decoder and the whole forward."""
    with torch.inference_mode():
        frame = net.frame(src, tgt)
        f_src, f_tgt = net.encode(src, tgt, frame)
        att = net.attention(f_src, f_tgt)
        xs = (src.positions - frame.source_centroid[:, None]) / frame.scale[:, None, None]
        xt = (tgt.positions - frame.target_centroid[:, None]) / frame.scale[:, None, None]
        pos = torch.cat([xs, xt])
        nrm = torch.cat([src.normals, tgt.normals])
        w = torch.cat([src.weights, tgt.weights])
        feats = pos.new_ones(*pos.shape[:2], 1, 12)
        inputs = []
        for block in net.encoder.blocks:
            inputs.append((feats, pos, nrm, w))
            feats = block(feats, pos, nrm, w)
            m = feats.shape[1]
            pos, nrm, w = pos[:, :m], nrm[:, :m], w[:, :m]

    def run(fn: Callable[[], object]) -> Callable[[], object]:
        def wrapped() -> object:
            with torch.inference_mode():
                return fn()

        return wrapped

    stages = {
        f"{tag}/encoder": run(lambda: net.encode(src, tgt, net.frame(src, tgt))),
        f"{tag}/attention": run(lambda: net.attention(f_src, f_tgt)),
        f"{tag}/decoder": run(lambda: net.head(att, f_src, f_tgt, frame, 3, None)),
        f"{tag}/total": run(lambda: net(src, tgt, top_k=3)),
    }
    if tag == "group":
        for i, (block, args) in enumerate(zip(net.encoder.blocks, inputs, strict=True)):
            stages[f"{tag}/block{i + 1}"] = run(lambda b=block, a=args: b(*a))
        stages[f"{tag}/pool"] = run(lambda: net.encoder.pool_descriptors(feats, pos))
    return stages


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--runs", type=int, default=9)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    rss_start = peak_rss_mb()
    source_name, src_pts, tgt_pts = load_pair()
    src_full = surfelcore.make_surfels(src_pts, num_threads=args.threads)
    tgt_full = surfelcore.make_surfels(tgt_pts, num_threads=args.threads)
    src = SurfelBatch.from_surfels(network_input(src_full, 1024), ordered=True)
    tgt = SurfelBatch.from_surfels(network_input(tgt_full, 1024), ordered=True)
    nets = {
        "group": SurfelRegNet().eval(),
        "flatten": SurfelRegNet(ModelConfig(head="flatten")).eval(),
        "orbit": SurfelRegNet(ModelConfig(conv_mode="orbit")).eval(),
    }

    # Memory first, on a fresh process: one inference, then one training step.
    rss0 = peak_rss_mb()
    with torch.inference_mode():
        nets["group"](src, tgt, top_k=3)
    infer_mb = peak_rss_mb() - rss0
    trainee = SurfelRegNet().train()
    criterion = RegistrationLoss()
    optimiser = torch.optim.Adam(trainee.parameters(), lr=1e-5)
    truth = torch.eye(4)[None]

    def train_step() -> None:
        loss = criterion(trainee(src, tgt), src, tgt, truth)
        optimiser.zero_grad()
        loss.total.backward()
        optimiser.step()

    rss0 = peak_rss_mb()
    train_step()
    train_mb = peak_rss_mb() - rss0

    from surfelcore.registration._refine import refine_pose

    hypotheses = nets["group"].predict(src, tgt, top_k=3).hypotheses
    stages: dict[str, Callable[[], object]] = {
        "make_surfels": lambda: surfelcore.make_surfels(src_pts, num_threads=args.threads),
        "refinement": lambda: [
            refine_pose(src_full, tgt_full, H, num_threads=args.threads) for H in hypotheses
        ],
        "train_step": train_step,
    }
    for tag, net in nets.items():
        stages.update(model_stages(tag, net, src, tgt))
    load_before = os.getloadavg()
    ms = {k: 1e3 * v for k, v in interleaved_medians(stages, args.runs, args.warmup).items()}

    def line(name: str, params: object, t: float | None) -> None:
        p = f"{params:,}" if isinstance(params, int) else str(params)
        print(f"| {name:<34} | {p:>9} | {'' if t is None else f'{t:.1f}':>12} |")

    g, f = nets["group"], nets["flatten"]
    print(f"SurfelRegNet: {source_name}, {args.threads} threads, torch {torch.__version__}")
    print(f"{platform.processor() or platform.machine()}, load average {load_before} at start")
    print()
    print(f"| {'module':<34} | {'params':>9} | {'latency (ms)':>12} |")
    print(f"|{'-' * 36}|{'-' * 11}|{'-' * 14}|")
    line("make_surfels (one scan)", "-", ms["make_surfels"])
    line("encoder (source + target)", count(g.encoder), ms["group/encoder"])
    for i, spec in enumerate(g.config.layers):
        line(
            f"  block {i + 1}: {spec.channels} ch, stride {spec.stride}",
            count(g.encoder.blocks[i]),
            ms[f"group/block{i + 1}"],
        )
    line("  pooling to 12 x 128", count(g.encoder.pool), ms["group/pool"])
    line("cross-attention (12 x 12)", count(g.attention), ms["group/attention"])
    line("decoder: group head (top 3)", count(g.head), ms["group/decoder"])
    line("network (forward, top 3)", count(g), ms["group/total"])
    line("refinement (3 hypotheses)", "-", ms["refinement"])
    line("decoder: flatten head (option)", count(f.head), ms["flatten/decoder"])
    line("network with flatten head", count(f), ms["flatten/total"])
    print()
    print(
        f"encoder with orbit-form weights: {ms['orbit/encoder']:.1f} ms "
        f"(dense, the default: {ms['group/encoder']:.1f} ms)"
    )
    print(f"training step (forward + loss + backward + Adam, batch 1): {ms['train_step']:.0f} ms")
    print(
        f"peak RSS {peak_rss_mb():.0f} MB (start {rss_start:.0f} MB); first inference added "
        f"{infer_mb:.0f} MB, first training step {train_mb:.0f} MB"
    )
    print(f"load average at the end: {os.getloadavg()}")

    if args.json is not None:
        report = {
            "data": source_name,
            "threads": args.threads,
            "torch": torch.__version__,
            "python": platform.python_version(),
            "load_average": [load_before, os.getloadavg()],
            "surfels_per_cloud": [len(src_full), len(tgt_full)],
            "parameters": {tag: count(net) for tag, net in nets.items()},
            "median_ms": ms,
            "inference_peak_rss_growth_mb": infer_mb,
            "train_step_peak_rss_growth_mb": train_mb,
            "peak_rss_mb": peak_rss_mb(),
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
