"""Procedural street scenes as one triangle mesh with per-face materials, ray-cast with Embree.

A scene is a straight main street along x with one to three perpendicular crossings, drawn from
realistic ranges: sloping, gently undulating ground with raised sidewalks behind kerbs, building
blocks along every street (some with ledges and set-back upper floors), walls and fences in the
gaps, parked cars, poles (some with lamp arms or sign plates) and trees. The vehicle's drive (a
:class:`~surfelcore.sim.Trajectory`) is planned first and kept clear of every object.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import trimesh

from ._mesh import (
    Footprints,
    Material,
    MeshBuilder,
    add_pole,
    add_tree,
    box,
    draw_albedo,
)
from ._trajectory import Trajectory

LANE_MARKING_ALBEDO = 0.75
"""Albedo of the painted dashed centre line and zebra crossings on the road."""


@dataclass(frozen=True)
class StreetLayout:
    """Where the streets are.

    Main street: ``|y| < road_width / 2``; crossings: ``|x - cx| < w / 2``. All values in
    metres. Outside the road the ground is raised by ``kerb_height``.
    """

    length: float
    half_width: float
    road_width: float
    sidewalk: float
    kerb_height: float
    crossings: tuple[tuple[float, float, float], ...]
    """Per crossing: centre x, road width, sidewalk width."""
    grade: tuple[float, float]
    """Ground slope dz/dx, dz/dy."""
    waves: tuple[tuple[float, float, float, float], ...]
    """Undulations: amplitude (m), wave vector kx, ky (rad/m), phase (rad)."""

    def ground_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Road-surface height z(x, y) in metres (sidewalks add ``kerb_height``)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        z = self.grade[0] * x + self.grade[1] * y
        for a, kx, ky, ph in self.waves:
            z = z + a * np.sin(kx * x + ky * y + ph)
        return z

    def is_road(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True where (x, y) lies on a carriageway (between the kerbs)."""
        x = np.asarray(x, dtype=np.float64)
        road = np.abs(np.asarray(y, dtype=np.float64)) < self.road_width / 2
        for cx, w, _ in self.crossings:
            road |= np.abs(x - cx) < w / 2
        return road & (np.abs(x) <= self.length / 2) & (np.abs(y) <= self.half_width)


@dataclass(frozen=True)
class GroundLayout:
    """The ground of a non-street scene: a plane with undulations, inside a rectangle.

    ``extent`` is (xmin, xmax, ymin, ymax) in metres; ``kerb_height`` is 0 (no sidewalks), so
    objects placed with the street helpers stand on the ground itself.
    """

    kind: str
    extent: tuple[float, float, float, float]
    grade: tuple[float, float] = (0.0, 0.0)
    waves: tuple[tuple[float, float, float, float], ...] = ()
    """Undulations: amplitude (m), wave vector kx, ky (rad/m), phase (rad)."""
    kerb_height: float = 0.0

    def ground_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height z(x, y) in metres."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        z = self.grade[0] * x + self.grade[1] * y
        for a, kx, ky, ph in self.waves:
            z = z + a * np.sin(kx * x + ky * y + ph)
        return z


