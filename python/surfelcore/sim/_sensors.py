"""Spinning multi-beam LiDAR models: beam elevations, azimuth step, range limits and noise."""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import numpy as np

from ..surfels._validation import _real, ordered_floats
from ._mounts import MAX_MOUNT_HEIGHT

_MAX_RAYS = 1 << 24
"""Rays per revolution a Sensor may cast (16.8 M; an HDL-64E at KITTI's density: 133 k)."""


@dataclass(frozen=True)
class Sensor:
    """A spinning LiDAR: one laser per elevation, fired at every azimuth step of a revolution.

    Use :func:`dataclasses.replace` (or :meth:`replace`) to derive variants, e.g. a coarser
    azimuth step for fast tests.

    Attributes
    ----------
    name : str
        Short identifier (``"hdl64"``, ``"os1_64"``, ...; see :data:`SENSOR_NAMES`).
    elevations_deg : tuple of float
        Beam elevation angles in degrees, positive up, one per laser (the ring count).
    azimuth_step_deg : float
        Horizontal angle between two firings of a laser (degrees); ``round(360 / step)`` rays
        per ring and revolution.
    max_range, min_range : float
        Returns beyond ``max_range`` or closer than ``min_range`` (metres) are dropped.
    mount_height : float
        Height of the optical centre above the road under the vehicle (metres, at most
        ``MAX_MOUNT_HEIGHT``, 100 m, as a :class:`Mount`'s ``height``).
    range_noise_std : float
        Standard deviation of the Gaussian range noise along each ray (metres).
    dropout : float
        Probability that a return is lost at random, on top of the material and weak-return
        dropouts of :func:`surfelcore.sim.simulate_scan`.
    falloff_range : float
        Range ``r0`` of the intensity falloff ``1 / (1 + (r / r0)^2)`` (metres).
    intensity_gain : float
        Receiver gain: intensity = ``clip(gain * albedo * |cos(incidence)| * falloff, 0, 1)``.
    min_return : float
        Returns whose noiseless intensity is below this are too weak to detect and are dropped.
        The strongest return a sensor can see is a white (albedo 1) surface hit head-on at
        ``min_range``: ``intensity_gain / (1 + (min_range / falloff_range)^2)``; a sensor whose
        strongest return is below ``min_return`` would never detect anything and is refused.
    intensity_noise_std : float
        Standard deviation of the additive intensity noise (before clipping to [0, 1]).
    """

    name: str
    elevations_deg: tuple[float, ...]
    azimuth_step_deg: float
    max_range: float
    min_range: float = 0.9
    mount_height: float = 1.73
    range_noise_std: float = 0.02
    dropout: float = 0.02
    falloff_range: float = 60.0
    intensity_gain: float = 2.0
    min_return: float = 0.004
    intensity_noise_std: float = 0.01

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in ("name", "elevations_deg"):
                continue
            # numpy's "ufunc 'isfinite' not supported" named nothing; True meant 1 degree
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise TypeError(f"{f.name} must be a number, got {value!r}")
            # What np.isfinite cannot take (a Fraction, an int beyond int64: its unnamed
            # "ufunc 'isfinite' not supported") as its float, as Mount does; 10**400 reads as
            # infinity and is refused by name below. Floats, NumPy scalars and other ints stay
            # as given (their scans unchanged).
            if not isinstance(value, float | np.floating | np.integer) and not (
                isinstance(value, int) and -(2**63) <= value < 2**63
            ):
                object.__setattr__(self, f.name, _real(value, f.name))
        # the beams in the given order (a set had none)
        el = ordered_floats(
            self.elevations_deg, "elevations_deg must be a sequence of angles (degrees)"
        )
        if not el or not all(np.isfinite(el)) or any(abs(e) >= 90.0 for e in el):
            raise ValueError("elevations_deg must be finite angles strictly inside (-90, 90)")
        object.__setattr__(self, "elevations_deg", el)
        for field in (
            "azimuth_step_deg",
            "max_range",
            "min_range",
            "falloff_range",
            "intensity_gain",
        ):
            value = getattr(self, field)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{field} must be positive and finite, got {value}")
        if self.azimuth_step_deg > 90.0:
            raise ValueError(f"azimuth_step_deg must be at most 90, got {self.azimuth_step_deg}")
        rays = self.num_beams * self.num_azimuths
        if rays > _MAX_RAYS:
            # azimuth_step_deg=1e-9 was accepted and cast_scan then asked for 2.6 TiB
            raise ValueError(
                f"elevations_deg and azimuth_step_deg give {rays:.3g} rays per revolution (at "
                f"most {_MAX_RAYS}, ~130 times an HDL-64E's): raise azimuth_step_deg"
            )
        if self.min_range >= self.max_range:
            raise ValueError(f"min_range ({self.min_range}) must be below max_range")
        for field in ("range_noise_std", "intensity_noise_std", "mount_height", "min_return"):
            value = getattr(self, field)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{field} must be non-negative and finite, got {value}")
        if self.mount_height > MAX_MOUNT_HEIGHT:
            # As Mount.height: mount_height=173 (centimetres) was accepted, and every scan of
            # the "vehicle" mount (which takes this height) came out empty, without a word.
            raise ValueError(
                f"mount_height must be at most {MAX_MOUNT_HEIGHT:g} m, got {self.mount_height}"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout}")
        if self.min_return >= 1.0:  # intensities are clipped to [0, 1]: no return, ever
            raise ValueError(f"min_return must lie in [0, 1), got {self.min_return}")
        # albedo <= 1, |cos| <= 1 and r >= min_range bound every return's noiseless intensity
        # (simulate_scan keeps i0 >= min_return): falloff_range=1e-9 or intensity_gain=1e-12
        # were accepted and then every scan came out empty. ratio * ratio: inf, not an
        # OverflowError, for a huge ratio.
        ratio = float(self.min_range) / float(self.falloff_range)  # NumPy scalars would warn
        strongest = self.intensity_gain / (1.0 + ratio * ratio)
        if strongest < self.min_return:
            raise ValueError(
                "intensity_gain, falloff_range and min_range allow no detectable return: a "
                "white (albedo 1) surface hit head-on at min_range returns intensity_gain / "
                f"(1 + (min_range / falloff_range)^2) = {strongest:.3g}, below min_return "
                f"({self.min_return}); raise intensity_gain or falloff_range, or lower min_return"
            )
        if self.range_noise_std > self.max_range:
            # 1e300 put inf into the scan with a RuntimeWarning only
            raise ValueError(
                f"range_noise_std ({self.range_noise_std}) must not exceed max_range "
                f"({self.max_range})"
            )

    @property
    def num_beams(self) -> int:
        """Number of lasers (rings)."""
        return len(self.elevations_deg)

    @property
    def num_azimuths(self) -> int:
        """Firings per laser and revolution."""
        return max(1, int(round(360.0 / self.azimuth_step_deg)))

    @property
    def num_rays(self) -> int:
        """Rays per revolution, ``num_beams * num_azimuths``."""
        return self.num_beams * self.num_azimuths

    def replace(self, **changes: object) -> Sensor:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def ray_directions(self, azimuth_offset_deg: float = 0.0) -> np.ndarray:
        """Unit ray directions in the sensor frame (x forward, y left, z up).

        Parameters
        ----------
        azimuth_offset_deg : float
            Phase of the first firing (degrees, finite); scans start at an arbitrary angle.

        Returns
        -------
        (num_beams * num_azimuths, 3) float64
            Ring-major: the rays of beam ``b`` are rows ``b * num_azimuths ... + num_azimuths``.
        """
        # NaN or Inf gave NaN directions silently, a string NumPy's UFuncTypeError
        offset = _real(azimuth_offset_deg, "azimuth_offset_deg")
        if not math.isfinite(offset):
            raise ValueError(f"azimuth_offset_deg must be finite, got {azimuth_offset_deg!r}")
        # fmod is exact: 1e20 degrees no longer rounds every firing to one angle
        offset = math.fmod(offset, 360.0)
        el = np.deg2rad(np.asarray(self.elevations_deg))
        n = self.num_azimuths
        az = np.deg2rad(offset + np.arange(n) * (360.0 / n))
        ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
        return np.stack(
            [ce * np.cos(az)[None, :], ce * np.sin(az)[None, :], np.broadcast_to(se, (len(el), n))],
            axis=-1,
        ).reshape(-1, 3)


