"""`AngleEstimator`: one leaf's angle, rate and uncertainty from its samples (the facade).

Feeds each leaf-frame `TimedSample` through the chosen configuration:

- ``product`` — stillness detector (chi-square, `stillness.py`) + eleven-state hinge EKF
  (`hinge_ekf.py`): bias and scale as states, zero-velocity updates at rest, centripetal relation,
  window gravity as an absolute angle, gated accelerometer during impacts, the frame stop, and the
  `rezero` hook for a confirmed latched closing.
- ``thesis`` — the thesis's two stages (fig. 3.3): drift compensation (`drift.py`, §3.3) and the
  coordinated-turn EKF (`thesis_door.py`, `thesis_window.py`, §3.1-3.2) in filterpy.

The sampling time of every step is the board clock (t_s differences), never the nominal ODR
(thesis ch. 7: the real rate was up to 10 % off).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from gateway.estimation.drift import ThesisDriftStage
from gateway.estimation.hinge_ekf import AL, BG, OM, TH, HingeEKF, Prior, ProcessNoise
from gateway.estimation.noise import DEG, G0, SensorNoise, moved_rate_dps
from gateway.estimation.stillness import DEFAULT_P_FALSE, StillnessDetector, chi2_threshold
from gateway.estimation.thesis_door import ThesisDoorFilter
from gateway.estimation.thesis_window import ThesisWindowFilter
from sensors.samples import TimedSample

Kind = Literal["door", "window"]
Hinge = Literal["vertical", "bottom", "top"]
ESTIMATORS = ("product", "thesis")

# Datasheet and installation tolerances behind the priors (LSM6DS3; docs/estimation.md).
GYRO_SCALE_TOL = 0.02  # sensitivity tolerance ±2 %
ACC_SCALE_TOL = 0.02
ACC_OFFSET_TOL_G = 0.040  # zero-g level ±40 mg
ACC_MISALIGN_TOL_RAD = math.radians(2.0)  # each sensitive axis within 2° of its nominal direction
HINGE_TILT_TOL_RAD = math.radians(0.5)  # a door hinge "a fraction of a degree" out of plumb
RADIUS_TOL_M = 0.01  # the handle radius is tape-measured to the nearest cm
LEVER_ARM_TOL_M = 0.05  # board on either face of a leaf up to ~5 cm thick, hinge pin at a face
MOUNT_ROT_TOL_RAD = math.radians(2.0)  # board stuck to the leaf by eye, square to its edge
# What the rigid-body model (lever arm included) leaves: the leaf twists and bends under the hand,
# moving the board by millimetres on a radius of ~1 m, and second-order products of the scale and
# misalignment errors (2 % × 2 %): about 1 % of the kinematic terms.
KIN_MODEL_SD = 0.01
# Windows keep 5 %. The sim window that went wrong at 1 % (seed 9) was a catch's ringing taken as
# motion and the gyro-delay ill-conditioning (both fixed); but on an exact synthetic sash 1 % still
# leaves s_r and k 3-4 sigma off (linearising rho (1 + s_r) alpha at an alpha uncertain by ±9 rad/s²
# per step), so the wider model error stays until that update is iterated (docs/estimation.md).
KIN_MODEL_SD_WINDOW = 0.05
# A hand on a moving leaf shakes it besides moving it rigidly (the rigid part, tremor included, is
# in the gyro and the model). Physiological tremor at the handle, 8-12 Hz, 0.1-0.4 N (1-2 % of a
# 10-30 N push), drives the leaf's first modes (door: torsion at 12-30 Hz, modal mass 20-35 % of a
# 20-40 kg leaf, 4-14 kg): a = (F/m) (f/f_n)² / |1 - (f/f_n)² + 2i zeta f/f_n|, 1 mg in the central
# case (0.25 N, 8 kg, f/f_n = 0.5), 0.06-20 mg over those ranges (the top near a resonance); over
# log-uniform ranges the root mean square is ~6 mg, dominated by the resonant few, which the gate
# and the consider rule handle. 2 mg lies between the central case and that rms; it is added
# while the leaf moves, never at rest.
ACC_MOTION_SD_G = 0.002
# An accelerometer sample whose innovation variance exceeds its noise this many times is about the
# leaf's motion (alpha uncertain: a push starts, a hand strikes, a stop is hit) and does not update
# the calibration states (a Schmidt consider update; docs/estimation.md). The ratio only has to
# separate two populations, and their gap is wide: f_x comes first, when alpha is what the jerk
# model left of it (rho² q_j dt / r ~ 1e4-1e5: every f_x sample of the dev openings is above 100),
# and f_y follows with alpha fixed (below 2 on 89-99.9 % of its samples, above 20 on 0-4 %: push
# onsets, stops). Any ratio from 5 to 20 makes the same partition to within 2 % of the f_y
# samples; 10 is the geometric middle of that range (at most a tenth of such a sample's variance
# could be the noise-level information the calibration states learn from).
KINEMATIC_RATIO = 10.0
FRAME_SD_DEG = 0.1  # seal compression at the stop
REZERO_SD_DEG = 0.2
SATURATION_FRACTION = 0.995  # of full scale: the reading is clipped
GATE_P = 1e-4  # probability that a good accelerometer or gyro sample is rejected as an outlier
GAP_PERIODS = 2.5  # a dt above this many sample periods is a gap (lost samples)
# Impact: a person accelerates a leaf by at most ALPHA_HUMAN; a rate step beyond twice that between
# two samples is a collision (frame, stop, knock) and its ringing, which the gyro samples alias
# (a leaf mode near the Nyquist rate integrates into tens of degrees, thesis ch. 7's "sudden drop").
ALPHA_HUMAN_DPS2 = math.degrees(20.0)  # 20 rad/s²: ProcessNoise.physical's push
# ... and changes it by at most that within a push's rise time (0.1 s): the jerk scale. The leaf's
# specific force then changes between two samples by about (r/g)(J + 2|omega|A) dt (tangential and
# centripetal terms) plus |omega| dt |c| (the turning gravity). A slam or kick can step it harder
# than that, but always the same way for a few samples (the push builds, the release drops it);
# two consecutive steps beyond twice that bound in opposite directions are a leaf mode ringing
# after a collision: a window's restrictor catch stops the sash within one sample and rings at
# ±3 g, while the aliased gyro steps stay under the rate rule and would integrate degrees.
JERK_HUMAN = 20.0 / 0.1  # rad/s³
RING_HOLD_S = 0.25  # ringing is over when no sign of it for this long (the stillness window)
RESTITUTION_MAX = 0.5  # a leaf rebounds from frame or stop at most at half its impact speed
# Where a door's leaf can be: its frame stops it at 0 (the seals give FRAME_SD_DEG), and no leaf on
# hinges opens past 180 deg (it folds back onto the wall it hangs on). A door's estimate whose
# GATE_P interval lies wholly outside that range contradicts the hinge, and one whose interval spans
# all of it knows nothing: either way its track is lost (`AngleEstimate.lost`; the pipeline then
# searches for the frame again). Found by the live soak: after samples were lost the angle read
# -17 deg with a 1.6 deg sd, then ran away to ~10^4 deg, for hours.
LEAF_RANGE_DEG = 180.0


def gyro_delay_s(odr_hz: float) -> float:
    """Group delay of the LSM6DS3 gyro chain: its digital low-pass at ODR/2, 2nd order (sqrt(2)/w_c)."""
    return math.sqrt(2.0) / (2.0 * math.pi * odr_hz / 2.0)


def acc_delay_s(odr_hz: float) -> float:
    """Accelerometer: the same digital low-pass after the analog anti-aliasing filter, whose
    bandwidth the chip picks from the ODR (datasheet: 50 Hz up to 104 Hz ODR, 100 at 208, 200 at 416,
    400 above)."""
    band = 50.0 if odr_hz < 150 else 100.0 if odr_hz < 300 else 200.0 if odr_hz < 600 else 400.0
    return gyro_delay_s(odr_hz) + math.sqrt(2.0) / (2.0 * math.pi * band)


def _uniform_sd(tol: float) -> float:
    """Standard deviation of a uniform error within ±tol."""
    return tol / math.sqrt(3.0)


class EstimatorConfigError(ValueError):
    """A door configuration that contradicts the board's own rest gravity, or is out of range."""


