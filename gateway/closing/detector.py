"""`ClosingDetector`: finds the moment a leaf closes against its frame (thesis §7.2).

The thesis proposed to let the angle tell the classifier when to look, because spikes in the
accelerometer alone arise at any time (feet, bumps). A closing here is:

1. an **opening**: the leaf was open beyond the stall zone (a gap of `STALL_GAP_M` at the board),
   or the last verdict was `ajar` (the leaf rests short of the frame and can still be closed);
2. an **approach**: the leaf moves toward the frame (rate below -`approach_dps` on at least
   `APPROACH_SAMPLES` consecutive samples) inside the stall zone, within `APPROACH_MEMORY_S` before
   the impact;
3. then either an **impact** — the leaf decelerates abruptly (a positive step of the leaf-normal
   specific force, the direction a closing leaf is pushed by whatever it hits) of more than
   `IMPACT_SIGMAS` standard deviations of the calibrated noise and than a tenth of the deceleration
   of stopping the approach within one sample (`IMPACT_FRACTION`), confirmed by the gyro rate
   falling below half the approach speed within a few samples, while the angle is within the
   strike's reach (`IMPACT_GAP_M` at the board, widened by 4 uncertainty sigmas) — or a **stall**:
   the leaf stops inside the stall zone without any impact (a closer too weak to push the bolt in,
   a bolt resting on the strike's lip, or a hand that stopped it): the gyro rate stays below the
   approach threshold for `STOP_HOLD_S`, or the estimator calls the leaf still; a leaf
   that crawled into the stall zone slower than the approach rate counts as approaching.

Where the leaf is comes from two independent sources that must both agree for an impact or a
stall: the estimator's angle (within its own sigmas) and, when the monitor gives it, the gyro's
own swing integral since the leaf was last at its frame (`swing.py`, within its sigmas). At low
rates the estimator's angle sigma near the frame can reach degrees, wide enough to take a leaf
stopped by a hand 20 deg out for one at the strike; the swing is not fooled by that.

A knock on a closed door has no opening and no approach; a door pulled against its latch moves
within the strike's play (a few mm) and never opens beyond the stall zone. After a `latched`
verdict the detector waits for a new opening; after `ajar`, for the leaf to come to rest (a bolt
bouncing on the strike's lip under the closer is still the same closing) and then a new approach.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

from gateway.estimation import AngleEstimate, SensorNoise
from gateway.estimation.noise import moved_rate_dps
from sensors.samples import TimedSample

# Geometry of a latch: bolt throw (12-18 mm) plus the strike's flared lip (6-14 mm) reach at most
# ~35 mm beyond the keeper; 50 mm at the board leaves room for the board sitting inside the edge.
IMPACT_GAP_M = 0.050
# A leaf that a closer brought toward the frame and that stopped within 120 mm of it (narrower than
# a person can pass) failed to close; at rest wider open it is simply open.
STALL_GAP_M = 0.120
APPROACH_SAMPLES = 2
APPROACH_MEMORY_S = 0.6  # the approach must be this recent (rate is held near 0 once the leaf rings)
IMPACT_SIGMAS = 8.0  # a per-sample false-trigger probability of ~1e-15 for Gaussian noise
# A collision stops the leaf within a contact time (seal or metal: ms), far shorter than a sample: the
# sample-mean deceleration is ~v·ODR. A hand or a closer changes the leaf's acceleration smoothly; at
# low rates its per-sample change can pass the noise threshold, never a tenth of v·ODR.
IMPACT_FRACTION = 0.1
# ... and it stops the leaf: within a few samples (contact time plus the chip's filter delay) the
# gyro rate must fall below half the approach speed; a hand or closer speeding the leaf up does not.
STOP_FRACTION = 0.5
STOP_SAMPLES = 3
STOP_MIN_S = 0.06
G0 = 9.80665
UNCERTAINTY_SIGMAS = 4.0  # the zones are widened by this many of the estimator's angle sigmas
# A leaf that approached and then turns slower than the approach threshold for this long has
# stopped: a bolt resting on the strike's lip, or a closer out of moment. The estimator's stillness
# test (made to trust a rest for its zero) takes ~1.5 s longer, past the verdict's deadline.
STOP_HOLD_S = 0.25
# "Stopped" is below the approach threshold: a leaf pressed against the strike's lip still shakes
# in its modes above the gyro's noise for a second. A closer that runs out of moment may crawl
# slower than that for seconds before it sticks: it is ajar all that time, and the verdict says so.


@dataclass(frozen=True, slots=True)
class Closing:
    """A detected closing: where to look for the verdict."""

    how: Literal["impact", "stall"]
    t_us: int  # board clock of the sample at which the impact (or the stall) was seen
    t_s: float
    from_deg: float  # widest angle of the opening that ended in this closing
    speed_dps: float  # approach speed just before the impact (0 for a stall at rest)
    angle_deg: float  # estimated angle on the last sample before the impact
    uncertainty_deg: float


def zone_deg(gap_m: float, radius_m: float) -> float:
    """Leaf angle at which the board, `radius_m` from the hinge, is `gap_m` from its closed place."""
    return math.degrees(math.asin(min(gap_m / radius_m, 1.0)))


class ClosingDetector:
    def __init__(self, radius_m: float, noise: SensorNoise) -> None:
        if not (math.isfinite(radius_m) and radius_m > 0):
            raise ValueError(f"radius must be a positive number of metres, not {radius_m!r}")
        self.radius_m = float(radius_m)
        self.impact_deg = zone_deg(IMPACT_GAP_M, radius_m)
        self.stall_deg = zone_deg(STALL_GAP_M, radius_m)
        self.approach_dps = moved_rate_dps(noise)
        # Noise of a one-sample difference of the leaf-normal axis.
        self.impact_step_g = IMPACT_SIGMAS * math.sqrt(2.0 * noise.acc_var[0])
        self.open = False  # start-up: a calibrated board starts at rest, closed (the estimator's zero)
        self._run = 0  # consecutive approaching samples
        self._approach_t = -math.inf  # last time the approach was confirmed inside the stall zone
        self._max_deg = 0.0
        self._prev: tuple[float, AngleEstimate] | None = None  # (a_x, estimate) of the last sample
        self._recent: deque[tuple[float, float]] = deque(maxlen=64)  # (t_s, rate) for the speed
        self.busy = False  # a closing was found and awaits its verdict
        self._gz_offset = noise.gyro_offset[2]
        self._candidate: tuple[Closing, float, int] | None = None  # impact awaiting the stop, deadline
        self._settling = False  # after an ajar verdict: not re-armed until the leaf is at rest
        self._slow_t0: float | None = None  # start of the current run of gyro rates below the approach
        self._entered = False  # the leaf crossed into the stall zone from an opening (a slow approach)
        self._prev_angle = 0.0

    def update(self, ts: TimedSample, est: AngleEstimate, swing_deg: float | None = None,
               swing_sd_deg: float = 0.0) -> Closing | None:
        """`swing_deg`, `swing_sd_deg`: the gyro's swing angle and its sigma (None: not known)."""
        ax = ts.sample.ax
        swing_wide = UNCERTAINTY_SIGMAS * swing_sd_deg
        swing_near = swing_deg is None or swing_deg < self.impact_deg + swing_wide
        swing_stall = swing_deg is None or swing_deg < self.stall_deg + swing_wide
        prev = self._prev
        self._prev = (ax, est)
        self._recent.append((est.t_s, est.rate_dps))
        if est.gap:
            self._run = 0
        if abs(ts.sample.gz - self._gz_offset) < self.approach_dps and not est.gap:
            if self._slow_t0 is None:
                self._slow_t0 = est.t_s
        else:
            self._slow_t0 = None
        stopped = est.still or (self._slow_t0 is not None and est.t_s - self._slow_t0 >= STOP_HOLD_S)
        wide = UNCERTAINTY_SIGMAS * est.uncertainty_deg
        # Open by either source beyond its own sigmas: at 13 Hz the estimator's sigma (degrees) can
        # swallow a 10-15 deg opening the swing resolves.
        swing_open = swing_deg is not None and swing_deg - swing_wide > self.stall_deg
        if est.angle_deg - wide > self.stall_deg or swing_open:
            if not self.busy:
                self.open = True
            self._max_deg = max(self._max_deg, est.angle_deg)
        if self.busy or not self.open or prev is None:
            return None
        if self._candidate is not None:
            found, deadline, left = self._candidate
            if -(ts.sample.gz - self._gz_offset) < STOP_FRACTION * found.speed_dps:
                self._candidate = None
                self.busy = True
                return found
            left -= 1
            self._candidate = None if (left <= 0 and est.t_s > deadline) else (found, deadline, left)
            if self._candidate is not None:
                return None
        if self._settling:
            self._settling = not stopped
            return None
        in_stall_zone = est.angle_deg < self.stall_deg and swing_stall
        # A closer too weak to sweep at the approach rate still carries the leaf into the zone.
        self._entered = self._entered or (in_stall_zone and self._prev_angle >= self.stall_deg)
        self._prev_angle = est.angle_deg
        if est.rate_dps < -self.approach_dps and est.angle_deg < self.stall_deg + wide:
            self._run += 1
            if self._run >= APPROACH_SAMPLES:
                self._approach_t = est.t_s
        else:
            self._run = 0
        recent = est.t_s - self._approach_t <= APPROACH_MEMORY_S
        ax_prev, est_prev = prev
        if recent and not est.gap:
            wide_prev = UNCERTAINTY_SIGMAS * est_prev.uncertainty_deg
            near = est_prev.angle_deg < self.impact_deg + wide_prev and swing_near
            step = ax - ax_prev
            collision = self._collision_g(est.t_s, est.t_s - est_prev.t_s)
            if near and step > self.impact_step_g and step > collision:
                found = self._found("impact", ts, est_prev)
                self.busy = False
                if -(ts.sample.gz - self._gz_offset) < STOP_FRACTION * found.speed_dps:
                    self.busy = True
                    return found
                self._candidate = (found, est.t_s + STOP_MIN_S, STOP_SAMPLES)
                return None
        if stopped and in_stall_zone and (math.isfinite(self._approach_t) or self._entered):
            return self._found("stall", ts, est)
        return None

    def _speed(self, t_s: float) -> float:
        """Fastest closing rate over the 0.3 s before `t_s` (deg/s, >= 0)."""
        return max((-r for t, r in self._recent if t_s - 0.3 <= t < t_s), default=0.0)

    def _collision_g(self, t_s: float, dt: float) -> float:
        v = self.radius_m * math.radians(self._speed(t_s))  # m/s at the board
        return IMPACT_FRACTION * v / max(dt, 1e-6) / G0

    def _found(self, how: Literal["impact", "stall"], ts: TimedSample, before: AngleEstimate) -> Closing:
        self.busy = True
        speed = 0.0
        if how == "impact":
            # The approach speed: the fastest closing rate over the last 0.3 s (the estimator's rate
            # on the impact sample itself is already disturbed).
            speed = self._speed(ts.t_s)
        return Closing(how, ts.sample.t_us, ts.t_s, max(self._max_deg, before.angle_deg), max(speed, 0.0),
                       before.angle_deg, before.uncertainty_deg)

    def decided(self, latched: bool) -> None:
        """The verdict for the pending closing: wait for a new opening (latched) or approach (ajar)."""
        self.busy = False
        self._candidate = None
        self._run = 0
        self._approach_t = -math.inf
        self._entered = False
        self.open = not latched
        self._settling = not latched
        self._max_deg = 0.0
