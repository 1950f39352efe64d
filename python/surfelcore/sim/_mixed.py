"""A seeded mixture of sensors, mounts, scene types and pair kinds (training / validation data).

:func:`draw_pair_options` turns a seed into the options of one :func:`simulate_pair` call,
drawn from :data:`MIXED_DISTRIBUTION` (documented there); :func:`make_mixed_pair` builds it.
Splits use disjoint seed blocks (:class:`surfelcore.data.SimMixedPairs`), so train and
validation never share a scene.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..surfels._validation import _real, _shown_number, integer, number_in
from ._pairs import PAIR_KINDS, SimPair, simulate_pair
from ._scene import INDOOR_SCENES, SCENE_TYPES, _check_seed
from ._sensors import get_sensor


def _normalised(weights: dict[str, float], name: str) -> dict[str, float]:
    # Each weight by its key: a list was a bare AttributeError ("no attribute 'values'"), "1",
    # None and 10**400 NumPy's unnamed "ufunc 'isfinite' not supported", and True counted as 1.
    if not isinstance(weights, Mapping):
        raise TypeError(
            f"{name} must be a dict mapping names to weights, got {type(weights).__name__}"
        )
    if not weights:
        raise ValueError(f"{name} must map names to non-negative weights, got {weights!r}")
    for key, w in weights.items():
        where = f"{name}[{key!r}]"
        x = _real(w, where)  # an int beyond any float reads as infinity
        if not math.isfinite(x) or x < 0:
            raise ValueError(
                f"{where} must be a non-negative finite weight, got {_shown_number(w)}"
            )
    total = float(sum(weights.values()))
    if total <= 0:
        raise ValueError(f"{name} must have a positive weight")
    return {k: float(w) / total for k, w in weights.items()}


def _interval(value: object, name: str, low: float, high: float) -> tuple[float, float]:
    """A (lo, hi) pair with low <= lo <= hi <= high, as floats, or an error naming ``name``:
    a reversed or NaN range made uniform draws outside it (NumPy does not check)."""
    try:
        lo, hi = value  # type: ignore[misc]
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a (low, high) pair of numbers, got {value!r}") from None
    lo, hi = number_in(lo, f"{name}[0]", low, high), number_in(hi, f"{name}[1]", low, high)
    if lo > hi:
        raise ValueError(f"{name} must be (low, high) with low <= high, got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class MixedDistribution:
    """Probabilities of each choice of a mixed pair (weights are normalised).

    Attributes
    ----------
    scenes : dict
        Scene type -> weight.
    sensors_outdoor, sensors_indoor : dict
        Sensor name -> weight, for outdoor scenes and for corridors and halls.
    mounts_outdoor, mounts_indoor : dict
        Mount name -> weight.
    kinds : dict
        Pair kind (``"sequential"``, ``"loop"``) -> weight.
    distance_outdoor, distance_indoor : (float, float)
        The pair's ``min_distance`` is uniform in this range (metres); ``max_distance`` is
        ``min_distance + distance_window``.
    distance_window : float
    motion_probability : float
        Probability that the scans are motion-distorted.
    speed_vehicle, speed_walking : (float, float)
        Carrier speed (m/s) when distorted: vehicles and tilted brackets outdoors; hand-held,
        backpack and every indoor carrier.
    range_noise_scale : (float, float)
        The sensor's range noise is multiplied by a factor uniform in this range.
    extra_dropout : (float, float)
        Added to the sensor's random dropout, uniform in this range.
    min_overlap : float
        Pairs are redrawn until their :func:`scan_overlap` reaches this.
    """

    scenes: dict[str, float] = field(
        default_factory=lambda: {
            "street": 0.35,
            "campus": 0.2,
            "park": 0.15,
            "corridor": 0.15,
            "hall": 0.15,
        }
    )
    sensors_outdoor: dict[str, float] = field(
        default_factory=lambda: {
            "hdl64": 0.25,
            "hdl32": 0.1,
            "vlp16": 0.2,
            "os1_64": 0.2,
            "os1_64_2048": 0.05,
            "os0_128": 0.2,
        }
    )
    sensors_indoor: dict[str, float] = field(
        default_factory=lambda: {
            "hdl32": 0.1,
            "vlp16": 0.3,
            "os1_64": 0.25,
            "os1_64_2048": 0.05,
            "os0_128": 0.3,
        }
    )
    mounts_outdoor: dict[str, float] = field(
        default_factory=lambda: {
            "vehicle": 0.55,
            "tilted_15": 0.08,
            "tilted_30": 0.08,
            "tilted_45": 0.04,
            "rolled_20": 0.05,
            "backpack": 0.05,
            "handheld": 0.15,
        }
    )
    mounts_indoor: dict[str, float] = field(
        default_factory=lambda: {
            "vehicle": 0.15,
            "tilted_15": 0.05,
            "tilted_30": 0.05,
            "backpack": 0.2,
            "handheld": 0.55,
        }
    )
    kinds: dict[str, float] = field(default_factory=lambda: {"sequential": 0.7, "loop": 0.3})
    distance_outdoor: tuple[float, float] = (0.0, 18.0)
    distance_indoor: tuple[float, float] = (0.0, 8.0)
    distance_window: float = 2.0
    motion_probability: float = 0.5
    speed_vehicle: tuple[float, float] = (3.0, 15.0)
    speed_walking: tuple[float, float] = (0.5, 2.0)
    range_noise_scale: tuple[float, float] = (0.5, 2.0)
    extra_dropout: tuple[float, float] = (0.0, 0.08)
    min_overlap: float = 0.4

    def __post_init__(self) -> None:
        from ._mounts import get_mount

        for name in ("scenes", "sensors_outdoor", "sensors_indoor", "mounts_outdoor"):
            object.__setattr__(self, name, _normalised(getattr(self, name), name))
        object.__setattr__(self, "mounts_indoor", _normalised(self.mounts_indoor, "mounts_indoor"))
        object.__setattr__(self, "kinds", _normalised(self.kinds, "kinds"))
        for s in self.scenes:
            if s not in SCENE_TYPES:
                raise ValueError(f"scenes: unknown scene type {s!r}")
        for d in (self.sensors_outdoor, self.sensors_indoor):
            for s in d:
                get_sensor(s)
        for d in (self.mounts_outdoor, self.mounts_indoor):
            for m in d:
                get_mount(m)
        for k in self.kinds:
            if k not in PAIR_KINDS:
                raise ValueError(f"kinds: unknown pair kind {k!r}")
        # Ranges of uniform draws (NumPy draws outside a reversed or NaN one without a word)
        # and the scalar settings, each with its bounds.
        for name, high in (
            ("distance_outdoor", math.inf),
            ("distance_indoor", math.inf),
            ("speed_vehicle", math.inf),
            ("speed_walking", math.inf),
            ("range_noise_scale", math.inf),
            ("extra_dropout", 1.0),
        ):
            object.__setattr__(self, name, _interval(getattr(self, name), name, 0.0, high))
        for name, high in (
            ("distance_window", math.inf),
            ("motion_probability", 1.0),
            ("min_overlap", 1.0),
        ):
            object.__setattr__(self, name, number_in(getattr(self, name), name, 0.0, high))


MIXED_DISTRIBUTION = MixedDistribution()
"""The default mixture: streets 35 %, campuses 20 %, parks 15 %, corridors 15 %, halls 15 %;
outdoors HDL-64E 25 %, HDL-32E 10 %, VLP-16 20 %, OS1-64 20 % (+5 % in 2048 columns),
OS0-128 20 %; indoors VLP-16 and OS0-128 30 % each, OS1-64 25 % (+5 %), HDL-32E 10 %; mounts
outdoors upright 55 %, tilted 15/30/45 deg 20 %, rolled 5 %, backpack 5 %, hand-held 15 %,
indoors hand-held 55 %, backpack 20 %, upright robot 15 %, tilted 10 %; sequential 70 %, loop
closures 30 %; 0-20 m apart outdoors, 0-10 m indoors; half of the pairs motion-distorted
(3-15 m/s vehicles, 0.5-2 m/s walking); range noise 0.5-2x the sensor's, extra dropout
0-8 %; overlap >= 40 %."""


def draw_pair_options(
    seed: int, distribution: MixedDistribution = MIXED_DISTRIBUTION, attempt: int = 0
) -> dict[str, Any]:
    """The :func:`simulate_pair` keyword arguments of mixed pair ``seed`` (deterministic)."""
    seed = _check_seed(seed)
    # -1, 1.5 and "a" were NumPy's SeedSequence errors, naming nothing. Unbounded above, as the
    # seed: every non-negative integer keys its own draw.
    attempt = integer(attempt, "attempt", 0, math.inf)  # type: ignore[arg-type]
    if not isinstance(distribution, MixedDistribution):  # None: "no attribute 'scenes'"
        raise TypeError(
            f"distribution must be a MixedDistribution, got {type(distribution).__name__}"
        )
    key = [seed, 0x313ED] if attempt == 0 else [seed, 0x313ED, attempt]
    rng = np.random.default_rng(np.random.SeedSequence(key))
    u = rng.random(12)  # a fixed number of draws per pair

    def pick(weights: dict[str, float], x: float) -> str:
        names = list(weights)
        cdf = np.cumsum([weights[n] for n in names])
        return names[min(int(np.searchsorted(cdf, x * cdf[-1], side="right")), len(names) - 1)]

    dist = distribution
    scene = pick(dist.scenes, u[0])
    indoor = scene in INDOOR_SCENES
    sensor = get_sensor(pick(dist.sensors_indoor if indoor else dist.sensors_outdoor, u[1]))
    mount = pick(dist.mounts_indoor if indoor else dist.mounts_outdoor, u[2])
    kind = pick(dist.kinds, u[3])
    lo, hi = dist.distance_indoor if indoor else dist.distance_outdoor
    dmin = lo + (hi - lo) * u[4]
    speed = 0.0
    if u[5] < dist.motion_probability:
        walking = indoor or mount in ("handheld", "backpack")
        slo, shi = dist.speed_walking if walking else dist.speed_vehicle
        speed = slo + (shi - slo) * u[6]
    nlo, nhi = dist.range_noise_scale
    dlo, dhi = dist.extra_dropout
    return {
        "sensor": sensor.name,
        "scene": scene,
        "mount": mount,
        "kind": kind,
        "min_distance": float(dmin),
        "max_distance": float(dmin + dist.distance_window),
        "speed": float(speed),
        "range_noise_std": float(sensor.range_noise_std * (nlo + (nhi - nlo) * u[7])),
        "dropout": float(min(0.5, sensor.dropout + dlo + (dhi - dlo) * u[8])),
        "min_overlap": dist.min_overlap,
    }


def make_mixed_pair(
    seed: int, distribution: MixedDistribution = MIXED_DISTRIBUTION, max_redraws: int = 6
) -> SimPair:
    """Mixed pair ``seed``: options from :func:`draw_pair_options`, built by
    :func:`simulate_pair` (scene ``seed`` of the drawn type).

    When the drawn options admit no pair (a distance longer than a small hall allows, an
    overlap floor never reached), the options are redrawn (deterministically, up to
    ``max_redraws`` times); ``meta["options"]`` holds the options used.
    """
    # 0 said "no valid options in 0 draws (None)"; each draw simulates a pair (~1 s).
    max_redraws = integer(max_redraws, "max_redraws", 1, 1000)
    last: Exception | None = None
    for attempt in range(max_redraws):
        options = draw_pair_options(seed, distribution, attempt)
        try:
            pair = simulate_pair(seed, **options)
        except ValueError as e:  # no pair for these options: draw others
            last = e
            continue
        pair.meta["options"] = options
        pair.meta["redraws"] = attempt
        return pair
    raise ValueError(f"mixed pair {seed}: no valid options in {max_redraws} draws ({last})")
