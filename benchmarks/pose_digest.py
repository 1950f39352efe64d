"""One SHA-256 over refine_pose and register poses on the real pairs: "the same bits" as a number.

Run it on two versions (two checkouts, or before and after a change) and compare the digests:
equal digests mean every pose below is bitwise the same. Per pair of ../shared/data: 9
``refine_pose`` runs (each residual from three seeded starts 0-10 degrees and ~1 m off the
reference, a 2 m pair gate; pose, fitness, RMSE and update count hashed) and ``register`` with
``search="auto"`` and ``"always"`` (float32 network products, so that the digest does not
depend on the CPU's bfloat16 support). The pairs are test data: this reports, it chooses nothing.

    python benchmarks/pose_digest.py
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

import surfelcore
from surfelcore.config import REGISTER_DEFAULTS
from surfelcore.data import load_shared_pair
from surfelcore.geometry import axis_angle_matrix

PAIRS = ("kitti", "hdl32", "ouster_tilted", "kitti07_sparse", "eth_rotating_laser")
RESIDUALS = ("point_to_plane", "symmetric", "plane_to_plane")


def digest(threads: int = 2) -> str:
    h = hashlib.sha256()
    rng = np.random.default_rng(5)
    for name in PAIRS:
        pair = load_shared_pair(name)
        src = surfelcore.make_surfels(pair.source, num_threads=threads)
        tgt = surfelcore.make_surfels(pair.target, num_threads=threads)
        for residual in RESIDUALS:
            for _ in range(3):
                axis = rng.normal(size=3)
                P = np.eye(4)
                P[:3, :3] = axis_angle_matrix(axis / np.linalg.norm(axis), rng.uniform(0, 10))
                P[:3, 3] = rng.normal(size=3)
                r = surfelcore.refine_pose(
                    src,
                    tgt,
                    P @ pair.T,
                    residual=residual,
                    max_correspondence_distance=2.0,
                    num_threads=threads,
                )
                h.update(r.transformation.tobytes())
                h.update(np.float64([r.fitness, r.rmse, r.iterations]).tobytes())
        for mode in ("auto", "always"):
            config = dataclasses.replace(
                REGISTER_DEFAULTS, search=mode, network_precision="float32"
            )
            r = surfelcore.register(src, tgt, config=config, num_threads=threads)
            h.update(r.transformation.tobytes())
        print(f"{name}: done", flush=True)
    return h.hexdigest()


if __name__ == "__main__":
    print(digest())
