"""Procedural scenes besides streets: campuses, parks, corridors and halls.

Each builder plans the carrier's path first (a closed-ish loop for campuses, parks and halls,
a straight walk for corridors) and places every object clear of it, as the street builder does.
All randomness comes from ``SeedSequence([seed, 0x5CE4E, tag])`` with one tag per scene type,
so the street scenes of :func:`surfelcore.sim.make_scene` are unchanged and each type is
deterministic on its own.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from ._mesh import Footprints, Material, MeshBuilder, add_pole, add_tree, box, draw_albedo
from ._scene import GroundLayout, Scene
from ._trajectory import Trajectory

PLACE_TAGS: dict[str, int] = {"campus": 0xCA, "park": 0xBA, "corridor": 0xC0, "hall": 0x4A}


def _streams(kind: str, seed: int) -> list[np.random.Generator]:
    """Independent generators: path, ground, structures, vegetation, furniture, misc."""
    ss = np.random.SeedSequence([seed, 0x5CE4E, PLACE_TAGS[kind]])
    return [np.random.default_rng(s) for s in ss.spawn(6)]


def _waves(
    rng: np.random.Generator, n: int, amp: tuple[float, float], wavelength: tuple[float, float]
) -> tuple[tuple[float, float, float, float], ...]:
    out = []
    for _ in range(n):
        a = float(rng.uniform(*amp))
        k = 2 * np.pi / float(rng.uniform(*wavelength))
        d = float(rng.uniform(0, 2 * np.pi))
        out.append((a, k * np.cos(d), k * np.sin(d), float(rng.uniform(0, 2 * np.pi))))
    return tuple(out)


def _loop_path(
    rng: np.random.Generator, ax: float, ay: float, jitter: float, arc: float = 0.92
) -> np.ndarray:
    """A smooth, nearly closed loop ``(ax, ay) * r(theta) * (cos, sin)`` sampled every ~0.1 m.

    ``r = 1 + sum_k a_k cos(k theta + phi_k)`` with ``sum a_k < 0.5``: star-shaped, never
    self-intersecting; ``arc`` of the full turn is walked, so the end comes back near the start.
    """
    ks = np.arange(2, 5)
    amps = rng.uniform(0.0, jitter, len(ks)) / (ks - 1)
    phases = rng.uniform(0, 2 * np.pi, len(ks))
    th0 = float(rng.uniform(0, 2 * np.pi))
    th = th0 + np.arange(0.0, 2 * np.pi * arc, 0.1 / max(ax, ay))
    r = 1.0 + np.sum(amps[:, None] * np.cos(ks[:, None] * th[None] + phases[:, None]), axis=0)
    return np.column_stack([ax * r * np.cos(th), ay * r * np.sin(th)])


def _add_heightfield(
    b: MeshBuilder,
    lay: GroundLayout,
    step: float,
    material_at: callable,  # type: ignore[valid-type]
    rng: np.random.Generator,
) -> None:
    """Ground cells of ``step`` metres over ``lay.extent``; one material per cell."""
    x0, x1, y0, y1 = lay.extent
    xb = np.append(np.arange(x0, x1, step), x1)
    yb = np.append(np.arange(y0, y1, step), y1)
    nx, ny = len(xb) - 1, len(yb) - 1
    ci, cj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    ci, cj = ci.ravel(), cj.ravel()
    cx4 = np.stack([xb[ci], xb[ci + 1], xb[ci + 1], xb[ci]], 1)
    cy4 = np.stack([yb[cj], yb[cj], yb[cj + 1], yb[cj + 1]], 1)
    cz4 = lay.ground_height(cx4, cy4)
    v = np.stack([cx4, cy4, cz4], -1).reshape(-1, 3)
    base = 4 * np.arange(len(ci))[:, None]
    f = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    mat = np.asarray(material_at(cx4.mean(1), cy4.mean(1)), dtype=np.uint8)
    table = {int(m): draw_albedo(rng, Material(int(m))) for m in sorted(set(mat.tolist()))}
    albedo = np.array([table[int(m)] for m in mat]) * rng.uniform(0.9, 1.1, len(ci))
    b.add(v, f, np.concatenate([mat, mat]), np.clip(np.concatenate([albedo, albedo]), 0, 1))


def _ground_z(lay: GroundLayout, x: float, y: float) -> float:
    return float(lay.ground_height(np.array([x]), np.array([y]))[0])


def _footprint_z(lay: GroundLayout, corners: np.ndarray) -> tuple[float, float]:
    z = lay.ground_height(corners[:, 0], corners[:, 1])
    return float(z.min()), float(z.max())


def _rotated_box(
    b: MeshBuilder,
    lay: GroundLayout,
    fp: Footprints | None,
    x: float,
    y: float,
    length: float,
    width: float,
    height: float,
    yaw: float,
    material: Material,
    albedo: float,
    z_base: float | None = None,
    margin: float = 0.3,
) -> bool:
    """A box standing on the ground (or at ``z_base``), if its bounding box is free."""
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = length / 2, width / 2
    corners = np.array(
        [[x + c * u - s * v, y + s * u + c * v] for u in (-hl, hl) for v in (-hw, hw)]
    )
    lo, hi = corners.min(0), corners.max(0)
    if fp is not None and not fp.take(lo[0], hi[0], lo[1], hi[1], margin=margin):
        return False
    if z_base is None:
        zmin, zmax = _footprint_z(lay, corners)
        z0, z1 = zmin - 0.3, zmax + height
    else:
        z0, z1 = z_base, z_base + height
    b.add_mesh(box((x, y, (z0 + z1) / 2), (length, width, z1 - z0), yaw), material, albedo)
    return True


def _add_bush(
    b: MeshBuilder, lay: GroundLayout, rng: np.random.Generator, x: float, y: float, r: float
) -> None:
    sphere = trimesh.creation.icosphere(subdivisions=1)
    v = sphere.vertices * (1.0 + 0.2 * rng.uniform(-1.0, 1.0, (len(sphere.vertices), 1)))
    v = v * np.array([r, r * float(rng.uniform(0.7, 1.3)), r * float(rng.uniform(0.5, 0.9))])
    v = v + np.array([x, y, _ground_z(lay, x, y) + 0.3 * r])
    b.add(v, sphere.faces, Material.BUSH, draw_albedo(rng, Material.BUSH))


def _random_xy(rng: np.random.Generator, extent: tuple[float, float, float, float]) -> np.ndarray:
    return np.array([rng.uniform(extent[0], extent[1]), rng.uniform(extent[2], extent[3])])


def _near_path(
    rng: np.random.Generator, path: np.ndarray, lo: float, hi: float
) -> tuple[float, float, float]:
    """A point ``lo..hi`` metres to one side of a random path point, and the path heading."""
    i = int(rng.integers(1, len(path) - 1))
    d = path[i + 1] - path[i - 1]
    heading = float(np.arctan2(d[1], d[0]))
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    off = side * float(rng.uniform(lo, hi))
    return (
        float(path[i, 0] - np.sin(heading) * off),
        float(path[i, 1] + np.cos(heading) * off),
        heading,
    )


# ----------------------------------------------------------------------------------- paths


def _campus_plan(r: np.random.Generator) -> tuple[GroundLayout, np.ndarray]:
    ax, ay = float(r.uniform(30.0, 45.0)), float(r.uniform(25.0, 40.0))
    path = _loop_path(r, ax, ay, 0.25)
    m = 70.0
    lay = GroundLayout(
        "campus",
        (-ax * 1.5 - m, ax * 1.5 + m, -ay * 1.5 - m, ay * 1.5 + m),
        (float(r.uniform(-0.02, 0.02)), float(r.uniform(-0.02, 0.02))),
        _waves(r, 3, (0.03, 0.2), (30.0, 100.0)),
    )
    return lay, path


def _park_plan(r: np.random.Generator) -> tuple[GroundLayout, np.ndarray]:
    ax, ay = float(r.uniform(25.0, 40.0)), float(r.uniform(20.0, 35.0))
    path = _loop_path(r, ax, ay, 0.35)
    m = 45.0
    lay = GroundLayout(
        "park",
        (-ax * 1.5 - m, ax * 1.5 + m, -ay * 1.5 - m, ay * 1.5 + m),
        (float(r.uniform(-0.03, 0.03)), float(r.uniform(-0.03, 0.03))),
        _waves(r, 4, (0.15, 0.7), (14.0, 50.0)),  # hummocks, dips: uneven ground
    )
    return lay, path


def _corridor_plan(r: np.random.Generator) -> tuple[GroundLayout, np.ndarray, dict[str, float]]:
    dims = {
        "length": float(r.uniform(40.0, 90.0)),
        "width": float(r.uniform(2.2, 4.0)),
        "height": float(r.uniform(2.5, 3.5)),
        "room_left": float(r.uniform(3.0, 6.0)),
        "room_right": float(r.uniform(3.0, 6.0)),
    }
    L = dims["length"]
    x = np.arange(-L / 2 + 3.0, L / 2 - 3.0, 0.1)
    amp = float(r.uniform(0.0, 0.12))
    ph = float(r.uniform(0, 2 * np.pi))
    path = np.column_stack([x, amp * np.sin(2 * np.pi * x / 17.0 + ph)])
    ext = (-L / 2 - 1.0, L / 2 + 1.0, -dims["width"] / 2 - 7.0, dims["width"] / 2 + 7.0)
    return GroundLayout("corridor", ext), path, dims


def _hall_plan(r: np.random.Generator) -> tuple[GroundLayout, np.ndarray, dict[str, float]]:
    dims = {
        "x": float(r.uniform(30.0, 70.0)),
        "y": float(r.uniform(20.0, 45.0)),
        "height": float(r.uniform(4.0, 10.0)),
    }
    path = _loop_path(r, dims["x"] * 0.28, dims["y"] * 0.28, 0.15)
    ext = (-dims["x"] / 2 - 1.0, dims["x"] / 2 + 1.0, -dims["y"] / 2 - 1.0, dims["y"] / 2 + 1.0)
    return GroundLayout("hall", ext), path, dims


def _plan(kind: str, seed: int) -> tuple[list[np.random.Generator], GroundLayout, np.ndarray, dict]:
    streams = _streams(kind, seed)
    r = streams[0]
    dims: dict[str, float] = {}
    if kind == "campus":
        lay, path = _campus_plan(r)
    elif kind == "park":
        lay, path = _park_plan(r)
    elif kind == "corridor":
        lay, path, dims = _corridor_plan(r)
    else:
        lay, path, dims = _hall_plan(r)
    return streams, lay, path, dims


def place_trajectory(kind: str, seed: int) -> Trajectory:
    """The carrier's path through scene (``kind``, ``seed``), without building the mesh."""
    streams, lay, path, _ = _plan(kind, seed)
    r = streams[0]
    outdoor = kind in ("campus", "park")
    sway = (float(r.uniform(0.1, 0.6)), float(r.uniform(0.1, 0.6))) if outdoor else (0.1, 0.1)
    phase = (float(r.uniform(0, 2 * np.pi)), float(r.uniform(0, 2 * np.pi)))
    return Trajectory(path, lay.ground_height, sway, phase, sway_wavelength=11.0)


