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
