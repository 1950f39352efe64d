"""Correctness checks behind the preprocessing benchmark (not timed; run before trusting numbers).

1. Voxel centroids, counts and mean intensity against a NumPy reference (float64 np.add.at),
   including a shuffled scan, +1e7 m coordinates, dense voxels and NaN/Inf/(0, 0, 0) rows.
2. k-NN exactness through the normals: a brute-force reference that computes float32 squared
   distances in the core's operation order and breaks ties by index, then PCA in float64, on
   grids with many exact distance ties, a lattice cloud, tiny and collinear sets, and KITTI
   with k = 3 and k = 40. Inputs are exactly representable so the reference sees the same
   local coordinates as the core.
3. Bitwise identical make_surfels outputs for 1..4 threads on 10k..1M-point inputs.

    .venv/bin/python benchmarks/preprocess/verify.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import surfelcore
from surfelcore._bench_cli import sized_scan


def reference_voxels(pts, inten, v):
    p = pts.astype(np.float64)
    ok = np.all(np.isfinite(p), 1) & ~np.all(p == 0, 1)
    if inten is not None:
        ok &= np.isfinite(inten)
    p = p[ok]
    cells = np.floor(p / v).astype(np.int64)
    u, inv, cnt = np.unique(
        (cells - cells.min(0))[:, ::-1], axis=0, return_inverse=True, return_counts=True
    )
    inv = inv.ravel()
    s = np.zeros((len(u), 3))
    np.add.at(s, inv, p)
    mean_i = None
    if inten is not None:
        si = np.zeros(len(u))
        np.add.at(si, inv, inten[ok].astype(np.float64))
        mean_i = si / cnt
    return s / cnt[:, None], cnt, mean_i


def reference_normals(local, k, sensor_local):
    m = len(local)
    kk = min(k, m)
    normals, valid, spacing = np.zeros((m, 3)), np.zeros(m, bool), np.zeros(m)
    for i in range(m):
        d = local - local[i]
        d2 = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2]  # float32, core order
        order = np.lexsort((np.arange(m), d2))[:kk]
        p = local[order].astype(np.float64)
        w, vec = np.linalg.eigh(np.cov(p.T, bias=True) * kk)
        ok = w[2] > 0 and w[1] > 1e-6 * w[2]
        to_sensor = sensor_local - local[i]
        n = vec[:, 0]
        if ok:
            n = -n if n @ to_sensor < 0 else n
        else:
            length = np.linalg.norm(to_sensor)
            n = to_sensor / length if length > 0 else np.array([0.0, 0.0, 1.0])
        normals[i], valid[i] = n, ok
        spacing[i] = np.sqrt(d2[order].astype(np.float64)).sum() / max(kk - 1, 1)
    return normals, valid, spacing


def check_normals(name, pts, v, k=16):
    s = surfelcore.make_surfels(
        pts, voxel_size=v, k=k, num_threads=2, radius_mode="density", density_scale=1e6
    )
    pos = s.positions.astype(np.float64)
    cells = np.floor(pos / v)
    origin = 0.5 * (cells.min(0) + cells.max(0) + 1) * v
    local = (pos - origin).astype(np.float32)
    n, valid, spacing = reference_normals(local, k, -origin)
    both = valid & s.valid
    bad = int(np.sum(np.abs(np.sum(n * s.normals, 1))[both] < 1 - 1e-5))
    sp_err = float(np.max(np.abs(s.radii * 1e6 * v - spacing) / np.maximum(spacing, 1e-12)))
    ok = bad == 0 and bool(np.all(valid == s.valid)) and sp_err < 1e-5
    print(
        f"  normals {name}: {len(pos)} surfels, valid flags agree {np.mean(valid == s.valid):.4f}"
        f", normal mismatches {bad}, spacing max rel err {sp_err:.1e}"
    )
    return ok


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("../shared/data"))
    args = parser.parse_args()
    path = args.data / "kitti" / "000000.bin"
    if not path.exists():
        print(f"verify: {path} not found (pass --data)", file=sys.stderr)
        return 1
    rng = np.random.default_rng(0)
    kitti = np.fromfile(path, np.float32).reshape(-1, 4)
    other = np.fromfile(args.data / "kitti" / "000049.bin", np.float32).reshape(-1, 4)
    ok = True

    print("voxel grid vs NumPy:")
    cases = {
        "kitti 0.3 m": (kitti[:, :3], kitti[:, 3], 0.3),
        "kitti 0.1 m": (kitti[:, :3], kitti[:, 3], 0.1),
        "kitti shuffled": (kitti[rng.permutation(len(kitti))][:, :3], None, 0.3),
        "kitti + 1e7 m": (kitti[:, :3].astype(np.float64) + 1e7, None, 0.3),
        "200k points, few voxels": (rng.normal(0, 0.5, (200_000, 3)), None, 0.25),
        "NaN/Inf/zero rows": (
            np.vstack([kitti[:1000, :3], [[np.nan, 0, 0], [0, 0, 0], [np.inf, 1, 1]]]),
            None,
            0.3,
        ),
    }
    for name, (pts, inten, v) in cases.items():
        mean, cnt, mean_i = reference_voxels(pts, inten, v)
        outs = [
            surfelcore.voxel_downsample(pts, inten, voxel_size=v, num_threads=t) for t in (1, 2, 3)
        ]
        cen, out_i, counts = outs[0]
        same = all(np.array_equal(o[0], cen) and np.array_equal(o[2], counts) for o in outs[1:])
        err = float(np.max(np.abs(cen - mean) / np.maximum(1, np.abs(mean))))
        i_err = 0.0 if inten is None else float(np.max(np.abs(out_i - mean_i)))
        good = same and np.array_equal(counts, cnt) and err < 1e-6 and i_err < 1e-6
        ok &= good
        print(
            f"  {name}: {len(cen)} voxels, counts exact {np.array_equal(counts, cnt)}, "
            f"centroid rel err {err:.1e} (float32 output), intensity err {i_err:.1e}, "
            f"threads 1/2/3 identical {same}"
        )

    print("k-NN + PCA vs brute force (ties by index):")
    g = np.stack(np.meshgrid(np.arange(40), np.arange(40), indexing="ij"), -1).reshape(-1, 2)
    z = np.round(np.sin(g[:, 0] / 5) * 8) / 8
    ok &= check_normals("grid with exact ties", np.column_stack([g + 0.5, z + 10.5]), 1.0)
    c = np.unique(rng.integers(0, 30, size=(3000, 3)), axis=0)
    ok &= check_normals(
        "lattice cloud", c + 0.5 + np.round(rng.uniform(-0.4, 0.4, c.shape) * 16) / 16, 1.0
    )
    ok &= check_normals(
        "5 points, k=5",
        np.array(
            [[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [2.5, 0.75, 0.5], [0.5, 3.5, 1.5], [5.5, 2.5, 0.5]]
        ),
        1.0,
        k=5,
    )
    ok &= check_normals(
        "collinear", np.column_stack([np.arange(50) + 0.5, np.full(50, 0.5), np.full(50, 0.5)]), 1.0
    )
    ok &= check_normals("kitti/7, k=40", kitti[::7, :3], 0.5, k=40)
    ok &= check_normals("kitti/7, k=3", kitti[::7, :3], 0.5, k=3)

    print("make_surfels bitwise identical for 1-4 threads:")
    for n, v in ((10_000, 0.3), (300_000, 0.1), (1_000_000, 0.3)):
        pts = sized_scan([kitti, other], n)
        outs = [surfelcore.make_surfels(pts, voxel_size=v, num_threads=t) for t in (1, 2, 3, 4)]
        ref = outs[0]
        same = all(
            np.array_equal(ref.positions, o.positions)
            and np.array_equal(ref.normals, o.normals)
            and np.array_equal(ref.radii, o.radii)
            and np.array_equal(ref.valid, o.valid)
            for o in outs[1:]
        )
        ok &= same
        print(f"  {n:,} points at {v} m: {len(ref)} surfels, identical {same}")
    print("all checks passed" if ok else "SOME CHECKS FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
