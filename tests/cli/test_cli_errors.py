"""User errors end in one line, ``surfelcore CMD: error: ...``, exit code 2, no traceback.

Runtime errors (a missing file, a broken settings file) come back from ``main()`` as 2;
argparse's own errors (a bad option value) raise ``SystemExit(2)``. Every case is run through
the real command (the real readers, parsers and library checks), in process, with capsys.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import surfelcore  # noqa: E402
from conftest import one_error_line
from surfelcore.cli import main

# the package under test (site-packages or a source tree): child processes get it first
PACKAGE_PARENT = str(Path(surfelcore.__file__).resolve().parents[1])

REPO = Path(__file__).resolve().parents[2]


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([PACKAGE_PARENT, env.get("PYTHONPATH", "")])
    env.update(extra)
    return env


@pytest.fixture()
def files(tmp_path: Path) -> Path:
    (tmp_path / "broken.toml").write_text("lr = \n")
    (tmp_path / "fast.toml").write_text('lr = "fast"\n')
    (tmp_path / "unknown.toml").write_text("bogus = 1\n")
    (tmp_path / "steps0.toml").write_text("steps = 0\n")
    (tmp_path / "model.toml").write_text('[model]\nattention_channels = "wide"\n')
    (tmp_path / "list.json").write_text("[1, 2]")
    (tmp_path / "bad.json").write_text("{bad")
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00garbage")
    (tmp_path / "folder").mkdir()
    (tmp_path / "empty.bin").write_bytes(b"")
    (tmp_path / "junk.bin").write_bytes(b"hello")
    (tmp_path / "scan.txt").write_text("1 2 3\n")
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)  # RecursionError
    (tmp_path / "deep.toml").write_text("a = " + "[" * 100_000 + "]" * 100_000)
    (tmp_path / "levels.toml").write_text(f"levels = [[1, {'9' * 400}]]\n")  # OverflowError
    (tmp_path / "settle.toml").write_text(f"settle = {'9' * 400}\n")
    (tmp_path / "pairs.toml").write_text("num_pairs = 9223372036854775807\n")  # hung
    os.mkfifo(tmp_path / "fifo.toml")  # was "no such settings file"; reading it would block
    # Valid TOML under another suffix: read as TOML and taken (a real YAML file: "not valid TOML")
    (tmp_path / "settings.yaml").write_text('steps = 1\npairs = "sim-test"\n')
    (tmp_path / "settings").write_text("steps = 1\n")
    (tmp_path / "upper.TOML").write_text("bogus = 1\n")  # the suffix in any case: read as TOML
    # One setting under both spellings: the later one silently won
    (tmp_path / "twice.toml").write_text("top-k = 1\ntop_k = 2\n")
    (tmp_path / "twice-eval.toml").write_text("num-pairs = 1\nnum_pairs = 2\n")
    (tmp_path / "twice-train.toml").write_text("[model]\nnum_points = 64\nnum-points = 32\n")
    (tmp_path / "twice.json").write_text('{"num_pairs": 1, "num_pairs": 2}')  # json kept the last
    return tmp_path


# (argv with {d} for the folder of `files`, command, a part of the message that names the cause)
RUNTIME_ERRORS = [
    (["train", "--config", "{d}/broken.toml"], "train", "broken.toml: not valid TOML"),
    (["train", "--config", "{d}/fast.toml"], "train", "key 'lr' must be a number, got 'fast'"),
    (["train", "--config", "{d}/unknown.toml"], "train", "unknown key 'bogus'"),
    (
        ["train", "--config", "{d}/steps0.toml"],
        "train",
        "TrainConfig.steps must be at least 1, got 0",
    ),
    (
        ["train", "--config", "{d}/model.toml"],
        "train",
        "table 'model': key 'attention_channels' must be an integer",
    ),
    (["train", "--config", "{d}/list.json"], "train", "list.json: must hold a table"),
    (["train", "--config", "{d}/bad.json"], "train", "bad.json: not valid JSON"),
    (["train", "--config", "{d}/binary.toml"], "train", "binary.toml: not a text file"),
    (["train", "--config", "{d}/missing.toml"], "train", "no such settings file"),
    (["train", "--config", "{d}/folder"], "train", "a folder, not a settings file"),
    (["train", "--kitti-root", "{d}/nowhere"], "train", "--kitti-root"),
    (["train", "--export", "{d}/a_file"], "train", "--export"),
    (["train", "--device", "tpu"], "train", "TrainConfig.device must be 'cpu', 'cuda' or"),
    (["demo", "--input", "{d}/missing.bin"], "demo", "missing.bin: no such file"),
    (["demo", "--input", "{d}/folder"], "demo", "is a folder, not a scan file"),
    (["demo", "--input", "{d}/empty.bin"], "demo", "empty.bin holds no points"),
    (["demo", "--input", "{d}/junk.bin"], "demo", "junk.bin is not a KITTI .bin file"),
    (["demo", "--input", "{d}/scan.txt"], "demo", "unsupported file type '.txt'"),
    (
        ["demo", "--output", "{d}/folder"],
        "demo",
        "{d}/folder is a folder; give a file name such as {d}/folder/x.png",
    ),
    (
        ["demo", "--output", "{d}/figure.foo"],
        "demo",
        "figure.foo: the format comes from the suffix",
    ),
    (
        ["demo", "--registration-output", "{d}/r.gif"],
        "demo",
        "--registration-output {d}/r.gif: the format comes from the suffix, one of .png",
    ),
    # the folders it would make: a file in their place failed mkdir after the surfels were made
    (["demo", "--output", "{d}/a_file/sub/d.png"], "demo", "a_file is a file, not a folder"),
    (["eval", "--pairs", "sim-test", "--methods", "nosuchmethod"], "eval", "nosuchmethod"),
    (["eval", "--methods", "icp"], "eval", "--pairs is required"),
    (["eval", "--pairs", "kitti-test", "--methods", "icp"], "eval", "needs --kitti-root"),
    (["eval", "--pairs", "kitti-test", "--kitti-root", "{d}/nowhere"], "eval", "no such folder"),
    (["eval", "--pairs", "shared", "--shared", "nope"], "eval", "unknown pair(s) ['nope']"),
    (["eval", "--pairs", "perturb", "--perturb-base", "nope"], "eval", "--perturb-base"),
    (["eval", "--pairs", "sim-test", "--sensor", "nope"], "eval", "--sensor"),
    (["eval", "--pairs", "sim-test", "--output-dir", "{d}/a_file"], "eval", "--output-dir"),
    (["eval", "--pairs", "sim-test", "--figure", "nope"], "eval", "--figure: unknown method"),
    (["eval", "--config", "{d}/unknown.toml"], "eval", "unknown key 'bogus'"),
    (["eval", "--config", "{d}/broken.toml"], "eval", "not valid TOML"),
    (["eval", "--config", "{d}/deep.json"], "eval", "deep.json: nested too deeply"),
    (["eval", "--config", "{d}/deep.toml"], "eval", "deep.toml: nested too deeply"),
    (["eval", "--config", "{d}/levels.toml"], "eval", "key 'levels' must look like"),
    (["eval", "--config", "{d}/settle.toml"], "eval", "key 'settle' must be a finite number"),
    (["eval", "--config", "{d}/pairs.toml"], "eval", "key 'num_pairs' must lie in [1, 100000]"),
    (["eval", "--config", "{d}/fifo.toml"], "eval", "fifo.toml: not a regular file"),
    (["train", "--config", "{d}/fifo.toml"], "train", "fifo.toml: not a regular file"),
    (
        ["train", "--config", "{d}/settings.yaml"],
        "train",
        "settings.yaml: a settings file must end in .toml or .json (any case), got suffix '.yaml'",
    ),
    (["eval", "--config", "{d}/settings.yaml"], "eval", "settings.yaml: a settings file must"),
    (
        ["register", "{d}/a.bin", "{d}/b.bin", "--config", "{d}/settings.yaml"],
        "register",
        "settings.yaml: a settings file must end in .toml or .json",
    ),
    (["train", "--config", "{d}/settings"], "train", "settings: a settings file must end in"),
    (["eval", "--config", "{d}/upper.TOML"], "eval", "upper.TOML: unknown key 'bogus'"),
    (
        ["register", "{d}/a.bin", "{d}/b.bin", "--config", "{d}/twice.toml"],
        "register",
        "twice.toml: keys 'top-k' (1) and 'top_k' (2) are the same setting; keep one",
    ),
    (
        ["eval", "--config", "{d}/twice-eval.toml"],
        "eval",
        "twice-eval.toml: keys 'num-pairs' (1) and 'num_pairs' (2) are the same setting",
    ),
    (
        ["eval", "--config", "{d}/twice.json"],
        "eval",
        "twice.json: not valid JSON: duplicate key 'num_pairs'",
    ),
    (
        ["train", "--config", "{d}/twice-train.toml"],
        "train",
        "twice-train.toml: table 'model': keys 'num_points' (64) and 'num-points' (32) are the",
    ),
    # The same --set field twice, under one spelling or both: the last one silently won
    (
        ["register", "{d}/a.bin", "{d}/b.bin", "--set", "top_k=1", "--set", "top_k=2"],
        "register",
        "--set: keys 'top_k' (1) and 'top_k' (2) are the same setting; keep one",
    ),
    (
        ["register", "{d}/a.bin", "{d}/b.bin", "--set", "top-k=3", "--set", "search=never"]
        + ["--set", "top_k=3"],
        "register",
        "--set: keys 'top-k' (3) and 'top_k' (3) are the same setting; keep one",
    ),
    # none is None only for a field that may be None: a bare word was the string "none"
    (
        ["register", "{d}/a.bin", "{d}/b.bin", "--set", "top_k=none"],
        "register",
        "--set: key 'top_k' cannot be none: RegisterConfig.top_k is int, never None (only "
        "correlation_plane_angle_deg may be None)",
    ),
    (
        ["register", "{d}/a.bin", "{d}/b.bin", "--set", "search=NONE"],
        "register",
        "--set: key 'search' cannot be NONE: RegisterConfig.search is str, never None",
    ),
    (
        ["register", "{d}/a.bin", "{d}/b.bin", "--set", "bogus=none"],
        "register",
        "--set: unknown key 'bogus'; known keys: search, ",
    ),
    # quoted, it is the string, which the field's own check refuses
    (
        ["register", "{d}/a.bin", "{d}/b.bin", "--set", 'correlation_plane_angle_deg="none"'],
        "register",
        "--set: RegisterConfig.correlation_plane_angle_deg must be",
    ),
]


@pytest.mark.parametrize(("argv", "command", "cause"), RUNTIME_ERRORS, ids=lambda x: str(x))
def test_user_error_is_one_line_and_exit_2(files, capsys, argv, command, cause):
    argv = [a.replace("{d}", str(files)) for a in argv]
    assert main(argv) == 2
    assert cause.replace("{d}", str(files)) in one_error_line(capsys, command)


def test_demo_makes_the_missing_folders_of_its_figure(tmp_path, capsys):
    """The check of demo's outputs is register's (check_output), but a missing folder is made,
    not refused: the default out/demo_surfels.png is in a folder a fresh clone lacks."""
    rng = np.random.default_rng(0)
    scan = tmp_path / "scan.npy"
    np.save(scan, rng.uniform(-20, 20, (3000, 3)).astype(np.float32))
    figure = tmp_path / "new" / "sub" / "d.png"
    argv = ["-q", "demo", "--no-register", "--input", str(scan), "--output", str(figure)]
    assert main(argv) == 0
    assert figure.read_bytes().startswith(b"\x89PNG")


def test_register_set_overrides_the_config_file_field_by_field(files):
    """--set over --config, as the command's help says: the same field in both is no error
    (unlike a field given twice in either), under either spelling."""
    from surfelcore.cli import build_parser
    from surfelcore.cli.register import _config

    (files / "register.toml").write_text('top-k = 3\nsearch = "fallback"\n')
    argv = ["register", "a.bin", "b.bin", "--config", str(files / "register.toml")]
    config, given = _config(build_parser().parse_args([*argv, "--set", "top_k=5"]))
    assert (config.top_k, config.search) == (5, "fallback")
    assert given == ["top_k", "search"]


@pytest.mark.parametrize("word", ["none", "None", "NONE"])
def test_register_set_none_is_none_for_a_field_that_may_be_none(files, capsys, word):
    """TOML has no null: `--set correlation_plane_angle_deg=none` was the string "none",
    refused as not a number, so the field's documented None could not be set from the CLI."""
    from surfelcore.cli import build_parser
    from surfelcore.cli.register import _config

    (files / "register.toml").write_text("correlation-plane-angle-deg = 45.0\ntop_k = 3\n")
    argv = ["register", "a.bin", "b.bin", "--config", str(files / "register.toml")]
    for key in ("correlation_plane_angle_deg", "correlation-plane-angle-deg"):
        config, given = _config(build_parser().parse_args([*argv, "--set", f"{key}={word}"]))
        assert config.correlation_plane_angle_deg is None and config.top_k == 3
        assert given == ["correlation_plane_angle_deg", "top_k"]
    # through main(): the setting passes, and the command goes on to the (missing) scans
    argv = ["register", f"{files}/a.bin", f"{files}/b.bin"]
    assert main([*argv, "--set", f"correlation_plane_angle_deg={word}"]) == 2
    assert "a.bin: no such file" in one_error_line(capsys, "register")


