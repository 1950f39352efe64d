"""Virtual LiDAR: deterministic, seeded scans of procedural street scenes (Embree ray casting).

>>> from surfelcore.sim import make_pair
>>> source, target, T = make_pair(seed=0)  # doctest: +SKIP
"""

from __future__ import annotations

from .._extras import require

require("trimesh", "embreex", feature="surfelcore.sim")

from ._lidar import ScanResult, cast_scan, simulate_scan, write_bin
from ._pairs import cached_scene, make_pair, relative_pose
from ._scene import (
    LANE_MARKING_ALBEDO,
    MATERIALS,
    Material,
    MaterialSpec,
    Scene,
    StreetLayout,
    make_scene,
    make_trajectory,
)
from ._sensors import HDL32E, HDL64E, SENSORS, Sensor, get_sensor
from ._trajectory import Trajectory

__all__ = [
    "HDL32E",
    "HDL64E",
    "LANE_MARKING_ALBEDO",
    "MATERIALS",
    "SENSORS",
    "Material",
    "MaterialSpec",
    "ScanResult",
    "Scene",
    "Sensor",
    "StreetLayout",
    "Trajectory",
    "cached_scene",
    "cast_scan",
    "get_sensor",
    "make_pair",
    "make_scene",
    "make_trajectory",
    "relative_pose",
    "simulate_scan",
    "write_bin",
]
