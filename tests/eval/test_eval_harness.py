"""Baselines recover a small known motion; the harness, tables, files, figure and CLI."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from surfelcore.cli import main
from surfelcore.data import Pair, shared_data_dir
from surfelcore.eval import (
    METHODS,
    evaluate,
    format_rr_matrix,
    format_table,
    make_method,
    plot_registration,
    pose_of,
    register_method,
    registration_errors,
    write_csv,
    write_json,
)
from surfelcore.sim import HDL64E, make_pair

pytest.importorskip("open3d", reason="the baselines need the [bench] extra (open3d)")
pytest.importorskip("small_gicp", reason="the baselines need the [bench] extra (small_gicp)")

SENSOR = HDL64E.replace(azimuth_step_deg=0.3)


@pytest.fixture(scope="module")
def small_motion():
    """Two scans of one static street 1-3 m apart (a small, exactly known motion)."""
    s, t, T = make_pair(seed=8, sensor=SENSOR, min_distance=1.0)
    assert 1.0 <= np.linalg.norm(T[:3, 3]) < 3.5
    return Pair("small", s, t, T)


@pytest.mark.parametrize("name", ["icp", "fpfh_ransac", "gicp"])
def test_every_baseline_recovers_a_small_known_motion(small_motion, name):
    method = make_method(name, "outdoor", num_threads=2)
    T = pose_of(method(small_motion.source, small_motion.target))
    assert T.shape == (4, 4) and T.dtype == np.float64
    re, te = registration_errors(T, small_motion.T)
    assert re < 0.5 and te < 0.1, (re, te)
    # and not by accident: identity is metres off
    assert registration_errors(np.eye(4), small_motion.T)[1] > 1.0


def test_fpfh_ransac_survives_a_large_rotation(small_motion):
    """A global method: a 150 degree / 3 m perturbation of the source does not stop it."""
    from surfelcore.data import PerturbedPairs

    p = PerturbedPairs([small_motion], levels=[(150.0, 3.0)], seed=2)[0]
    T = make_method("fpfh_ransac")(p.source, p.target)
    re, te = registration_errors(T, p.T)
    assert re < 1.0 and te < 0.2, (re, te)


def test_registry_and_unavailable_methods(small_motion, tmp_path):
    assert {"icp", "fpfh_ransac", "gicp", "surfelcore"} <= set(METHODS)
    with pytest.raises(ValueError, match="name"):
        make_method("ndt")
    with pytest.raises(ValueError, match="profile"):
        make_method("icp", "underwater")

    def broken_factory(profile="outdoor", num_threads=None):
        raise ImportError("no module named 'fancy_reg'")

    register_method("test_broken", broken_factory, overwrite=True)
    with pytest.raises(ValueError, match="exists"):
        register_method("test_broken", broken_factory)
    exact = small_motion.T

    def oracle(source_points, target_points):
        return exact

    def sometimes(source_points, target_points):
        raise RuntimeError("diverged")

    def scaled(source_points, target_points):  # graded RE 0 / TE 0, a success, before
        return np.diag([2.0, 2.0, 2.0, 1.0])

    pairs = [small_motion]
    res = evaluate(
        pairs,
        {
            "oracle": oracle,
            "test_broken": "test_broken",
            "fails": sometimes,
            "scaled": scaled,
            "surfelcore": "surfelcore",
        },
        progress=False,
        compute_f1=True,
    )
    assert res.unavailable["test_broken"].startswith("ImportError")
    assert res.unavailable["fails"] == "RuntimeError: diverged"
    assert res.unavailable["scaled"].startswith(
        "ValueError: the method's pose must be a rigid pose"
    )
    # the network row is either a real result or unavailable with its reason, never a crash
    assert "surfelcore" in res.unavailable or res.summary()["all"]["surfelcore"]["pairs"] == 1
    s = res.summary()["all"]["oracle"]
    assert s["rr"] == 1.0 and s["re_median"] == 0.0 and s["f1_mean"] == 1.0
    table = format_table(res, "demo")
    assert "oracle" in table and "unavailable: ImportError" in table
    assert "100.0" in table
    rec = next(r for r in res.records if r["method"] == "oracle")
    assert rec["time_s"] >= 0 and rec["success"] and rec["success_2m"]
    # files
    c = write_csv(res, tmp_path / "r.csv")
    rows = list(csv.DictReader(c.open()))
    assert len(rows) == 5 and {r["method"] for r in rows} == {
        "oracle",
        "test_broken",
        "fails",
        "scaled",
        "surfelcore",
    }
    j = json.loads(write_json(res, tmp_path / "r.json", {"pairs": "toy"}).read_text())
    assert j["summary"]["all"]["oracle"]["rr"] == 1.0 and j["config"] == {"pairs": "toy"}
    assert "test_broken" in j["unavailable"]
    del METHODS["test_broken"]


@pytest.mark.parametrize("methods", [["icp", "gcip"], {"mine": "gcip"}])
def test_an_unknown_method_name_stops_the_run_before_any_pair(methods):
    """A typo ran every pair and showed the row as "unavailable"; now a ValueError up front."""

    def pairs():
        raise AssertionError("no pair may be loaded")
        yield  # pragma: no cover

    with pytest.raises(ValueError, match=r"unknown method \['gcip'\]"):
        evaluate(pairs(), methods, progress=False)


def test_every_timed_call_starts_after_the_settle_time(small_motion):
    """The harness idles ``settle_s`` before each timed call, and the idle is not timed."""
    import time

    calls = []

    def oracle(source_points, target_points):
        calls.append(time.perf_counter())
        return small_motion.T

    pairs = [small_motion, small_motion]
    res = evaluate(pairs, {"a": oracle, "b": oracle}, progress=False, compute_f1=False,
                   warmup=False, settle_s=0.2)  # fmt: skip
    gaps = np.diff(calls)
    assert len(calls) == 4 and np.all(gaps >= 0.2), gaps
    assert all(r["time_s"] < 0.1 for r in res.records)  # the oracle itself takes microseconds
    calls.clear()
    evaluate(pairs, {"a": oracle}, progress=False, compute_f1=False, warmup=False, settle_s=0)
    assert len(calls) == 2
    for bad in (-0.1, float("nan"), True, "1", 11.0):
        with pytest.raises(ValueError, match="settle_s"):
            evaluate(pairs, {"a": oracle}, progress=False, compute_f1=False, settle_s=bad)


def test_grouped_table_and_rr_matrix(small_motion):
    from surfelcore.data import PerturbedPairs

    pp = PerturbedPairs([small_motion], levels=[(5.0, 0.1), (90.0, 2.0)], seed=0)

    def truth_of_base(source_points, target_points):  # ignores the perturbation: fails at 90
        return small_motion.T

    res = evaluate(
        pp,
        {"base": truth_of_base},
        progress=False,
        compute_f1=False,
        group=lambda p: f"{p.meta['rotation_deg']:g}deg",
    )
    assert res.groups() == ["5deg", "90deg"]
    summ = res.summary()
    assert summ["5deg"]["base"]["rr"] == 0.0 and summ["90deg"]["base"]["rr"] == 0.0
    assert summ["5deg"]["base"]["re_median"] == pytest.approx(5.0, abs=1e-6)
    assert "[90deg]" in format_table(res) and "RR(%)" in format_rr_matrix(res)
    with pytest.raises(TypeError, match="group must return a str label, got NoneType"):
        evaluate(
            pp, {"base": truth_of_base}, progress=False, compute_f1=False, group=lambda p: None
        )


def test_json_takes_array_config_values(small_motion, tmp_path):
    res = evaluate([small_motion], {"exact": lambda s, t: small_motion.T}, progress=False,
                   compute_f1=False)  # fmt: skip
    path = write_json(res, tmp_path / "e.json", config={"T": np.eye(4), "v": np.float32(2.5)})
    config = json.loads(path.read_text())["config"]
    assert config["T"] == np.eye(4).tolist() and config["v"] == 2.5


@pytest.mark.parametrize("config", [Path("eval.toml"), [("pairs", "toy")], "pairs=toy"])
def test_json_config_must_be_a_mapping(small_motion, tmp_path, config):
    """A path (the config file instead of its table) was dict()'s "'PosixPath' object is not
    iterable", a list of pairs was taken, a string dict()'s "dictionary update sequence"."""
    res = evaluate([small_motion], {"exact": lambda s, t: small_motion.T}, progress=False,
                   compute_f1=False)  # fmt: skip
    with pytest.raises(TypeError, match="^config must be a mapping or None, got "):
        write_json(res, tmp_path / "e.json", config=config)
    assert not (tmp_path / "e.json").exists()


