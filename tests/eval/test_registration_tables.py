"""benchmarks/registration_tables.py: the tables it prints from eval JSON files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "registration_tables.py"


def record(method: str, group: str, success: bool, time_s: float, pair: str = "p") -> dict:
    return {
        "pair": pair,
        "group": group,
        "scale": "outdoor",
        "method": method,
        "re_deg": 0.1 if success else 90.0,
        "te_m": 0.01 if success else 5.0,
        "success": success,
        "time_s": time_s,
    }


def write(folder: Path, records: list[dict]) -> None:
    folder.mkdir(parents=True)
    (folder / "eval_x.json").write_text(json.dumps({"records": records}))


def test_tables_count_trials_and_time_ratios(tmp_path):
    perturbed = [
        record("surfelcore", "5deg", True, 0.2),
        record("surfelcore", "90deg", False, 0.4),
        record("kiss_matcher_gicp", "5deg", True, 0.9),
        record("kiss_matcher_gicp", "90deg", True, 0.9),
        record("surfelcore_nonet", "5deg", True, 0.6),
        record("surfelcore_nonet", "90deg", True, 0.6),
    ]
    for seed in (0, 1):
        write(tmp_path / f"perturb-seed{seed}", perturbed)
        write(tmp_path / f"perturb-3dmatch-seed{seed}", perturbed[:2])  # the RGB-D pair's rows
    write(tmp_path / "shared", [record("surfelcore", "g", True, 0.2, pair="kitti")])
    write(tmp_path / "sim-test", [record("surfelcore", "g", True, 0.2)])
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--format-only", "--output-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "| surfelcore | 1/1 | 0/1 | **1/2** |" in out
    assert "| kiss_matcher_gicp | 1/1 | 1/1 | **2/2** |" in out
    # median times: surfelcore 0.3 s, KISS-Matcher + GICP 0.9 s, no network 0.6 s
    assert "kiss_matcher_gicp / surfelcore: 3.00x" in out
    assert "surfelcore_nonet / surfelcore: 2.00x" in out
    assert "| surfelcore | 1/1 | **1/1** |" in out  # shared, by pair
    assert "Table 3, 3DMatch (indoor bounds: RE < 15°, TE < 30 cm), --seed 1" in out


def test_format_only_without_a_run_names_the_folder(tmp_path):
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--format-only", "--output-dir", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert done.returncode != 0
    assert "perturb-seed0" in done.stderr and "without --format-only" in done.stderr
