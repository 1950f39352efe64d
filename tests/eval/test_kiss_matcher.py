"""KISS-Matcher baselines on a real pair, their unavailable rows, and the real/ shared pairs."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from surfelcore.data import (
    SHARED_PAIRS,
    Pair,
    PerturbedPairs,
    load_shared_pair,
    shared_data_dir,
    transform_points,
)
from surfelcore.eval import (
    evaluate,
    format_table,
    make_method,
    method_params,
    pair_set,
    registration_errors,
)

try:
    import kiss_matcher  # noqa: F401

    _HAVE_KISS = True
except ImportError:
    _HAVE_KISS = False

needs_kiss = pytest.mark.skipif(
    not _HAVE_KISS, reason="KISS-Matcher is not installed (pip install kiss-matcher)"
)

import surfelcore  # noqa: E402

# the package under test (site-packages or a source tree): child processes get it first
PACKAGE_PARENT = str(Path(surfelcore.__file__).resolve().parents[1])
REAL = ("ouster_tilted", "kitti07_sparse", "eth_rotating_laser")


def _needs_shared(*names: str) -> None:
    for n in names:
        f = shared_data_dir() / SHARED_PAIRS[n].source
        if not f.is_file():
            pytest.skip(f"shared real scans not found ({f}); set SURFELCORE_SHARED_DATA")


@pytest.fixture(scope="module")
def hdl32() -> Pair:
    _needs_shared("hdl32")
    return load_shared_pair("hdl32")


@needs_kiss
def test_kiss_matcher_registers_the_hdl32_pair(hdl32):
    method = make_method("kiss_matcher", "outdoor")
    re, te = registration_errors(method(hdl32.source, hdl32.target), hdl32.T)
    assert re < 5.0 and te < 0.6, (re, te)
    assert method.last_valid is True


@needs_kiss
def test_kiss_matcher_registers_the_hdl32_pair_rotated_by_120_degrees(hdl32):
    """A global method: the identity is 120 degrees off, KISS-Matcher still registers it."""
    p = PerturbedPairs([hdl32], levels=[(120.0, 2.0)], seed=3)[0]
    assert registration_errors(np.eye(4), p.T)[0] > 100.0
    re, te = registration_errors(make_method("kiss_matcher")(p.source, p.target), p.T)
    assert re < 5.0 and te < 0.6, (re, te)
    # GICP from KISS-Matcher's pose lands on the reference (itself a GICP optimum)
    gicp = make_method("kiss_matcher_gicp", "outdoor", num_threads=2)
    re, te = registration_errors(gicp(p.source, p.target), p.T)
    assert re < 1.0 and te < 0.05, (re, te)


@needs_kiss
def test_kiss_matcher_parameters_are_recorded():
    params = method_params(make_method("kiss_matcher_gicp", "outdoor", num_threads=1))
    assert params["kiss"]["voxel_size"] == 0.3 and params["kiss"]["use_quatro"] is False
    assert params["num_threads"] == 1 and params["max_distance"] == 1.0
    assert method_params(make_method("kiss_matcher", "indoor"))["voxel_size"] == 0.05


@needs_kiss
@pytest.mark.parametrize(
    "cloud, match",
    [
        ("np.zeros((1000, 3))", "no features"),  # one voxel: KISS-Matcher 1.0.2 segfaults
        ("np.arange(30.0)[:, None] * np.array([1.0, 0.7, 0.3])", "no features"),  # sparse line
        ("np.full((50, 3), np.nan)", "holds 0 finite points, too few"),
        ("np.zeros((0, 3))", "holds 0 finite points"),
    ],
)
def test_degenerate_clouds_raise_value_error_not_a_crash(cloud, match):
    """Run in a subprocess: before the check, the library killed the interpreter."""
    code = textwrap.dedent(
        f"""
        import numpy as np
        from surfelcore.eval import make_method
        good = np.random.default_rng(0).uniform(-5, 5, (3000, 3))
        try:
            make_method("kiss_matcher")({cloud}, good)
        except ValueError as exc:
            print("ValueError:", exc)
        """
    )
    env_path = PACKAGE_PARENT
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": env_path},
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "ValueError: source_points" in out.stdout and match in out.stdout, out.stdout


def test_missing_kiss_matcher_is_reported_unavailable_with_the_pip_command(monkeypatch):
    """Without the package both rows say how to install it; the other methods still run."""
    monkeypatch.setitem(sys.modules, "kiss_matcher", None)  # what `import` sees when absent
    rng = np.random.default_rng(0)
    pts = rng.uniform(-10, 10, (500, 3))
    pair = Pair("toy", pts, pts, np.eye(4))
    res = evaluate(
        [pair],
        {
            "kiss_matcher": "kiss_matcher",
            "kiss_matcher_gicp": "kiss_matcher_gicp",
            "oracle": lambda s, t: np.eye(4),
        },
        progress=False,
        compute_f1=False,
    )
    assert set(res.unavailable) == {"kiss_matcher", "kiss_matcher_gicp"}
    for reason in res.unavailable.values():
        assert reason.startswith("ImportError") and "pip install kiss-matcher" in reason
    assert res.summary()["all"]["oracle"]["rr"] == 1.0
    table = format_table(res)
    assert "kiss_matcher_gicp  unavailable: ImportError" in table
    assert "pip install kiss-matcher" in table


def test_shared_pair_set_covers_every_real_pair():
    _needs_shared(*SHARED_PAIRS)
    ps = pair_set("shared")
    names = [p.name for p in ps.pairs]
    assert names == [f"shared-{n}" for n in SHARED_PAIRS]
    assert {f"shared-{n}" for n in REAL} <= set(names)
    for n in REAL:  # the folder spelling of ../shared/data/README.md works too
        a, b = load_shared_pair(n), load_shared_pair(f"real/{n}")
        assert a.name == b.name == f"shared-{n}" and np.array_equal(a.T, b.T)
        assert a.scale == "outdoor" and a.meta["pose"] == "reference estimate"
        # the reference pose aligns the scans, the identity does not as well
        tree = cKDTree(a.target[:, :3])
        sample = a.source[np.random.default_rng(0).choice(len(a.source), 3000, replace=False)]
        ref = np.mean(tree.query(transform_points(a.T, sample)[:, :3])[0] < 0.3)
        ident = np.mean(tree.query(sample[:, :3])[0] < 0.3)
        assert ref > 0.4 and ref > ident + 0.1, (n, ref, ident)
    with pytest.raises(ValueError, match="name"):
        load_shared_pair("real/velodyne_missing")
