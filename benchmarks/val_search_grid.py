"""The rotation search's grid around each hypothesis, three ways, on the simulated val split.

``registration.local_rotations`` runs each axis from ``-radius`` in steps of ``step``: at
``RegisterConfig``'s 37.5 / 15 degrees the points sit at +-7.5 and +-22.5 degrees, 56 inside the
ball, and the identity replaces the first of them, (-7.5, -7.5, -7.5), so one corner of the
inner cube is missing. This script scores ``register`` (bundled weights, every other default)
from raw points (as users call it and the tables measure it) on the 112 val pairs every
selection script uses (``select_weights.validation_sets``; ../shared/data is never used) with

* ``shipped``: the grid as it is (56 rotations);
* ``corner``: the same grid with the identity added, not in place of a point (57);
* ``centred``: a grid through zero, steps of ``step`` from 0 (81 at 37.5 / 15: what
  ``search_step_deg``'s docstring said before 0.7.9),

the three in one loop, pair by pair. It prints, per grid, the pairs registered (RE < 5 deg,
TE < 60 cm), those gained and lost against ``shipped``, the searched share and the mean time of
a searched call.

    python benchmarks/val_search_grid.py
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Iterator

import numpy as np

import surfelcore
import surfelcore.registration._search as search
from select_weights import validation_sets
from surfelcore.config import REGISTER_DEFAULTS, grid_slack
from surfelcore.eval import is_success, registration_errors
from surfelcore.geometry import axis_angle_matrix

SHIPPED = search.local_rotations


def _rotations(w: np.ndarray) -> np.ndarray:
    """exp([w]) of rotation vectors (degrees), nearest the identity first, the identity first."""
    w = w[np.argsort(np.linalg.norm(w, axis=1), kind="stable")]
    out = [np.eye(3)]
    for v in w:
        angle = float(np.linalg.norm(v))
        if angle > 0.0:
            out.append(axis_angle_matrix(v / angle, angle))
    return np.array(out)


def _ball(axis: np.ndarray, radius_deg: float, slack: float) -> np.ndarray:
    w = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    return w[np.linalg.norm(w, axis=1) <= radius_deg + slack]


def with_corner(radius_deg: float, step_deg: float) -> np.ndarray:
    """The shipped grid's points, all of them, and the identity."""
    slack = grid_slack(step_deg)
    axis = np.arange(-radius_deg, radius_deg + slack, step_deg)
    return _rotations(_ball(axis, radius_deg, slack))


def centred(radius_deg: float, step_deg: float) -> np.ndarray:
    """A grid through zero: multiples of ``step_deg`` within the ball."""
    slack = grid_slack(step_deg)
    n = math.floor((radius_deg + slack) / step_deg)
    axis = step_deg * np.arange(-n, n + 1)
    return _rotations(_ball(axis, radius_deg, slack))


GRIDS: dict[str, Callable[[float, float], np.ndarray]] = {
    "shipped": SHIPPED,
    "corner": with_corner,
    "centred": centred,
}


@contextlib.contextmanager
def grid(build: Callable[[float, float], np.ndarray]) -> Iterator[None]:
    """``register``'s search takes ``build`` as its grid (it imports ``local_rotations`` from
    ``registration._search`` at each call)."""
    search.local_rotations = build
    try:
        yield
    finally:
        search.local_rotations = SHIPPED


def main() -> None:
    config = dataclasses.replace(REGISTER_DEFAULTS, network_precision="float32")
    r, s = config.search_radius_deg, config.search_step_deg
    for name, build in GRIDS.items():
        print(f"{name}: {len(build(r, s))} rotations per hypothesis")
    model = surfelcore.load_model()
    ok = {name: [] for name in GRIDS}
    searched = {name: [] for name in GRIDS}
    ms = {name: [] for name in GRIDS}
    pairs = [p for group in validation_sets().values() for p in group]
    for i, pair in enumerate(pairs):
        for name, build in GRIDS.items():
            with grid(build):
                t0 = time.perf_counter()
                result = surfelcore.register(
                    pair.source, pair.target, model=model, config=config, num_threads=2
                )
                ms[name].append(1e3 * (time.perf_counter() - t0))
            errors = registration_errors(result.transformation, pair.T)
            ok[name].append(is_success(*errors, 5.0, 0.6))
            searched[name].append(bool(result.searched))
        print(f"pair {i + 1}/{len(pairs)}", flush=True)
    base = np.array(ok["shipped"])
    print("| grid | registered | gained / lost vs shipped | searched | ms mean searched |")
    print("|---|---:|---:|---:|---:|")
    for name in GRIDS:
        a, hit = np.array(ok[name]), np.array(searched[name])
        mean = np.mean(np.array(ms[name])[hit]) if hit.any() else float("nan")
        print(
            f"| {name} | {a.sum()} / {len(a)} | +{int((a & ~base).sum())} / "
            f"-{int((base & ~a).sum())} | {100 * hit.mean():.0f} % | {mean:.0f} |"
        )


if __name__ == "__main__":
    main()
