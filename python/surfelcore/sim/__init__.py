"""Virtual LiDAR: deterministic, seeded scans of procedural street scenes (Embree ray casting).

>>> from surfelcore.sim import make_pair
>>> source, target, T = make_pair(seed=0)  # doctest: +SKIP
"""

from __future__ import annotations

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
from ._sensors import (
    HDL32E,
    HDL64E,
    OS0_128,
    OS1_64,
    OS1_64_2048,
    SENSOR_NAMES,
    SENSORS,
    VLP16,
    Sensor,
    get_sensor,
)
from ._trajectory import Trajectory

__all__ = [
    "HDL32E",
    "HDL64E",
    "LANE_MARKING_ALBEDO",
    "MATERIALS",
    "SENSORS",
    "SENSOR_NAMES",
    "Material",
    "MaterialSpec",
    "OS0_128",
    "OS1_64",
    "OS1_64_2048",
    "ScanResult",
    "Scene",
    "Sensor",
    "StreetLayout",
    "Trajectory",
    "VLP16",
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
