"""`impact`: a knock, kick or bump on a closed leaf, with its strength (a possible break-in attempt).

A closed leaf at rest reads its rest specific force plus white noise; a blow rings the leaf's modes
and the board reads their acceleration. A sample is a *hit* when its deviation from the rest
reference is beyond what the calibrated noise gives once in `P_FALSE` samples: the deviation's
squared norm over the per-axis variance is chi-square with 3 degrees of freedom (the same test as
the stillness detector, docs/estimation.md, at a far smaller false-alarm probability: this one rings
an alarm). The pipeline's own `impact` event (a gyro rate step no hand can make) is a hit too.

A leaf is not always white noise at rest: air pressure rattles a closed door on its seals (a few mg
at its modes, the office-day soak's false impacts sat just above a 3.3 mg floor). The detector keeps
the rest's own background, the mean squared deviation over `BACKGROUND_TAU_S` of the samples that are
no part of a blow, and the threshold is the larger of the calibrated one and the same chi-square
quantile of that background (constant false-alarm rate, as a radar's CFAR): a narrowband rattle
peaks at 1.4 of its rms, far inside the quantile's 6.9, while a knock (80 mg and up) stays far above.

Hits less than `QUIET_S` apart are one impact (a knock is 2-5 blows, a kick rings for a while); the
event leaves once the leaf has been quiet that long, with the peak deviation as its strength. The
reference follows the rest slowly (temperature moves the zero-g level by ~0.5 mg/degC) and only
while no hit is under way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from gateway.estimation.stillness import chi2_threshold

P_FALSE = 1e-9  # per sample: at 104 Hz, about one false hit in 100 days of a perfectly quiet door
QUIET_S = 1.0
REF_TAU_S = 2.0  # the rest reference's time constant
REF_MIN_S = 0.25  # reference settled this long before hits count (the stillness window)
# The background's time constant: long beside a rattle's period and a knock's ringing (excluded
# anyway), short beside how slowly air pressure changes (minutes).
BACKGROUND_TAU_S = 10.0
CHI2_3 = chi2_threshold(3, P_FALSE)


def noise_threshold_g(acc_var: tuple[float, float, float], acc_lsb_g: float) -> float:
    """Deviation norm (g) that white noise of these variances exceeds with probability `P_FALSE`."""
    var = max(max(acc_var), acc_lsb_g**2 / 12.0)  # quantisation is the floor of what a board resolves
    return math.sqrt(CHI2_3 * var)


@dataclass
class _Burst:
    t0_s: float
    t0_us: int
    last_hit_s: float
    peak_g: float
    hits: int
    saturated: bool
    sources: set[str]


class ImpactDetector:
    def __init__(self, threshold_g: float) -> None:
        """`threshold_g`: the floor (the calibrated noise's, or the site's `impact_min_g`)."""
        self.floor_g = threshold_g
        self.threshold_g = threshold_g  # in force now: the floor or the background's quantile
        self._floor_var = threshold_g * threshold_g / CHI2_3  # per axis
        self._background_var = self._floor_var
        self._ref: list[float] | None = None
        self._ref_t0 = 0.0
        self._last_t: float | None = None
        self._burst: _Burst | None = None

    def cancel(self) -> None:
        """The leaf opened: what looked like a blow was its start (an opening is its own event)."""
        self._burst, self._ref = None, None
        self._reset_background()

    def _reset_background(self) -> None:
        self._background_var, self.threshold_g = self._floor_var, self.floor_g

    def gyro_hit(self, t_s: float, t_us: int) -> None:
        """The pipeline's `impact` (a rate step no hand makes) on the armed, closed leaf."""
        if self._ref is None or t_s - self._ref_t0 < REF_MIN_S:
            return
        if self._burst is None:
            self._burst = _Burst(t_s, t_us, t_s, 0.0, 1, False, {"gyro"})
        else:
            self._burst.last_hit_s = max(self._burst.last_hit_s, t_s)
            self._burst.hits += 1
            self._burst.sources.add("gyro")

    def sample(self, t_s: float, t_us: int, acc: tuple[float, float, float], armed: bool,
               saturated: bool = False) -> dict[str, Any] | None:
        """One leaf-frame sample; returns the details of a finished impact, if one just finished."""
        done = self._finish_if_quiet(t_s)
        if self._ref is None:
            if armed:
                self._ref, self._ref_t0 = list(acc), t_s
            self._last_t = t_s
            return done
        dev = math.dist(acc, self._ref)
        settled = t_s - self._ref_t0 >= REF_MIN_S
        hit = settled and dev > self.threshold_g
        if hit:
            b = self._burst
            if b is None:
                self._burst = _Burst(t_s, t_us, t_s, dev, 1, saturated, set())
                b = self._burst
            else:
                b.last_hit_s, b.peak_g = t_s, max(b.peak_g, dev)
                b.hits += 1
                b.saturated |= saturated
            b.sources.add("accelerometer")
        elif self._burst is not None:
            self._burst.peak_g = max(self._burst.peak_g, dev)  # the ringing after the hit
        elif armed:
            dt = max(t_s - (self._last_t if self._last_t is not None else t_s), 0.0)
            k = min(1.0, dt / REF_TAU_S)
            self._ref = [r + k * (a - r) for r, a in zip(self._ref, acc, strict=True)]
            if settled:
                kb = min(1.0, dt / BACKGROUND_TAU_S)
                self._background_var += kb * (dev * dev / 3.0 - self._background_var)
                self.threshold_g = math.sqrt(CHI2_3 * max(self._floor_var, self._background_var))
        if not armed and self._burst is None:
            self._ref = None  # the background stays: a rattled leaf's stillness test flickers
        self._last_t = t_s
        return done

    def _finish_if_quiet(self, t_s: float) -> dict[str, Any] | None:
        b = self._burst
        if b is None or t_s - b.last_hit_s < QUIET_S:
            return None
        self._burst = None
        return {"strength_g": round(b.peak_g, 4), "samples_over": b.hits,
                "duration_s": round(b.last_hit_s - b.t0_s, 3),
                "threshold_g": round(self.threshold_g, 5), "saturated": b.saturated,
                "detected_by": sorted(b.sources), "t_start_us": b.t0_us}

    @property
    def active(self) -> bool:
        return self._burst is not None
