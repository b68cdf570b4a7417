"""The board's attitude at rest against its calibration: `tamper` and the gravity-magnitude fault.

A leaf turns about its hinge, the leaf frame's z axis (docs/mounting.md), so whatever its angle the
rest specific force keeps its angle to z: about 0 deg on a door (gravity along the hinge), about
90 deg on a window (gravity across it). A board torn off, turned or remounted has another one. The
rest vector's magnitude is 1 g whatever the attitude; a still board reading far from its calibrated
magnitude has a broken accelerometer.

"At rest" here is the board's own: over `WINDOW_S` every axis's sample variance within what its
calibrated noise allows (chi-square bound) and the gyro near its zero-rate level. It does not use
the angle estimator, whose state means nothing once the board has left the leaf. A rotation about
the hinge axis alone is indistinguishable from opening the leaf: that kind of remounting is not seen.
"""

from __future__ import annotations

import math
from collections import deque

from gateway.estimation import SensorNoise
from gateway.estimation.stillness import chi2_threshold

WINDOW_S = 1.0
P_MOVING = 1e-3  # probability that a still window is called moving (only delays the checks)
# Zero-rate level change over temperature: LSM6DS3 ±0.05 dps/degC, over ±40 degC.
GYRO_DRIFT_DPS = 2.0
# Attitude change a mounted board never shows: accelerometer misalignment up to 2 deg per axis (the
# z axis picks up the turning in-plane part, twice that between two angles), the zero-g level's
# temperature drift (0.5 mg/degC x 30 degC = 0.9 deg) and the hinge's tilt (0.5 deg) stay below 6 deg.
TAMPER_DEG = 10.0
# Magnitude change a mounted board never shows: zero-g offsets ±40 mg per axis seen at another
# angle (up to 2 x 40 x sqrt 2 mg), sensitivity ±2 % on two axes, temperature drift (35 mg).
GRAVITY_TOL_G = 0.2
HOLD_S = 2.0  # the mismatch must hold at rest this long (a board still lying, not one still window)
JUDGE_PER_WINDOW = 8  # the window is judged this often per window length: HOLD_S is 16 judgements


def polar_deg(v: tuple[float, float, float] | list[float]) -> float:
    """Angle between a vector and the hinge axis (leaf z), degrees."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return math.degrees(math.acos(max(-1.0, min(1.0, v[2] / n)))) if n > 0 else float("nan")


class AttitudeWatch:
    def __init__(self, noise: SensorNoise, rest_g: tuple[float, float, float]) -> None:
        self.noise = noise
        self.rest = tuple(float(v) for v in rest_g)
        self.rest_polar_deg = polar_deg(self.rest)
        self.rest_norm_g = math.sqrt(sum(v * v for v in self.rest))
        self.n = max(8, round(WINDOW_S * noise.odr_hz))
        dof = self.n - 1
        # a window's sample variance over the calibrated one: chi2(dof)/dof, its upper bound
        self._ratio = chi2_threshold(dof, P_MOVING) / dof
        self._judge_every = max(1, self.n // JUDGE_PER_WINDOW)
        self._since_judged = self._judge_every - 1  # the first whole window is judged at once
        self._ref = (*self.rest, *(float(v) for v in noise.gyro_offset))
        self._win: deque[tuple[float, ...]] = deque()
        self._sum = [0.0] * 6
        self._sq = [0.0] * 6
        self._tamper_since: float | None = None
        self._gravity_since: float | None = None
        self._gravity_ok_since: float | None = None
        self.still = False
        self.polar_deg: float | None = None
        self.norm_g: float | None = None
        self.tampered = False
        self.gravity_bad = False

    def sample(self, t_s: float, acc: tuple[float, float, float], gyro: tuple[float, float, float]) -> None:
        # deviations from the calibrated rest keep the running sums small (no cancellation over days)
        ref = self._ref
        row = (acc[0] - ref[0], acc[1] - ref[1], acc[2] - ref[2], gyro[0] - ref[3], gyro[1] - ref[4],
               gyro[2] - ref[5])
        self._win.append(row)
        for i, v in enumerate(row):
            self._sum[i] += v
            self._sq[i] += v * v
        if len(self._win) > self.n:
            old = self._win.popleft()
            for i, v in enumerate(old):
                self._sum[i] -= v
                self._sq[i] -= v * v
        if len(self._win) < self.n:
            return
        # The sums follow every sample; the verdict needs no more than a few per window (a
        # board's attitude holds for seconds before it counts), and was most of this call's cost.
        self._since_judged += 1
        if self._since_judged < self._judge_every:
            return
        self._since_judged = 0
        self.still = self._is_still()
        if not self.still:
            self._tamper_since = self._gravity_since = self._gravity_ok_since = None
            return
        mean = [s / self.n + r for s, r in zip(self._sum[:3], self.rest, strict=True)]
        self.polar_deg = polar_deg(mean)
        self.norm_g = math.sqrt(sum(m * m for m in mean))
        if abs(self.polar_deg - self.rest_polar_deg) > TAMPER_DEG:
            self._tamper_since = t_s if self._tamper_since is None else self._tamper_since
            if t_s - self._tamper_since >= HOLD_S:
                self.tampered = True
        else:
            self._tamper_since = None
        off = abs(self.norm_g - self.rest_norm_g)
        if off > GRAVITY_TOL_G:
            self._gravity_ok_since = None
            self._gravity_since = t_s if self._gravity_since is None else self._gravity_since
            if t_s - self._gravity_since >= HOLD_S:
                self.gravity_bad = True
        elif off < GRAVITY_TOL_G / 2:
            self._gravity_since = None
            self._gravity_ok_since = t_s if self._gravity_ok_since is None else self._gravity_ok_since
            if t_s - self._gravity_ok_since >= HOLD_S:
                self.gravity_bad = False

    def _is_still(self) -> bool:
        n = self.n
        var_cal = (*self.noise.acc_var, *self.noise.gyro_var)
        for i in range(6):
            var = max(self._sq[i] - self._sum[i] ** 2 / n, 0.0) / (n - 1)
            if var > self._ratio * var_cal[i]:
                return False
        return all(abs(self._sum[3 + i] / n) <= GYRO_DRIFT_DPS for i in range(3))
