"""Hostile use of the Python layer (issue 13): fork, far-away coordinates, bad surfels, bad
models, misleading messages. Cases that used to hang or kill the interpreter run in a
subprocess with a timeout."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import REPO, load_bin, shared_file


def run_python(code: str, timeout: float) -> subprocess.CompletedProcess[str]:
    """Run ``code`` in a fresh interpreter with this checkout's package first on the path."""
    env_path = str(REPO / "python")
    return subprocess.run(
        [sys.executable, "-c", f"import sys; sys.path.insert(0, {env_path!r})\n" + code],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def rotation_error_deg(T: np.ndarray, T_ref: np.ndarray) -> float:
    R = T[:3, :3].T @ T_ref[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


# --- 4: fork after OpenMP -------------------------------------------------------------------


def test_pool_over_make_surfels_after_the_parent_used_two_threads(hdl32_scan):
    """A fork Pool used to hang in the first parallel region (libgomp's pool does not survive
    fork); now each child runs on one thread and gives the parent's result."""
    path = shared_file("hdl32", "source.bin")
    code = textwrap.dedent(f"""
        import multiprocessing as mp
        import numpy as np
        import surfelcore
        pts = np.fromfile({str(path)!r}, np.float32).reshape(-1, 4)[::3]
        ref = surfelcore.make_surfels(pts, num_threads=2).positions

        def work(nt):
            return surfelcore.make_surfels(pts, num_threads=nt).positions

        if __name__ == "__main__":
            with mp.get_context("fork").Pool(2) as pool:
                out = pool.map(work, [None, 2, 1])
            assert all(np.array_equal(o, ref) for o in out)
            print("ok")
    """)
    done = run_python(code, timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]


@pytest.mark.slow
def test_pool_over_register_after_the_parent_used_two_threads():
    """register in a forked child used to hang even with num_threads=1 (inside a torch op while
    load_model built the network); now it returns the parent's pose."""
    src = shared_file("hdl32", "source.bin")
    tgt = shared_file("hdl32", "target.bin")
    code = textwrap.dedent(f"""
        import multiprocessing as mp
        import numpy as np
        import surfelcore
        src = np.fromfile({str(src)!r}, np.float32).reshape(-1, 4)[::4]
        tgt = np.fromfile({str(tgt)!r}, np.float32).reshape(-1, 4)[::4]
        surfelcore.make_surfels(src, num_threads=2)
        ref = surfelcore.register(src, tgt, num_threads=2).transformation

        def work(nt):
            return surfelcore.register(src, tgt, num_threads=nt).transformation

        if __name__ == "__main__":
            with mp.get_context("fork").Pool(2) as pool:
                out = pool.map(work, [None, 1])
            assert all(np.array_equal(o, ref) for o in out), [np.abs(o - ref).max() for o in out]
            print("ok")
    """)
    done = run_python(code, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]


# --- register's pose does not depend on num_threads -----------------------------------------


@pytest.mark.slow
def test_register_is_bitwise_equal_for_one_and_two_threads():
    """The network used to run on num_threads torch threads, whose matrix products round
    differently (the pose moved by 4e-15); now the pose is bitwise the same, whatever torch's
    own setting, which register restores."""
    import torch

    import surfelcore

    src = load_bin(shared_file("hdl32", "source.bin"))
    tgt = load_bin(shared_file("hdl32", "target.bin"))
    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        one = surfelcore.register(src, tgt, num_threads=1)
        assert torch.get_num_threads() == 2
        two = surfelcore.register(src, tgt, num_threads=2)
        torch.set_num_threads(1)
        default = surfelcore.register(src, tgt)
    finally:
        torch.set_num_threads(previous)
    np.testing.assert_array_equal(one.transformation, two.transformation)
    np.testing.assert_array_equal(one.transformation, default.transformation)
    np.testing.assert_array_equal(one.hypotheses, two.hypotheses)