def _hdl64_elevations() -> tuple[float, ...]:
    # The HDL-64E has two blocks of 32 lasers: the upper block spaced ~1/3 deg from +2 deg, the
    # lower block spaced ~1/2 deg; here both are stretched to the +2 .. -24.8 deg field of view.
    upper = np.linspace(2.0, -8.33, 32)
    lower = np.linspace(-8.87, -24.8, 32)
    return tuple(float(round(e, 4)) for e in np.concatenate([upper, lower]))


HDL64E = Sensor(
    name="hdl64",
    elevations_deg=_hdl64_elevations(),
    azimuth_step_deg=0.1728,
    max_range=120.0,
)
"""Velodyne HDL-64E as in KITTI: 64 beams from +2 to -24.8 deg, 0.1728 deg azimuth step (2083
firings per laser, the 10 Hz spin), 120 m, 1.73 m mount; ~120-130k points in a street."""

HDL32E = Sensor(
    name="hdl32",
    elevations_deg=tuple(float(round(e, 4)) for e in np.linspace(10.67, -30.67, 32)),
    azimuth_step_deg=0.16,
    max_range=100.0,
)
"""Velodyne HDL-32E: 32 beams 1.33 deg apart from +10.67 to -30.67 deg, 0.16 deg step, 100 m."""

