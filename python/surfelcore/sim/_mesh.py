"""The building blocks of every procedural scene: surface materials (albedo range, dropout),
a mesh builder with one material and albedo per object, boxes, footprints for overlap
rejection, poles and trees. Streets (:mod:`._scene`) and the other places (:mod:`._places`)
are built from them."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

import numpy as np
import trimesh

__all__ = [
    "MATERIALS",
    "Footprints",
    "Ground",
    "Material",
    "MaterialSpec",
    "MeshBuilder",
    "add_pole",
    "add_tree",
    "box",
    "draw_albedo",
]


class Ground(Protocol):
    """What the pole and tree builders stand on: a street's or another place's layout."""

    kerb_height: float

    def ground_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray: ...


class Material(IntEnum):
    """Surface classes of a scene; ``MATERIALS`` gives their albedo range and dropout."""

    ROAD = 0
    SIDEWALK = 1
    KERB = 2
    FACADE = 3
    CAR = 4
    POLE = 5
    TRUNK = 6
    CROWN = 7
    WALL = 8
    FENCE = 9
    GRASS = 10
    PAVING = 11
    FLOOR = 12
    CEILING = 13
    BUSH = 14
    FURNITURE = 15


@dataclass(frozen=True)
class MaterialSpec:
    """Albedo range (drawn per object) and extra return dropout of a material."""

    albedo: tuple[float, float]
    dropout: float


MATERIALS: dict[Material, MaterialSpec] = {
    Material.ROAD: MaterialSpec((0.08, 0.18), 0.0),
    Material.SIDEWALK: MaterialSpec((0.25, 0.40), 0.0),
    Material.KERB: MaterialSpec((0.35, 0.50), 0.0),
    Material.FACADE: MaterialSpec((0.25, 0.75), 0.03),
    Material.CAR: MaterialSpec((0.05, 0.80), 0.05),  # paint; windows lose returns
    Material.POLE: MaterialSpec((0.35, 0.65), 0.0),
    Material.TRUNK: MaterialSpec((0.20, 0.35), 0.0),
    Material.CROWN: MaterialSpec((0.30, 0.50), 0.35),  # foliage lets many beams through
    Material.WALL: MaterialSpec((0.30, 0.60), 0.0),
    Material.FENCE: MaterialSpec((0.40, 0.70), 0.45),  # see-through mesh / slats
    Material.GRASS: MaterialSpec((0.15, 0.35), 0.05),  # blades scatter some returns away
    Material.PAVING: MaterialSpec((0.20, 0.45), 0.0),
    Material.FLOOR: MaterialSpec((0.20, 0.60), 0.0),
    Material.CEILING: MaterialSpec((0.50, 0.85), 0.0),
    Material.BUSH: MaterialSpec((0.25, 0.45), 0.30),  # dense foliage, less than a crown
    Material.FURNITURE: MaterialSpec((0.10, 0.80), 0.02),
}


class MeshBuilder:
    """Collects triangle soups with one material and albedo per object."""

    def __init__(self) -> None:
        self.vertices: list[np.ndarray] = []
        self.faces: list[np.ndarray] = []
        self.material: list[np.ndarray] = []
        self.albedo: list[np.ndarray] = []
        self._nv = 0

    def add(
        self,
        v: np.ndarray,
        f: np.ndarray,
        material: Material | np.ndarray,
        albedo: float | np.ndarray,
    ) -> None:
        self.vertices.append(np.asarray(v, dtype=np.float64))
        self.faces.append(np.asarray(f, dtype=np.int64) + self._nv)
        self._nv += len(v)
        n = len(f)
        self.material.append(np.broadcast_to(np.asarray(material, dtype=np.uint8), (n,)).copy())
        self.albedo.append(np.broadcast_to(np.asarray(albedo, dtype=np.float32), (n,)).copy())

    def add_mesh(self, m: trimesh.Trimesh, material: Material, albedo: float) -> None:
        self.add(m.vertices, m.faces, material, albedo)

    def build(self) -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray]:
        mesh = trimesh.Trimesh(
            np.concatenate(self.vertices), np.concatenate(self.faces), process=False, validate=False
        )
        return mesh, np.concatenate(self.material), np.concatenate(self.albedo)


def box(
    center: tuple[float, float, float], extents: tuple[float, float, float], yaw: float = 0.0
) -> trimesh.Trimesh:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = center
    return trimesh.creation.box(extents=extents, transform=T)


def draw_albedo(rng: np.random.Generator, material: Material) -> float:
    lo, hi = MATERIALS[material].albedo
    return float(rng.uniform(lo, hi))


class Footprints:
    """Axis-aligned 2-D boxes of placed objects, for overlap rejection."""

    def __init__(self, path_xy: np.ndarray, clearance: float) -> None:
        self.boxes = np.zeros((0, 4))
        self.path = path_xy
        self.clearance = clearance

    def free(self, xmin: float, xmax: float, ymin: float, ymax: float, margin: float = 0.3) -> bool:
        b = self.boxes
        if len(b) and np.any(
            (b[:, 0] < xmax + margin)
            & (b[:, 1] > xmin - margin)
            & (b[:, 2] < ymax + margin)
            & (b[:, 3] > ymin - margin)
        ):
            return False
        c = self.clearance
        p = self.path
        return not np.any(
            (p[:, 0] > xmin - c)
            & (p[:, 0] < xmax + c)
            & (p[:, 1] > ymin - c)
            & (p[:, 1] < ymax + c)
        )

    def take(self, xmin: float, xmax: float, ymin: float, ymax: float, margin: float = 0.3) -> bool:
        if not self.free(xmin, xmax, ymin, ymax, margin):
            return False
        self.boxes = np.vstack([self.boxes, [xmin, xmax, ymin, ymax]])
        return True


def add_pole(
    b: MeshBuilder,
    lay: Ground,
    rng: np.random.Generator,
    x: float,
    y: float,
    radius: float,
    axis: str,
    sign: float,
) -> None:
    z = float(lay.ground_height(np.array([x]), np.array([y]))[0]) + lay.kerb_height
    height = float(rng.uniform(3.5, 9.0))
    albedo = draw_albedo(rng, Material.POLE)
    b.add_mesh(
        trimesh.creation.cylinder(
            radius=radius, segment=[[x, y, z - 0.2], [x, y, z + height]], sections=12
        ),
        Material.POLE,
        albedo,
    )
    kind = rng.uniform()
    toward_road = -sign
    if kind < 0.45 and height > 5.0:  # lamp arm over the road
        arm = float(rng.uniform(1.0, 2.2))
        dx, dy = (0.0, toward_road * arm / 2) if axis == "x" else (toward_road * arm / 2, 0.0)
        ext = (0.12, arm, 0.12) if axis == "x" else (arm, 0.12, 0.12)
        b.add_mesh(box((x + dx, y + dy, z + height - 0.1), ext), Material.POLE, albedo)
    elif kind < 0.65:  # sign plate
        w, h = float(rng.uniform(0.5, 0.9)), float(rng.uniform(0.5, 0.9))
        zc = z + min(height - h / 2, float(rng.uniform(2.2, 2.8)))
        ext = (w, 0.04, h) if axis == "y" else (0.04, w, h)
        b.add_mesh(
            box((x, y, zc), ext, float(rng.uniform(-0.3, 0.3))),
            Material.POLE,
            float(rng.uniform(0.6, 0.95)),
        )


def add_tree(
    b: MeshBuilder, lay: Ground, rng: np.random.Generator, x: float, y: float, crown: float
) -> None:
    z = float(lay.ground_height(np.array([x]), np.array([y]))[0]) + lay.kerb_height
    trunk_h = float(rng.uniform(1.8, 3.5))
    trunk_r = float(rng.uniform(0.12, 0.3))
    b.add_mesh(
        trimesh.creation.cylinder(
            radius=trunk_r,
            segment=[[x, y, z - 0.2], [x, y, z + trunk_h + crown * 0.5]],
            sections=10,
        ),
        Material.TRUNK,
        draw_albedo(rng, Material.TRUNK),
    )
    sphere = trimesh.creation.icosphere(subdivisions=2)
    v = sphere.vertices * (1.0 + 0.15 * rng.uniform(-1.0, 1.0, (len(sphere.vertices), 1)))
    v = v * np.array(
        [crown, crown * float(rng.uniform(0.85, 1.15)), crown * float(rng.uniform(0.7, 1.2))]
    )
    v = v + np.array([x, y, z + trunk_h + crown * 0.8])
    b.add(v, sphere.faces, Material.CROWN, draw_albedo(rng, Material.CROWN))
