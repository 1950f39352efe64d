"""Free-space verification (registration.PoseVerifier): what each sensor saw through."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import surfelcore
from surfelcore.config import REGISTER_DEFAULTS
from surfelcore.data import axis_angle_matrix
from surfelcore.registration import FreeSpace, PoseVerifier


def wall(x: float = 10.0, half: float = 3.0, step: float = 0.1) -> np.ndarray:
    """Points of a wall facing the sensor at distance ``x`` along +x."""
    g = np.arange(-half, half + step / 2, step)
    y, z = np.meshgrid(g, g)
    return np.column_stack([np.full(y.size, x), y.ravel(), z.ravel()])


def test_points_before_a_seen_wall_are_seen_through_and_others_are_not():
    space = FreeSpace(wall(), bin_deg=1.0)
    points = np.array(
        [
            [5.0, 0.0, 0.0],  # between the sensor and the wall: the rays passed there
            [9.7, 0.0, 0.0],  # within the 0.5 m margin of the wall
            [10.1, 0.0, 0.0],  # on the wall
            [14.0, 0.0, 0.0],  # behind it: occluded, not seen
            [-5.0, 0.0, 0.0],  # a direction without any surfel (sky, out of range)
            [0.0, 0.0, 5.0],
        ]
    )
    mask = space.seen_through(points, margin=0.5, margin_ratio=0.02)
    np.testing.assert_array_equal(mask, [True, False, False, False, False, False])


def test_a_zero_weight_scores_by_fitness_alone():
    config = dataclasses.replace(REGISTER_DEFAULTS, visibility_weight=0.0)
    s = surfelcore.make_surfels(np.random.default_rng(0).uniform(-5, 5, (500, 3)))
    verifier = PoseVerifier(s, s, config)
    assert verifier.score(0.42, np.eye(4)) == 0.42
    assert verifier._built is None  # no direction image was built for it


def test_the_true_pose_contradicts_less_than_a_shift_or_a_turn(hdl32_surfels):
    """On a real pair (0.5 m apart): the reference pose puts few surfels of either scan into the
    other's seen free space; the same pose 3 m along the street or turned by 180 degrees about
    the vertical (what a symmetric street allows) puts many more there."""
    src, tgt, T = hdl32_surfels
    verifier = PoseVerifier(src, tgt, dataclasses.replace(REGISTER_DEFAULTS, visibility_weight=1.0))
    shifted = T.copy()
    shifted[:3, 3] += [3.0, 0.0, 0.0]
    turned = T.copy()
    turned[:3, :3] = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), 180.0) @ T[:3, :3]
    truth = verifier.contradiction(T)
    assert truth < 0.08  # 0.049 at 0.6.0: noise, moving cars, bins at grazing incidence
    assert verifier.contradiction(shifted) > truth + 0.04  # 0.157
    assert verifier.contradiction(turned) > truth + 0.04  # 0.103
    assert verifier.score(0.5, T) == pytest.approx(0.5 - truth)


def test_far_clouds_are_compared_by_fitness_alone(hdl32_surfels):
    """Georeferenced clouds are registered in a local frame whose origin is not a sensor, so
    the free-space check is off there: any weight gives the weight-0 result, bit for bit."""
    torch = pytest.importorskip("torch")
    import surfelcore
    from conftest import small_correspondence_config
    from surfelcore.nn import SurfelRegNet

    src, tgt, _ = hdl32_surfels
    far = np.eye(4)
    far[:3, 3] = [4000.0, -3000.0, 50.0]
    src, tgt = src.transform(far), tgt.transform(far)
    torch.manual_seed(0)
    net = SurfelRegNet(small_correspondence_config()).eval()
    poses = [
        surfelcore.register(
            src,
            tgt,
            model=net,
            config=dataclasses.replace(REGISTER_DEFAULTS, visibility_weight=w, search="always"),
        ).transformation
        for w in (0.0, 5.0)
    ]
    np.testing.assert_array_equal(poses[0], poses[1])


def test_free_space_keeps_the_true_pose_of_a_corridor_loop_closure():
    """A simulated val pair (a VLP-16 on a backpack walking a corridor back, sensors 7 m apart
    and turned 170 degrees; the source perturbed as the selection scripts do, seed 1): by
    fitness alone (0.5.2's setting) `register` ends turned by 180 degrees, the two sensors
    together; with the free-space score (the defaults) it keeps the true pose."""
    pytest.importorskip("torch")
    import surfelcore
    from surfelcore.config import RegisterConfig
    from surfelcore.data import SimMixedPairs, perturb_pair
    from surfelcore.eval import registration_errors
    from surfelcore.geometry import pose_matrix, random_rotation

    pair = SimMixedPairs("val", 83)[82]
    assert pair.meta["scene"] == "corridor" and pair.meta["kind"] == "loop"
    rng = np.random.default_rng(1)
    direction = rng.normal(size=3)
    pair = perturb_pair(
        pair, pose_matrix(random_rotation(rng, 180.0), 2.0 * direction / np.linalg.norm(direction))
    )
    # The sensor-frame ring on both (0.6.8's surfels of this pair): the test is about the score.
    # With the scan ring (0.7.0's default) the network's hypotheses differ and both scores end
    # on the half turn of this corridor; benchmarks/val_rotated_inputs.py counts that pair.
    fitness_alone = RegisterConfig(
        network_precision="float32", visibility_weight=0.0, fallback_fitness=0.53, cameras="sensor"
    )
    old = surfelcore.register(pair.source, pair.target, config=fitness_alone, num_threads=2)
    new = surfelcore.register(
        pair.source,
        pair.target,
        config=RegisterConfig(network_precision="float32", cameras="sensor"),
        num_threads=2,
    )
    assert registration_errors(old.transformation, pair.T)[0] > 150.0
    re, te = registration_errors(new.transformation, pair.T)
    assert re < 5.0 and te < 0.6


@pytest.mark.parametrize(
    ("bin_deg", "error", "words"),
    [
        (0, ValueError, "bin_deg must be a finite number >= 0.25"),  # was ZeroDivisionError
        (0.1, ValueError, "bin_deg"),  # below 0.25 (0.01 asked for 5 GB of bins)
        (1e-7, ValueError, "bin_deg"),  # NumPy's "array is too big"
        (-1.0, ValueError, "bin_deg"),  # a negative step: accepted, bins of nothing
        (float("nan"), ValueError, "bin_deg"),  # "cannot convert float NaN to integer"
        (True, TypeError, "bin_deg must be a number"),  # taken as 1 degree
        ("1", TypeError, "bin_deg must be a number"),  # math.radians' "must be real number"
    ],
)
def test_free_space_names_a_bin_it_cannot_build(bin_deg, error, words):
    with pytest.raises(error, match=words):
        FreeSpace(wall(), bin_deg=bin_deg)


def test_free_space_checks_its_positions_and_points():
    with pytest.raises(ValueError, match=r"positions must be \(N, 3\+\) points"):
        FreeSpace(wall()[:, :2], bin_deg=1.0)  # was IndexError
    with pytest.raises(ValueError, match=r"positions must be \(N, 3\+\) points"):
        FreeSpace(np.zeros(3), bin_deg=1.0)
    with pytest.raises(TypeError, match="positions must be a float32 or float64 array"):
        FreeSpace(wall().astype(complex), bin_deg=1.0)  # the imaginary part was dropped
    with pytest.raises(TypeError, match="positions must be a float32 or float64 array"):
        FreeSpace("abc", bin_deg=1.0)  # NumPy's "could not convert string to float"
    # A NaN row is no surfel: left out, not wrapped into some bin as a NaN range.
    holed = np.vstack([wall(), [[np.nan, 0.0, 0.0]]])
    space, plain = FreeSpace(holed, bin_deg=1.0), FreeSpace(wall(), bin_deg=1.0)
    np.testing.assert_array_equal(space._nearest, plain._nearest)
    assert not np.isnan(space._nearest).any()

    points = np.array([[5.0, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    with pytest.raises(ValueError, match="points must be finite: 1 of 2 rows"):
        plain.seen_through(points, margin=0.5, margin_ratio=0.02)
    with pytest.raises(ValueError, match=r"points must be \(N, 3\+\) points"):
        plain.seen_through(np.zeros((4, 2)), margin=0.5, margin_ratio=0.02)
    for margin, ratio, words in [
        (float("nan"), 0.02, "margin"),  # every point was silently "not seen through"
        (-1.0, 0.02, "margin"),
        ("a", 0.02, "margin must be a number"),  # NumPy's UFuncTypeError
        (0.5, 1.0, "margin_ratio"),
        (0.5, float("nan"), "margin_ratio"),
    ]:
        with pytest.raises((TypeError, ValueError), match=words):
            plain.seen_through(points[:1], margin=margin, margin_ratio=ratio)
    # The checked call is the one it was.
    np.testing.assert_array_equal(plain.seen_through(points[:1], 0.5, 0.02), [True])


def test_pose_verifier_refuses_an_empty_cloud():
    """Its share of contradicting surfels was 0 / 0: score() returned NaN."""
    s = surfelcore.make_surfels(np.random.default_rng(0).uniform(-5, 5, (500, 3)))
    empty = s.select(np.array([], dtype=np.intp))
    for source, target, name in ((empty, s, "source"), (s, empty, "target")):
        with pytest.raises(ValueError, match=f"{name} must contain at least one surfel"):
            PoseVerifier(source, target, REGISTER_DEFAULTS)