@dataclass(eq=False)
class Scene:
    """A static street scene: one triangle mesh, per-face material and albedo, and a drive.

    Attributes
    ----------
    seed : int
        The seed it was built from (``make_scene(seed)`` rebuilds it exactly).
    layout : StreetLayout or GroundLayout
        Where the ground is (streets: roads, sidewalks and lane markings).
    mesh : trimesh.Trimesh
        World-frame triangles (metres, z up), ``process=False`` so face order is stable.
    face_material : (F,) uint8
        :class:`Material` of each face.
    face_albedo : (F,) float32
        Albedo in [0, 1] of each face (drawn per object).
    trajectory : Trajectory
        The vehicle's drive, clear of every object.
    counts : dict
        Number of objects per kind.
    kind : str
        Scene type (``"street"``, ``"campus"``, ``"park"``, ``"corridor"``, ``"hall"``).
    """

    seed: int
    layout: StreetLayout | GroundLayout
    mesh: trimesh.Trimesh
    face_material: np.ndarray
    face_albedo: np.ndarray
    trajectory: Trajectory
    counts: dict[str, int] = field(default_factory=dict)
    kind: str = "street"
    """Scene type: one of :data:`surfelcore.sim.SCENE_TYPES`."""

    def __post_init__(self) -> None:
        # A scene built by hand: an empty mesh failed in the first cast with NumPy's "zero-size
        # array to reduction operation", per-face arrays of another length indexed wrongly.
        faces = len(self.mesh.faces)
        if faces == 0:
            raise ValueError("mesh has no triangle: a scene needs surfaces to scan")
        for name in ("face_material", "face_albedo"):
            if len(getattr(self, name)) != faces:
                raise ValueError(
                    f"{name} must hold one value per face ({faces}), got {len(getattr(self, name))}"
                )

    @cached_property
    def _intersector(self) -> trimesh.ray.ray_pyembree.RayMeshIntersector:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        return RayMeshIntersector(self.mesh)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First hit of each ray (Embree through ``trimesh.ray.ray_pyembree``).

        Parameters
        ----------
        origins : (R, 3) or (3,) float
            Ray origins in the world frame (metres); one origin is broadcast to every ray.
        directions : (R, 3) float
            Ray directions (normalised here).

        Returns
        -------
        distance : (R,) float64
            Distance to the first hit (metres), ``inf`` where the ray hits nothing.
        face : (R,) int64
            Index of the hit face, -1 where nothing is hit.
        """
        d = np.asarray(directions, dtype=np.float64)
        if d.ndim != 2 or d.shape[1] != 3:
            raise ValueError(f"directions must have shape (R, 3), got {d.shape}")
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(np.asarray(origins, dtype=np.float64), d.shape)
        distance = np.full(len(d), np.inf)
        face = np.full(len(d), -1, dtype=np.int64)
        if len(d) == 0:
            return distance, face
        # Embree finds the first triangle; the distance is the float64 ray-plane intersection
        # with that triangle (what trimesh's intersects_location computes, minus its overhead)
        tri = np.asarray(self._intersector.intersects_first(o, d), dtype=np.int64)
        ray = np.nonzero(tri >= 0)[0]
        f = tri[ray]
        n = self.face_normals[f]
        denom = np.einsum("ij,ij->i", n, d[ray])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.einsum("ij,ij->i", n, self._face_vertex[f] - o[ray]) / denom
        ok = np.isfinite(t) & (t > 0)
        distance[ray[ok]] = t[ok]
        face[ray[ok]] = f[ok]
        return distance, face

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(F, 3) float64 unit face normals (``mesh.face_normals``, cached)."""
        return np.ascontiguousarray(self.mesh.face_normals, dtype=np.float64)

    @cached_property
    def _face_vertex(self) -> np.ndarray:
        return np.ascontiguousarray(self.mesh.triangles[:, 0], dtype=np.float64)

    def surface_albedo(self, points: np.ndarray, face: np.ndarray) -> np.ndarray:
        """Albedo at world points on the given faces, with lane markings painted on the road.

        Parameters
        ----------
        points : (R, 3) float64
            World points on the surface.
        face : (R,) int64
            The face each point lies on.

        Returns
        -------
        (R,) float64 in [0, 1]
        """
        albedo = self.face_albedo[face].astype(np.float64)
        road = self.face_material[face] == Material.ROAD
        if road.any() and isinstance(self.layout, StreetLayout):
            x, y = points[road, 0], points[road, 1]
            lay = self.layout
            # dashed centre line of the main street, away from the crossings
            paint = (np.abs(y) < 0.075) & (np.mod(x, 9.0) < 3.0)
            for cx, w, _ in lay.crossings:
                paint &= np.abs(x - cx) > w / 2 + 6.0
                # zebra crossing just before and after the junction
                zone = (np.abs(np.abs(x - cx) - (w / 2 + 3.0)) < 1.5) & (
                    np.abs(y) < lay.road_width / 2 - 0.3
                )
                paint |= zone & (np.mod(y, 1.0) < 0.5)
            albedo[road] = np.where(paint, LANE_MARKING_ALBEDO, albedo[road])
        return albedo


