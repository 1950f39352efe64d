"""register on raw scans in frames other than their sensor's: the network's own pose."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

import surfelcore  # noqa: E402
from surfelcore.config import RegisterConfig  # noqa: E402
from surfelcore.eval import registration_errors  # noqa: E402
from surfelcore.geometry import axis_angle_matrix  # noqa: E402

TILTS = {"x90": ((1.0, 0.0, 0.0), 90.0), "xy135": ((1.0, 1.0, 0.0), 135.0)}


def tilted(points: np.ndarray, R: np.ndarray) -> np.ndarray:
    out = np.array(points, dtype=np.float64)
    out[:, :3] = out[:, :3] @ R.T
    return out


@pytest.mark.parametrize("tilt", sorted(TILTS))
@pytest.mark.parametrize("name", ["hdl32", "ouster_tilted"])
def test_the_network_alone_registers_a_tilted_real_scan(name, tilt):
    """The source's raw points turned about a horizontal axis before ``register`` makes its
    surfels: the network's own pose (no refinement, no search) registers the pair. (These two
    pairs register with the sensor-frame ring too; the next test shows a pair where the ring
    decides.)"""
    from surfelcore.data import load_shared_pair

    try:
        pair = load_shared_pair(name)
    except FileNotFoundError as exc:
        pytest.skip(f"../shared/data is missing: {exc}")
    axis, degrees = TILTS[tilt]
    P = np.eye(4)
    P[:3, :3] = axis_angle_matrix(np.asarray(axis) / np.linalg.norm(axis), degrees)
    source = tilted(pair.source, P[:3, :3])
    result = surfelcore.register(
        source,
        pair.target,
        refine=False,
        config=RegisterConfig(network_precision="float32"),
        num_threads=2,
    )
    re, te = registration_errors(result.network_transformation, pair.T @ np.linalg.inv(P))
    assert re < 5.0 and te < 0.6, (re, te)


def test_the_scan_ring_decides_a_rotated_val_pair():
    """Simulated val pair 12 (an Ouster OS1-64 in a corridor), its source rotated by the draw
    of ``benchmarks/val_rotated_inputs.py`` before its surfels are made: with the frame's ring a
    third of the source's surfels get no weight and the network's pose is ~90 degrees off; with
    the scan ring (the default) it registers."""
    from scipy.spatial.transform import Rotation

    from surfelcore.data import SimMixedPairs

    pair = SimMixedPairs("val", 13)[12]
    P = np.eye(4)
    P[:3, :3] = Rotation.random(random_state=np.random.default_rng([0, 0x5E1, 12])).as_matrix()
    source = tilted(pair.source, P[:3, :3])
    errors = {}
    for ring in ("scan", "sensor"):
        result = surfelcore.register(
            source,
            pair.target,
            refine=False,
            config=RegisterConfig(network_precision="float32", cameras=ring),
            num_threads=2,
        )
        errors[ring] = registration_errors(result.network_transformation, pair.T @ np.linalg.inv(P))
    assert errors["scan"][0] < 5.0 and errors["scan"][1] < 0.6, errors
    assert errors["sensor"][0] > 30.0, errors
