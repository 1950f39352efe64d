"""Virtual LiDAR: deterministic, seeded scans of procedural scenes (Embree ray casting).

Sensors (:data:`SENSOR_NAMES`: HDL-64E at KITTI's density, HDL-32E, VLP-16, Ouster OS1-64 in
1024 and 2048 columns, OS0-128), mounts (:data:`MOUNT_NAMES`: upright vehicle, tilted brackets,
backpack, hand-held), scene types (:data:`SCENE_TYPES`: streets, campuses, parks, corridors,
halls) and pair kinds (:data:`PAIR_KINDS`: sequential, loop closure), all selectable by name;
:func:`make_mixed_pair` draws all of them from a documented distribution.

>>> from surfelcore.sim import make_pair, simulate_pair
>>> source, target, T = make_pair(seed=0)  # doctest: +SKIP
>>> p = simulate_pair(1, "os0_128", scene="hall", mount="handheld", kind="loop")  # doctest: +SKIP
"""

from __future__ import annotations

from .._extras import require

require("trimesh", "embreex", feature="surfelcore.sim")

from ._lidar import ScanResult, cast_scan, interpolate_pose, simulate_scan, write_bin
from ._mesh import MATERIALS, Material, MaterialSpec
from ._mixed import MIXED_DISTRIBUTION, MixedDistribution, draw_pair_options, make_mixed_pair
from ._mounts import MOUNT_NAMES, MOUNTS, Mount, get_mount
from ._pairs import (
    LOOP_LATERAL_OFFSET,
    LOOP_YAW_JITTER_DEG,
    PAIR_KINDS,
    SimPair,
    cached_scene,
    make_pair,
    relative_pose,
    scan_overlap,
    simulate_pair,
)
from ._scene import (
    INDOOR_SCENES,
    LANE_MARKING_ALBEDO,
    SCENE_TYPES,
    GroundLayout,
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
    "INDOOR_SCENES",
    "LANE_MARKING_ALBEDO",
    "LOOP_LATERAL_OFFSET",
    "LOOP_YAW_JITTER_DEG",
    "MATERIALS",
    "MIXED_DISTRIBUTION",
    "MOUNTS",
    "MOUNT_NAMES",
    "OS0_128",
    "OS1_64",
    "OS1_64_2048",
    "PAIR_KINDS",
    "SCENE_TYPES",
    "SENSORS",
    "SENSOR_NAMES",
    "VLP16",
    "GroundLayout",
    "Material",
    "MaterialSpec",
    "MixedDistribution",
    "Mount",
    "ScanResult",
    "Scene",
    "Sensor",
    "SimPair",
    "StreetLayout",
    "Trajectory",
    "cached_scene",
    "cast_scan",
    "draw_pair_options",
    "get_mount",
    "get_sensor",
    "interpolate_pose",
    "make_mixed_pair",
    "make_pair",
    "make_scene",
    "make_trajectory",
    "relative_pose",
    "scan_overlap",
    "simulate_pair",
    "simulate_scan",
    "write_bin",
]