def _draw_layout(rng: np.random.Generator) -> StreetLayout:
    length = float(rng.uniform(240.0, 320.0))
    crossings: list[tuple[float, float, float]] = []
    for _ in range(int(rng.integers(1, 4))):
        for _try in range(20):
            cx = float(rng.uniform(-length / 2 + 50.0, length / 2 - 50.0))
            if all(abs(cx - c[0]) > 45.0 for c in crossings):
                crossings.append((cx, float(rng.uniform(6.5, 10.0)), float(rng.uniform(1.5, 4.0))))
                break
    crossings.sort()
    waves = tuple(
        (
            float(rng.uniform(0.03, 0.15)),
            *(2 * np.pi / float(rng.uniform(40.0, 120.0)) * np.array([np.cos(a), np.sin(a)])),
            float(rng.uniform(0, 2 * np.pi)),
        )
        for a in rng.uniform(0, 2 * np.pi, 3)
    )
    return StreetLayout(
        length=length,
        half_width=60.0,
        road_width=float(rng.uniform(7.0, 12.0)),
        sidewalk=float(rng.uniform(2.0, 5.0)),
        kerb_height=float(rng.uniform(0.10, 0.18)),
        crossings=tuple(crossings),
        grade=(float(rng.uniform(-0.04, 0.04)), float(rng.uniform(-0.015, 0.015))),
        waves=waves,  # type: ignore[arg-type]
    )


def _lane_offset(width: float, parked_both_sides: bool) -> float:
    """Distance of the right-hand lane centre from the street axis."""
    if parked_both_sides:
        return (width / 2 - 1.95) / 2 + 0.1
    return width / 4


def _plan_path(lay: StreetLayout, rng: np.random.Generator, both_sides: bool) -> np.ndarray:
    """The drive: along the main street, with probability 1/2 turning into a crossing."""
    y0 = -_lane_offset(lay.road_width, both_sides)
    amp = float(rng.uniform(0.0, 0.3))
    lam = float(rng.uniform(40.0, 90.0))
    ph = float(rng.uniform(0, 2 * np.pi))
    x_start = -lay.length / 2 + 35.0
    x_end = lay.length / 2 - 35.0

    def lane(x: np.ndarray) -> np.ndarray:
        return y0 + amp * np.sin(2 * np.pi * x / lam + ph) * np.clip((x - x_start) / 10.0, 0, 1)

    step = 0.1
    straight = np.arange(x_start, x_end, step)
    if lay.crossings and rng.uniform() < 0.5:
        cx, wc, _ = lay.crossings[int(rng.integers(len(lay.crossings)))]
        side = 1.0 if rng.uniform() < 0.5 else -1.0  # +1: left turn (to +y), -1: right turn
        c2 = wc / 4  # lane offset in the crossing (no parking near the junction)
        x_lane = cx + side * c2  # heading +/-y, the right-hand lane
        for radius in np.arange(12.0, 3.0, -0.5):
            xs = x_lane - radius  # arc start on the main street
            if xs < x_start + 60.0:  # keep a long approach before the turn
                continue
            ys = lane(np.array([xs]))[0]
            a = np.arange(0.0, np.pi / 2, step / radius)
            arc = np.column_stack([xs + radius * np.sin(a), ys + side * radius * (1 - np.cos(a))])
            y_turn = ys + side * radius
            y_far = side * (lay.half_width - 25.0)
            leg = np.arange(y_turn, y_far, side * step)
            path = np.vstack(
                [
                    np.column_stack(
                        [np.arange(x_start, xs, step), lane(np.arange(x_start, xs, step))]
                    ),
                    arc,
                    np.column_stack([np.full(len(leg), x_lane), leg]),
                ]
            )
            if _clear_of_kerbs(lay, path, 1.2):
                return path
    return np.column_stack([straight, lane(straight)])


def _clear_of_kerbs(lay: StreetLayout, path: np.ndarray, margin: float) -> bool:
    for dx, dy in ((margin, 0), (-margin, 0), (0, margin), (0, -margin)):
        if not np.all(lay.is_road(path[:, 0] + dx, path[:, 1] + dy)):
            return False
    return True


