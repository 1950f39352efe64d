"""``eval`` and ``train`` refuse, before any work, outputs they could only fail to write after
it, and options of one pair set given to another; each error is one line naming the option.

Every refused case here used to run first: the whole evaluation (or the training) went by, then
the command failed (or hung on a FIFO) writing its results, or the option was dropped without a
word. Now nothing runs, so these need neither the shared scans nor a network.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import surfelcore
from conftest import one_error_line
from surfelcore.cli import main

PACKAGE_PARENT = str(Path(surfelcore.__file__).resolve().parents[1])

# A real, small run if a check were missing: one shared pair, one baseline, no F1.
EVAL = ["eval", "--pairs", "shared", "--shared", "hdl32", "--methods", "gicp", "--no-f1"]


@pytest.fixture()
def a_file(tmp_path: Path) -> Path:
    path = tmp_path / "a_file"
    path.write_text("x")
    return path


def test_eval_output_dir_through_a_file_is_refused_before_the_run(tmp_path, a_file, capsys):
    out = a_file / "sub"
    assert main([*EVAL, "--output-dir", str(out)]) == 2
    line = one_error_line(capsys, "eval")
    assert line.endswith(f"--output-dir {out}: {a_file} is a file, not a folder"), line
    assert "RR(%)" not in capsys.readouterr().out  # no table: nothing ran


@pytest.mark.parametrize("name", ["eval_shared.csv", "eval_shared.json", "eval_shared_gicp.png"])
def test_eval_result_name_taken_by_a_folder_is_refused_before_the_run(tmp_path, capsys, name):
    (tmp_path / name).mkdir()
    argv = [*EVAL, "--output-dir", str(tmp_path), "--figure", "gicp"]
    assert main(argv) == 2
    line = one_error_line(capsys, "eval")
    assert f"--output-dir {tmp_path}: {tmp_path / name}, where a result goes, is a folder" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_eval_result_name_taken_by_a_fifo_is_refused_not_a_hang(tmp_path):
    # A child with a time limit: without the check, write_json blocked on the FIFO for ever.
    os.mkfifo(tmp_path / "eval_shared.json")
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([PACKAGE_PARENT, os.environ.get("PYTHONPATH", "")])
    )
    out = subprocess.run(
        [sys.executable, "-m", "surfelcore", "-q", *EVAL, "--output-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip() == (
        f"surfelcore eval: error: --output-dir {tmp_path}: {tmp_path / 'eval_shared.json'}, where "
        "a result goes, is not a regular file (a FIFO, device, socket); move it away or give "
        "another folder"
    )


@pytest.mark.parametrize(
    ("options", "cause"),
    [
        # Ignored before: every shared pair (or every one of the base) ran.
        (["--pairs", "shared", "--num-pairs", "1"], "num_pairs (--num-pairs) does not apply"),
        (
            ["--pairs", "perturb", "--perturb-base", "shared-hdl32", "--num-pairs", "3"],
            "num_pairs (--num-pairs) does not apply to the shared pairs",
        ),
        (
            ["--pairs", "perturb", "--perturb-base", "shared", "--shared", "hdl32"],
            "shared_names (--shared) picks the pairs of the 'shared' set only, not of 'perturb'",
        ),
        (["--pairs", "sim-test", "--shared", "hdl32"], "shared_names (--shared) picks the"),
        # One pair under both spellings: loaded and scored twice, silently (a group of 2 pairs).
        (
            ["--pairs", "shared", "--shared", "real/kitti07_sparse,kitti07_sparse"],
            "shared_names (--shared): pair 'kitti07_sparse' is named twice",
        ),
        (
            ["--pairs", "perturb", "--perturb-base", "shared-real/hdl32,hdl32"],
            "perturb_base (--perturb-base): pair 'hdl32' is named twice",
        ),
        # Named the library's argument: "names: duplicate pair name 'hdl32'"
        (["--pairs", "shared", "--shared", "hdl32,hdl32"], "(--shared): pair 'hdl32' is named"),
        # evaluate's API advice ("pass a mapping of names"), after the pairs were made
        (
            ["--pairs", "shared", "--shared", "hdl32", "--methods", "gicp,icp,gicp"],
            "--methods: 'gicp' is named twice; each method runs once",
        ),
        # "num_scenes must be at most 10000, got 15000": an argument nobody gave
        (
            ["--pairs", "sim-test", "--num-pairs", "30000"],
            "num_pairs must be at most 20000 (10000 simulated test scenes of 2 pairs), got 30000",
        ),
    ],
    ids=lambda x: " ".join(x) if isinstance(x, list) else None,
)
def test_eval_pair_set_options_are_refused_where_they_would_be_ignored(
    tmp_path, capsys, options, cause
):
    argv = ["eval", *options, "--no-f1", "--output-dir", str(tmp_path / "out")]
    if "--methods" not in options:
        argv += ["--methods", "gicp"]
    assert main(argv) == 2
    assert cause in one_error_line(capsys, "eval")
    assert not (tmp_path / "out").exists()


def test_train_export_through_a_file_is_refused_before_training(tmp_path, a_file, capsys):
    pytest.importorskip("torch")
    config = tmp_path / "tiny.toml"
    config.write_text(
        "steps = 1\ntrain_pairs = 1\nval_pairs = 1\nazimuth_step_deg = 1.5\nthreads = 1\n"
        f'cache_dir = "{tmp_path / "cache"}"\n[model]\nnum_points = 128\n'
    )
    run, export = tmp_path / "run", a_file / "weights"
    argv = ["train", "--config", str(config), "--out-dir", str(run), "--export", str(export)]
    assert main(argv) == 2
    line = one_error_line(capsys, "train")
    assert line.endswith(f"--export {export}: {a_file} is a file, not a folder"), line
    assert not run.exists() and not (tmp_path / "cache").exists()  # nothing trained