def test_train_on_a_missing_gpu_is_refused_before_any_work(files, capsys, tmp_path):
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("this torch sees a CUDA device")
    argv = ["train", "--device", "cuda", "--out-dir", str(tmp_path / "run")]
    assert main(argv) == 2
    assert "sees no CUDA device" in one_error_line(capsys, "train")
    assert not (tmp_path / "run").exists()


# Refused by the option's type before any work (argparse: usage, then one error line).
BAD_VALUES = [
    (["demo", "--voxel-size", "0"], "--voxel-size"),  # was silently 0.3 (`or default`)
    (["demo", "--voxel-size", "-1"], "--voxel-size"),
    (["demo", "--voxel-size", "nan"], "--voxel-size"),
    (["demo", "--voxel-size", "1e-300"], "--voxel-size"),  # said "no valid point"
    (["demo", "--num-threads", "-3"], "--num-threads"),
    (["demo", "--num-threads", "0"], "--num-threads"),
    (["demo", "--num-threads", "1000000"], "--num-threads"),  # libgomp would exit(1)
    # Above the library's max(256, cores): the CLI took up to 1,024, and the call then refused it.
    (["demo", "--num-threads", str(max(256, os.cpu_count() or 1) + 1)], "--num-threads"),
    (["demo", "--rotation-deg", "inf"], "--rotation-deg"),
    (["eval", "--pairs", "sim-test", "--num-threads", "-3"], "--num-threads"),
    (["eval", "--pairs", "nope"], "--pairs"),
    (["eval", "--pairs", "sim-test", "--num-pairs", "0"], "--num-pairs"),
    (["eval", "--pairs", "sim-test", "--num-pairs", "1" + "0" * 20], "--num-pairs"),  # hung
    (["eval", "--pairs", "sim-test", "--azimuth-step", "0"], "--azimuth-step"),
    (["eval", "--pairs", "sim-test", "--methods", ","], "--methods"),
    (["eval", "--pairs", "perturb", "--levels", "5deg"], "--levels"),
    (["eval", "--pairs", "perturb", "--levels", "5:0.1,nan:1"], "--levels"),
    (["eval", "--pairs", "perturb", "--seed", "-1"], "--seed"),
    (["eval", "--pairs", "sim-test", "--settle", "-0.1"], "--settle"),
    (["eval", "--pairs", "sim-test", "--settle", "nan"], "--settle"),
    (["train", "--steps", "0"], "--steps"),
    (["train", "--seed", "-1"], "--seed"),
    (["train", "--train-pairs", "many"], "--train-pairs"),
]


