"""num_threads never changes results, and the GIL is released during the C++ work."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

import surfelcore


def big_cloud(n=300_000, seed=12):
    rng = np.random.default_rng(seed)
    return rng.uniform(-40, 40, size=(n, 3)).astype(np.float32), rng.uniform(0, 1, n)


@pytest.mark.slow
@pytest.mark.parametrize("radius_mode", ["perspective", "density"])
def test_one_and_two_threads_give_identical_arrays(radius_mode):
    pts, inten = big_cloud(150_000)
    kw = dict(voxel_size=0.5, num_surfels=2000, radius_mode=radius_mode)
    a = surfelcore.make_surfels(pts, inten, num_threads=1, **kw)
    b = surfelcore.make_surfels(pts, inten, num_threads=2, **kw)
    c = surfelcore.make_surfels(pts, inten, num_threads=3, **kw)  # more threads than cores
    for name in ("positions", "normals", "radii", "intensity", "valid"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        np.testing.assert_array_equal(getattr(a, name), getattr(c, name), err_msg=name)


def test_real_scan_identical_across_threads(kitti_scan):
    a = surfelcore.make_surfels(kitti_scan, num_threads=1)
    b = surfelcore.make_surfels(kitti_scan, num_threads=2)
    for name in ("positions", "normals", "radii", "valid"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_a_python_thread_keeps_running_while_make_surfels_works():
    pts, inten = big_cloud(1_500_000)
    ticks = []
    done = threading.Event()

    def ticker():
        while not done.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    t = threading.Thread(target=ticker)
    t.start()
    try:
        start = time.perf_counter()
        surfelcore.make_surfels(pts, inten, voxel_size=0.2, num_threads=1)
        end = time.perf_counter()
    finally:
        done.set()
        t.join()
    inside = [x for x in ticks if start < x < end]
    # Holding the GIL for the whole call would allow at most a tick or two inside it.
    assert end - start > 0.05
    assert len(inside) >= 10, (len(inside), end - start)


@pytest.mark.slow
def test_repeated_calls_on_a_simulated_scan_are_stable():
    # Regression: a neighbour-search change crashed on sparse simulated scans in about half of
    # the processes. Each run is a fresh process; torch (with its own libgomp) is loaded first.
    code = (
        "import torch\n"
        "import numpy as np, surfelcore\n"
        "from surfelcore.sim import HDL64E, make_pair\n"
        "scan, _, _ = make_pair(seed=1000000, sensor=HDL64E.replace(azimuth_step_deg=1.5))\n"
        "ref = surfelcore.make_surfels(scan, num_threads=1)\n"
        "for threads in (2, 1, 3, 2, 2, 1, 2, 2):\n"
        "    torch.set_num_threads(1 + threads % 2)\n"
        "    s = surfelcore.make_surfels(scan, num_threads=threads)\n"
        "    assert np.array_equal(s.normals, ref.normals)\n"
        "print('ok')\n"
    )
    import subprocess
    import sys

    for _ in range(4):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
