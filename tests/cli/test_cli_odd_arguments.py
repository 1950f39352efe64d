"""Option combinations the commands used to take without a word: an ``eval`` option the chosen
pair set never reads (dropped, and recorded in the JSON as if used), and ``demo``'s two figures
given one file (the second replaced the first, after all the work). Each is now refused before
any work, in one line naming the options, exit code 2."""

from __future__ import annotations

import json

import pytest

from conftest import one_error_line
from surfelcore.cli import main
from surfelcore.data import shared_data_dir

SIMULATED = "the simulated pairs (--pairs sim-test, or perturb of sim-test) only"


@pytest.mark.parametrize(
    ("options", "cause"),
    [
        # sim-test's pairs come from their scenes' own seeds: seed 0's pairs, as if seed 5
        (["--pairs", "sim-test", "--seed", "5"], "--seed applies to --pairs perturb only"),
        (["--pairs", "sim-test", "--levels", "5:0.1"], "--levels applies to --pairs perturb"),
        (["--pairs", "sim-test", "--perturb-base", "shared"], "--perturb-base applies to"),
        (["--pairs", "sim-test", "--kitti-root", "{tmp}"], "--kitti-root applies to --pairs kitti"),
        # the real pairs as they are, whatever the sensor
        (
            ["--pairs", "shared", "--shared", "hdl32", "--sensor", "hdl32"],
            f"--sensor applies to {SIMULATED}",
        ),
        (
            ["--pairs", "shared", "--shared", "hdl32", "--azimuth-step", "1"],
            "--azimuth-step applies",
        ),
        (
            ["--pairs", "shared", "--shared", "hdl32", "--seed", "3"],
            "--seed applies to --pairs perturb",
        ),
        (
            ["--pairs", "perturb", "--perturb-base", "shared-hdl32", "--sensor", "vlp16"],
            f"--sensor applies to {SIMULATED}; --pairs perturb --perturb-base shared-hdl32 would",
        ),
        (
            ["--pairs", "kitti-test", "--kitti-root", "{tmp}", "--sensor", "hdl32"],
            "--sensor applies",
        ),
    ],
    ids=lambda x: " ".join(x) if isinstance(x, list) else None,
)
def test_eval_options_the_pair_set_would_ignore_are_refused(tmp_path, capsys, options, cause):
    options = [o.replace("{tmp}", str(tmp_path)) for o in options]
    # A cheap run if the check were missing: one coarse simulated pair, one baseline, no F1.
    extra = ["--num-pairs", "1", "--azimuth-step", "2"] if options[1] == "sim-test" else []
    out = tmp_path / "out"
    argv = ["eval", *options, *extra, "--methods", "gicp", "--no-f1", "--output-dir", str(out)]
    assert main(argv) == 2
    line = one_error_line(capsys, "eval")
    assert cause in line and line.endswith("would ignore it"), line
    assert not out.exists()


@pytest.mark.skipif(
    not (shared_data_dir() / "hdl32" / "source.bin").is_file(),
    reason=f"shared real scans not found in {shared_data_dir()}",
)
def test_eval_settings_file_may_hold_the_options_of_another_pair_set(tmp_path, capsys):
    """One file for several runs: its perturbation settings are not used for --pairs shared
    (and not refused by pair_set, which refuses them from a caller)."""
    pytest.importorskip("small_gicp", reason="the gicp baseline needs the [bench] extra")
    config = tmp_path / "eval.toml"
    config.write_text(
        'levels = "5:0.1"\nperturb_base = "shared-kitti"\nseed = 4\nsensor = "hdl32"\n'
        'methods = "gicp"\nno_f1 = true\nnum_threads = 1\n'
    )
    argv = ["-q", "eval", "--config", str(config), "--pairs", "shared", "--shared", "hdl32"]
    assert main([*argv, "--output-dir", str(tmp_path / "out")]) == 0
    doc = json.loads((tmp_path / "out" / "eval_shared.json").read_text())
    assert [r["pair"] for r in doc["records"]] == ["shared-hdl32"]
    # The same setting typed beside --pairs shared is the user's, for this run: refused.
    assert main([*argv, "--seed", "4", "--output-dir", str(tmp_path / "cli")]) == 2
    assert "--seed applies to --pairs perturb only" in one_error_line(capsys, "eval")
    assert not (tmp_path / "cli").exists()


@pytest.mark.parametrize("second", ["a.png", "sub/../a.png"])
def test_demo_figures_given_one_file_are_refused_before_any_work(tmp_path, capsys, second):
    first = tmp_path / "a.png"
    argv = ["demo", "--output", str(first), "--registration-output", str(tmp_path / second)]
    assert main(argv) == 2
    line = one_error_line(capsys, "demo")
    assert line.endswith("are one file; the second figure would replace the first: give two names")
    assert f"--output {first} and --registration-output " in line
    assert list(tmp_path.iterdir()) == []  # nothing made, no figure written


def test_demo_figure_names_that_are_one_file_through_a_link_are_refused(tmp_path, capsys):
    first = tmp_path / "a.png"
    first.write_bytes(b"old")
    (tmp_path / "b.png").hardlink_to(first)
    argv = ["demo", "--output", str(first), "--registration-output", str(tmp_path / "b.png")]
    assert main(argv) == 2
    assert "are one file" in one_error_line(capsys, "demo")
    assert first.read_bytes() == b"old"
    # --no-register writes one figure: its --registration-output is not checked
    argv = ["demo", "--no-register", "--output", str(first), "--registration-output", str(first)]
    assert main(argv) == 0
    assert first.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_an_option_of_an_argument_group_takes_a_negative_number_list():
    """The parser knew only the options added with its own add_argument: one of an argument
    group (or a mutually exclusive group) still read `--offset -1e3` as "expected one
    argument"."""
    from surfelcore.cli._args import Parser

    parser = Parser(prog="x")
    parser.add_argument_group("g").add_argument("--offset", type=float)
    parser.add_mutually_exclusive_group().add_argument("--origins", type=str)
    parser.add_argument("--flag", action="store_true")
    args = parser.parse_args(["--offset", "-1e3", "--orig", "-1,2,3", "--flag"])
    assert (args.offset, args.origins, args.flag) == (-1000.0, "-1,2,3", True)
