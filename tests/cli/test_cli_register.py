"""``surfelcore surfels`` and ``surfelcore register`` through the real commands on the shared
HDL-32E pair: the same surfels and poses as the library calls, settings from --set / --config,
and one-line errors."""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

import surfelcore
from conftest import one_error_line
from surfelcore.cli import main
from surfelcore.config import RegisterConfig
from surfelcore.data import shared_data_dir

HDL32 = shared_data_dir() / "hdl32"
SOURCE, TARGET = HDL32 / "source.bin", HDL32 / "target.bin"
needs_hdl32 = pytest.mark.skipif(
    not SOURCE.is_file(), reason=f"shared real scans not found in {shared_data_dir()}"
)


def _scan(path):
    points, intensity = surfelcore.read_points(path)
    return np.column_stack([points, intensity])


@needs_hdl32
@pytest.mark.parametrize("suffix", [".npz", ".ply"])
def test_surfels_writes_what_make_surfels_makes(tmp_path, capsys, suffix):
    out = tmp_path / f"src{suffix}"
    rc = main(["surfels", str(SOURCE), "-o", str(out), "--voxel-size", "0.5", "--num-threads", "1"])
    assert rc == 0
    assert f"wrote {out}" in capsys.readouterr().out
    want = surfelcore.make_surfels(*surfelcore.read_points(SOURCE), voxel_size=0.5)
    got = surfelcore.read_surfels(out)
    for name in ("positions", "normals", "radii", "intensity", "valid"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name


@needs_hdl32
def test_register_prints_the_library_pose_and_writes_it(tmp_path, capsys):
    out, doc, fig = tmp_path / "T.txt", tmp_path / "r.json", tmp_path / "r.png"
    args = ["-q", "register", str(SOURCE), str(TARGET), "-o", str(out), "--json", str(doc)]
    assert main([*args, "--figure", str(fig)]) == 0
    assert fig.read_bytes().startswith(b"\x89PNG")
    printed = capsys.readouterr().out
    assert printed == out.read_text() and printed.startswith("# p_target = T @ p_source")
    want = surfelcore.register(_scan(SOURCE), _scan(TARGET))
    assert np.array_equal(np.loadtxt(out), want.transformation)  # %.17g round-trips float64
    result = json.loads(doc.read_text())
    assert np.array_equal(result["transformation"], want.transformation)
    assert np.array_equal(result["network_transformation"], want.network_transformation)
    assert result["searched"] == want.searched and result["refine"] is True
    assert result["config"] == json.loads(json.dumps(RegisterConfig().__dict__))
    # the reference pose is a GICP estimate: within a degree and a few centimetres of it
    reference = np.loadtxt(HDL32 / "T_target_source.txt")
    assert np.linalg.norm(want.transformation[:3, 3] - reference[:3, 3]) < 0.05


@needs_hdl32
def test_register_takes_surfel_files_settings_and_the_network_alone(tmp_path, capsys):
    src = tmp_path / "src.npz"
    assert main(["-q", "surfels", str(SOURCE), "-o", str(src), "--cameras", "scan"]) == 0
    capsys.readouterr()
    config = tmp_path / "register.toml"
    config.write_text('search = "fallback"\nfinal-surfels = 500\n')
    doc = tmp_path / "r.json"
    args = ["-q", "register", str(src), str(TARGET), "--config", str(config)]
    args += ["--set", "search=never", "--network-only", "--json", str(doc)]
    assert main(args) == 0
    result = json.loads(doc.read_text())
    assert result["config"]["search"] == "never"  # --set wins over the file
    assert result["config"]["final_surfels"] == 500
    assert result["refine"] is False
    assert result["transformation"] == result["network_transformation"]
    cfg = RegisterConfig(search="never", final_surfels=500)
    want = surfelcore.register(
        surfelcore.read_surfels(src), _scan(TARGET), refine=False, config=cfg
    )
    assert np.array_equal(np.loadtxt(capsys.readouterr().out.splitlines()), want.transformation)


@needs_hdl32
def test_register_set_none_reaches_the_library(tmp_path, capsys):
    """`--set correlation_plane_angle_deg=none`: the correlation keeps the ground surfels, as
    RegisterConfig(correlation_plane_angle_deg=None) does (TOML has no null; the bare word was
    the string "none", refused)."""
    doc = tmp_path / "r.json"
    args = ["-q", "register", str(SOURCE), str(TARGET), "--json", str(doc)]
    args += ["--set", "correlation_plane_angle_deg=None", "--set", "search=always"]
    assert main(args) == 0
    result = json.loads(doc.read_text())
    assert result["config"]["correlation_plane_angle_deg"] is None
    cfg = RegisterConfig(correlation_plane_angle_deg=None, search="always")
    want = surfelcore.register(_scan(SOURCE), _scan(TARGET), config=cfg)
    assert np.array_equal(np.loadtxt(capsys.readouterr().out.splitlines()), want.transformation)


def _write_scan_ply(path, scan):
    """A scanner's binary .ply: x, y, z, intensity (no surfel properties)."""
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {len(scan)}\n"
    header += "".join(f"property float {n}\n" for n in ("x", "y", "z", "intensity"))
    path.write_bytes((header + "end_header\n").encode() + scan.astype("<f4").tobytes())


@needs_hdl32
def test_register_reads_a_surfel_ply_as_surfels_and_a_scan_ply_as_points(tmp_path, capsys):
    src, tgt = tmp_path / "src.ply", tmp_path / "tgt.ply"
    assert main(["-q", "surfels", str(SOURCE), "-o", str(src), "--cameras", "scan"]) == 0
    _write_scan_ply(tgt, _scan(TARGET))
    capsys.readouterr()
    assert main(["-q", "register", str(src), str(tgt), "--network-only"]) == 0
    got = np.loadtxt(capsys.readouterr().out.splitlines())
    want = surfelcore.register(surfelcore.read_surfels(src), _scan(TARGET), refine=False)
    assert np.array_equal(got, want.transformation)
    # read as a scan, the surfel file's centres would have been voxelised into other surfels
    as_scan = surfelcore.register(surfelcore.read_points(src)[0], _scan(TARGET), refine=False)
    assert not np.array_equal(got, as_scan.transformation)


@needs_hdl32
@pytest.mark.parametrize(
    "extra, message",
    [
        (["--set", "bogus=1"], "--set: unknown key 'bogus'; known keys: search, "),
        (["--set", "search=nevr"], "--set: RegisterConfig.search must be one of"),
        (["--set", "top_k=3\ny=4"], "--set: a VALUE is one line"),
        (["--weights", __file__], "is not a readable surfelcore checkpoint (torch.load with"),
        (["--set", "final_surfels=2.5"], "final_surfels must be an integer"),
        (["--set", "search"], "--set wants NAME=VALUE"),
        (["--weights", "v9"], "--weights v9: neither a bundled version"),
        (["--output", "T.csv"], "--output T.csv: the format comes from the suffix"),
        (["--figure", "r.gif"], "--figure r.gif: the format comes from the suffix"),
        (["--config", "missing.toml"], "no such settings file"),
        # tomllib's int() past Python's digit limit: "Exceeds the limit (4300 digits) ... use
        # sys.set_int_max_str_digits()", naming neither --set nor the key
        (
            ["--set", "top_k=" + "9" * 5000],
            "--set: key 'top_k': VALUE is an integer of 5000 digits, more than Python reads",
        ),
    ],
)
def test_register_errors_are_one_line(capsys, extra, message):
    rc = main(["register", str(SOURCE), str(TARGET), *extra])
    assert rc == 2
    assert message in one_error_line(capsys, "register")


def test_register_and_surfels_refuse_missing_scans_and_bad_options(tmp_path, capsys):
    assert main(["register", str(tmp_path / "none.bin"), str(tmp_path)]) == 2
    line = one_error_line(capsys, "register")
    assert "source " in line and "none.bin: no such file" in line
    assert main(["surfels", str(tmp_path), "-o", str(tmp_path / "s.npz")]) == 2
    assert "is a folder, not a scan file" in one_error_line(capsys, "surfels")
    with pytest.raises(SystemExit) as exc:
        main(["register", "a.bin", "b.bin", "--sensor-origins", "1,2,3"])
    assert exc.value.code == 2
    assert "six finite numbers" in capsys.readouterr().err
    # --k below make_surfels' 3 is the option's error (it was the library's "k must be ...").
    with pytest.raises(SystemExit) as exc:
        main(["surfels", "a.bin", "-o", str(tmp_path / "s.npz"), "--k", "2"])
    assert exc.value.code == 2
    assert "argument --k: must be at least 3" in capsys.readouterr().err


@needs_hdl32
def test_register_untrained_is_the_eval_ablation_network(tmp_path, capsys):
    from surfelcore.eval import make_method

    doc = tmp_path / "r.json"
    rc = main(
        ["-q", "register", str(SOURCE), str(TARGET), "--untrained", "--network-only"]
        + ["--json", str(doc)]
    )
    assert rc == 0
    result = json.loads(doc.read_text())
    assert result["weights"].startswith("untrained")
    pair = surfelcore.data.load_shared_pair("hdl32")
    method = make_method("surfelcore_untrained_net")
    assert np.array_equal(result["transformation"], method(pair.source, pair.target))


@needs_hdl32
def test_register_config_errors_name_the_file(tmp_path, capsys):
    config = tmp_path / "bad.toml"
    config.write_text('top_k = "three"\n')
    assert main(["register", str(SOURCE), str(TARGET), "--config", str(config)]) == 2
    assert f"{config}: RegisterConfig.top_k must be an integer" in one_error_line(
        capsys, "register"
    )


@contextlib.contextmanager
def _fifo(path):
    """A FIFO at ``path`` with a reader open, so that a command that wrongly writes to it
    returns (and the test fails) rather than blocking until a reader comes."""
    os.mkfifo(path)
    reader = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        yield path
    finally:
        os.close(reader)


@needs_hdl32
@pytest.mark.parametrize(
    "command, option, name",
    [
        ("register", "--output", "T.txt"),  # hung after printing the pose
        ("register", "--json", "r.json"),  # hung too
        ("register", "--figure", "r.png"),  # "File or stream is not seekable", after the work
        ("surfels", "--output", "s.npz"),
        ("demo", "--output", "d.png"),
        ("demo", "--registration-output", "r.png"),
    ],
)
def test_outputs_that_are_not_regular_files_are_refused_first(
    tmp_path, capsys, command, option, name
):
    with _fifo(tmp_path / name) as fifo:
        argv = {
            "register": ["register", str(SOURCE), str(TARGET), "--network-only"],
            "surfels": ["surfels", str(SOURCE)],
            "demo": ["demo", "--output", str(tmp_path / "d0.png")],
        }[command]
        assert main([*argv, option, str(fifo)]) == 2
    line = one_error_line(capsys, command)
    assert f"{option} {fifo} exists and is not a regular file" in line
    assert not (tmp_path / "d0.png").exists()  # demo: refused before its first figure


@needs_hdl32
def test_register_writes_no_output_when_another_is_refused_or_fails(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    ok_txt, ok_json = out / "ok.txt", out / "ok.json"
    args = ["register", str(SOURCE), str(TARGET), "--network-only", "-o", str(ok_txt)]
    with _fifo(tmp_path / "fifo.png") as fifo:
        assert main([*args, "--figure", str(fifo), "--json", str(ok_json)]) == 2
    assert "--figure" in one_error_line(capsys, "register")
    assert sorted(p.name for p in out.iterdir()) == []  # ok.txt was written, then the error

    # A figure that fails while it is written, after the registration: nothing is left either.
    import surfelcore.eval

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device", str(args[3]))

    monkeypatch.setattr(surfelcore.eval, "plot_registration", broken)
    fig = out / "r.png"
    assert main([*args, "--figure", str(fig), "--json", str(ok_json)]) == 2
    assert "No space left on device" in one_error_line(capsys, "register")
    assert sorted(p.name for p in out.iterdir()) == []  # no ok.txt, no hidden parts


@needs_hdl32
@pytest.mark.parametrize("suffix", [".ply", ".npz"])
def test_surfels_refuses_a_surfel_file_as_its_scan(tmp_path, capsys, suffix):
    made = tmp_path / f"o{suffix}"
    assert main(["-q", "surfels", str(SOURCE), "-o", str(made), "--voxel-size", "0.5"]) == 0
    capsys.readouterr()
    out = tmp_path / "o2.npz"
    assert main(["surfels", str(made), "-o", str(out)]) == 2
    line = one_error_line(capsys, "surfels")
    assert f"scan {made} is a surfel file written by surfelcore surfels, not a scan" in line
    assert not out.exists()  # a .ply's centres were made into surfels again, without a word


@needs_hdl32
def test_register_network_only_warns_about_refinement_settings(tmp_path, capsys):
    args = ["register", str(SOURCE), str(TARGET), "--network-only", "--set", "cameras=sensor"]
    assert main([*args, "--set", "search=always", "--set", "top_k=5"]) == 0
    warnings = [x for x in capsys.readouterr().err.splitlines() if x.startswith("WARNING ")]
    assert len(warnings) == 1, warnings
    assert (
        "--network-only: ignoring RegisterConfig field(s) search, top_k from --set" in (warnings[0])
    )
    # the fields the network reads are no cause for a warning
    assert main(args) == 0
    assert "WARNING" not in capsys.readouterr().err


def test_register_sensor_origins_are_bounded(capsys):
    from surfelcore.cli.register import MAX_SENSOR_ORIGIN, _origins

    with pytest.raises(SystemExit) as exc:
        main(["register", "a.bin", "b.bin", "--sensor-origins", "1e308,0,0,0,0,0"])
    assert exc.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("surfelcore register: error: argument --sensor-origins: each ")
    assert "within 1e+07 m of its frame's origin" in last
    # a UTM northing is fine
    assert _origins(f"0,{MAX_SENSOR_ORIGIN},0,-{MAX_SENSOR_ORIGIN},0,0")[0][1] == 1e7


def test_a_number_list_option_takes_a_value_that_starts_with_minus(tmp_path, capsys):
    # `--sensor-origins -1,2,...` was argparse's "expected one argument" (it read the value as
    # an option: only -5 or -.5 looked like a negative number to it), and so was a number
    # argparse does not take for one (`--rotation-deg -1e1`); only `--OPTION=-1,...` worked.
    from surfelcore.cli import build_parser

    parser = build_parser()
    want = ((-1.0, 2.0, 0.5), (0.0, -0.25, 1.7))
    for given in (
        ["--sensor-origins", "-1,2,0.5,0,-0.25,1.7"],
        ["--sensor-origins=-1,2,0.5,0,-0.25,1.7"],
        ["--sensor-orig", "-1,2,0.5,0,-0.25,1.7"],  # an abbreviation, as argparse allows
    ):
        assert parser.parse_args(["register", "a.bin", "b.bin", *given]).sensor_origins == want
    assert parser.parse_args(["demo", "--rotation-deg", "-1e1"]).rotation_deg == -10.0
    assert parser.parse_args(["demo", "--rotation-deg", "-5"]).rotation_deg == -5.0
    # Past the parser: the command runs (and finds no scan).
    origins = ["--sensor-origins", "-1,2,0.5,0,-0.25,1.7"]
    assert main(["register", str(tmp_path / "none.bin"), str(tmp_path), *origins]) == 2
    assert "none.bin: no such file" in one_error_line(capsys, "register")
    # A bad list is the option's own error, not "expected one argument".
    with pytest.raises(SystemExit) as exc:
        main(["register", "a.bin", "b.bin", "--sensor-origins", "-1,2"])
    assert exc.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("surfelcore register: error: argument --sensor-origins: must be six")
    # A value that is no number list is still read as an option, a flag never takes one, and
    # nothing after `--` changes.
    with pytest.raises(SystemExit):
        main(["register", "a.bin", "b.bin", "--sensor-origins", "-x"])
    assert "argument --sensor-origins: expected one argument" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["register", "a.bin", "b.bin", "--network-only", "-1,2"])
    assert "unrecognized arguments: -1,2" in capsys.readouterr().err
    args = parser.parse_args(["register", "--output", "T.txt", "--", "-1", "-2,3"])
    assert (str(args.source), str(args.target), str(args.output)) == ("-1", "-2,3", "T.txt")


@needs_hdl32
def test_an_output_that_is_an_input_is_refused_before_any_work(tmp_path, capsys):
    """It was replaced without a word: `surfels scan.ply -o scan.ply` left the surfels and lost
    the scan; `register --json` onto its --config file lost the settings, and onto the .json
    beside its --weights checkpoint left a checkpoint that no longer loaded."""
    scan = tmp_path / "scan.ply"
    _write_scan_ply(scan, _scan(SOURCE))
    link = tmp_path / "link.ply"  # the same file under another name
    link.symlink_to(scan)
    before = scan.read_bytes()
    for out in (scan, link):
        assert main(["surfels", str(scan), "-o", str(out)]) == 2
        line = one_error_line(capsys, "surfels")
        assert f"--output {out} is the scan ({scan}); writing it would replace that input" in line
    assert scan.read_bytes() == before

    config = tmp_path / "r.json"
    config.write_text('{"top_k": 2}')
    args = ["register", str(SOURCE), str(TARGET), "--network-only"]
    assert main([*args, "--config", str(config), "--json", str(config)]) == 2
    assert f"--json {config} is the --config file ({config})" in one_error_line(capsys, "register")
    assert config.read_text() == '{"top_k": 2}'

    import shutil

    bundled = Path(surfelcore.__file__).parent / "nn" / "weights" / "surfelregnet-v3"
    weights, sidecar = tmp_path / "w.pt", tmp_path / "w.json"
    shutil.copy(bundled.with_suffix(".pt"), weights)
    shutil.copy(bundled.with_suffix(".json"), sidecar)
    assert main([*args, "--weights", str(weights), "--json", str(sidecar)]) == 2
    assert f"--json {sidecar} is the --weights file's .json" in one_error_line(capsys, "register")
    assert sidecar.read_bytes() == bundled.with_suffix(".json").read_bytes()
    # a new output, or one that is no input, is written as before
    assert main(["-q", *args, "--weights", "v3", "--json", str(tmp_path / "w2.json")]) == 0


@needs_hdl32
def test_register_writes_outputs_whose_names_are_long_but_legal(tmp_path, capsys):
    """Each output went through a hidden ``.NAME.part.SUFFIX`` beside it, 7 characters longer:
    a legal name of 249 to 255 characters failed after the registration, with "File name too
    long" naming that hidden file."""
    stem = "b" * 250  # "b" * 250 + ".json": 255 characters, the most a name may have
    outputs = {"-o": ".txt", "--json": ".json", "--figure": ".png"}
    args = ["-q", "register", str(SOURCE), str(TARGET), "--network-only"]
    for option, suffix in outputs.items():
        args += [option, str(tmp_path / f"{stem}{suffix}")]
    umask = os.umask(0o022)
    try:
        assert main(args) == 0
    finally:
        os.umask(umask)
    printed = capsys.readouterr().out
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(f"{stem}{suffix}" for suffix in outputs.values())  # no hidden parts
    pose = tmp_path / f"{stem}.txt"
    assert pose.read_text() == printed
    assert json.loads((tmp_path / f"{stem}.json").read_text())["refine"] is False
    assert (tmp_path / f"{stem}.png").read_bytes()[:4] == b"\x89PNG"
    assert (pose.stat().st_mode & 0o777) == 0o644  # what open() gives, not mkstemp's 0600


def test_a_failure_renaming_an_output_into_place_names_its_option(tmp_path):
    """A failure at the end, the sync or rename of a written part (here a folder made at the
    output's place during the work), was an OSError line without the option that named it."""
    from surfelcore.cli import CliError
    from surfelcore.cli.register import _write_all

    pose = tmp_path / "T.txt"

    def write(part):  # noqa: ANN001, ANN202
        part.write_text("pose")
        pose.mkdir()  # something else takes the name meanwhile
        (pose / "kept").write_text("")

    with pytest.raises(CliError, match=rf"^--output {pose}: cannot write it: "):
        _write_all([("--output", pose, write)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["T.txt"]  # no part left behind
