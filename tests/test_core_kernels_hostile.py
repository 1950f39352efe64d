"""The compiled kernels called directly refuse thread counts and inputs that crashed them.

Each case runs in a fresh interpreter: before the fix a case segfaulted (a team of 10**6
threads in libgomp) or aborted (PCL's kd-tree assertion on NaN), which would take the test
runner down with it.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import surfelcore

# The surfelcore this test session imports (the installed package in CI, python/ in a dev
# checkout with the built modules copied in), so the child runs the same build.
PYTHON_DIR = str(Path(surfelcore.__file__).resolve().parent.parent)

SETUP = """
import numpy as np
import surfelcore
C = surfelcore._core
F = np.ones((10, 4), np.float32)
I = np.zeros((30, 3), np.int64)
W = np.ones((30, 3), np.float32)
P = np.random.default_rng(0).random((300, 3)).astype(np.float32)
X = P.copy(); X[:10] = np.nan
"""

CASES = [
    ("C.interpolate_rows(F, I, W, 10**6)", "num_threads must be at most"),
    ("C.aggregate_neighbours(F, I, np.ones((30, 5, 3), np.float32), 10**6)", "at most"),
    ("Q = np.random.rand(1, 100, 3); C.nearest_k(Q, Q, 3, np.inf, 10**6)", "at most"),
    (
        "C.orbit_bins(np.random.rand(20, 3, 4, 5).astype(np.float32),"
        " np.zeros((2, 3, 5), np.int64), 6, 10**6)",
        "at most",
    ),
    ("C.interpolate_rows(F, I, W, 0)", "num_threads must be at least 1"),
    ("from surfelcore import _pcl; _pcl.voxel_normals(P, 0.5, 10, -1)", "num_threads must be in"),
    ("from surfelcore import _pcl; _pcl.voxel_normals(P, 0.5, 10, 10**6)", "num_threads must be"),
    ("from surfelcore import _pcl; _pcl.bench_voxel_normals(P, 0.5, 10, 10**6)", "num_threads"),
    ("from surfelcore import _pcl; _pcl.estimate_normals(X, 10, [0, 0, 0])", "must be finite"),
    ("from surfelcore import _pcl; _pcl.voxel_normals(X, 0.5, 10, 1)", "must be finite"),
    ("from surfelcore import _pcl; _pcl.voxel_normals(P, 0.0, 10, 1)", "voxel_size must be"),
    ("from surfelcore import _pcl; _pcl.estimate_normals(P, -1, [0, 0, 0])", "k must be at least"),
]


def assert_refused_in_a_child(setup: str, call: str, errors: str, words: str) -> None:
    """Run ``call`` in a fresh interpreter: it must raise one of ``errors`` (not crash, hang or
    pass), with ``words`` in the message."""
    code = setup + textwrap.dedent(f"""
    try:
        {call}
    except ({errors}) as exc:
        print("REFUSED", exc)
    else:
        print("ACCEPTED")
    """)
    env = dict(os.environ, PYTHONPATH=PYTHON_DIR + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env
    )
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
    assert "REFUSED" in proc.stdout and words in proc.stdout, proc.stdout


@pytest.mark.parametrize(("call", "words"), CASES, ids=[c for c, _ in CASES])
def test_kernel_refuses_instead_of_crashing(call, words):
    assert_refused_in_a_child(SETUP, call, "ValueError,", words)


READER_CASES = [
    ("garbage.pcd", b"garbage\x00\x01", "no DATA line"),  # segfaulted in PCL's header parser
    (
        "huge.ply",  # a billion declared vertices: PCL hung
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\nxx",
        "the header declares 1000000000 vertex items",
    ),
    ("folder.pcd", None, "is a directory"),  # PCL hung on a folder
]


@pytest.mark.parametrize(("name", "data", "words"), READER_CASES, ids=[c[0] for c in READER_CASES])
def test_the_compiled_readers_check_the_header_before_pcl(tmp_path, name, data, words):
    """``_pcl.read_pcd`` / ``read_ply`` called directly (``read_points`` checked the header
    first, the private readers did not) run the package's header check before PCL."""
    path = tmp_path / name
    if data is None:
        path.mkdir()
    else:
        path.write_bytes(data)
    reader = "read_ply" if name.endswith(".ply") else "read_pcd"
    call = f"_pcl.{reader}({str(path)!r})"
    assert_refused_in_a_child("from surfelcore import _pcl\n", call, "ValueError, OSError", words)