def _add_ground(b: MeshBuilder, lay: StreetLayout, rng: np.random.Generator) -> None:
    road_albedo = draw_albedo(rng, Material.ROAD)
    walk_albedo = draw_albedo(rng, Material.SIDEWALK)
    kerb_albedo = draw_albedo(rng, Material.KERB)
    L, H = lay.length / 2 + 12.0, lay.half_width
    xs = [np.arange(-L, L, 2.0), [L]]
    ys = [np.arange(-H, H, 2.0), [H]]
    ys.append([-lay.road_width / 2, lay.road_width / 2])
    for cx, w, _ in lay.crossings:
        xs.append([cx - w / 2, cx + w / 2])
    xb = np.unique(np.round(np.concatenate(xs), 6))
    yb = np.unique(np.round(np.concatenate(ys), 6))
    nx, ny = len(xb) - 1, len(yb) - 1
    ci, cj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    ci, cj = ci.ravel(), cj.ravel()
    road = lay.is_road(0.5 * (xb[ci] + xb[ci + 1]), 0.5 * (yb[cj] + yb[cj + 1]))
    raise_ = np.where(road, 0.0, lay.kerb_height)
    cx4 = np.stack([xb[ci], xb[ci + 1], xb[ci + 1], xb[ci]], 1)
    cy4 = np.stack([yb[cj], yb[cj], yb[cj + 1], yb[cj + 1]], 1)
    cz4 = lay.ground_height(cx4, cy4) + raise_[:, None]
    v = np.stack([cx4, cy4, cz4], -1).reshape(-1, 3)
    base = 4 * np.arange(len(ci))[:, None]
    f = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    material = np.concatenate([np.where(road, Material.ROAD, Material.SIDEWALK)] * 2)
    jitter = rng.uniform(0.92, 1.08, len(ci))
    albedo = np.concatenate([np.where(road, road_albedo, walk_albedo) * jitter] * 2)
    b.add(v, f, material, np.clip(albedo, 0, 1))
    # vertical kerb faces wherever a road cell meets a raised cell
    grid = road.reshape(nx, ny)
    quads = []
    ix, jy = np.nonzero(grid[:-1, :] != grid[1:, :])
    for i, j in zip(ix, jy, strict=True):
        x = xb[i + 1]
        quads.append([[x, yb[j]], [x, yb[j + 1]]])
    ix, jy = np.nonzero(grid[:, :-1] != grid[:, 1:])
    for i, j in zip(ix, jy, strict=True):
        y = yb[j + 1]
        quads.append([[xb[i], y], [xb[i + 1], y]])
    if quads:
        q = np.asarray(quads)  # (K, 2 ends, xy)
        zb = lay.ground_height(q[..., 0], q[..., 1])
        v = np.concatenate(
            [
                np.dstack([q, zb[..., None]]),
                np.dstack([q[:, ::-1], zb[:, ::-1, None] + lay.kerb_height]),
            ],
            axis=1,
        ).reshape(-1, 3)
        base = 4 * np.arange(len(q))[:, None]
        b.add(v, np.concatenate([base + [0, 1, 2], base + [0, 2, 3]]), Material.KERB, kerb_albedo)


def _frontages(lay: StreetLayout) -> list[tuple[str, float, float, float, float]]:
    """Building lines: (axis, fixed coordinate, start, end, outward sign).

    ``axis="x"``: the facade runs along x at y = fixed, buildings extend towards ``sign * y``.
    """
    out: list[tuple[str, float, float, float, float]] = []
    y_line = lay.road_width / 2 + lay.sidewalk
    cuts = [(-lay.length / 2 - 1.0, -lay.length / 2)]
    cuts += [(cx - w / 2 - sw, cx + w / 2 + sw) for cx, w, sw in lay.crossings]
    cuts += [(lay.length / 2, lay.length / 2 + 1.0)]
    for (_, a), (b, _) in zip(cuts[:-1], cuts[1:], strict=True):
        for sign in (1.0, -1.0):
            out.append(("x", sign * y_line, a, b, sign))
    for cx, w, sw in lay.crossings:
        for sign in (1.0, -1.0):
            for ys in (1.0, -1.0):
                lo, hi = sorted((ys * y_line, ys * lay.half_width))
                out.append(("y", cx + sign * (w / 2 + sw), lo, hi, sign))
    return out