def test_csv_writes_array_fields_as_one_json_line(tmp_path):
    """A record field holding an array was written as NumPy's multi-line print, "..." past
    1000 values: not one line per record, and not the values."""
    from surfelcore.eval import EvalResult

    big = np.arange(2000.0).reshape(-1, 2)
    record = {"pair": "p", "group": "all", "method": "m", "re_deg": big, "te_m": np.float64(0.5)}
    record |= {"success": np.bool_(True), "precision": [1.0, float("nan")], "f1": np.array(0.25)}
    path = write_csv(EvalResult(records=[record], methods=["m"]), tmp_path / "a.csv")
    assert len(path.read_text().splitlines()) == 2  # the header and one row
    (row,) = csv.DictReader(path.open())
    assert np.array_equal(json.loads(row["re_deg"]), big)
    assert json.loads(row["precision"]) == [1.0, None]  # non-finite: null, as in write_json
    assert (row["te_m"], row["success"], row["f1"]) == ("0.5", "True", "0.25")
    with pytest.raises(TypeError, match=r"result.records\[0\]\['pair'\] must hold numbers"):
        write_csv(EvalResult(records=[{"pair": np.array([object()])}]), tmp_path / "b.csv")
    with pytest.raises(TypeError, match=r"result.records\[0\] must be a dict"):
        write_csv(EvalResult(records=[["p", "all"]]), tmp_path / "b.csv")  # an empty row before
    assert not (tmp_path / "b.csv").exists()


