"""What the estimator needs to know about a board's noise, in the leaf frame.

Built from the stationary calibration (thesis §2.2-2.3 eq. 2.7-2.8, 2.12-2.13; §5.4 for a mounted
board): per-axis sample variances, the gyro zero-rate offsets and the rest specific force ("gravity
vector"), each with the standard error of its mean. Every threshold and noise density of the
estimators derives from these numbers or from datasheet/physics constants stated where used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sensors.mounting import AxisMap

G0 = 9.80665  # m/s² per g (standard gravity; the accelerometer reports g)
DEG = np.pi / 180.0
# The slowest a person or a door closer turns a leaf (a closer sweeps at >= 10 deg/s): slower, and
# out of the gyro's noise by fewer sigmas, the leaf is not being moved by either.
MOVED_MIN_DPS = 2.0
MOVED_SIGMAS = 5.0


class NoiseModelError(ValueError):
    """Calibration numbers the estimator cannot use (non-finite, non-positive variances)."""


@dataclass(frozen=True, slots=True)
class SensorNoise:
    """Leaf-frame noise statistics of one board at rest."""

    acc_var: tuple[float, float, float]  # g², per-sample variance
    gyro_var: tuple[float, float, float]  # (deg/s)², per-sample variance
    gyro_offset: tuple[float, float, float]  # deg/s, zero-rate level
    gyro_offset_var: tuple[float, float, float]  # (deg/s)², variance of that mean
    rest: tuple[float, float, float]  # g, mean specific force at rest with the leaf closed
    rest_var: tuple[float, float, float]  # g², variance of that mean
    odr_hz: float  # measured sample rate during calibration

    def __post_init__(self) -> None:
        for name in ("acc_var", "gyro_var", "gyro_offset", "gyro_offset_var", "rest", "rest_var"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise NoiseModelError(f"noise model: {name} must be three finite numbers, not {v!r}")
        for name in ("acc_var", "gyro_var"):
            if min(getattr(self, name)) <= 0:
                raise NoiseModelError(f"noise model: {name} must be positive, not {getattr(self, name)}")
        if min(self.gyro_offset_var) < 0 or min(self.rest_var) < 0:
            raise NoiseModelError("noise model: variances of the means must not be negative")
        if not (np.isfinite(self.odr_hz) and self.odr_hz > 0):
            raise NoiseModelError(f"noise model: odr_hz must be positive, not {self.odr_hz!r}")
        if not 0.5 < float(np.linalg.norm(self.rest)) < 1.5:
            raise NoiseModelError(
                f"noise model: rest specific force {self.rest} is not about 1 g: the board was not at rest"
            )

    def to_leaf(self, axis_map: AxisMap) -> SensorNoise:
        """The same statistics with axes permuted from the board frame to the leaf frame."""
        if axis_map.is_identity:
            return self
        i, s = axis_map.index, axis_map.sign

        def signed(v: tuple[float, float, float]) -> tuple[float, float, float]:
            return (s[0] * v[i[0]], s[1] * v[i[1]], s[2] * v[i[2]])

        def perm(v: tuple[float, float, float]) -> tuple[float, float, float]:
            return (v[i[0]], v[i[1]], v[i[2]])

        return SensorNoise(
            acc_var=perm(self.acc_var), gyro_var=perm(self.gyro_var),
            gyro_offset=signed(self.gyro_offset), gyro_offset_var=perm(self.gyro_offset_var),
            rest=signed(self.rest), rest_var=perm(self.rest_var), odr_hz=self.odr_hz,
        )

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in
                ((f, getattr(self, f)) for f in self.__dataclass_fields__)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SensorNoise:
        try:
            return cls(**{k: (tuple(float(x) for x in d[k]) if k != "odr_hz" else float(d[k]))
                          for k in cls.__dataclass_fields__})
        except KeyError as exc:
            raise NoiseModelError(f"noise model: missing field {exc.args[0]!r}") from exc
        except (TypeError, ValueError) as exc:
            raise NoiseModelError(f"noise model: {exc}") from exc


def moved_rate_dps(noise: SensorNoise) -> float:
    """The rate a leaf is moved at by a person or a closer: at least MOVED_MIN_DPS and well out of
    the gyro's noise (MOVED_SIGMAS of it). The closing detector's approach, the frame search, and
    what a gap in the samples may be bridged across (the estimator and the pipeline) use it."""
    return max(MOVED_MIN_DPS, MOVED_SIGMAS * math.sqrt(noise.gyro_var[2]))
