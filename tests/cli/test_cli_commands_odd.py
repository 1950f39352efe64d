"""Odd but plausible uses of ``surfelcore train`` and ``surfelcore register`` that used to go
wrong without a word, or only after the work.

* ``train`` with a correspondence-head config in a folder that already holds a run trained
  afresh and replaced it (weights, card, metrics appended to the old ones): that trainer
  cannot resume, so the folder is refused unless ``--no-resume`` says to start over.
* ``train --export`` the run folder itself failed after the training (SameFileError on the
  card), half exported.
* An empty path option: ``train --export ""`` exported into the current folder, ``--kitti-root
  ""`` searched it, ``register --weights ""`` failed as "PosixPath('.') has an empty name".
* ``register --set cameras=...`` with two surfel files changed nothing, without a word.
* ``--help > /dev/full`` or ``--help | head -c0`` ended with code 0, the help text lost;
  ``demo | head -c0`` failed before it wrote its figures.

Where a check was missing, the training itself would run: ``train_correspondence`` and
``train`` are replaced by stubs there, so only the export test trains (one tiny step).
"""

from __future__ import annotations

import types
from pathlib import Path

import pytest

from conftest import one_error_line
from surfelcore.cli import main
from surfelcore.data import shared_data_dir

HDL32 = shared_data_dir() / "hdl32"
SOURCE, TARGET = HDL32 / "source.bin", HDL32 / "target.bin"

# The smallest correspondence-head run: one simulated train pair, one val pair, one step.
CORR_TOML = (
    "train_pairs = 1\nval_pairs = 1\nsteps = 1\nthreads = 1\nlog_every = 1\n"
    '[model]\nnum_points = 64\nhead = "correspondence"\n'
)


@pytest.fixture()
def corr_config(tmp_path: Path) -> Path:
    pytest.importorskip("torch")
    path = tmp_path / "corr.toml"
    path.write_text(CORR_TOML)
    return path


@pytest.fixture()
def no_training(monkeypatch: pytest.MonkeyPatch) -> list[object]:
    """Both trainers replaced: each call is recorded and trains nothing (no weights)."""
    import surfelcore.train
    import surfelcore.train._corr

    calls: list[object] = []

    def stub(config, **_kwargs):  # noqa: ANN001, ANN202
        calls.append(config)
        return types.SimpleNamespace(
            out_dir=Path(config.out_dir),
            steps=config.steps,
            start_step=0,
            seconds=0.0,
            final_loss=0.0,
            val_metrics={},
            weights=None,
        )

    monkeypatch.setattr(surfelcore.train._corr, "train_correspondence", stub)
    monkeypatch.setattr(surfelcore.train, "train", stub)
    return calls


def test_train_correspondence_head_refuses_a_run_folder_unless_no_resume(
    tmp_path, corr_config, no_training, capsys
):
    run = tmp_path / "run"
    run.mkdir()
    (run / "surfelregnet-corr.pt").write_bytes(b"the first run's weights")
    (run / "metrics.jsonl").write_text('{"step": 880}\n')
    argv = ["train", "--config", str(corr_config), "--out-dir", str(run), "--seed", "5"]
    assert main(argv) == 2
    line = one_error_line(capsys, "train")
    assert f"out_dir {run} already holds a run (surfelregnet-corr.pt, metrics.jsonl)" in line
    assert "give --no-resume to start over there, or another --out-dir" in line
    assert no_training == []  # refused before any work
    assert (run / "surfelregnet-corr.pt").read_bytes() == b"the first run's weights"
    # --no-resume starts over, as asked; a fresh folder needs nothing.
    assert main([*argv, "--no-resume"]) == 0
    assert main(["train", "--config", str(corr_config), "--out-dir", str(tmp_path / "new")]) == 0
    assert len(no_training) == 2


def test_train_export_into_the_run_folder_copies_only_what_is_missing(
    tmp_path, corr_config, capsys
):
    from surfelcore import load_model
    from surfelcore.nn._checkpoint import bundled_weights_name

    run = tmp_path / "run"
    argv = ["-q", "train", "--config", str(corr_config), "--out-dir", str(run)]
    assert main([*argv, "--export", str(run)]) == 0, capsys.readouterr().err
    exported = run / bundled_weights_name()
    assert f"exported {exported}" in capsys.readouterr().out
    assert load_model(exported).config.head == "correspondence"
    assert (run / "model_card.json").is_file()


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["train", "--export", ""], "--export"),
        (["train", "--kitti-root="], "--kitti-root"),
        (["register", "a.bin", "b.bin", "--weights", ""], "--weights"),
    ],
)
def test_an_empty_path_option_is_a_usage_error_naming_it(
    tmp_path, no_training, capsys, argv, option
):
    if argv[0] == "train":
        argv = [*argv, "--out-dir", str(tmp_path / "run")]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"error: argument {option}: must not be empty" in err, err
    assert no_training == [] and not (tmp_path / "run").exists()


