"""A small deterministic street scan, cast analytically: the embedded default input of the demo.

A spinning 64-beam sensor (HDL-64E elevations, 1.73 m above the ground) inside a street: ground,
two facades, a few parked boxes and poles. Intersections are closed-form (planes, boxes,
cylinders), so the scan needs nothing beyond NumPy. The full simulator is :mod:`surfelcore.sim`.
"""

from __future__ import annotations

import numpy as np


def _ray_box(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1, t2 = (lo - o) * inv, (hi - o) * inv
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)


def _ray_cylinder(
    o: np.ndarray, d: np.ndarray, cx: float, cy: float, r: float, h: float
) -> np.ndarray:
    ox, oy = o[0] - cx, o[1] - cy
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (ox * d[:, 0] + oy * d[:, 1])
    c = ox**2 + oy**2 - r**2
    disc = b**2 - 4 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    z = o[2] + t * d[:, 2]
    return np.where((disc > 0) & (t > 0) & (z > -1.73) & (z < h), t, np.inf)


def synthetic_scan(seed: int = 0, azimuth_steps: int = 1024) -> np.ndarray:
    """An (N, 4) float32 scan (x, y, z, intensity in [0, 1]) in the sensor frame.

    Deterministic for ``seed`` (range noise, intensity texture).
    """
    rng = np.random.default_rng(seed)
    elev = np.deg2rad(np.linspace(2.0, -24.8, 64))
    azim = np.linspace(-np.pi, np.pi, azimuth_steps, endpoint=False)
    el, az = np.meshgrid(elev, azim, indexing="ij")
    d = np.column_stack(
        [(np.cos(el) * np.cos(az)).ravel(), (np.cos(el) * np.sin(az)).ravel(), np.sin(el).ravel()]
    )
    o = np.zeros(3)
    hits = [np.where(d[:, 2] < 0, -1.73 / np.minimum(d[:, 2], -1e-9), np.inf)]  # ground
    albedo = [0.25]
    for y in (-9.0, 11.0):  # facades, 14 m tall
        with np.errstate(divide="ignore"):
            t = (y - o[1]) / d[:, 1]
        z = t * d[:, 2]
        hits.append(np.where((t > 0) & (z < 12.3), t, np.inf))
        albedo.append(0.6)
    for x, y in ((6.0, -6.5), (-8.0, -6.5), (14.0, 7.5), (-3.0, 7.5)):  # parked cars
        hits.append(
            _ray_box(o, d, np.array([x - 2.2, y - 0.9, -1.73]), np.array([x + 2.2, y + 0.9, -0.3]))
        )
        albedo.append(0.9)
    for x in (-20.0, -10.0, 0.0, 10.0, 20.0):  # poles
        hits.append(_ray_cylinder(o, d, x, -7.8, 0.15, 4.0))
        albedo.append(0.4)
    t_all = np.stack(hits, axis=1)
    first = np.argmin(t_all, axis=1)
    t = t_all[np.arange(len(d)), first]
    keep = np.isfinite(t) & (t < 120.0)
    t = t[keep] + rng.normal(0.0, 0.02, keep.sum())
    pts = d[keep] * t[:, None]
    texture = rng.uniform(0.8, 1.0, keep.sum())
    inten = np.clip(np.asarray(albedo)[first[keep]] * texture * np.exp(-t / 80.0), 0.0, 1.0)
    return np.column_stack([pts, inten]).astype(np.float32)