# The noise figures below follow the datasheets' range accuracy (quoted as +-2 cm for the
# HDL-64E, +-3 cm for the VLP-16, +-3 to 5 cm for the Ouster OS1 / OS0 at typical ranges, taken
# here as one standard deviation) and the sensors' weaker returns: the VLP-16 and the Ouster
# units fire fewer photons per shot than the HDL-64E, so dark or grazing surfaces drop out
# earlier (a higher ``min_return``) and the Ouster's short-range OS0 falls off faster.
VLP16 = Sensor(
    name="vlp16",
    elevations_deg=tuple(float(e) for e in np.arange(15.0, -15.5, -2.0)),
    azimuth_step_deg=0.2,
    max_range=100.0,
    min_range=0.5,
    range_noise_std=0.03,
    dropout=0.03,
    falloff_range=45.0,
    min_return=0.008,
)
"""Velodyne VLP-16 (Puck): 16 beams 2 deg apart from +15 to -15 deg, 0.2 deg step (10 Hz), 100 m."""

OS1_64 = Sensor(
    name="os1_64",
    elevations_deg=tuple(float(round(e, 4)) for e in np.linspace(22.5, -22.5, 64)),
    azimuth_step_deg=360.0 / 1024,
    max_range=120.0,
    min_range=0.5,
    range_noise_std=0.03,
    dropout=0.04,
    falloff_range=50.0,
    min_return=0.01,
    intensity_noise_std=0.02,
)
"""Ouster OS1-64: 64 uniform beams over +-22.5 deg (0.714 deg apart), 1024 columns, 120 m."""

OS1_64_2048 = OS1_64.replace(name="os1_64_2048", azimuth_step_deg=360.0 / 2048)
"""Ouster OS1-64 in its 2048-column mode (2048 x 10 Hz)."""

OS0_128 = Sensor(
    name="os0_128",
    elevations_deg=tuple(float(round(e, 4)) for e in np.linspace(45.0, -45.0, 128)),
    azimuth_step_deg=360.0 / 1024,
    max_range=50.0,
    min_range=0.3,
    range_noise_std=0.03,
    dropout=0.05,
    falloff_range=25.0,
    min_return=0.012,
    intensity_noise_std=0.02,
)
"""Ouster OS0-128: 128 uniform beams over +-45 deg (0.709 deg apart), 1024 columns, 50 m."""

SENSORS: dict[str, Sensor] = {
    s.name: s for s in (HDL64E, HDL32E, VLP16, OS1_64, OS1_64_2048, OS0_128)
}
"""Every named sensor; ``get_sensor(name)`` and ``make_pair(sensor=name)`` take these names."""

SENSOR_NAMES: tuple[str, ...] = tuple(SENSORS)
"""The public sensor names: hdl64, hdl32, vlp16, os1_64, os1_64_2048, os0_128."""

_ALIASES = {name.replace("_", ""): name for name in SENSORS}
_ALIASES.update({"hdl64e": "hdl64", "hdl32e": "hdl32", "os164": "os1_64", "os0128": "os0_128"})


def get_sensor(sensor: str | Sensor) -> Sensor:
    """Resolve a sensor name (any case, ``-`` / ``_`` ignored: ``"HDL-64E"``, ``"os0_128"``,
    ``"OS1-64"``, ``"vlp16"``); a :class:`Sensor` passes through. Names: :data:`SENSOR_NAMES`."""
    if isinstance(sensor, Sensor):
        return sensor
    if not isinstance(sensor, str):
        raise TypeError(f"sensor must be a name or a Sensor, got {type(sensor).__name__}")
    key = sensor.lower().replace("-", "").replace("_", "").replace(" ", "")
    if key not in _ALIASES:
        raise ValueError(f"sensor must be one of {list(SENSOR_NAMES)}, got {sensor!r}")
    return SENSORS[_ALIASES[key]]