def hinge_from_gravity(rest: tuple[float, float, float]) -> Hinge:
    """Which way the hinge runs, from the rest specific force in the leaf frame (docs/mounting.md)."""
    ax, ay, az = (abs(v) for v in rest)
    if az >= max(ax, ay):
        return "vertical"
    if ay < ax:
        raise EstimatorConfigError(
            f"rest gravity {tuple(round(v, 3) for v in rest)} g points along the leaf normal (x): "
            "the leaf is horizontal or the axis map is wrong"
        )
    return "bottom" if rest[1] < 0 else "top"


@dataclass(frozen=True, slots=True)
class AngleEstimate:
    t_us: int  # exactly as received
    t_s: float
    angle_deg: float
    rate_dps: float
    uncertainty_deg: float  # one standard deviation
    still: bool
    saturated: bool
    acc_rejected: bool  # accelerometer not used for this sample (gate or saturation)
    gap: bool  # samples were lost just before this one
    ringing: bool = False  # after an impact: gyro not integrated, rate held near 0 (rebound)
    # a door's track is lost: "beyond_frame", "beyond_range" (past LEAF_RANGE_DEG) or "unknown"
    # (its uncertainty spans the leaf's whole range); "" while tracked
    lost: str = ""


class AngleEstimator:
    def __init__(self, kind: Kind, radius_m: float, noise: SensorNoise, estimator: str = "product",
                 acc_fs_g: float = 16.0, gyro_fs_dps: float = 2000.0,
                 p_false: float = DEFAULT_P_FALSE) -> None:
        if kind not in ("door", "window"):
            raise EstimatorConfigError(f"kind must be 'door' or 'window', not {kind!r}")
        if estimator not in ESTIMATORS:
            raise EstimatorConfigError(f"estimator must be one of {ESTIMATORS}, not {estimator!r}")
        if not (isinstance(radius_m, int | float) and 0.05 <= radius_m <= 5.0):
            raise EstimatorConfigError(f"radius {radius_m!r} m is not a leaf radius (0.05-5 m)")
        self.hinge = hinge_from_gravity(noise.rest)
        if (kind == "door") != (self.hinge == "vertical"):
            raise EstimatorConfigError(
                f"kind {kind!r} but the rest gravity {tuple(round(v, 3) for v in noise.rest)} g says "
                f"the hinge is {self.hinge}: check --kind and the axis map"
            )
        self.kind, self.radius_m, self.noise, self.mode = kind, float(radius_m), noise, estimator
        self._acc_limit = SATURATION_FRACTION * acc_fs_g
        self._gyro_limit = SATURATION_FRACTION * gyro_fs_dps
        self._gz_offset = noise.gyro_offset[2]
        self._gap_dt = GAP_PERIODS / noise.odr_hz
        self._period = 1.0 / noise.odr_hz
        self._moved_dps = moved_rate_dps(noise)
        self._last_t: float | None = None
        self._last_gz = 0.0
        self._last_f: tuple[float, float] | None = None
        self._last_step = (0.0, 0.0)  # previous x-y specific-force step, when beyond the bound
        self._ring_until = -math.inf
        self._acc_blocked = False
        self._was_still = False
        self._rest_t0 = math.inf  # a door's rest mean: when it began, its accelerometer sums so far
        self._rest_sum = np.zeros(2)
        self._rest_sq = np.zeros(2)
        self._rest_n = 0
        self._rest_theta = 0.0  # the angle where the pooled rest is
        self._rest_due = True  # the leaf turned since the last rest mean: a new one has information
        self._anchor_theta = 0.0  # angle and variance at the last rest mean
        self._anchor_var = 0.0
        self._rest_recent: deque[np.ndarray] = deque()
        self._rebound_sd = 0.0
        # A rest's samples are applied a block at a time (`_flush_rest`): count, span, sums
        self._blk_n = 0
        self._blk_dt = 0.0
        self._blk_gz = 0.0
        if estimator == "product":
            self._init_product(p_false)
        else:
            self._init_thesis(p_false)

    # -- construction ------------------------------------------------------------------------
    def _init_product(self, p_false: float) -> None:
        n = self.noise
        rest_xy = (n.rest[0], n.rest[1])
        door = self.kind == "door"
        tilt_sd = _uniform_sd(math.sin(HINGE_TILT_TOL_RAD))
        if door:
            # A door's rest x-y is offsets and misalignment, which do not turn; o is their drift since
            # the calibration. The hinge tilt's turning part enters as accelerometer variance.
            o_mean, o_sd = rest_xy, tilt_sd
        else:
            # A window's turning part is gravity itself; o is the zero-g offset (datasheet ±40 mg).
            o_mean, o_sd = (0.0, 0.0), _uniform_sd(ACC_OFFSET_TOL_G)
        prior = Prior(
            theta_sd=math.radians(FRAME_SD_DEG),
            bias_sd=math.radians(math.sqrt(n.gyro_offset_var[2])),
            k_sd=_uniform_sd(GYRO_SCALE_TOL),
            o_mean=o_mean,
            o_sd=(math.sqrt(o_sd**2 + n.rest_var[0]), math.sqrt(o_sd**2 + n.rest_var[1])),
            s_r_sd=math.hypot(_uniform_sd(RADIUS_TOL_M / self.radius_m), _uniform_sd(ACC_SCALE_TOL)),
            s_x_sd=math.sqrt(2.0) * _uniform_sd(ACC_SCALE_TOL),
            # the skew couples only the tiny tangential term on a door: unobservable, held at 0
            mu_sd=math.sqrt(2.0) * _uniform_sd(ACC_MISALIGN_TOL_RAD),
            # an in-plane rotation beta of the board acts as a lever arm -beta r (R(-beta) p)
            d_sd=math.sqrt(_uniform_sd(LEVER_ARM_TOL_M) ** 2
                           + (self.radius_m * _uniform_sd(math.sin(MOUNT_ROT_TOL_RAD))) ** 2
                           + (self.radius_m * _uniform_sd(math.sin(ACC_MISALIGN_TOL_RAD))) ** 2),
        )
        self.detector = StillnessDetector(n, p_false=p_false)
        self.ekf = HingeEKF(
            self.radius_m, rest_xy, (n.acc_var[0], n.acc_var[1]), n.gyro_var[2] * DEG**2, prior,
            ProcessNoise.physical(), chi2_threshold(1, GATE_P), chi2_threshold(1, GATE_P),
            KIN_MODEL_SD if door else KIN_MODEL_SD_WINDOW,
            rotating=True,
            # The filter runs at the gyro's delayed time t - tau_g (the gyro then measures omega
            # itself, the accelerometer the state tau_a - tau_g earlier still) and its output is
            # carried forward by tau_g. Modelled as gyro = omega - tau_g alpha instead, a push from
            # rest (omega = alpha dt/2 under the constant-jerk step) is seen by the gyro through
            # (dt/2 - tau_g) alpha, nearly 0 at 52 Hz (dt/2 = 10, tau_g = 9 ms): a 1 dps reading
            # then made alpha 16 rad/s² and omega 10 dps on the first sample of a push.
            tau_gyro=0.0, tau_acc=acc_delay_s(n.odr_hz) - gyro_delay_s(n.odr_hz), acc_informs_angle=True,
            kinematic_ratio=KINEMATIC_RATIO if door else math.inf,
        )
        self._motion_var = ACC_MOTION_SD_G**2
        # A rest's accelerometer mean gains on its noise (var/n) until the offsets' random walk
        # (q_o t) catches up: var/(ODR t) = q_o t at t = sqrt(var / (ODR q_o)), ~2-3 s.
        self._rest_recent = deque(maxlen=self.detector.n)
        self._rest_average_s = math.sqrt(max(n.acc_var[0], n.acc_var[1]) / (n.odr_hz * self.ekf.q.offset))
        self._turn_gate = chi2_threshold(1, GATE_P)
        self._range_k = math.sqrt(self._turn_gate)  # the GATE_P interval, in standard deviations
        self._lead_s = gyro_delay_s(n.odr_hz)  # output = state carried forward by the gyro's delay
        # what two still samples differ by at most (chi-square, 2 dof, at the gate's probability)
        self._acc_step_noise = math.sqrt(2.0 * max(n.acc_var[0], n.acc_var[1]) * chi2_threshold(2, GATE_P))
        self._rest_xy_norm = math.hypot(n.rest[0], n.rest[1])
        self._acc_sd = math.sqrt(max(n.acc_var[0], n.acc_var[1]))
        # A turning leaf's rate stands out of the gyro's noise (chi-square, 1 dof, at the gate's
        # probability): below it the filter's omega and alpha are the noise the jerk model follows.
        self._turning_rate = math.sqrt(self._turn_gate * n.gyro_var[2]) * DEG
        # ZUPT resolution: what the detector cannot tell from zero over its window.
        self._zupt_omega_sd = math.sqrt(n.gyro_var[2] / self.detector.n) * DEG
        self._zupt_alpha_sd = math.sqrt(n.acc_var[0] / self.detector.n) * G0 / self.radius_m

    def _init_thesis(self, p_false: float) -> None:
        n = self.noise
        self.drift = ThesisDriftStage(n, p_false)
        r_diag = np.array([n.acc_var[0] * G0**2, n.acc_var[1] * G0**2, n.gyro_var[2] * DEG**2])
        if self.kind == "door":
            self.thesis = ThesisDoorFilter(self.radius_m, r_diag)
            self._acc_offset = np.array([n.rest[0], n.rest[1]])
        else:
            sign = 1.0 if self.hinge == "top" else -1.0
            self.thesis = ThesisWindowFilter(self.radius_m, r_diag, sign)
            # §5.4: subtract what gravity explains at rest, the remainder is the offset.
            self._acc_offset = np.array([n.rest[0], n.rest[1] - sign])

    # -- per sample ----------------------------------------------------------------------------
    def update(self, ts: TimedSample) -> AngleEstimate:
        s = ts.sample
        dt = 0.0 if self._last_t is None else ts.t_s - self._last_t
        if dt < 0:
            raise ValueError(f"sample n={ts.n} goes back in time ({dt:.6f} s): time base not monotonic")
        self._last_t = ts.t_s
        gap = dt > self._gap_dt
        acc_sat = max(abs(s.ax), abs(s.ay), abs(s.az)) >= self._acc_limit
        gyro_sat = max(abs(s.gx), abs(s.gy), abs(s.gz)) >= self._gyro_limit
        gz = s.gz - self._gz_offset
        acc = np.array([s.ax, s.ay, s.az])
        if self.mode == "product":
            return self._update_product(ts, dt, gz, acc, acc_sat, gyro_sat, gap)
        return self._update_thesis(ts, dt, gz, acc, gap, acc_sat or gyro_sat)

    def _update_product(self, ts: TimedSample, dt: float, gz: float, acc: np.ndarray, acc_sat: bool,
                        gyro_sat: bool, gap: bool) -> AngleEstimate:
        ekf = self.ekf
        if gap:
            self.detector.reset()
            if self._bridges(gz):
                self._bridge(dt - self._period)
                dt = self._period
        jolt = dt > 0 and not gap and (abs(gz - self._last_gz) > 2.0 * ALPHA_HUMAN_DPS2 * dt
                                       or self._acc_jolt(acc, dt))
        self._last_gz = gz
        self._last_f = (float(acc[0]), float(acc[1]))
        if acc_sat or gyro_sat or jolt:
            if ts.t_s > self._ring_until:  # a new impact: the leaf stops, rebounding at most at
                self._rebound_sd = max(RESTITUTION_MAX * abs(ekf.x[OM]), math.radians(2.0))
                ekf.stop(self._rebound_sd, math.radians(ALPHA_HUMAN_DPS2))  # half its impact speed
            # The leaf's modes ring far longer than the gyro is held (a 12 Hz torsion mode at 2 %
            # damping decays e-fold in 0.66 s; from ~1 g to the 0.5 mg noise takes ~5 s), and the
            # gyro aliases their surface rotation as small alternating rates the rigid-body model
            # takes for alpha: the calibration states learn again only from a swing that starts
            # from rest (seed 3002: k went from +0.05 % to -0.66 % in 0.4 s after a latching).
            ekf.learn_calibration = False
            self._ring_until = ts.t_s + RING_HOLD_S
        ringing = ts.t_s <= self._ring_until
        still = self.detector.update(acc, gz, ekf.x[BG] / DEG, ekf.P[BG, BG] / DEG**2)
        still = still and not (acc_sat or gyro_sat or ringing)
        quiet = self.detector.acc_quiet
        # A door's still sample after a still one joins the rest's block. Not a window's: its
        # gravity at rest is an angle measurement, and one update per block from the mean taught
        # k far less than the per-sample updates did (2 % scale: learned 0.8 % instead of 2.3 %).
        block = still and self._was_still and dt > 0 and self.kind == "door"
        if not block:
            self._flush_rest()
        if self.kind == "door":
            self._rest_average(ts.t_s, acc, still)
        if block:
            if quiet:
                self._acc_blocked = False
            self._blk_n += 1
            self._blk_dt += dt
            self._blk_gz += gz
            # At rest nothing the filter tracks moves faster than the stillness window resolves:
            # a window's still samples are applied as one (docs/performance.md: most of a door's
            # samples are at rest, and their per-sample steps were most of a worker's CPU).
            if self._blk_n >= self.detector.n:
                self._flush_rest()
        elif ringing:
            self._acc_blocked = True
            # The samples alias the leaf's vibration: integrate nothing, hold the rigid rate near 0.
            ekf.step(dt, None, None)
            ekf.zero_velocity(self._rebound_sd, math.radians(ALPHA_HUMAN_DPS2))
        else:
            # A still door's accelerometer says nothing about its angle that an offset drifting with
            # temperature could not mimic (the hinge tilt's lever is a few mg per radian): it is used
            # while the door moves. A window's gravity is an angle measurement at rest too.
            # On a door "not still" is not enough: a false alarm of the detector (1e-3 per test
            # and sample, every few seconds at 52 Hz) would admit the accelerometer at rest, and
            # each time its residual (offsets drifting with temperature against the turning tilt
            # of a few mg) pulled the angle a little the same way: 2 deg over a 10-minute hold.
            # The door's accelerometer is used while the leaf's motion shows in it, the
            # kinematic terms r·alpha, r·omega² above one standard deviation of its noise; at
            # rest only its mean over the rest's first seconds is used (`_rest_average`).
            use_acc = not acc_sat and (self.kind == "window" or (not still and self._motion_shows()))
            # After an impact or an accelerometer outlier the leaf's modes shake its normal axis
            # for a second or two: the accelerometer stays out until its window is quiet again
            # (variance within its noise). A window's quiet accelerometer is believed even against
            # the state (gravity is the angle: then the state is what is wrong); a door's carries
            # only the tilt's weak angle information and stays gated.
            if quiet or (self._acc_blocked and self._probe_agrees()):
                self._acc_blocked = False
            force = quiet and self.kind == "window"
            mode = "force" if force else ("probe" if self._acc_blocked else "gate")
            ekf.motion_var = 0.0 if self._was_still else self._motion_var
            ekf.step(dt, gz * DEG, (acc[0], acc[1]) if use_acc else None, mode, at_rest=self._was_still)
        self._was_still = still
        if still and not block:
            ekf.learn_calibration = True
            self._rest_constraints()
        # theta(t) = theta(t - tau_g) + tau_g omega (the rate is reported as the gyro saw it)
        lead = 0.0 if still or ringing else self._lead_s
        p = ekf.P
        var = float(p[TH, TH] + 2.0 * lead * p[TH, OM] + lead * lead * p[OM, OM])
        return AngleEstimate(
            int(ts.sample.t_us), float(ts.t_s), float((ekf.x[TH] + lead * ekf.x[OM]) / DEG),
            float(ekf.x[OM] / DEG),
            math.sqrt(max(var, 0.0)) / DEG, bool(still), bool(acc_sat or gyro_sat),
            bool(ekf.acc_rejected), bool(gap), bool(ringing), self._lost(),
        )

    def _bridges(self, gz: float) -> bool:
        """A gap between samples on a leaf no one moved: neither the filter's rate before it nor the
        gyro's after it is one a person or a closer turns a leaf at (`moved_rate_dps`). The leaf is
        then taken to be where it was (`_bridge`); a leaf that moved in the gap is the pipeline's
        to re-find (`DoorPipeline._lost_track`)."""
        rate_before = abs(float(self.ekf.x[OM])) / DEG
        rate_after = abs(gz - float(self.ekf.x[BG]) / DEG)
        return max(rate_before, rate_after) <= self._moved_dps

    def _bridge(self, span_s: float) -> None:
        """Across a gap on an unmoved leaf the angle stays and only the calibration states' random
        walks go on. Predicted instead, the jerk model's variance over seconds (q_j dt^5 / 20:
        10^4 deg after 5 s) let the hinge tilt's weak angle information drag the angle tens of
        degrees the next samples (bench/soak.py live, hours 1-2)."""
        self._flush_rest()
        if span_s > 0:
            self.ekf.hold(span_s, self._zupt_omega_sd, self._zupt_alpha_sd)

    def _lost(self) -> str:
        """Why a door's track is lost (`LEAF_RANGE_DEG`), "" while it is not."""
        if self.kind != "door":
            return ""
        theta, sd = float(self.ekf.x[TH]) / DEG, math.sqrt(max(float(self.ekf.P[TH, TH]), 0.0)) / DEG
        k = self._range_k
        if 2.0 * k * sd > LEAF_RANGE_DEG:
            return "unknown"
        if theta < -k * math.hypot(sd, FRAME_SD_DEG):
            return "beyond_frame"
        if theta - k * sd > LEAF_RANGE_DEG:
            return "beyond_range"
        return ""

    def _rest_constraints(self) -> None:
        """After a still sample (or block): zero velocity, the frame stop."""
        ekf = self.ekf
        # A window's ZUPT keeps teaching its calibration (its gravity is the angle at rest; held
        # out, the quick bench's bottom-hinged 60-90 deg openings lost 0.7 deg); a door's does not.
        ekf.zero_velocity(self._zupt_omega_sd, self._zupt_alpha_sd, learn=self.kind == "window")
        # The leaf cannot be beyond its stop: an angle a little below 0 is put on it; one below by
        # more than its uncertainty allows is a lost track (`_lost`), which a clamp would hide.
        theta_sd = math.sqrt(max(float(ekf.P[TH, TH]), 0.0))
        if -self._range_k * math.hypot(theta_sd, math.radians(FRAME_SD_DEG)) <= ekf.x[TH] < 0.0:
            ekf.set_angle(0.0, math.radians(FRAME_SD_DEG))
        ekf.symmetrize()

    def _flush_rest(self) -> None:
        """Apply a door rest's pending block of still samples (`HingeEKF.rest_block`), then the rest
        constraints once."""
        m = self._blk_n
        if m == 0:
            return
        ekf = self.ekf
        ekf.rest_block(self._blk_dt, self._blk_gz / m * DEG, m)
        self._drop_block()
        self._rest_constraints()

    def _drop_block(self) -> None:
        self._blk_n, self._blk_dt, self._blk_gz = 0, 0.0, 0.0

    def flush(self) -> None:
        """Bring the filter's state up to the last sample (a rest's pending block applied)."""
        if self.mode == "product":
            self._flush_rest()

    def _rest_average(self, t_s: float, acc: np.ndarray, still: bool) -> None:
        """A door's accelerometer over the first `_rest_average_s` of each rest, applied once as its mean.

        Past that the offsets' temperature drift (q_o) would outgrow what averaging gains, and the
        rest is left to the zero-velocity updates (see `HingeEKF.update_rest`). Called before the
        sample's own step, so the mean is applied to the state at rest; a sample is counted once
        a whole stillness window after it has been judged still (the detector's window reaches
        back n samples, so the last ones before a push may already carry its start).

        A rest is one place of the leaf, not one run of still samples: a closed door that air
        pressure shakes on its seals keeps the stillness test flickering, and a mean per run
        counted the same rest's information dozens of times a minute (the soak's calibration
        states and angle wandered). The mean is applied once per rest, at its first interruption
        once it holds a stillness window's worth of samples (shorter interruptions are pooled
        across) or after `_rest_average_s`; the next one waits until the leaf has turned
        significantly against its angle's uncertainty (`_turned`). The mean's variance is the larger of the
        calibrated noise and the samples' own spread (a vibration the noise model does not hold).
        """
        self._rest_recent.append(acc[:2].copy())
        theta = float(self.ekf.x[TH])
        if not self._rest_due and self._turned(self._anchor_theta, self._anchor_var):
            self._rest_due = True
        pooling = math.isfinite(self._rest_t0)
        if pooling and self._turned(self._rest_theta, 0.0):
            self._rest_t0, pooling = math.inf, False  # moved before a window's worth: not this rest's
        enough = self._rest_n >= self.detector.n
        if pooling and (t_s - self._rest_t0 >= self._rest_average_s or (enough and not still)):
            self._apply_rest_mean()
            pooling = False
        if not pooling and still and self._rest_due and self.ekf.learn_calibration:
            self._rest_t0, self._rest_theta, self._rest_n = t_s, theta, 0
            self._rest_sum[:], self._rest_sq[:] = 0.0, 0.0
            self._rest_due = False
            pooling = True
        if pooling and still and len(self._rest_recent) == self._rest_recent.maxlen:
            f = self._rest_recent[0]
            self._rest_sum += f
            self._rest_sq += f * f
            self._rest_n += 1

    def _apply_rest_mean(self) -> None:
        self._flush_rest()
        n = self._rest_n
        self._rest_t0 = math.inf
        if n < self.detector.n:
            self._rest_due = True  # too few still samples: this rest is still to be measured
            return
        mean = self._rest_sum / n
        spread = np.maximum(self._rest_sq / n - mean * mean, 0.0) * n / (n - 1)
        acc_var = self.noise.acc_var
        var = (max(acc_var[0], float(spread[0])) / n, max(acc_var[1], float(spread[1])) / n)
        self.ekf.update_rest(float(mean[0]), float(mean[1]), var)
        self._anchor_theta, self._anchor_var = float(self.ekf.x[TH]), float(self.ekf.P[TH, TH])

    def _turned(self, since: float, since_var: float) -> bool:
        """The angle moved from `since` by more than its uncertainty allows (chi-square, 1 dof, GATE_P)."""
        d = float(self.ekf.x[TH]) - since
        return d * d > self._turn_gate * (float(self.ekf.P[TH, TH]) + since_var)

    def _acc_jolt(self, acc: np.ndarray, dt: float) -> bool:
        """Two x-y specific-force steps in a row beyond a push's bound, opposite ways (JERK_HUMAN)."""
        if self._last_f is None:
            return False
        w = abs(float(self.ekf.x[OM]))
        lever = self.radius_m / G0
        bound = 2.0 * (lever * (JERK_HUMAN + 2.0 * w * math.radians(ALPHA_HUMAN_DPS2))
                       + w * self._rest_xy_norm) * dt + self._acc_step_noise
        sx, sy = float(acc[0]) - self._last_f[0], float(acc[1]) - self._last_f[1]
        big = math.hypot(sx, sy) > bound
        reversal = big and sx * self._last_step[0] + sy * self._last_step[1] < 0.0
        self._last_step = (sx, sy) if big else (0.0, 0.0)
        return reversal

    def _motion_shows(self) -> bool:
        """The leaf turns (its rate is out of the gyro's noise) and its kinematic terms r·alpha,
        r·omega² stand out of the accelerometer's noise.

        Without the rate test, alpha alone passed: the jerk model follows the gyro's noise with an
        alpha of ~0.05 rad/s², four times the 0.5 mg lever (r alpha / g) on a 0.8 m leaf. A closed
        door rattled on its seals by air pressure (stillness flickering) then used 85 % of its
        accelerometer samples, and their residual against offsets drifted with the temperature
        (the tilt's lever, a few mg per radian) pulled the angle 5 deg in a minute (the office-day
        soak, hour 10: the door read 40 deg open while closed for 12 hours).
        """
        x = self.ekf.x
        if abs(float(x[OM])) <= self._turning_rate:
            return False
        lever = self.radius_m / G0
        return lever * math.hypot(float(x[AL]), float(x[OM]) ** 2) > self._acc_sd

    def _probe_agrees(self) -> bool:
        """The last probed accelerometer sample passed the gate on both axes: the ringing is over."""
        return self.ekf.acc_probe_ok

    def _update_thesis(self, ts: TimedSample, dt: float, gz: float, acc: np.ndarray, gap: bool,
                       saturated: bool) -> AngleEstimate:
        omega = self.drift.update(acc, gz, dt) * DEG
        a = (acc[:2] - self._acc_offset) * G0
        self.thesis.step(dt, float(a[0]), float(a[1]), omega)
        return AngleEstimate(
            int(ts.sample.t_us), float(ts.t_s), self.thesis.angle_rad / DEG, self.thesis.rate_rad_s / DEG,
            math.sqrt(max(self.thesis.angle_var, 0.0)) / DEG, bool(self.drift.last_gate >= 1.0),
            bool(saturated), False, bool(gap),
        )

    # -- hooks ---------------------------------------------------------------------------------
    def rezero(self, angle_deg: float = 0.0, sigma_deg: float = REZERO_SD_DEG) -> None:
        """A confirmed latched closing (closing verdict): the leaf is at `angle_deg` within sigma."""
        if not (math.isfinite(angle_deg) and math.isfinite(sigma_deg) and sigma_deg > 0):
            raise ValueError(f"rezero needs a finite angle and positive sigma, not {angle_deg}, {sigma_deg}")
        # The verdict is authoritative (it exists because errors pile up where the filter may be
        # overconfident): the angle is reset to it, not fused, and decorrelated from the rest.
        self.flush()
        if self.mode == "product":
            self.ekf.reset_angle(math.radians(angle_deg), math.radians(sigma_deg))
        else:
            self.thesis.ekf.x[3, 0] = math.radians(angle_deg)
            self.thesis.ekf.P[3, :] = 0.0
            self.thesis.ekf.P[:, 3] = 0.0
            self.thesis.ekf.P[3, 3] = math.radians(sigma_deg) ** 2

    def learned(self) -> tuple[np.ndarray, np.ndarray] | None:
        """What this filter learned of the board (gyro bias, scale, offsets, lever: `HingeEKF.learned`),
        for a fresh filter on the same board (`adopt`); None for the thesis filter."""
        if self.mode != "product":
            return None
        self.flush()
        return self.ekf.learned()

    def adopt(self, learned: tuple[np.ndarray, np.ndarray] | None) -> None:
        """Start from another filter's `learned` states (taken at the same instant) instead of the
        calibration's: the bias has drifted with the temperature since, and a fresh filter on a
        closed door rattled on its seals (never still for long) integrated that drift below the
        frame within a minute (`tests/test_track_lost.py`)."""
        if learned is not None and self.mode == "product":
            self.ekf.adopt(learned)

    @property
    def closed_rest(self) -> tuple[float, float]:
        """A window's leaf-frame x-y specific force at its closed rest (`HingeEKF.u0`)."""
        return float(self.ekf.u0[0]), float(self.ekf.u0[1])

    def measure_frame(self, rest_xy: tuple[float, float], sd_deg: float = FRAME_SD_DEG) -> None:
        """A window's rest measured at its frame becomes its closed reference (§5.4, as a calibration
        made closed), and the angle is 0 there."""
        self.ekf.u0 = np.array(rest_xy, dtype=float)
        self.rezero(0.0, sd_deg)

    @property
    def angle_deg(self) -> float:
        return (self.ekf.x[TH] if self.mode == "product" else self.thesis.angle_rad) / DEG

    def state(self) -> dict[str, Any]:
        """JSON-able filter state for the worker to persist (the stillness window is not kept)."""
        self.flush()
        if self.mode == "product":
            x, p = self.ekf.x, self.ekf.P
            extra: dict[str, Any] = {}
        else:
            x, p = self.thesis.ekf.x.ravel(), self.thesis.ekf.P
            extra = {"bias_dps": self.drift.bias_dps}
        return {"estimator": self.mode, "kind": self.kind, "last_t_s": self._last_t,
                "x": [float(v) for v in x], "P": [[float(v) for v in row] for row in p], **extra}

    def restore(self, state: dict[str, Any]) -> None:
        """Resume from `state()`; raises ValueError naming what does not fit this estimator."""
        if state.get("estimator") != self.mode or state.get("kind") != self.kind:
            raise ValueError(f"state is for {state.get('estimator')}/{state.get('kind')}, "
                             f"not {self.mode}/{self.kind}")
        x = np.asarray(state["x"], dtype=float)
        p = np.asarray(state["P"], dtype=float)
        if self.mode == "product":
            target_x, target_p = self.ekf.x, self.ekf.P
        else:
            target_x, target_p = self.thesis.ekf.x, self.thesis.ekf.P
            self.drift.bias_dps = float(state.get("bias_dps", 0.0))
        if x.size != target_x.size or p.shape != target_p.shape or not np.all(np.isfinite(p)):
            raise ValueError(f"state has x of {x.size} and P of {p.shape}; expected {target_x.size}")
        self._drop_block()  # a pending block is of another state
        target_x[...] = x.reshape(target_x.shape)
        target_p[...] = p
        last = state.get("last_t_s")
        self._last_t = None if last is None else float(last)