@pytest.mark.parametrize(("argv", "option"), BAD_VALUES, ids=lambda x: str(x))
def test_bad_option_value_exits_2_naming_the_option(capsys, argv, option):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith(f"surfelcore {argv[0]}: error: argument {option}"), last


@pytest.mark.parametrize("module", [["surfelcore", "train"], ["surfelcore.train"]], ids=str)
def test_console_script_and_train_module_print_one_line(files, module):
    # The real entry points, in a fresh interpreter: exit status 2 and no traceback.
    out = subprocess.run(
        [sys.executable, "-m", *module, "--config", str(files / "broken.toml")],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=60,
    )
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        f"surfelcore train: error: {files / 'broken.toml'}: not valid TOML: "
        "Invalid value (at line 1, column 6)"
    ]


@pytest.mark.parametrize("how", ["--debug", "SURFELCORE_DEBUG"])
def test_debug_shows_the_traceback(files, how):
    flag = ["--debug"] if how == "--debug" else []
    env = _env(SURFELCORE_DEBUG="1") if how == "SURFELCORE_DEBUG" else _env()
    out = subprocess.run(
        [sys.executable, "-m", "surfelcore", *flag, "demo", "--input", str(files / "junk.bin")],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert out.returncode == 1 and "Traceback" in out.stderr and "ValueError" in out.stderr


@pytest.mark.parametrize("value", ["", "0", "false", "False", "NO", "off", " 0 "])
def test_debug_variable_spelled_false_keeps_the_one_line(files, capsys, monkeypatch, value):
    monkeypatch.setenv("SURFELCORE_DEBUG", value)  # "false" turned tracebacks on
    assert main(["demo", "--input", str(files / "missing.bin")]) == 2
    assert "missing.bin: no such file" in one_error_line(capsys, "demo")


@pytest.mark.parametrize("value", ["1", "true", "yes", "on"])
def test_debug_variable_set_reraises(files, monkeypatch, value):
    from surfelcore.cli import CliError

    monkeypatch.setenv("SURFELCORE_DEBUG", value)
    with pytest.raises(CliError, match="missing.bin: no such file"):
        main(["demo", "--input", str(files / "missing.bin")])


def test_ctrl_c_exits_130_without_a_traceback(tmp_path):
    # The surfel figure is written before the registration demo (torch import, model load, two
    # make_surfels), which runs for seconds after it, so the signal lands in the command.
    # SIGINT back to its default in the child: a suite started in the background (`make test &`)
    # inherits SIG_IGN, and Python then installs no KeyboardInterrupt handler at all.
    import time

    figure = tmp_path / "d.png"
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "surfelcore", "demo", "--output", str(figure)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
        cwd=tmp_path,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 60
        while not figure.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert figure.exists() and proc.poll() is None
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    # What the demo found before the interrupt is printed all the same (after its figure).
    assert out.startswith("input"), out
    # 130, or (about one clean-clone CI run in thirty, not reproduced locally) death by the
    # re-raised SIGINT after the message: what a shell reports as 130 as well. The message and
    # no traceback are what the user sees either way.
    assert proc.returncode in (130, -signal.SIGINT), err
    assert err.strip().splitlines()[-1] == "surfelcore demo: interrupted" and "Traceback" not in err


def test_a_missing_optional_dependency_is_one_line_naming_it(tmp_path):
    code = (
        "import sys\n"
        "sys.modules['matplotlib'] = None  # as if not installed: its import raises\n"
        "from surfelcore.cli import main\n"
        f"sys.exit(main(['demo', '--no-register', '--output', {str(tmp_path / 'd.png')!r}]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), timeout=60
    )
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip() == (
        "surfelcore demo: error: matplotlib is not installed; pip install 'surfelcore[eval]'"
    )


def test_a_settings_file_with_a_byte_order_mark_reads_as_without(tmp_path):
    """A UTF-8 byte-order mark (what some Windows editors write first) failed as "not valid
    TOML (at line 1, column 1)" or JSON's "Unexpected UTF-8 BOM"."""
    from surfelcore._settings_file import read_table

    bom = b"\xef\xbb\xbf"
    for name, text in (("s.toml", 'top_k = 5\ncameras = "scan"\n'), ("s.json", '{"top_k": 5}')):
        plain, marked = tmp_path / name, tmp_path / f"bom-{name}"
        plain.write_text(text)
        marked.write_bytes(bom + text.encode())
        assert read_table(marked) == read_table(plain)
    # Only a leading mark is dropped: one inside a value is that value's character.
    (tmp_path / "inner.toml").write_bytes(b'cameras = "\xef\xbb\xbfscan"\n')
    assert read_table(tmp_path / "inner.toml") == {"cameras": "\ufeffscan"}
