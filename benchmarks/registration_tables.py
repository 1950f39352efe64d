"""Run the registration evaluation of docs/results.md and print its tables (the test split).

One machine state for every table: Table 3 (the five real LiDAR pairs of ../shared/data
perturbed by 5-180 degrees, seeds 0 and 1, the ablation rows beside KISS-Matcher; the 3DMatch
RGB-D pair's perturbations in rows of their own), Table 1 (every real pair unperturbed), the
simulated test split and the unperturbed latency loop of ``bench_register.py --anchor``.
Each ``surfelcore eval`` run writes its JSON under ``--output-dir``; the script then prints the
Markdown tables, the time ratios against KISS-Matcher + GICP and those of the ablation
pipelines against ``register``, all from those JSON files. Nothing is chosen here: the real
pairs are test pairs.

    python benchmarks/registration_tables.py                 # run everything (~18 min, 2 cores)
    python benchmarks/registration_tables.py --format-only   # the tables of an earlier run
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

SHARED = "kitti,hdl32,ouster_tilted,kitti07_sparse,eth_rotating_laser"
INDOOR = "3dmatch"  # the RGB-D pair: Table 1 and its own perturbation rows (indoor bounds)
ABLATION = (
    "surfelcore,surfelcore_net,surfelcore_nosearch,surfelcore_untrained,"
    "surfelcore_untrained_nosearch,surfelcore_nonet,"
    "surfelcore_v1,surfelcore_v1_net,"  # v1: the paper's global head (0.1.0's weights)
    "surfelcore_level,surfelcore_level_net,"  # the network's pose on its matching level (0.7.4)
    "surfelcore_plane,surfelcore_plane_net"  # target normals, the level's window (0.7.5)
)
RUNS = {
    "perturb-seed0": [
        "--pairs", "perturb", "--perturb-base", f"shared-{SHARED}", "--no-f1", "--seed", "0",
        "--methods",
        f"{ABLATION},surfelcore_untrained_net,kiss_matcher,kiss_matcher_gicp",
    ],
    "perturb-seed1": [
        "--pairs", "perturb", "--perturb-base", f"shared-{SHARED}", "--no-f1", "--seed", "1",
        "--methods", f"{ABLATION},kiss_matcher_gicp",
    ],
    "perturb-3dmatch-seed0": [
        "--pairs", "perturb", "--perturb-base", f"shared-{INDOOR}", "--no-f1", "--seed", "0",
        "--methods", "surfelcore,surfelcore_net,kiss_matcher_gicp",
    ],
    "perturb-3dmatch-seed1": [
        "--pairs", "perturb", "--perturb-base", f"shared-{INDOOR}", "--no-f1", "--seed", "1",
        "--methods", "surfelcore,surfelcore_net,kiss_matcher_gicp",
    ],
    "shared": [
        "--pairs", "shared", "--shared", f"{SHARED},{INDOOR}",
        "--methods", "surfelcore,surfelcore_net,kiss_matcher,kiss_matcher_gicp,gicp,fpfh_ransac",
    ],
    "sim-test": [
        "--pairs", "sim-test", "--num-pairs", "10", "--no-f1",
        "--methods", "surfelcore,surfelcore_net,kiss_matcher_gicp,gicp",
    ],
}  # fmt: skip
"""The ``surfelcore eval`` arguments of each run, by its output folder."""

ANCHOR = "kiss_matcher_gicp"


def run_all(output_dir: Path) -> None:
    for name, args in RUNS.items():
        out = output_dir / name
        cmd = [sys.executable, "-m", "surfelcore", "eval", *args, "--output-dir", str(out)]
        print("$", " ".join(cmd[1:]), flush=True)
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    bench = Path(__file__).with_name("bench_register.py")
    cmd = [sys.executable, str(bench), "--runs", "5", "--anchor", "--pairs", *SHARED.split(",")]
    print("$", " ".join(cmd[1:]), flush=True)
    subprocess.run(cmd, check=True)


def records(output_dir: Path, name: str) -> list[dict]:
    files = sorted((output_dir / name).glob("eval_*.json"))
    if not files:
        raise SystemExit(f"no eval_*.json under {output_dir / name}: run without --format-only")
    return json.loads(files[0].read_text())["records"]


def median_ms(recs: list[dict], method: str) -> float:
    return 1e3 * statistics.median(r["time_s"] for r in recs if r["method"] == method)


def table(recs: list[dict], group_key: str = "group") -> str:
    """Methods x groups (registered / trials), then all, median RE / TE / time."""
    methods = list(dict.fromkeys(r["method"] for r in recs))
    groups = list(dict.fromkeys(r[group_key] for r in recs))
    lines = [
        "| method | " + " | ".join(groups) + " | all | RE med ° | TE med cm | time med ms |",
        "|---|" + "---:|" * (len(groups) + 4),
    ]
    for m in methods:
        rs = [r for r in recs if r["method"] == m]
        cells = []
        for g in groups:
            x = [r for r in rs if r[group_key] == g]
            cells.append(f"{sum(r['success'] for r in x)}/{len(x)}")
        done = sum(r["success"] for r in rs)
        re = statistics.median(r["re_deg"] for r in rs)
        te = 100 * statistics.median(r["te_m"] for r in rs)
        lines.append(
            f"| {m} | " + " | ".join(cells) + f" | **{done}/{len(rs)}** | {re:.2f} | {te:.1f} "
            f"| {median_ms(recs, m):.0f} |"
        )
    return "\n".join(lines)


def ratios(recs: list[dict]) -> str:
    """KISS-Matcher + GICP's median time over register's, and every surfelcore_* row's."""
    methods = list(dict.fromkeys(r["method"] for r in recs))
    if "surfelcore" not in methods:
        return ""
    base = median_ms(recs, "surfelcore")
    parts = []
    if ANCHOR in methods:
        parts.append(f"{ANCHOR} / surfelcore: {median_ms(recs, ANCHOR) / base:.2f}x")
    parts += [
        f"{m} / surfelcore: {median_ms(recs, m) / base:.2f}x"
        for m in methods
        if m.startswith("surfelcore_")
    ]
    return "time ratios (medians): " + "; ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", type=Path, default=Path("out/tables"))
    parser.add_argument(
        "--format-only", action="store_true", help="only print the tables of an earlier run"
    )
    args = parser.parse_args()
    if not args.format_only:
        run_all(args.output_dir)
    both = []
    for seed in (0, 1):
        recs = records(args.output_dir, f"perturb-seed{seed}")
        both += recs
        print(f"\nTable 3, --seed {seed}\n\n{table(recs)}\n\n{ratios(recs)}")
    common = {r["method"] for r in records(args.output_dir, "perturb-seed1")}
    pooled = [r for r in both if r["method"] in common]
    print(f"\nTable 3, both seeds: {ratios(pooled)}")
    for seed in (0, 1):
        recs = records(args.output_dir, f"perturb-3dmatch-seed{seed}")
        print(f"\nTable 3, 3DMatch (indoor bounds: RE < 15°, TE < 30 cm), --seed {seed}\n")
        print(f"{table(recs)}\n\n{ratios(recs)}")
    for name in ("shared", "sim-test"):
        recs = records(args.output_dir, name)
        key = "pair" if name == "shared" else "scale"
        print(f"\n{name}\n\n{table(recs, key)}")


if __name__ == "__main__":
    main()