def _add_buildings(
    b: MeshBuilder,
    lay: StreetLayout,
    fp: Footprints,
    rng: np.random.Generator,
    counts: dict[str, int],
) -> None:
    for axis, line, start, end, sign in _frontages(lay):
        cursor = start + float(rng.uniform(0.0, 3.0))
        while cursor < end - 2.0:
            if rng.uniform() < 0.75:
                length = min(float(rng.uniform(6.0, 35.0)), end - cursor)
                depth = float(rng.uniform(8.0, 18.0))
                setback = float(rng.uniform(0.0, 2.5)) if rng.uniform() < 0.5 else 0.0
                height = float(
                    rng.choice(
                        [rng.uniform(4.0, 9.0), rng.uniform(9.0, 16.0), rng.uniform(16.0, 25.0)],
                        p=[0.35, 0.45, 0.2],
                    )
                )
                if length >= 4.0 and _place_building(
                    b, lay, fp, rng, axis, line, cursor, length, depth, setback, height, sign
                ):
                    counts["buildings"] += 1
                cursor += length
            else:
                gap = min(float(rng.uniform(2.0, 10.0)), end - cursor)
                kind = rng.choice(["wall", "fence", "none"], p=[0.4, 0.35, 0.25])
                if kind != "none" and gap > 1.0:
                    _place_barrier(
                        b, lay, fp, rng, axis, line, cursor, gap, sign, str(kind), counts
                    )
                cursor += gap