def test_figure_is_a_png(small_motion, tmp_path):
    path = plot_registration(
        small_motion.source,
        small_motion.target,
        small_motion.T,
        tmp_path / "fig" / "pair.png",
        T_gt=small_motion.T,
        method="exact",
    )
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def test_cli_sim_test(tmp_path, capsys):
    rc = main(
        [
            "eval",
            "--pairs",
            "sim-test",
            "--num-pairs",
            "1",
            "--methods",
            "icp,surfelcore",
            "--azimuth-step",
            "1.0",
            "--output-dir",
            str(tmp_path),
            "--figure",
            "icp",
            "--no-progress",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "RR(%)" in out and "icp" in out and "surfelcore" in out
    for suffix in (".csv", ".json", "_icp.png"):
        assert (tmp_path / f"eval_sim-test{suffix}").is_file()
    doc = json.loads((tmp_path / "eval_sim-test.json").read_text())
    assert doc["config"]["sensor"]["azimuth_step_deg"] == 1.0 and len(doc["records"]) == 2


def test_cli_perturb(tmp_path, capsys):
    rc = main(
        [
            "eval",
            "--pairs",
            "perturb",
            "--num-pairs",
            "1",
            "--methods",
            "icp",
            "--levels",
            "5:0.1,180:3.6",
            "--azimuth-step",
            "1.0",
            "--output-dir",
            str(tmp_path),
            "--no-f1",
            "--no-progress",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "[5deg/10cm]" in out and "[180deg/360cm]" in out
    rows = list(csv.DictReader((tmp_path / "eval_perturb.csv").open()))
    assert len(rows) == 2
    with pytest.raises(SystemExit) as exit_info:  # argparse's own error
        main(["eval", "--pairs", "perturb", "--levels", "5deg", "--methods", "icp"])
    assert exit_info.value.code == 2
    assert "--levels: must look like 5:0.1" in capsys.readouterr().err


def test_pose_of_accepts_arrays_tensors_and_result_objects():
    import torch

    T = np.arange(16.0).reshape(4, 4)
    assert np.array_equal(pose_of(T), T)  # not its transpose (arrays have a .T)
    assert np.array_equal(pose_of(T.tolist()), T)
    assert np.array_equal(pose_of(torch.from_numpy(T)), T)

    class Result:
        transformation = T

    assert np.array_equal(pose_of(Result()), T)
    with pytest.raises(ValueError, match="4x4"):
        pose_of(np.eye(3))


@pytest.mark.skipif(
    not (shared_data_dir() / "hdl32" / "source.bin").is_file(),
    reason=f"shared real scans not found in {shared_data_dir()}",
)
def test_cli_shared_hdl32(tmp_path, capsys):
    rc = main(
        [
            "eval",
            "--pairs",
            "shared",
            "--shared",
            "hdl32",
            "--methods",
            "gicp",
            "--output-dir",
            str(tmp_path),
            "--no-f1",
            "--no-progress",
        ]
    )
    assert rc == 0
    doc = json.loads((tmp_path / "eval_shared.json").read_text())
    rec = doc["records"][0]
    assert rec["pair"] == "shared-hdl32" and rec["success"]  # the easy pair (0.5 m apart)
    assert main(["eval", "--pairs", "shared", "--methods", "nope"]) == 2
    assert "unknown method(s) ['nope']" in capsys.readouterr().err


@pytest.mark.skipif(
    not (shared_data_dir() / "hdl32" / "source.bin").is_file(),
    reason=f"shared real scans not found in {shared_data_dir()}",
)
@pytest.mark.parametrize(
    "name",
    [
        "surfelcore_nosearch",
        "surfelcore_f32",
        "surfelcore_untrained",
        "surfelcore_untrained_nosearch",
        "surfelcore_nonet",
        "surfelcore_v1",
    ],
)
def test_ablation_methods_register_the_hdl32_pair(name):
    """Every ablation row of Table 3 runs through register (the no-network stand-in included,
    whose predict must accept what register passes) and registers the easy real pair."""
    from surfelcore.data import load_shared_pair
    from surfelcore.eval import is_success, registration_errors

    pair = load_shared_pair("hdl32")
    T = make_method(name, "outdoor", num_threads=2)(pair.source, pair.target)
    assert is_success(*registration_errors(T, pair.T), 5.0, 0.6)


@pytest.mark.skipif(
    not (shared_data_dir() / "3dmatch" / "redkitchen_000.bin").is_file(),
    reason=f"shared real scans not found in {shared_data_dir()}",
)
def test_surfelcore_registers_the_3dmatch_pair_indoors():
    """The indoor profile makes surfels with register's virtual cameras: with make_surfels' own
    ring (horizontal, about the fragment's z axis) all but 41 of the RGB-D fragment's 12,984
    surfels had radius 1 (no confidence), and register ended 121 degrees off."""
    from surfelcore.data import load_shared_pair
    from surfelcore.eval import is_success, registration_errors

    pair = load_shared_pair("3dmatch")
    T = make_method("surfelcore", "indoor", num_threads=2)(pair.source, pair.target)
    assert is_success(*registration_errors(T, pair.T), 15.0, 0.3)  # the indoor bounds


def test_f1_is_scored_on_the_finite_rows_of_a_scan(small_motion):
    """A scan with NaN rows (an organized cloud's no-returns) stopped the whole run with
    fpfh_correspondences' "source must be finite", naming no pair."""
    source = small_motion.source.copy()
    source[::50, :3] = np.nan
    pair = Pair("with_nan_rows", source, small_motion.target, small_motion.T)

    def oracle(source_points, target_points):
        return small_motion.T

    res = evaluate([pair], {"oracle": oracle}, progress=False, warmup=False, settle_s=0)
    (record,) = res.records
    assert record["success"] and record["f1"] is not None and record["f1"] > 0.5
    empty = Pair("all_nan", np.full_like(source, np.nan), small_motion.target, small_motion.T)
    with pytest.raises(ValueError, match="pair 'all_nan': source must be a non-empty"):
        evaluate([empty], {"oracle": oracle}, progress=False, warmup=False, settle_s=0)