# ---------------------------------------------------------------------------------- builders


def _build_campus(
    b: MeshBuilder, lay: GroundLayout, path: np.ndarray, streams: list, counts: dict
) -> None:
    _, r_ground, r_build, r_veg, r_furn, r_misc = streams
    tree = cKDTree(path)
    plazas = [path[int(i)] for i in r_ground.integers(0, len(path), int(r_ground.integers(1, 4)))]
    plaza_r = r_ground.uniform(10.0, 25.0, len(plazas))

    def material(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        xy = np.column_stack([x, y])
        paved = tree.query(xy)[0] < 4.0
        for c, rad in zip(plazas, plaza_r, strict=True):
            paved |= np.linalg.norm(xy - c, axis=1) < rad
        return np.where(paved, Material.PAVING, Material.GRASS)

    _add_heightfield(b, lay, 2.0, material, r_ground)
    fp = Footprints(path[::5], clearance=6.0)
    inner = (lay.extent[0] + 10, lay.extent[1] - 10, lay.extent[2] + 10, lay.extent[3] - 10)
    grid_yaw = float(r_build.uniform(0, np.pi / 2))
    for _ in range(90):
        x, y = _random_xy(r_build, inner)
        length, width = float(r_build.uniform(10.0, 60.0)), float(r_build.uniform(8.0, 30.0))
        height = float(
            r_build.choice(
                [r_build.uniform(4.0, 10.0), r_build.uniform(10.0, 20.0), r_build.uniform(20, 35)],
                p=[0.35, 0.45, 0.2],
            )
        )
        yaw = grid_yaw + (
            float(r_build.choice([0.0, np.pi / 2]))
            if r_build.uniform() < 0.7
            else float(r_build.uniform(0, np.pi))
        )
        albedo = draw_albedo(r_build, Material.FACADE)
        if _rotated_box(
            b, lay, fp, x, y, length, width, height, yaw, Material.FACADE, albedo, margin=3.0
        ):
            counts["buildings"] += 1
            if r_build.uniform() < 0.35:  # a lower wing or an upper floor
                c, s = np.cos(yaw), np.sin(yaw)
                top = _footprint_z(lay, np.array([[x, y]]))[1] + height
                _rotated_box(
                    b,
                    lay,
                    None,
                    x + c * length * 0.2,
                    y + s * length * 0.2,
                    length * 0.5,
                    width * 0.6,
                    float(r_build.uniform(2.5, 6.0)),
                    yaw,
                    Material.FACADE,
                    albedo,
                    z_base=top - 0.1,
                )
    fp.clearance = 1.6
    for _ in range(int(r_veg.integers(30, 70))):
        x, y, _h = _near_path(r_veg, path, 2.5, 12.0)
        if fp.take(x - 0.4, x + 0.4, y - 0.4, y + 0.4, margin=1.0):
            add_tree(b, lay, r_veg, x, y, float(r_veg.uniform(1.5, 4.0)))  # type: ignore[arg-type]
            counts["trees"] += 1
    for _ in range(int(r_veg.integers(3, 10))):  # hedges
        x, y, h = _near_path(r_veg, path, 3.0, 10.0)
        if _rotated_box(
            b,
            lay,
            fp,
            x,
            y,
            float(r_veg.uniform(4.0, 15.0)),
            float(r_veg.uniform(0.6, 1.2)),
            float(r_veg.uniform(0.8, 1.6)),
            h,
            Material.BUSH,
            draw_albedo(r_veg, Material.BUSH),
        ):
            counts["bushes"] += 1
    fp.clearance = 1.3
    for _ in range(int(r_furn.integers(10, 25))):  # lamp posts
        x, y, _h = _near_path(r_furn, path, 1.8, 3.0)
        if fp.take(x - 0.3, x + 0.3, y - 0.3, y + 0.3, margin=0.3):
            add_pole(b, lay, r_furn, x, y, float(r_furn.uniform(0.06, 0.12)), "x", 1.0)  # type: ignore[arg-type]
            counts["poles"] += 1
    for _ in range(int(r_furn.integers(8, 25))):  # benches, bins, bike racks
        x, y, h = _near_path(r_furn, path, 1.8, 4.0)
        if _rotated_box(
            b,
            lay,
            fp,
            x,
            y,
            float(r_furn.uniform(0.5, 2.2)),
            float(r_furn.uniform(0.4, 0.7)),
            float(r_furn.uniform(0.45, 1.1)),
            h,
            Material.FURNITURE,
            draw_albedo(r_furn, Material.FURNITURE),
        ):
            counts["furniture"] += 1


def _build_park(
    b: MeshBuilder, lay: GroundLayout, path: np.ndarray, streams: list, counts: dict
) -> None:
    _, r_ground, _r_build, r_veg, r_furn, r_misc = streams
    tree = cKDTree(path)

    def material(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        on_path = tree.query(np.column_stack([x, y]))[0] < 1.5  # gravel path
        return np.where(on_path, Material.PAVING, Material.GRASS)

    _add_heightfield(b, lay, 1.5, material, r_ground)
    fp = Footprints(path[::5], clearance=2.0)
    inner = (lay.extent[0] + 5, lay.extent[1] - 5, lay.extent[2] + 5, lay.extent[3] - 5)
    for _ in range(int(r_veg.integers(120, 220))):
        x, y = (
            _random_xy(r_veg, inner)
            if r_veg.uniform() < 0.6
            else _near_path(r_veg, path, 3, 15)[:2]
        )
        crown = float(r_veg.uniform(1.2, 4.5))
        if fp.take(x - 0.5, x + 0.5, y - 0.5, y + 0.5, margin=crown * 0.6):
            add_tree(b, lay, r_veg, x, y, crown)  # type: ignore[arg-type]
            counts["trees"] += 1
    fp.clearance = 1.5
    for _ in range(int(r_veg.integers(60, 150))):
        x, y = (
            _random_xy(r_veg, inner) if r_veg.uniform() < 0.5 else _near_path(r_veg, path, 2, 8)[:2]
        )
        rad = float(r_veg.uniform(0.4, 1.4))
        if fp.take(x - rad, x + rad, y - rad, y + rad, margin=0.1):
            _add_bush(b, lay, r_veg, x, y, rad)  # type: ignore[arg-type]
            counts["bushes"] += 1
    fp.clearance = 1.2
    for _ in range(int(r_furn.integers(4, 12))):  # benches
        x, y, h = _near_path(r_furn, path, 1.8, 3.0)
        if _rotated_box(
            b,
            lay,
            fp,
            x,
            y,
            1.8,
            0.5,
            0.5,
            h,
            Material.FURNITURE,
            draw_albedo(r_furn, Material.FURNITURE),
        ):
            counts["furniture"] += 1
    for _ in range(int(r_misc.integers(5, 20))):  # rocks
        x, y = _random_xy(r_misc, inner)
        s = float(r_misc.uniform(0.4, 2.0))
        if _rotated_box(
            b,
            lay,
            fp,
            x,
            y,
            s,
            s * float(r_misc.uniform(0.5, 1.0)),
            s * 0.6,
            float(r_misc.uniform(0, np.pi)),
            Material.WALL,
            draw_albedo(r_misc, Material.WALL),
        ):
            counts["rocks"] += 1


def _slab(
    b: MeshBuilder,
    x0: float,
    x1: float,
    y0: float,
    y1: float,
    z0: float,
    z1: float,
    material: Material,
    albedo: float,
) -> None:
    b.add_mesh(
        box(((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2), (x1 - x0, y1 - y0, z1 - z0)),
        material,
        albedo,
    )


def _build_corridor(
    b: MeshBuilder,
    lay: GroundLayout,
    path: np.ndarray,
    streams: list,
    counts: dict,
    dims: dict[str, float],
) -> None:
    _, r_ground, r_build, _r_veg, r_furn, r_misc = streams
    L, w, H = dims["length"], dims["width"], dims["height"]
    _add_heightfield(b, lay, 2.0, lambda x, y: np.full(len(x), Material.FLOOR), r_ground)
    x0, x1, y0, y1 = lay.extent
    _slab(b, x0, x1, y0, y1, H, H + 0.2, Material.CEILING, draw_albedo(r_ground, Material.CEILING))
    wall = draw_albedo(r_build, Material.WALL)
    t = 0.15
    for xe in (-L / 2 - t, L / 2):  # end walls
        _slab(b, xe, xe + t, y0, y1, -0.1, H + 0.1, Material.WALL, wall)
    for sign, depth in ((1.0, dims["room_left"]), (-1.0, dims["room_right"])):
        yi = sign * w / 2  # corridor wall
        yo = sign * (w / 2 + depth)  # back wall of the rooms
        lo, hi = sorted((yo, yo + sign * t))
        _slab(b, -L / 2, L / 2, lo, hi, -0.1, H + 0.1, Material.WALL, wall)
        cursor = -L / 2
        while cursor < L / 2:
            seg = min(float(r_build.uniform(3.0, 9.0)), L / 2 - cursor)
            lo, hi = sorted((yi, yi + sign * t))
            _slab(b, cursor, cursor + seg, lo, hi, -0.1, H + 0.1, Material.WALL, wall)
            mid = cursor + seg / 2  # partition between two rooms
            lo2, hi2 = sorted((yi + sign * t, yo))  # behind the wall: no coplanar faces
            _slab(b, mid - t / 2, mid + t / 2, lo2, hi2, -0.1, H + 0.1, Material.WALL, wall)
            if r_build.uniform() < 0.5:  # a pillar standing out of the wall
                pd = float(r_build.uniform(0.25, 0.4))
                lo3, hi3 = sorted((yi, yi - sign * pd))
                _slab(b, cursor - 0.25, cursor + 0.25, lo3, hi3, -0.1, H + 0.1, Material.WALL, wall)
                counts["pillars"] += 1
            cursor += seg
            door = float(r_build.uniform(0.9, 1.8))
            if r_build.uniform() < 0.7:  # a doorway into the room behind
                counts["doors"] += 1
                # furniture in the room, seen through the door
                fx = cursor + door / 2 + float(r_furn.uniform(-1.0, 1.0))
                fy = sign * (w / 2 + float(r_furn.uniform(1.0, max(1.1, depth - 0.8))))
                _rotated_box(
                    b,
                    lay,
                    None,
                    fx,
                    fy,
                    float(r_furn.uniform(0.6, 2.0)),
                    float(r_furn.uniform(0.5, 1.2)),
                    float(r_furn.uniform(0.7, 2.0)),
                    float(r_furn.uniform(0, np.pi)),
                    Material.FURNITURE,
                    draw_albedo(r_furn, Material.FURNITURE),
                    z_base=0.0,
                )
                counts["furniture"] += 1
            else:
                lo, hi = sorted((yi, yi + sign * t))
                door = min(door, L / 2 - cursor)
                _slab(b, cursor, cursor + door, lo, hi, -0.1, H + 0.1, Material.WALL, wall)
            cursor += door
        # cabinets and benches along the corridor wall, never narrowing it by more than 0.5 m
        for _ in range(int(r_furn.integers(2, 8))):
            fx = float(r_furn.uniform(-L / 2 + 1, L / 2 - 1))
            fd = float(r_furn.uniform(0.3, 0.5))
            lo, hi = sorted((yi, yi - sign * fd))
            _slab(
                b,
                fx,
                fx + float(r_furn.uniform(0.6, 2.5)),
                lo,
                hi,
                0.0,
                float(r_furn.uniform(0.45, 2.0)),
                Material.FURNITURE,
                draw_albedo(r_furn, Material.FURNITURE),
            )
            counts["furniture"] += 1
    lamp = float(r_misc.uniform(0.7, 0.95))
    x = -L / 2 + float(r_misc.uniform(1.0, 3.0))
    while x < L / 2 - 1:  # ceiling lights
        _slab(b, x - 0.6, x + 0.6, -0.15, 0.15, H - 0.08, H, Material.FURNITURE, lamp)
        x += float(r_misc.uniform(3.0, 5.0))


def _build_hall(
    b: MeshBuilder,
    lay: GroundLayout,
    path: np.ndarray,
    streams: list,
    counts: dict,
    dims: dict[str, float],
) -> None:
    _, r_ground, r_build, _r_veg, r_furn, r_misc = streams
    X, Y, H = dims["x"], dims["y"], dims["height"]
    _add_heightfield(b, lay, 2.0, lambda x, y: np.full(len(x), Material.FLOOR), r_ground)
    x0, x1, y0, y1 = lay.extent
    _slab(b, x0, x1, y0, y1, H, H + 0.3, Material.CEILING, draw_albedo(r_ground, Material.CEILING))
    wall = draw_albedo(r_build, Material.WALL)
    t = 0.3
    _slab(b, -X / 2 - t, -X / 2, y0, y1, -0.1, H + 0.1, Material.WALL, wall)
    _slab(b, X / 2, X / 2 + t, y0, y1, -0.1, H + 0.1, Material.WALL, wall)
    _slab(b, x0, x1, -Y / 2 - t, -Y / 2, -0.1, H + 0.1, Material.WALL, wall)
    _slab(b, x0, x1, Y / 2, Y / 2 + t, -0.1, H + 0.1, Material.WALL, wall)
    beam = float(r_build.uniform(4.0, 8.0))  # roof beams across the hall
    for bx in np.arange(-X / 2 + beam, X / 2 - 0.5, beam):
        _slab(b, bx - 0.15, bx + 0.15, -Y / 2, Y / 2, H - 0.6, H, Material.WALL, wall)
    fp = Footprints(path[::5], clearance=1.4)
    sx, sy = float(r_build.uniform(6.0, 10.0)), float(r_build.uniform(6.0, 10.0))
    size = float(r_build.uniform(0.4, 0.8))
    round_ = r_build.uniform() < 0.4
    for px in np.arange(-X / 2 + sx, X / 2 - 1.0, sx):
        for py in np.arange(-Y / 2 + sy, Y / 2 - 1.0, sy):
            if not fp.take(px - size, px + size, py - size, py + size, margin=0.0):
                continue
            if round_:
                cyl = trimesh.creation.cylinder(
                    radius=size / 2, segment=[[px, py, -0.1], [px, py, H]], sections=12
                )
                b.add_mesh(cyl, Material.WALL, wall)
            else:
                _slab(
                    b,
                    px - size / 2,
                    px + size / 2,
                    py - size / 2,
                    py + size / 2,
                    -0.1,
                    H,
                    Material.WALL,
                    wall,
                )
            counts["pillars"] += 1
    inner = (-X / 2 + 1.0, X / 2 - 1.0, -Y / 2 + 1.0, Y / 2 - 1.0)
    for _ in range(int(r_furn.integers(25, 70))):
        x, y = _random_xy(r_furn, inner)
        kind = r_furn.uniform()
        if kind < 0.35:  # shelves
            dims3 = (r_furn.uniform(1.0, 4.0), r_furn.uniform(0.4, 0.9), r_furn.uniform(1.5, 2.6))
        elif kind < 0.7:  # tables, desks
            dims3 = (r_furn.uniform(0.8, 2.0), r_furn.uniform(0.6, 1.4), r_furn.uniform(0.7, 0.8))
        else:  # crates, machines
            e = r_furn.uniform(0.5, 1.6)
            dims3 = (e, e * r_furn.uniform(0.6, 1.0), e * r_furn.uniform(0.6, 1.4))
        yaw = float(r_furn.choice([0.0, np.pi / 2]) + r_furn.normal(0.0, 0.05))
        if _rotated_box(
            b,
            lay,
            fp,
            x,
            y,
            float(dims3[0]),
            float(dims3[1]),
            float(dims3[2]),
            yaw,
            Material.FURNITURE,
            draw_albedo(r_furn, Material.FURNITURE),
            z_base=0.0,
            margin=0.3,
        ):
            counts["furniture"] += 1
    lamp = float(r_misc.uniform(0.7, 0.95))
    for lx in np.arange(-X / 2 + 3.0, X / 2 - 2.0, float(r_misc.uniform(4.0, 7.0))):
        for ly in np.arange(-Y / 2 + 3.0, Y / 2 - 2.0, 6.0):
            _slab(
                b,
                lx - 0.6,
                lx + 0.6,
                ly - 0.2,
                ly + 0.2,
                H - 1.0,
                H - 0.9,
                Material.FURNITURE,
                lamp,
            )


def make_place(kind: str, seed: int) -> Scene:
    """Build a campus, park, corridor or hall scene (deterministic per ``seed``)."""
    streams, lay, path, dims = _plan(kind, seed)
    trajectory = place_trajectory(kind, seed)
    b = MeshBuilder()
    keys = ("buildings", "trees", "bushes", "poles", "furniture", "rocks", "pillars", "doors")
    counts = {k: 0 for k in keys}
    if kind == "campus":
        _build_campus(b, lay, path, streams, counts)
    elif kind == "park":
        _build_park(b, lay, path, streams, counts)
    elif kind == "corridor":
        _build_corridor(b, lay, path, streams, counts, dims)
    else:
        _build_hall(b, lay, path, streams, counts, dims)
    mesh, material, albedo = b.build()
    return Scene(seed, lay, mesh, material, albedo, trajectory, counts, kind=kind)