def _rect(
    axis: str, line: float, u0: float, u1: float, v0: float, v1: float
) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) of a frontage-aligned rectangle (u along the line, v across)."""
    lo, hi = sorted((line + v0, line + v1))
    return (u0, u1, lo, hi) if axis == "x" else (lo, hi, u0, u1)


def _ground_under(lay: StreetLayout, r: tuple[float, float, float, float]) -> tuple[float, float]:
    gx, gy = np.meshgrid(np.linspace(r[0], r[1], 5), np.linspace(r[2], r[3], 5))
    z = lay.ground_height(gx, gy) + lay.kerb_height
    return float(z.min()), float(z.max())


def _add_aabb(
    b: MeshBuilder,
    r: tuple[float, float, float, float],
    z0: float,
    z1: float,
    material: Material,
    albedo: float,
) -> None:
    b.add_mesh(
        box(
            ((r[0] + r[1]) / 2, (r[2] + r[3]) / 2, (z0 + z1) / 2),
            (r[1] - r[0], r[3] - r[2], z1 - z0),
        ),
        material,
        albedo,
    )


def _place_building(
    b: MeshBuilder,
    lay: StreetLayout,
    fp: Footprints,
    rng: np.random.Generator,
    axis: str,
    line: float,
    u: float,
    length: float,
    depth: float,
    setback: float,
    height: float,
    sign: float,
) -> bool:
    for _ in range(3):  # at corners, shallower buildings may still fit
        r = _rect(axis, line, u, u + length, sign * setback, sign * (setback + depth))
        if fp.take(*r, margin=-0.01):  # neighbours may touch
            break
        depth *= 0.6
    else:
        return False
    zmin, zmax = _ground_under(lay, r)
    albedo = draw_albedo(rng, Material.FACADE)
    top = zmax + height
    _add_aabb(b, r, zmin - 0.5, top, Material.FACADE, albedo)
    if rng.uniform() < 0.3 and height > 8.0:  # a set-back upper floor
        inset = float(rng.uniform(1.0, 3.0))
        r2 = _rect(
            axis,
            line,
            u + inset,
            u + length - inset,
            sign * (setback + inset),
            sign * (setback + depth - inset),
        )
        if r2[1] > r2[0] + 1 and r2[3] > r2[2] + 1:
            _add_aabb(b, r2, top - 0.1, top + float(rng.uniform(2.5, 4.0)), Material.FACADE, albedo)
    if rng.uniform() < 0.5:  # ledges at floor lines along the street face
        floor = float(rng.uniform(3.0, 3.6))
        out = float(rng.uniform(0.15, 0.4))
        thick = float(rng.uniform(0.2, 0.4))
        z = zmax + floor
        while z < top - 1.0:
            r3 = _rect(axis, line, u, u + length, sign * (setback - out), sign * setback)
            _add_aabb(b, r3, z, z + thick, Material.FACADE, albedo)
            z += floor
    return True


def _place_barrier(
    b: MeshBuilder,
    lay: StreetLayout,
    fp: Footprints,
    rng: np.random.Generator,
    axis: str,
    line: float,
    u: float,
    length: float,
    sign: float,
    kind: str,
    counts: dict[str, int],
) -> None:
    thick = 0.25 if kind == "wall" else 0.05
    height = float(rng.uniform(1.2, 2.5) if kind == "wall" else rng.uniform(1.0, 2.0))
    r = _rect(axis, line, u + 0.2, u + length - 0.2, sign * 0.3, sign * (0.3 + thick))
    if not fp.take(*r, margin=0.1):
        return
    zmin, zmax = _ground_under(lay, r)
    material = Material.WALL if kind == "wall" else Material.FENCE
    _add_aabb(b, r, zmin - 0.2, zmax + height, material, draw_albedo(rng, material))
    counts["walls" if kind == "wall" else "fences"] += 1


def _streets(lay: StreetLayout) -> list[tuple[str, float, float, float, float, float]]:
    """Kerb lines: (axis, kerb coordinate, start, end, sign to the sidewalk, sidewalk width)."""
    out = []
    cuts = [(-lay.length / 2 - 1.0, -lay.length / 2)]
    cuts += [(cx - w / 2 - sw, cx + w / 2 + sw) for cx, w, sw in lay.crossings]
    cuts += [(lay.length / 2, lay.length / 2 + 1.0)]
    for (_, a), (b, _) in zip(cuts[:-1], cuts[1:], strict=True):
        for sign in (1.0, -1.0):
            out.append(("x", sign * lay.road_width / 2, a + 2.0, b - 2.0, sign, lay.sidewalk))
    for cx, w, sw in lay.crossings:
        for sign in (1.0, -1.0):
            for ys in (1.0, -1.0):
                y0 = lay.road_width / 2 + lay.sidewalk + 2.0
                lo, hi = sorted((ys * y0, ys * (lay.half_width - 2.0)))
                out.append(("y", cx + sign * w / 2, lo, hi, sign, sw))
    return out


def _add_cars(
    b: MeshBuilder,
    lay: StreetLayout,
    fp: Footprints,
    rng: np.random.Generator,
    both_sides: bool,
    counts: dict[str, int],
) -> None:
    for axis, kerb, start, end, sign, _ in _streets(lay):
        if axis == "x" and sign < 0 and not both_sides:
            continue
        occupancy = float(rng.uniform(0.3, 0.9))
        cursor = start + (4.0 if axis == "x" else 2.0)
        end -= 4.0 if axis == "x" else 2.0
        while cursor < end:
            van = rng.uniform() < 0.1
            length = float(rng.uniform(4.8, 6.0) if van else rng.uniform(3.6, 5.0))
            if cursor + length > end:
                break
            if rng.uniform() < occupancy:
                width = float(rng.uniform(1.65, 1.95))
                v = kerb - sign * (0.15 + width / 2)  # centre across the street
                yaw_jitter = float(rng.normal(0.0, 0.03))
                u = cursor + length / 2
                cx_, cy_ = (u, v) if axis == "x" else (v, u)
                hu, hv = length / 2 + 0.2, width / 2 + 0.2  # yaw jitter stays inside
                hx, hy = (hu, hv) if axis == "x" else (hv, hu)
                if fp.take(cx_ - hx, cx_ + hx, cy_ - hy, cy_ + hy, margin=0.0):
                    _add_car(
                        b,
                        lay,
                        rng,
                        cx_,
                        cy_,
                        (0.0 if axis == "x" else np.pi / 2) + yaw_jitter,
                        length,
                        width,
                        van,
                    )
                    counts["cars"] += 1
                cursor += length + float(rng.uniform(0.6, 3.0))
            else:
                cursor += float(rng.uniform(3.0, 8.0))


def _add_car(
    b: MeshBuilder,
    lay: StreetLayout,
    rng: np.random.Generator,
    x: float,
    y: float,
    yaw: float,
    length: float,
    width: float,
    van: bool,
) -> None:
    z = float(lay.ground_height(np.array([x]), np.array([y]))[0])
    albedo = draw_albedo(rng, Material.CAR)
    clearance = float(rng.uniform(0.2, 0.32))
    body_h = float(rng.uniform(1.4, 1.8) if van else rng.uniform(0.55, 0.75))
    b.add_mesh(
        box((x, y, z + clearance + body_h / 2), (length, width, body_h), yaw), Material.CAR, albedo
    )
    if not van:
        cabin_l = length * float(rng.uniform(0.45, 0.6))
        cabin_h = float(rng.uniform(0.4, 0.6))
        shift = length * float(rng.uniform(-0.12, 0.05))
        c, s = np.cos(yaw), np.sin(yaw)
        b.add_mesh(
            box(
                (x + c * shift, y + s * shift, z + clearance + body_h + cabin_h / 2),
                (cabin_l, width * 0.88, cabin_h),
                yaw,
            ),
            Material.CAR,
            min(1.0, albedo * 0.6),
        )
    c, s = np.cos(yaw), np.sin(yaw)
    r = float(rng.uniform(0.28, 0.34))
    for du in (-0.32 * length, 0.32 * length):
        for dv in (-width / 2 + 0.1, width / 2 - 0.1):
            wx, wy = x + c * du - s * dv, y + s * du + c * dv
            axis = np.array([-s, c, 0.0]) * 0.1
            centre = np.array([wx, wy, z + r])
            wheel = trimesh.creation.cylinder(
                radius=r, segment=[centre - axis, centre + axis], sections=10
            )
            b.add_mesh(wheel, Material.CAR, 0.05)


def _add_street_furniture(
    b: MeshBuilder,
    lay: StreetLayout,
    fp: Footprints,
    rng: np.random.Generator,
    counts: dict[str, int],
) -> None:
    for axis, kerb, start, end, sign, walk in _streets(lay):
        # poles close to the kerb
        cursor = start + float(rng.uniform(0.0, 15.0))
        spacing = float(rng.uniform(15.0, 35.0))
        while cursor < end:
            v = kerb + sign * float(rng.uniform(0.35, 0.6))
            x, y = (cursor, v) if axis == "x" else (v, cursor)
            radius = float(rng.uniform(0.06, 0.15))
            if fp.take(x - 0.3, x + 0.3, y - 0.3, y + 0.3, margin=0.2):
                add_pole(b, lay, rng, x, y, radius, axis, sign)
                counts["poles"] += 1
            cursor += spacing * float(rng.uniform(0.8, 1.2))
        # trees on wide sidewalks
        if walk < 2.5 or rng.uniform() < 0.35:
            continue
        cursor = start + float(rng.uniform(0.0, 8.0))
        spacing = float(rng.uniform(7.0, 20.0))
        while cursor < end:
            v = kerb + sign * min(walk / 2, float(rng.uniform(1.0, 1.6)))
            x, y = (cursor, v) if axis == "x" else (v, cursor)
            crown = float(rng.uniform(1.5, 3.5))
            if fp.take(x - 0.4, x + 0.4, y - 0.4, y + 0.4, margin=0.3):
                add_tree(b, lay, rng, x, y, crown)
                counts["trees"] += 1
            cursor += spacing * float(rng.uniform(0.8, 1.25))


def _add_street_ends(b: MeshBuilder, lay: StreetLayout, rng: np.random.Generator) -> None:
    """Facades closing each street, so that no scan looks off the edge of the world."""
    L, H = lay.length / 2, lay.half_width
    for sign in (1.0, -1.0):
        r = (L + 2.0, L + 12.0) if sign > 0 else (-L - 12.0, -L - 2.0)
        rect = (*r, -H, H)
        _add_aabb(
            b,
            rect,
            -20.0,
            _ground_under(lay, rect)[1] + float(rng.uniform(8.0, 20.0)),
            Material.FACADE,
            draw_albedo(rng, Material.FACADE),
        )
        for cx, w, sw in lay.crossings:
            y0, y1 = (H + 2.0, H + 12.0) if sign > 0 else (-H - 12.0, -H - 2.0)
            rect = (cx - w / 2 - sw - 10.0, cx + w / 2 + sw + 10.0, y0, y1)
            _add_aabb(
                b,
                rect,
                -20.0,
                _ground_under(lay, rect)[1] + float(rng.uniform(8.0, 20.0)),
                Material.FACADE,
                draw_albedo(rng, Material.FACADE),
            )


def _check_seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an integer, got {type(seed).__name__}")
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    return int(seed)


def _streams(seed: int) -> list[np.random.Generator]:
    """Independent generators per build stage.

    Layout, path, ground, buildings, cars, furniture, street ends (in that order).
    """
    return [np.random.default_rng(s) for s in np.random.SeedSequence([seed, 0x5CE4E]).spawn(7)]


def _layout_and_trajectory(
    r_layout: np.random.Generator, r_path: np.random.Generator
) -> tuple[StreetLayout, bool, Trajectory]:
    lay = _draw_layout(r_layout)
    both_sides = lay.road_width >= 9.0
    path = _plan_path(lay, r_path, both_sides)
    sway = (float(r_path.uniform(0.05, 0.3)), float(r_path.uniform(0.05, 0.3)))
    phase = (float(r_path.uniform(0, 2 * np.pi)), float(r_path.uniform(0, 2 * np.pi)))
    return lay, both_sides, Trajectory(path, lay.ground_height, sway, phase)


SCENE_TYPES: tuple[str, ...] = ("street", "campus", "park", "corridor", "hall")
"""Scene types of :func:`make_scene`: procedural streets (the default), campuses (open squares,
buildings of varied size and orientation, lawns, trees, lamp posts, benches), parks (uneven
ground, many trees and bushes, rocks, benches), corridors (walls with doorways into furnished
rooms, pillars, cabinets, ceiling lights) and halls (pillar grids, roof beams, shelves, tables,
crates)."""

INDOOR_SCENES: tuple[str, ...] = ("corridor", "hall")


def _check_kind(kind: object) -> str:
    if not isinstance(kind, str) or kind not in SCENE_TYPES:
        raise ValueError(f"scene must be one of {list(SCENE_TYPES)}, got {kind!r}")
    return kind


def make_trajectory(seed: int = 0, kind: str = "street") -> Trajectory:
    """The drive (or walk) through scene ``(seed, kind)``, without building its mesh (cheap).

    Identical to ``make_scene(seed, kind).trajectory``.
    """
    seed = _check_seed(seed)
    if _check_kind(kind) != "street":
        from ._places import place_trajectory

        return place_trajectory(kind, seed)
    streams = _streams(seed)
    return _layout_and_trajectory(streams[0], streams[1])[2]


def make_scene(seed: int = 0, kind: str = "street") -> Scene:
    """Build the procedural scene of ``seed`` (deterministic: same seed and kind, same mesh).

    Parameters
    ----------
    seed : int
        Non-negative scene seed.
    kind : str
        Scene type, one of :data:`SCENE_TYPES` (default ``"street"``).

    Returns
    -------
    Scene
        Streets: a main street 240-320 m long with one to three crossings; campuses and parks:
        a 150-250 m loop walk; corridors: 40-90 m; halls: 30-70 x 20-45 m with a loop inside.
        Tens of thousands of triangles.

    Raises
    ------
    TypeError, ValueError
        If ``seed`` is not a non-negative integer or ``kind`` is not a scene type.
    """
    seed = _check_seed(seed)
    if _check_kind(kind) != "street":
        from ._places import make_place

        return make_place(kind, seed)
    r_layout, r_path, r_ground, r_build, r_cars, r_furn, r_ends = _streams(seed)
    lay, both_sides, trajectory = _layout_and_trajectory(r_layout, r_path)
    b = MeshBuilder()
    counts = {k: 0 for k in ("buildings", "walls", "fences", "cars", "poles", "trees")}
    fp = Footprints(trajectory.xy[::5], clearance=1.4)
    _add_ground(b, lay, r_ground)
    _add_buildings(b, lay, fp, r_build, counts)
    _add_cars(b, lay, fp, r_cars, both_sides, counts)
    _add_street_furniture(b, lay, fp, r_furn, counts)
    _add_street_ends(b, lay, r_ends)
    mesh, material, albedo = b.build()
    counts["crossings"] = len(lay.crossings)
    return Scene(seed, lay, mesh, material, albedo, trajectory, counts)
