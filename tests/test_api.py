"""The Python surface: zero-copy arrays, the Surfels container, lazy heavy imports, docs."""

from __future__ import annotations

import doctest
import json
import subprocess
import sys

import numpy as np
import pytest

import surfelcore
import surfelcore.surfels._make


def _pyproject_version() -> str:
    """The version's one source (what CMake compiles into the core)."""
    import tomllib
    from pathlib import Path

    with open(Path(__file__).parents[1] / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["project"]["version"]


def test_version_has_one_source():
    import surfelcore

    assert surfelcore.__version__ == _pyproject_version() == surfelcore.build_info()["version"]


def test_outputs_are_handed_over_without_copies():
    pts = np.random.default_rng(15).uniform(-5, 5, size=(5000, 3))
    s = surfelcore.make_surfels(pts, voxel_size=0.5, k=4)
    for arr in (s.positions, s.normals, s.radii, s.valid):
        # Owned by the C++ vector that produced it (a capsule), not a NumPy copy.
        assert not arr.flags.owndata and arr.base is not None
        assert arr.flags.c_contiguous


def test_core_outputs_satisfy_the_checks_they_skip():
    # make_surfels wraps the core's arrays without re-validating them: they must pass anyway.
    rng = np.random.default_rng(18)
    pts = np.column_stack([rng.uniform(-9, 9, (6000, 3)), rng.uniform(0, 300, 6000)])
    s = surfelcore.make_surfels(pts, voxel_size=0.5, k=6)
    checked = surfelcore.Surfels(
        s.positions, s.normals, s.radii, s.intensity, s.valid, s.timings, s.num_input
    )
    for name in ("positions", "normals", "radii", "intensity", "valid"):
        arr = getattr(s, name)
        assert arr.dtype == getattr(checked, name).dtype and arr.flags.c_contiguous
        assert np.shares_memory(arr, getattr(checked, name))  # nothing needed converting
    picked = s.select(s.valid)
    assert picked.positions.flags.c_contiguous and len(picked) == int(s.valid.sum())
    try:
        s.select(np.ones(3, dtype=bool))
    except ValueError as exc:
        assert "boolean index" in str(exc)
    else:
        raise AssertionError("a mask of the wrong length was accepted")


def test_to_torch_shares_memory():
    s = surfelcore.make_surfels(np.random.default_rng(16).normal(5, 2, (4000, 3)), k=4)
    t = s.to_torch()
    assert t["positions"].shape == (len(s), 3)
    assert t["positions"].data_ptr() == s.positions.ctypes.data
    assert np.shares_memory(t["normals"].numpy(), s.normals)


def test_fourth_column_is_intensity_and_explicit_intensity_wins():
    rng = np.random.default_rng(17)
    pts = np.column_stack([rng.uniform(-9, 9, (3000, 3)), rng.uniform(0, 1, 3000)])
    a = surfelcore.make_surfels(pts, voxel_size=0.6, k=4)
    b = surfelcore.make_surfels(pts[:, :3], pts[:, 3], voxel_size=0.6, k=4)
    np.testing.assert_array_equal(a.radii, b.radii)
    np.testing.assert_array_equal(a.intensity, b.intensity)
    c = surfelcore.make_surfels(pts, np.zeros(3000), voxel_size=0.6, k=4)
    assert np.all(c.intensity == 0)
    # gamma = 0 gives radius 0 wherever a camera sees the surfel (1 elsewhere: no information)
    assert np.all((c.radii == 0) | (c.radii == 1)) and (c.radii == 0).mean() > 0.5


def test_surfels_transform_and_select():
    s = surfelcore.make_surfels(np.random.default_rng(18).normal(8, 2, (4000, 3)), k=4)
    c, sn = np.cos(0.4), np.sin(0.4)
    T = np.array([[c, -sn, 0, 1.0], [sn, c, 0, -2.0], [0, 0, 1, 0.5], [0, 0, 0, 1]])
    moved = s.transform(T)
    np.testing.assert_allclose(moved.positions, s.positions @ T[:3, :3].T + T[:3, 3], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(moved.normals, axis=1), 1, atol=1e-5)
    np.testing.assert_array_equal(moved.radii, s.radii)
    sub = s.select(s.valid)
    assert len(sub) == s.valid.sum() and repr(sub).startswith("Surfels(M=")
    assert len(s.select([])) == 0 and len(s.select([-1, 0])) == 2
    np.testing.assert_array_equal(s.select([-1]).positions, s.positions[-1:])


def test_surfels_fields_cannot_be_reassigned_and_replace_checks_again():
    """A field set by hand skipped every check: ``s.radii = s.radii[:5]`` made register fail
    with NumPy's broadcast error, a shorter ``positions`` a mismatched set."""
    import copy
    import dataclasses
    import pickle

    s = surfelcore.make_surfels(np.random.default_rng(18).normal(8, 2, (4000, 3)), k=4)
    for name in ("positions", "normals", "radii", "valid", "intensity", "num_input"):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(s, name, getattr(s, name))
    with pytest.raises(ValueError, match="radii has 5 rows"):
        dataclasses.replace(s, radii=s.radii[:5])
    lower = dataclasses.replace(s, radii=s.radii * 0.5)
    np.testing.assert_array_equal(lower.radii, s.radii * np.float32(0.5))
    for again in (pickle.loads(pickle.dumps(s)), copy.deepcopy(s)):
        np.testing.assert_array_equal(again.positions, s.positions)
        assert again.timings == s.timings and len(again) == len(s)


@pytest.mark.parametrize(
    ("index", "error", "words"),
    [
        (0, ValueError, "must be 1-D"),  # gave len 3: one row's coordinates as three surfels
        (np.array([[0, 1], [2, 3]]), ValueError, "must be 1-D"),  # positions (2, 2, 3)
        (np.ones(3, dtype=bool), ValueError, "boolean index has shape"),
        ([0.5], TypeError, "integers or booleans"),
        ([10**6], IndexError, "outside"),
    ],
)
def test_surfels_select_refuses_what_is_not_a_row_index(index, error, words):
    s = surfelcore.make_surfels(np.random.default_rng(18).normal(8, 2, (2000, 3)), k=4)
    with pytest.raises(error, match=words):
        s.select(index)


def test_surfels_valid_must_be_a_mask_of_one_per_surfel():
    s = surfelcore.make_surfels(np.random.default_rng(18).normal(8, 2, (2000, 3)), k=4)
    m = len(s)
    with pytest.raises(ValueError, match=rf"valid must have shape \({m},\)"):
        surfelcore.Surfels(s.positions, s.normals, s.radii, valid=np.ones((m, 3), bool))
    with pytest.raises(TypeError, match="valid must be a boolean"):
        surfelcore.Surfels(s.positions, s.normals, s.radii, valid=np.full(m, "no"))
    with pytest.raises(TypeError, match="valid must be a boolean"):
        surfelcore.Surfels(s.positions, s.normals, s.radii, valid=np.full(m, 0.5))
    zero_one = surfelcore.Surfels(s.positions, s.normals, s.radii, valid=np.arange(m) % 2)
    assert zero_one.valid.dtype == bool and zero_one.valid.sum() == m // 2


def test_import_is_light():
    code = (
        "import sys, time; t = time.perf_counter(); import surfelcore; "
        "dt = time.perf_counter() - t; import numpy as np; "
        "surfelcore.make_surfels(np.random.default_rng(0).normal(size=(500, 3)), k=4); "
        "print(dt, 'torch' in sys.modules, 'surfelcore._pcl' in sys.modules, "
        "'matplotlib' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    dt, torch_loaded, pcl_loaded, mpl_loaded = out.stdout.split()
    assert (torch_loaded, pcl_loaded, mpl_loaded) == ("False", "False", "False")
    assert float(dt) < 1.0


def test_docstring_examples_run():
    result = doctest.testmod(surfelcore.surfels._make, verbose=False)
    assert result.attempted > 0 and result.failed == 0


def test_cli_version_and_config():
    # python -m surfelcore.cli is the same command line ("is a package and cannot be directly
    # executed" before it had a __main__).
    out, again = (
        subprocess.run(
            [sys.executable, "-m", module, "--version"], capture_output=True, text=True, check=True
        ).stdout
        for module in ("surfelcore", "surfelcore.cli")
    )
    assert again == out
    assert (
        f"surfelcore {_pyproject_version()}" in out
        and "OpenMP: on" in out
        and "build: Release" in out
    )
    cfg = subprocess.run(
        [sys.executable, "-m", "surfelcore", "config"], capture_output=True, text=True, check=True
    ).stdout
    defaults = json.loads(cfg)
    assert defaults["make_surfels"]["voxel_size"] == 0.3
    from surfelcore.config import REFINE_DEFAULTS, REGISTER_DEFAULTS

    assert defaults["refine_pose"]["max_iterations"] == REFINE_DEFAULTS.max_iterations
    assert defaults["register"]["search_starts"] == REGISTER_DEFAULTS.search_starts
    info = surfelcore.build_info()
    assert info["openmp"] > 0 and info["max_threads"] >= 1


@pytest.mark.slow
def test_demo_writes_figures_and_registers_a_pair(tmp_path):
    png, reg = tmp_path / "demo.png", tmp_path / "registration.png"
    args = ["demo", "--output", str(png), "--registration-output", str(reg)]
    out = subprocess.run(
        [sys.executable, "-m", "surfelcore", *args], capture_output=True, text=True, check=True
    ).stdout
    assert "surfels" in out and "radius" in out and "timing" in out
    assert png.stat().st_size > 10_000
    line = next(x for x in out.splitlines() if x.strip().startswith("RE "))
    re_deg, te_cm = float(line.split()[1]), float(line.split()[4])
    assert re_deg < 1.0 and te_cm < 10.0, line  # the bundled weights register the demo pair
    assert "encoder" in out and "refinement" in out and reg.stat().st_size > 10_000


def test_cli_parser_builds_without_the_heavy_optional_imports():
    # `surfelcore --version` must work in a venv with only numpy (the wheel install check).
    code = (
        "import sys\n"
        "for m in ('torch', 'open3d', 'small_gicp', 'matplotlib', 'scipy', 'trimesh', 'tomllib'):\n"
        "    sys.modules[m] = None  # any import of them now raises ImportError\n"
        "from surfelcore.cli import build_parser\n"
        "build_parser()\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.strip() == "ok", out.stderr[-2000:]
