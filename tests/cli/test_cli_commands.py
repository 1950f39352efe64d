"""``eval --config``, ``eval`` with no runnable method, logging levels, ``bench`` and the data
folder's environment variable, through the real commands on the shared HDL-32E pair (the
smallest real pair; the tests skip when ../shared/data is absent)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import surfelcore
from surfelcore.cli import main
from surfelcore.data import shared_data_dir

# the package under test (site-packages or a source tree): child processes get it first
PACKAGE_PARENT = str(Path(surfelcore.__file__).resolve().parents[1])

REPO = Path(__file__).resolve().parents[2]

needs_hdl32 = pytest.mark.skipif(
    not (shared_data_dir() / "hdl32" / "source.bin").is_file(),
    reason=f"shared real scans not found in {shared_data_dir()}",
)


def _eval_config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "eval.toml"
    path.write_text(text)
    return path


@needs_hdl32
def test_eval_reads_its_settings_from_toml_and_the_command_line_wins(tmp_path, capsys):
    pytest.importorskip("small_gicp", reason="the gicp baseline needs the [bench] extra")
    config = _eval_config(
        tmp_path,
        'pairs = "shared"\nshared = ["hdl32"]\nmethods = "gicp"\nno-f1 = true\n'
        f'seed = 7\noutput_dir = "{tmp_path / "from_file"}"\nnum_threads = 1\n',
    )
    rc = main(["-q", "eval", "--config", str(config), "--output-dir", str(tmp_path / "cli")])
    assert rc == 0
    captured = capsys.readouterr()
    assert "gicp" in captured.out and captured.err == ""  # -q: no INFO lines, no bar
    doc = json.loads((tmp_path / "cli" / "eval_shared.json").read_text())
    cfg = doc["config"]
    assert (cfg["pairs"], cfg["shared"], cfg["methods"], cfg["seed"]) == (
        "shared",
        "hdl32",
        "gicp",
        7,
    )
    assert cfg["no_f1"] is True and cfg["num_threads"] == 1 and cfg["config"] == str(config)
    assert not (tmp_path / "from_file").exists()  # --output-dir overrode the file
    assert [r["method"] for r in doc["records"]] == ["gicp"]


@pytest.mark.parametrize(
    ("text", "cause"),
    [
        ('num_pairs = "3"\n', "key 'num_pairs' must be an integer, got '3'"),
        ("num_pairs = 0\n", "key 'num_pairs' must lie in [1, 100000], got 0"),
        ("no_f1 = 1\n", "key 'no_f1' must be true or false"),
        ("methods = [1]\n", "key 'methods' must be a list of strings"),
        ("levels = [[5, 0.1], [200, 1]]\n", "key 'levels' must be deg in [0, 180]"),
        ('pairs = "everything"\n', "key 'pairs' must be one of sim-test"),
        ("nosuchkey = 1\n", "unknown key 'nosuchkey'; known keys: pairs, methods"),
        # named neither the file nor the key (the last two only after the pairs were made)
        ('methods = "icp,,gicp"\n', "key 'methods' must be a comma-separated list without"),
        ("methods = []\n", "key 'methods' must name at least one item, got []"),
        ("shared = []\n", "key 'shared' must name at least one item, got []"),
    ],
    ids=lambda x: x.split("=")[0].strip() if "=" in x else x[:20],
)
def test_eval_config_errors_name_the_key_and_the_file(tmp_path, capsys, text, cause):
    config = _eval_config(tmp_path, text)
    assert main(["eval", "--config", str(config)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"surfelcore eval: error: {config}: ") and cause in err


@needs_hdl32
def test_eval_exits_2_when_no_requested_method_can_run(tmp_path, capsys, monkeypatch):
    # A garbage checkpoint: the surfelcore method cannot load its network. Exit 0 used to
    # report success with an empty table.
    garbage = tmp_path / "weights.pt"
    garbage.write_bytes(b"not a checkpoint")
    monkeypatch.setenv("SURFELCORE_CHECKPOINT", str(garbage))
    argv = ["eval", "--pairs", "shared", "--shared", "hdl32", "--methods", "surfelcore"]
    rc = main([*argv, "--no-f1", "--output-dir", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert rc == 2
    last = captured.err.strip().splitlines()[-1]
    assert last.startswith("surfelcore eval: error: no requested method could run (surfelcore: ")
    assert str(garbage) in last
    assert "unavailable" in captured.out  # the table still says why
    assert not (tmp_path / "out").exists()  # no result files for a run that did not happen


@needs_hdl32
def test_eval_logs_progress_at_info_level_without_a_bar_off_a_terminal(tmp_path, capsys):
    pytest.importorskip("small_gicp", reason="the gicp baseline needs the [bench] extra")
    argv = ["eval", "--pairs", "shared", "--shared", "hdl32", "--methods", "gicp", "--no-f1"]
    assert main([*argv, "--output-dir", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "INFO surfelcore.cli.eval: shared real pairs ['hdl32']" in err
    assert "pairs/s" not in err and "it/s" not in err  # no bar: stderr is not a terminal


def test_bench_runs_the_checkout_harness(tmp_path, capsys):
    # The smallest real run: surfelcore alone, one thread, one synthetic scan, one repeat.
    out = tmp_path / "bench"
    args = ["--tools", "surfelcore", "--threads", "1", "--voxel-sizes", "0.5", "--main-voxel"]
    args += ["0.5", "--repeats", "1", "--warmup", "0", "--cold-repeats", "1", "--idle", "0"]
    args += ["--sizes", "--scans", "synthetic", "--no-plot", "--out", str(out)]
    assert main(["-v", "bench", *args]) == 0
    assert "DEBUG surfelcore.cli.bench: running " in capsys.readouterr().err  # -v: debug lines
    report = json.loads((out / "bench_preprocess.json").read_text())
    (config,) = report["configs"]
    assert config["scan"] == "synthetic" and config["results"]["surfelcore"]["num_surfels"] > 1000


def test_bench_options_are_the_harness_options(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["bench", "--k", "2"])
    assert exit_info.value.code == 2
    assert "surfelcore bench: error: argument --k: must lie in [3, 256]" in capsys.readouterr().err


def test_bench_threads_are_bounded_as_the_library_bounds_them(capsys):
    from surfelcore.surfels._validation import max_threads

    # --k 2 after it: were the count taken (1,024 was), argparse would stop there instead.
    with pytest.raises(SystemExit) as exit_info:
        main(["bench", "--threads", str(max_threads() + 1), "--k", "2"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "surfelcore bench: error: argument --threads: must lie in [1, max(256, cores)]" in err
    with pytest.raises(SystemExit) as exit_info:
        main(["bench", "--threads", str(max_threads()), "--k", "2"])
    assert "argument --k" in capsys.readouterr().err  # the bound itself is a thread count


def test_bench_without_a_checkout_says_where_the_benchmark_lives(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SURFELCORE_BENCH_HARNESS", str(tmp_path / "nowhere.py"))
    assert main(["bench", "--quick"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("surfelcore bench: error: the benchmark is not part of the installed")
    assert "benchmarks/bench_preprocess.py" in err and len(err.splitlines()) == 1


def test_harness_runs_as_a_script():
    env = dict(os.environ, PYTHONPATH=PACKAGE_PARENT)
    out = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "bench_preprocess.py"), "--help"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert out.returncode == 0 and "--out OUT" in out.stdout, out.stderr


def test_the_data_folder_comes_from_surfelcore_data(tmp_path, monkeypatch):
    monkeypatch.delenv("SURFELCORE_SHARED_DATA", raising=False)
    monkeypatch.setenv("SURFELCORE_DATA", str(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the current name warns about nothing
        assert shared_data_dir() == tmp_path


def test_the_old_data_variable_still_works_with_a_deprecation_warning(tmp_path, monkeypatch):
    monkeypatch.delenv("SURFELCORE_DATA", raising=False)
    monkeypatch.setenv("SURFELCORE_SHARED_DATA", str(tmp_path))
    with pytest.warns(DeprecationWarning, match=r"SURFELCORE_SHARED_DATA is deprecated; set"):
        assert shared_data_dir() == tmp_path
    # Both set and different: the new name wins, and the old one is reported as ignored.
    monkeypatch.setenv("SURFELCORE_DATA", str(tmp_path / "new"))
    with pytest.warns(DeprecationWarning, match="ignored"):
        assert shared_data_dir() == tmp_path / "new"