@pytest.mark.skipif(not SOURCE.is_file(), reason=f"shared scans not found in {shared_data_dir()}")
def test_register_says_that_cameras_does_not_apply_to_two_surfel_files(tmp_path, capsys):
    pytest.importorskip("torch")
    src, tgt = tmp_path / "s.npz", tmp_path / "t.npz"
    for scan, out in ((SOURCE, src), (TARGET, tgt)):
        assert main(["-q", "surfels", str(scan), "-o", str(out)]) == 0
    capsys.readouterr()
    argv = ["-q", "register", "--network-only", "--set", "cameras=sensor"]
    assert main([*argv, str(src), str(tgt)]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("# p_target = T @ p_source") and len(out.splitlines()) == 5
    warnings = [line for line in err.splitlines() if line.startswith("WARNING ")]
    assert len(warnings) == 1, err
    assert "ignoring RegisterConfig field cameras from --set: both inputs are surfel" in err
    # A raw scan on either side gets its surfels with those cameras: no warning.
    assert main([*argv, str(src), str(TARGET)]) == 0
    assert "WARNING" not in capsys.readouterr().err


def _run_cli(argv: list[str], stdout: int, **env: str):  # noqa: ANN202 (CompletedProcess)
    """``python -m surfelcore ARGV`` in a fresh interpreter, its stdout onto ``stdout`` (a
    file descriptor); ``env``: variables to set, "" to unset one."""
    return _run_python(["-m", "surfelcore", *argv], stdout, **env)


def _run_python(args: list[str], stdout: int, *, shell: str = "", **env: str):  # noqa: ANN202
    """``python ARGS`` (this package importable) in a fresh interpreter, as :func:`_run_cli`;
    ``shell``: a ``sh -c`` line run around it, ``"$@"`` standing for the command."""
    import os
    import subprocess
    import sys

    from conftest import PACKAGE_PARENT

    child = dict(os.environ)
    child["PYTHONPATH"] = os.pathsep.join([PACKAGE_PARENT, child.get("PYTHONPATH", "")])
    for name, value in env.items():
        child.pop(name, None)
        if value:
            child[name] = value
    command = [sys.executable, *args]
    if shell:
        command = ["sh", "-c", shell, "sh", *command]
    return subprocess.run(
        command, stdout=stdout, stderr=subprocess.PIPE, text=True, env=child, timeout=120
    )


def _closed_pipe() -> int:
    """The write end of a pipe whose reader has left (`surfelcore ... | true`)."""
    import os

    read, write = os.pipe()
    os.close(read)
    return write


@pytest.mark.skipif(not SOURCE.is_file(), reason=f"shared scans not found in {shared_data_dir()}")
def test_register_writes_its_files_before_a_closed_stdout_and_ends_quietly(tmp_path):
    # `register SRC TGT -o T.txt | true` printed the pose first: unbuffered (as here), the print
    # failed the command with "error: Broken pipe" and T.txt was never written.
    import os

    import numpy as np

    pytest.importorskip("torch")
    pose, doc = tmp_path / "T.txt", tmp_path / "r.json"
    argv = ["-q", "register", "--network-only", str(SOURCE), str(TARGET)]
    stdout = _closed_pipe()
    try:
        out = _run_cli([*argv, "-o", str(pose), "--json", str(doc)], stdout, PYTHONUNBUFFERED="1")
        # Buffered, the print waits until main's flush: a quiet end there too (it was the
        # interpreter's "Exception ignored ... BrokenPipeError", exit code 120).
        version = _run_cli(["--version"], stdout, PYTHONUNBUFFERED="")
    finally:
        os.close(stdout)
    assert out.returncode == 141 and out.stderr == "", out.stderr  # 128 + SIGPIPE, as `cat`
    assert np.loadtxt(pose).shape == (4, 4) and doc.is_file()
    assert version.returncode == 141 and version.stderr == "", version.stderr


@pytest.mark.skipif(not SOURCE.is_file(), reason=f"shared scans not found in {shared_data_dir()}")
def test_eval_writes_its_csv_and_json_before_a_closed_stdout(tmp_path):
    # The table was printed first: with a closed stdout (`eval ... | head`) the command ended
    # after the whole run with neither file written.
    import os

    pytest.importorskip("small_gicp")
    argv = ["-q", "eval", "--pairs", "shared", "--shared", "hdl32", "--methods", "gicp"]
    stdout = _closed_pipe()
    try:
        out = _run_cli(
            [*argv, "--no-f1", "--no-warmup", "--output-dir", str(tmp_path)],
            stdout,
            PYTHONUNBUFFERED="1",
        )
    finally:
        os.close(stdout)
    assert out.returncode == 141 and out.stderr == "", out.stderr
    assert (
        len(list(tmp_path.glob("eval_*.csv"))) == 1 and len(list(tmp_path.glob("eval_*.json"))) == 1
    )


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
@pytest.mark.parametrize("unbuffered", ["1", ""])
def test_version_onto_a_full_disk_is_one_error_line(unbuffered):
    # It was a traceback from argparse's action (unbuffered), or the interpreter's "Exception
    # ignored ... OSError" at exit, code 120 (buffered); `config > /dev/full` is one line too.
    import os

    full = os.open("/dev/full", os.O_WRONLY)
    try:
        out = _run_cli(["--version"], full, PYTHONUNBUFFERED=unbuffered)
    finally:
        os.close(full)
    assert out.returncode == 2, out.stderr
    assert out.stderr.splitlines() == ["surfelcore: error: [Errno 28] No space left on device"]


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
@pytest.mark.parametrize("unbuffered", ["1", ""])
@pytest.mark.parametrize("argv", [["--help"], ["register", "--help"], ["demo", "-h"]])
def test_help_onto_a_full_disk_is_one_error_line_as_version_is(argv, unbuffered):
    # argparse drops an OSError of its messages: unbuffered, the help text was lost and the
    # command ended with code 0 (buffered, main's flush already failed it as for --version).
    import os

    full = os.open("/dev/full", os.O_WRONLY)
    try:
        out = _run_cli(argv, full, PYTHONUNBUFFERED=unbuffered)
    finally:
        os.close(full)
    assert out.returncode == 2, out.stderr
    assert out.stderr.splitlines() == ["surfelcore: error: [Errno 28] No space left on device"]


@pytest.mark.parametrize("unbuffered", ["1", ""])
@pytest.mark.parametrize("argv", [["--help"], ["register", "--help"]])
def test_help_onto_a_closed_stdout_ends_quietly_with_141(argv, unbuffered):
    # Unbuffered, it ended with code 0 (argparse dropped the BrokenPipeError), as if shown.
    import os

    stdout = _closed_pipe()
    try:
        out = _run_cli(argv, stdout, PYTHONUNBUFFERED=unbuffered)
    finally:
        os.close(stdout)
    assert out.returncode == 141 and out.stderr == "", out.stderr


def test_help_without_any_stdout_goes_to_stderr_as_argparse_does():
    # `surfelcore --help >&-`: no sys.stdout at all; the help went nowhere (argparse writes it
    # to stderr then).
    import subprocess

    out = _run_python(["-m", "surfelcore", "--help"], subprocess.PIPE, shell='exec "$@" >&-')
    assert out.returncode == 0 and out.stderr.startswith("usage: surfelcore"), out.stderr


def test_demo_writes_its_figure_before_a_closed_stdout_and_ends_quietly(tmp_path):
    # The results were printed before the figure was saved: with a closed stdout (`demo |
    # head -c0`, unbuffered) the command ended at the first line, and no figure was written.
    import os

    import numpy as np

    rng = np.random.default_rng(0)
    scan, figure = tmp_path / "scan.npy", tmp_path / "d.png"
    np.save(scan, rng.uniform(-20, 20, (3000, 3)).astype(np.float32))
    argv = ["-q", "demo", "--no-register", "--input", str(scan), "--output", str(figure)]
    stdout = _closed_pipe()
    try:
        out = _run_cli(argv, stdout, PYTHONUNBUFFERED="1")
    finally:
        os.close(stdout)
    assert out.returncode == 141 and out.stderr == "", out.stderr
    assert figure.read_bytes().startswith(b"\x89PNG")


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
@pytest.mark.parametrize("stdout", ["closed", "full"])
def test_a_demo_error_is_not_hidden_by_a_stdout_that_fails(tmp_path, stdout):
    # The lines gathered so far are printed before the error line; printed in a `finally`, a
    # closed stdout (`| head -c0`) turned a figure error into a quiet exit 141 and a full disk
    # into "No space left on device", the figure's error lost.
    import os

    import numpy as np

    scan = tmp_path / "scan.npy"
    np.save(scan, np.random.default_rng(0).uniform(-20, 20, (3000, 3)).astype(np.float32))
    code = (
        "import sys\nfrom surfelcore.cli import demo, main\n"
        "def broken(s, path):\n    raise ValueError('the figure broke')\n"
        "demo._figure = broken\n"
        f"sys.exit(main(['-q', 'demo', '--no-register', '--input', {str(scan)!r}, "
        f"'--output', {str(tmp_path / 'd.png')!r}]))\n"
    )
    fd = _closed_pipe() if stdout == "closed" else os.open("/dev/full", os.O_WRONLY)
    try:
        out = _run_python(["-c", code], fd, PYTHONUNBUFFERED="1")
    finally:
        os.close(fd)
    assert out.returncode == 2, out.stderr
    assert out.stderr.splitlines() == ["surfelcore demo: error: the figure broke"]


def test_demo_prints_its_lines_after_both_figures(tmp_path, capsys, monkeypatch):
    # Both figures are written before the first line, and the text is what it was, line by
    # line: the surfels' lines and figure, then the registration's lines and figure. The
    # registration demo's own work is replaced by a stub (the full demo: the Ctrl-C test).
    import numpy as np

    from surfelcore.cli import demo

    rng = np.random.default_rng(0)
    scan, first, second = tmp_path / "scan.npy", tmp_path / "s.png", tmp_path / "r.png"
    np.save(scan, rng.uniform(-20, 20, (3000, 3)).astype(np.float32))
    real_figure = demo._figure
    printed_before: list[str] = []

    def figure(s, path):  # noqa: ANN001, ANN202
        real_figure(s, path)
        printed_before.append(capsys.readouterr().out)

    def register_demo(args, lines):  # noqa: ANN001, ANN202
        args.registration_output.write_bytes(b"figure")
        printed_before.append(capsys.readouterr().out)
        lines.append(f"figure    {args.registration_output}")

    monkeypatch.setattr(demo, "_figure", figure)
    monkeypatch.setattr(demo, "_register_demo", register_demo)
    argv = ["-q", "demo", "--input", str(scan), "--output", str(first)]
    assert main([*argv, "--registration-output", str(second)]) == 0
    assert printed_before == ["", ""]
    lines = capsys.readouterr().out.splitlines()
    heads = [line[:10] for line in lines]
    assert heads[:4] == ["input     ", "surfels   ", "timing    ", "radius    "]
    assert set(heads[4:-2]) == {"          "} and lines[4].startswith("          range   0- 10")
    assert lines[-2:] == [f"figure    {first}", f"figure    {second}"]


def test_bench_harness_variable_that_points_nowhere_or_at_no_harness_is_one_line(
    tmp_path, capsys, monkeypatch
):
    # A missing file or a folder said "... or set $SURFELCORE_BENCH_HARNESS", which was set; a
    # file that is not Python, or has no main(), was a traceback (exit code 1).
    (tmp_path / "folder").mkdir()
    (tmp_path / "broken.py").write_text("def main(:\n")
    (tmp_path / "no_main.py").write_text("x = 1\n")
    cases = [
        ("missing.py", "$SURFELCORE_BENCH_HARNESS={h} names no file: point it at benchmarks/"),
        ("folder", "$SURFELCORE_BENCH_HARNESS={h} is a folder: point it at benchmarks/"),
        ("broken.py", "{h}: not valid Python: invalid syntax (line 1)"),
        ("no_main.py", "{h} has no main(argv, prog) function"),
    ]
    for name, expected in cases:
        harness = tmp_path / name
        monkeypatch.setenv("SURFELCORE_BENCH_HARNESS", str(harness))
        assert main(["bench", "--quick"]) == 2
        line = one_error_line(capsys, "bench")
        assert expected.format(h=harness) in line, line
        assert "or set $SURFELCORE_BENCH_HARNESS" not in line


def test_train_config_paths_that_point_nowhere_are_refused_before_any_work(
    tmp_path, no_training, capsys
):
    # They failed once the run folder was made, as "root: no KITTI sequence ..." and "no
    # checkpoint at ...", naming neither the setting nor the file.
    pytest.importorskip("torch")
    run = tmp_path / "run"
    cases = [
        ('kitti_root = "{d}/nowhere"', "key 'kitti_root' '{d}/nowhere': no such folder"),
        ('init_weights = "{d}/nowhere.pt"', "key 'init_weights' '{d}/nowhere.pt': no such file"),
        ('init_weights = "{d}"', "key 'init_weights' '{d}': is a folder, not a weights file"),
        ('kitti_root = ""', "key 'kitti_root' must not be empty"),
    ]
    config = tmp_path / "paths.toml"
    for setting, expected in cases:
        config.write_text(f"steps = 1\n{setting.format(d=tmp_path)}\n")
        assert main(["train", "--config", str(config), "--out-dir", str(run)]) == 2
        line = one_error_line(capsys, "train")
        assert f"{config}: {expected.format(d=tmp_path)}" in line, line
    assert no_training == [] and not run.exists()
    # --kitti-root given overrides the file's: that one is checked instead (and "bundled" is
    # no file, yet valid init_weights).
    config.write_text('steps = 1\nkitti_root = "/nowhere"\ninit_weights = "bundled"\n')
    argv = ["train", "--config", str(config), "--out-dir", str(run)]
    assert main([*argv, "--kitti-root", str(tmp_path)]) == 0, capsys.readouterr().err
    assert len(no_training) == 1
