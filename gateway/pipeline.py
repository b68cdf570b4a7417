"""The per-door pipeline: board messages in, angle estimates and events out.

A live worker and `replay` run exactly this. Messages are what the serial link yields
(`TimedSample | Hello | Comment | Reply`, docs/architecture.md); `feed(bytes)` decodes raw board
bytes with the same decoder and time base first. Stages:

1. axis map (site config) to the leaf frame;
2. until a calibration exists, calibrate from the initial rest like the thesis's boards at start-up
   (§5.2): `sensors.calibration.calibrate_stationary` over a sliding window, retried as the data
   grows until the board has been still long enough;
3. `AngleEstimator` per sample; events from the state changes (docs/estimation.md).

A door's hinge is vertical, so gravity does not turn with the leaf and no rest tells its angle
(docs/mounting.md). The estimator's zero is the calibration rest, which is the frame only when the
pipeline saw the board from its power-up (sample numbers from 0) and at rest from its first sample
(§5.2: boards start at rest, closed). A calibration made on a later rest (the stream began
mid-motion or with too short a rest, or was joined late: a worker restarted while the board
streams, a door moving or held open while the gateway starts) is at an unknown angle: no angle is
published until a closing finds the frame (`FrameSearch`); the samples from that rest on are held
and then run through a fresh estimator started at the angle the frame
implies, so the first opening and closing are reported, late but right.

A window's hinge is horizontal: gravity turns with the sash and is an absolute angle reference
(§3.2, eq. 3.12-3.13), so a window never needs to be assumed closed. Its calibration rest is placed
by gravity (`window_rest`): a rest within its error of the sash vertical is the closed frame; any
other is turned back by its gravity angle to give the estimator its closed reference, and a start-up
calibration starts the estimator at that angle. Restarted with a stored calibration, a window waits
for its first rest (`GravityStart`) and starts at the angle between that rest's gravity and the
closed reference.

The closing verdict (a later issue) calls `rezero` after a confirmed latched closing.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from gateway.closing import ClosingModel, ClosingMonitor, default_model
from gateway.closing.detector import (
    APPROACH_MEMORY_S,
    G0,
    IMPACT_FRACTION,
    IMPACT_GAP_M,
    IMPACT_SIGMAS,
    zone_deg,
)
from gateway.closing.swing import MAX_DT_S as SWING_MAX_DT_S
from gateway.closing.swing import SwingIntegrator
from gateway.estimation import (
    AngleEstimate,
    AngleEstimator,
    EstimatorConfigError,
    NoiseModelError,
    SensorNoise,
)
from gateway.estimation.estimator import (
    ACC_MISALIGN_TOL_RAD,
    ACC_OFFSET_TOL_G,
    ACC_SCALE_TOL,
    FRAME_SD_DEG,
    GATE_P,
    HINGE_TILT_TOL_RAD,
    REZERO_SD_DEG,
)
from gateway.estimation.noise import moved_rate_dps
from gateway.estimation.stillness import chi2_threshold
from sensors.calibration import (
    CalibrationDocument,
    CalibrationRefused,
    Correction,
    StationaryCalibration,
    StillnessPolicy,
    calibrate_stationary,
)
from sensors.link import BoardStream
from sensors.mounting import AxisMap
from sensors.recording import validate_header
from sensors.samples import Comment, Hello, TimedSample

log = logging.getLogger(__name__)

CALIBRATION_S = 3.0  # rest needed at start-up (the simulator and real boards start with a few s)
CALIBRATION_RETRY_S = 0.5  # slide the window by this much when the board was not yet still
_DEFAULT_POLICY = StillnessPolicy()
MAX_SEGMENTS = 10  # calibrate_stationary's segment tests: up to 10 segments of >= 10 samples
# Samples held while the frame is searched for: a door held open longer than this is re-anchored on
# a later rest (the swing integral links every rest to the frame just as well), so memory is bounded.
MAX_HELD_S = 600.0
# The board numbers its samples from 0 at power-up. A stream first seen later than this after it
# began joined a board that may have moved meanwhile (a restarted worker, a gateway booting beside a
# streaming board): its first rest is not §5.2's closed start either.
JOINED_AT_BOOT_S = 1.0
# A window's rest reads as closed while its gravity angle lies within this many of its standard
# deviations of 0: the estimator's own outlier gate (1 dof at GATE_P), so a closed sash is taken as
# closed but for once in 1/GATE_P starts.
WINDOW_CLOSED_SIGMAS = math.sqrt(chi2_threshold(1, GATE_P))
BOOT_CLOCK_US = 10_000_000  # the board clock at its first sample: its boot time, a few seconds at most


class PipelineConfigError(ValueError):
    """A door configuration that cannot run (bad kind, radius, axis map)."""


@dataclass(frozen=True, slots=True)
class DoorConfig:
    kind: str
    radius_m: float
    axis_map: AxisMap = field(default_factory=AxisMap)
    estimator: str = "product"
    odr_hz: float | None = None  # nominal, informative only: dt always comes from the board clock

    @classmethod
    def from_header(cls, header: dict[str, Any], **overrides: Any) -> DoorConfig:
        """From a `#door` header; keyword overrides (None = keep) win, like CLI flags."""
        meta = dict(header)
        for key, value in overrides.items():
            if value is not None:
                meta[{"radius": "radius_m"}.get(key, key)] = value
        try:
            validate_header({k: meta[k] for k in ("kind", "radius_m", "odr_hz") if k in meta})
        except ValueError as exc:
            raise PipelineConfigError(str(exc)) from exc
        try:
            axis_map = AxisMap.parse(str(meta.get("axis_map", "+x+y+z")))
        except ValueError as exc:
            raise PipelineConfigError(str(exc)) from exc
        return cls(kind=meta["kind"], radius_m=float(meta["radius_m"]), axis_map=axis_map,
                   estimator=str(meta.get("estimator", "product")), odr_hz=float(meta["odr_hz"]))


@dataclass(frozen=True, slots=True)
class Event:
    name: str
    t_us: int  # of the sample at which the event was decided
    fields: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"event": self.name, "t_us": self.t_us, **self.fields}


@dataclass(frozen=True, slots=True)
class Pending:
    """A sample with no angle yet (angle_deg null): before the calibration existed, or (referencing)
    calibrated on a rest of unknown angle, before a closing found the frame."""

    t_us: int
    referencing: bool = False


Output = AngleEstimate | Event | Pending


def estimate_json(e: AngleEstimate) -> dict[str, Any]:
    out: dict[str, Any] = {
        "t_us": e.t_us, "angle_deg": round(e.angle_deg, 4), "rate_dps": round(e.rate_dps, 3),
        "uncertainty_deg": round(e.uncertainty_deg, 4), "still": e.still,
    }
    for flag in ("saturated", "acc_rejected", "gap"):
        if getattr(e, flag):
            out[flag] = True
    return out


def output_json(o: Output) -> dict[str, Any]:
    if isinstance(o, AngleEstimate):
        return estimate_json(o)
    if isinstance(o, Event):
        return o.to_json()
    if o.referencing:
        return {"t_us": o.t_us, "angle_deg": None, "referencing": True}
    return {"t_us": o.t_us, "angle_deg": None, "calibrating": True}


def noise_from_calibration(cal: StationaryCalibration, correction: Correction | None = None) -> SensorNoise:
    """The estimator's view of a stationary calibration (board frame).

    With a `Correction` (a stored document's bench and gyro-scale sections applied to every sample)
    the gyro offset is already removed and the rest vector is the corrected one.
    """
    rest = tuple(cal.gravity_g.value)
    offset = tuple(cal.gyro_offset_dps.value)
    if correction is not None:
        rest = tuple(float(v) for v in correction.gravity_g)
        offset = (0.0, 0.0, 0.0)
    return SensorNoise(
        acc_var=tuple(cal.acc_variance_g2.value), gyro_var=tuple(cal.gyro_variance_dps2.value),
        gyro_offset=offset, gyro_offset_var=tuple(se * se for se in cal.gyro_offset_dps.se),
        rest=rest, rest_var=tuple(se * se for se in cal.gravity_g.se), odr_hz=cal.odr_hz,
    )


def _uniform_sd(tol: float) -> float:
    return tol / math.sqrt(3.0)


def _wrap_deg(a: float) -> float:
    """An angle in (-180, 180]."""
    a = math.fmod(a + 180.0, 360.0)
    return a + 180.0 if a <= 0.0 else a - 180.0


def gravity_angle_deg(f_xy: tuple[float, float], ref_xy: tuple[float, float]) -> float:
    """The leaf angle that turns the closed rest `ref_xy` into the rest `f_xy` (leaf frame).

    At rest f = Rz(theta)ᵀ u0 (docs/mounting.md): f's direction is u0's turned by -theta, for both
    hinge types (bottom-hung u0 = (0, -1): f = (-sin, -cos); top-hung u0 = (0, 1): f = (sin, cos)).
    """
    return _wrap_deg(math.degrees(math.atan2(ref_xy[1], ref_xy[0]) - math.atan2(f_xy[1], f_xy[0])))


def _offset_sd_g(noise: SensorNoise) -> tuple[float, float]:
    """Per axis: the zero-g offset (the estimator's window prior, datasheet ±40 mg) and the rest's SE."""
    o = _uniform_sd(ACC_OFFSET_TOL_G)
    return (math.sqrt(o * o + noise.rest_var[0]), math.sqrt(o * o + noise.rest_var[1]))


def absolute_window_sd_deg(noise: SensorNoise, f_xy: tuple[float, float], angle_deg: float) -> float:
    """Standard deviation of a window's angle read from one rest against the sash vertical.

    The error is what turns the rest vector within the leaf plane (x-y): the zero-g offsets' part
    across it (per axis uniform ±40 mg; across the vector at theta: x by cos, y by sin), the
    accelerometer's axis misalignment (±2°), the frame out of plumb (±0.5°, as a door's hinge) and
    the x/y scale mismatch (±2 % per axis, d atan2 = s_x sin cos). The same tolerances as the
    estimator's priors (gateway/estimation/estimator.py).
    """
    n = math.hypot(*f_xy)
    th = math.radians(angle_deg)
    sox, soy = _offset_sd_g(noise)
    var = (sox * math.cos(th)) ** 2 / n**2 + (soy * math.sin(th)) ** 2 / n**2
    var += _uniform_sd(ACC_MISALIGN_TOL_RAD) ** 2 + _uniform_sd(HINGE_TILT_TOL_RAD) ** 2
    var += (math.sqrt(2.0) * _uniform_sd(ACC_SCALE_TOL) * math.sin(th) * math.cos(th)) ** 2
    return math.degrees(math.sqrt(var))


def relative_window_sd_deg(noise: SensorNoise, f_xy: tuple[float, float], angle_deg: float,
                           samples: int) -> float:
    """Standard deviation of a window's angle read from a rest against its measured closed rest u0.

    At theta the unknown offsets o leave f - Rz(theta)ᵀ u0 = (I - Rz(theta)ᵀ) o, of size
    2 sin(theta/2) |o|: nothing at the frame, the offsets' whole prior at 60°. The x/y scale mismatch
    and skew (the estimator's s_x, mu priors) turn the vector by s_x sin cos and mu sin²; the two
    rests' means add their noise.
    """
    n = math.hypot(*f_xy)
    th = math.radians(angle_deg)
    so = max(_offset_sd_g(noise))
    var = (2.0 * math.sin(0.5 * th) * so / n) ** 2
    var += (math.sqrt(2.0) * _uniform_sd(ACC_SCALE_TOL) * math.sin(th) * math.cos(th)) ** 2
    var += (math.sqrt(2.0) * _uniform_sd(ACC_MISALIGN_TOL_RAD) * math.sin(th) ** 2) ** 2
    var += (max(noise.acc_var[0], noise.acc_var[1]) / max(samples, 1) + max(noise.rest_var)) / n**2
    return max(math.degrees(math.sqrt(var)), FRAME_SD_DEG)


@dataclass(frozen=True, slots=True)
class WindowRest:
    """Where a window's calibration rest is: its closed reference, angle and that angle's error."""

    closed_rest: tuple[float, float, float]  # the rest turned back to the sash vertical (leaf frame)
    angle_deg: float  # of the calibration rest; 0 when it is the frame
    sd_deg: float  # 0 when the rest is taken as the frame (its own measurement is the reference)
    hinge: str


def window_rest(noise: SensorNoise) -> WindowRest:
    """Place a window's calibration rest by its gravity (leaf frame; docs/mounting.md).

    Closed, the sash hangs vertical: gravity lies along y (bottom-hung: -y, top-hung: +y) and the
    angle is the turn of the rest from there (`gravity_angle_deg`). The two hinge types read any rest
    at angles 180° apart, so exactly one of them puts the rest in [-m, 180 - m), m = the closed gate
    below: a sash cannot rest beyond its frame by more than the reading's error. Near 90° the y
    gravity vanishes but x still tells (bottom-hung opens to -x, top-hung to +x); near the frame a
    small x offset cannot make a closed sash read as one opened by 180°.
    A rest within `WINDOW_CLOSED_SIGMAS` of closed is the frame: its own measurement (offsets
    included) is then the estimator's exact closed reference, as in §5.4. Farther, the rest is
    turned back by its angle, and that angle's error (`absolute_window_sd_deg`) goes with it.
    """
    fx, fy, fz = noise.rest
    n = math.hypot(fx, fy)
    margin = WINDOW_CLOSED_SIGMAS * absolute_window_sd_deg(noise, (fx, fy), 0.0)
    hinge, angle = "bottom", gravity_angle_deg((fx, fy), (0.0, -n))
    if not -margin <= angle < 180.0 - margin:
        hinge, angle = "top", _wrap_deg(angle + 180.0)
    sd = absolute_window_sd_deg(noise, (fx, fy), angle)
    if abs(angle) <= WINDOW_CLOSED_SIGMAS * sd:
        return WindowRest(noise.rest, 0.0, 0.0, hinge)
    c, s = math.cos(math.radians(angle)), math.sin(math.radians(angle))
    # f = Rz(theta)ᵀ u0, so u0 = Rz(theta) f
    return WindowRest((c * fx - s * fy, s * fx + c * fy, fz), angle, sd, hinge)


class GravityStart:
    """A window restarted with a stored calibration: its first rest's gravity gives the angle.

    The estimator's stillness detector judges its last `n` samples still; their mean specific force
    against the closed reference is the angle (`gravity_angle_deg`) and `relative_window_sd_deg` its
    error against that reference (the reference's own, `WindowRest.sd_deg`, the pipeline adds). A
    sash at its restrictor catch rings after the stop (the estimator's ringing: never still), so the
    rest is the settled sash.
    """

    def __init__(self, noise: SensorNoise, rest: WindowRest, n: int) -> None:
        self.noise, self.rest, self.n = noise, rest, n
        self._xy: list[tuple[float, float]] = []

    def update(self, ts: TimedSample, e: AngleEstimate) -> tuple[float, float] | None:
        """(angle, sd) once the last n samples are a rest, else None."""
        self._xy.append((ts.sample.ax, ts.sample.ay))
        if len(self._xy) > self.n:
            self._xy.pop(0)
        if not (e.still and not e.ringing and len(self._xy) == self.n):
            return None
        f = (sum(v[0] for v in self._xy) / self.n, sum(v[1] for v in self._xy) / self.n)
        ref = (self.rest.closed_rest[0], self.rest.closed_rest[1])
        raw = gravity_angle_deg(f, ref)
        sd = relative_window_sd_deg(self.noise, f, raw, self.n)  # the reference's own: the pipeline's
        if raw < 0.0:  # beyond the frame by the reading's error: at the frame
            return 0.0, math.hypot(sd, raw)
        return raw, sd


class FrameSearch:
    """Finds the frame for a calibration made at a rest of unknown angle (a door's rest shows none).

    The leaf's turn since that rest is the gyro's swing integral (`SwingIntegrator`, the closing
    verdict's). A closing shows where the frame is: an approach (rate toward the frame beyond the
    closing detector's `approach_dps`, within `APPROACH_MEMORY_S` of the impact), an impact (the
    estimator's ringing, or the closing detector's collision step of the leaf-normal force: above
    its noise and a tenth of stopping the approach within a sample, as at 26 Hz and below the
    chip's filter smears the gyro's stop), then the first rest, which must be the most closed place
    the leaf has been since the calibration (within the strike's reach and 4 sigmas of the swing): a
    leaf cannot rest beyond its frame, and a blow that stops it part-way (a foot) leaves it where it
    was before.
    That rest is the frame (latched) or a bolt on the strike's lip (ajar), so the angle found
    carries the strike's reach as its uncertainty.
    """

    def __init__(self, noise: SensorNoise, radius_m: float) -> None:
        self.swing = SwingIntegrator(noise)
        self.approach_dps = moved_rate_dps(noise)
        self.reach_deg = zone_deg(IMPACT_GAP_M, radius_m)
        self.radius_m = radius_m
        self.impact_step_g = IMPACT_SIGMAS * math.sqrt(2.0 * noise.acc_var[0])
        self._prev: tuple[float, float, float] | None = None  # t_s, a_x, rate of the last sample
        self._min_deg = 0.0  # most closed swing angle seen outside impacts
        self._approach_t = -math.inf
        self._hit = False  # an impact after an approach, awaiting the rest
        self._was_ringing = False

    def update(self, ts: TimedSample, e: AngleEstimate) -> float | None:
        """The swing angle of the frame's rest once a closing showed it, else None."""
        phi = self.swing.update(ts, e)
        found: float | None = None
        approaching = e.t_s - self._approach_t <= APPROACH_MEMORY_S
        if self._prev is not None and approaching:
            t0, a0, rate0 = self._prev
            dt = max(e.t_s - t0, 1e-6)
            v = self.radius_m * math.radians(max(-rate0, 0.0))
            step = ts.sample.ax - a0
            if step > self.impact_step_g and step > IMPACT_FRACTION * v / dt / G0:
                self._hit = True
        self._prev = (e.t_s, ts.sample.ax, e.rate_dps)
        if e.ringing:
            if not self._was_ringing and approaching:
                self._hit = True
        else:
            if e.rate_dps < -self.approach_dps:
                self._approach_t = e.t_s
            self._min_deg = min(self._min_deg, phi)
            if self._hit and e.still:
                self._hit = False
                if phi <= self._min_deg + self.tolerance_deg:
                    found = phi
        self._was_ringing = e.ringing
        return found

    @property
    def tolerance_deg(self) -> float:
        return self.reach_deg + 4.0 * self.swing.sd_deg

    @property
    def frame_sd_deg(self) -> float:
        """RMS error of taking the rest for the frame: uniform on [0, reach] about 0, and the swing's."""
        return math.hypot(self.reach_deg / math.sqrt(3.0), self.swing.sd_deg)


class DoorPipeline:
    """One door: messages in order -> outputs in order."""

    def __init__(self, config: DoorConfig,
                 calibration: CalibrationDocument | StationaryCalibration | None = None,
                 calibration_s: float = CALIBRATION_S, closing_model: ClosingModel | None = None,
                 at_frame: bool = True) -> None:
        """`calibration`: a stored document (its stationary section is required; bench and gyro-scale
        sections correct every sample) or a bare stationary result; None calibrates from the initial
        rest. `closing_model`: the door's latched/ajar model (docs/closing.md); None = the default.
        `at_frame`: with a calibration, whether the leaf is known to be at its frame at the first
        sample (a door last seen latched and at rest); False searches for the frame first, as after
        a late start-up calibration. Doors only: a window's gravity places it (`GravityStart`)."""
        self.config = config
        self._closing_model = closing_model
        self.closing: ClosingMonitor | None = None  # doors only: one latched/ajar verdict per closing
        self._correction: Correction | None = None
        self.hello: Hello | None = None
        self.estimator: AngleEstimator | None = None
        self.calibration: StationaryCalibration | None = None
        self._calibration_s = calibration_s
        self._pending: list[TimedSample | Event] = []  # awaiting the start-up calibration, in order
        self._first_t: float = 0.0
        self._next_attempt_s = calibration_s
        self._refused = False  # a start-up window was refused: the rest found later is not the start
        self._joined_late = False  # the first sample seen was not near the board's first
        self._search: FrameSearch | None = None  # calibrated at a rest of unknown angle (doors)
        self._gravity: GravityStart | None = None  # a window with a stored calibration, before its rest
        self.window_rest: WindowRest | None = None  # where a window's calibration rest is
        # a window whose closed reference was turned back from an open rest: its first rest at the
        # frame is measured and becomes the reference (the last n leaf-frame x-y samples)
        self._frame_unmeasured = False
        self._recent_xy: deque[tuple[float, float]] = deque()
        # since the anchor rest, with the events among them, replayed once the frame is found
        self._held: list[TimedSample | Event] = []
        self._anchor_deg = 0.0  # the search's swing angle at _held[0]
        self._anchor_learned: tuple[np.ndarray, np.ndarray] | None = None  # the estimator's, at _held[0]
        # the start-up `calibrated` event, at once: in the output stream it waits with the held samples
        self.calibrated_event: Event | None = None
        self.config_conflict: str | None = None  # why the board cannot run with this config
        self._stream: BoardStream | None = None
        self._was_still = False
        self._in_impact = False
        self._prev_t = 0.0
        self._estimated = 0
        self.samples = 0
        if isinstance(calibration, CalibrationDocument):
            if calibration.stationary is None:
                raise PipelineConfigError(
                    f"calibration of board {calibration.board_id!r} has no stationary section "
                    f"(has: {', '.join(calibration.sections) or 'nothing'})"
                )
            self.hello = calibration.hello
            if calibration.bench is not None or calibration.gyro_scale:
                self._correction = Correction(calibration)
            self._start(calibration.stationary, None, at_frame=at_frame, placed=False)
        elif calibration is not None:
            self._start(calibration, None, at_frame=at_frame, placed=False)

    # -- input ---------------------------------------------------------------------------------
    def feed(self, data: bytes) -> list[Output]:
        """Raw board bytes (a recording body, or a port read) through the same decoder and time base
        as the live serial link (`sensors.link.BoardStream`)."""
        if self._stream is None:
            self._stream = BoardStream()
        out: list[Output] = []
        for msg in self._stream.feed(data):
            out.extend(self.process(msg))
        return out

    def process(self, msg: object) -> list[Output]:
        """One message as the serial link yields it."""
        if isinstance(msg, TimedSample):
            return self._sample(msg)
        if isinstance(msg, Hello):
            self.hello = msg
            return []
        if isinstance(msg, Comment):
            return []
        return []  # host-command replies carry nothing for the angle

    def process_all(self, msgs: Iterable[object]) -> list[Output]:
        out: list[Output] = []
        for m in msgs:
            out.extend(self.process(m))
        return out

    # -- calibration ---------------------------------------------------------------------------
    def _start(self, cal: StationaryCalibration, t_us: int | None, *, at_frame: bool = True,
               placed: bool = True) -> list[Output]:
        """A fresh estimator from `cal`. `t_us`: the sample a start-up calibration was decided at
        (None: a given one). `placed`: a window's angle is set by the caller (False: a given
        calibration's window waits for its first rest, `GravityStart`)."""
        noise = noise_from_calibration(cal, self._correction).to_leaf(self.config.axis_map)
        measured = noise
        wrest: WindowRest | None = None
        if self.config.kind == "window" and abs(noise.rest[2]) < math.hypot(noise.rest[0], noise.rest[1]):
            # §3.2: gravity places the rest; the estimator gets the closed reference (its u0)
            wrest = window_rest(noise)
            noise = replace(noise, rest=wrest.closed_rest)
        self.window_rest = wrest
        # The estimator takes its closed reference as exact; one turned back from an open rest is
        # off by that rest's gravity-angle error, a constant between its angle and the sash's: added
        # to every published uncertainty until the frame is measured (`_measure_frame`).
        self._reference_sd = wrest.sd_deg if wrest is not None and wrest.angle_deg else 0.0
        self._frame_unmeasured = self._reference_sd > 0.0
        hello = self.hello
        old = self.closing
        self.estimator = AngleEstimator(
            self.config.kind, self.config.radius_m, noise, self.config.estimator,
            acc_fs_g=hello.acc_fs_g if hello else 16.0, gyro_fs_dps=hello.gyro_fs_dps if hello else 2000.0,
        )
        self.calibration = cal
        self._estimated = 0  # samples this estimator has taken (a gap needs one before it to judge)
        if self.estimator.mode == "product":
            self._recent_xy = deque(maxlen=self.estimator.detector.n)
        if self.config.kind == "door":
            self.closing = ClosingMonitor(self._closing_model or default_model(), self.config.radius_m, noise)
            if old is not None:  # what the worker set on the monitor it had (model, kept decisions)
                self.closing.model, self.closing.keep_decisions = old.model, old.keep_decisions
        if not at_frame and self.config.kind == "door":
            self._search = FrameSearch(noise, self.config.radius_m)
        if wrest is not None and t_us is not None and wrest.angle_deg:
            # a start-up calibration rest is where the sash is now: start at its gravity angle
            # relative to the reference built from this very rest the angle is exact; the
            # reference's own error is `_reference_sd`
            self.estimator.rezero(wrest.angle_deg, FRAME_SD_DEG)
        elif wrest is not None and not placed:
            # a given calibration: the sash may be anywhere; its first rest says where
            self._gravity = GravityStart(noise, wrest, self.estimator.detector.n
                                         if self.estimator.mode == "product" else 1)
        if t_us is None:
            return []
        fields: dict[str, Any] = {
            "samples": cal.samples, "duration_s": round(cal.duration_s, 3), "odr_hz": round(cal.odr_hz, 3),
            "hinge": self.estimator.hinge, "gyro_offset_dps": [round(v, 4) for v in noise.gyro_offset],
            "rest_g": [round(v, 5) for v in measured.rest],
            "at_frame": self._search is None and (wrest is None or not wrest.angle_deg),
        }
        if wrest is not None:
            fields["angle_at_start_deg"] = round(wrest.angle_deg, 3)
            fields["uncertainty_deg"] = round(max(wrest.sd_deg, FRAME_SD_DEG) if wrest.angle_deg
                                              else FRAME_SD_DEG, 3)
        self.calibrated_event = Event("calibrated", t_us, fields)
        return [self.calibrated_event]

    def _try_calibrate(self, ts: TimedSample) -> list[Output]:
        """Buffer until a window at rest calibrates; lines leave in time order (Pending, events)."""
        self._pending.append(ts)
        if ts.t_s - self._first_t < self._next_attempt_s:
            return []
        cut = ts.t_s - self._calibration_s
        window = [p for p in self._pending if isinstance(p, TimedSample) and p.t_s >= cut]
        per_segment = _DEFAULT_POLICY.min_samples_per_segment
        segments = max(3, min(MAX_SEGMENTS, len(window) // per_segment))
        policy = StillnessPolicy(min_duration_s=0.9 * self._calibration_s, segments=segments)
        # Pending samples are in the leaf frame; a calibration is always kept in the board frame
        # (like a stored document), so _start() maps it to the leaf frame exactly once.
        to_board = self.config.axis_map.inverse()
        board_window = window if to_board.is_identity else [
            TimedSample(to_board.apply(p.sample), p.t_s, p.n) for p in window]
        try:
            cal = calibrate_stationary(board_window, hello=self.hello, policy=policy)
            # Only a rest that began with the stream is the start of §5.2 (closed); one found after a
            # refused window followed motion (or whatever else was refused) and may be anywhere.
            started = self._start(cal, ts.sample.t_us, at_frame=not (self._refused or self._joined_late))
        except (CalibrationRefused, EstimatorConfigError, NoiseModelError) as exc:
            self._refused = True
            if not isinstance(exc, CalibrationRefused):
                self.config_conflict = str(exc)  # the board contradicts the config: tell the installer
            # Not still yet, or a board that contradicts the door's config (a window's gravity on a
            # "door"): say why and try again later; what lies before the next window leaves now, so
            # the buffer stays bounded.
            self._next_attempt_s = ts.t_s - self._first_t + CALIBRATION_RETRY_S
            self._pending.append(Event("calibration_refused", ts.sample.t_us, {"reason": str(exc)}))
            return self._release(cut + CALIBRATION_RETRY_S)
        out = self._release(window[0].t_s)
        # The window was at rest: run the estimator over it so its samples get angles too (or, at a
        # rest of unknown angle, are held for the replay); the `calibrated` event goes where it was
        # decided, after its last sample.
        step = self._estimate if self._search is None else self._probe
        for p in self._pending[:-1]:
            out.extend(step(p) if isinstance(p, TimedSample) else self._event_out(p))
        for ev in started:
            out.extend(self._event_out(ev))
        out.extend(step(ts))
        self._pending = []
        return out

    def _release(self, before_s: float) -> list[Output]:
        """Pending lines (and buffered events) for the samples older than `before_s`."""
        out: list[Output] = []
        while self._pending:
            p = self._pending[0]
            if isinstance(p, TimedSample):
                if p.t_s >= before_s:
                    break
                out.append(Pending(p.sample.t_us))
            else:
                out.append(p)
            self._pending.pop(0)
        return out

    # -- per sample ----------------------------------------------------------------------------
    def _sample(self, ts: TimedSample) -> list[Output]:
        self.samples += 1
        if self._correction is not None:
            ts = self._correction.timed(ts)
        if not self.config.axis_map.is_identity:
            ts = TimedSample(self.config.axis_map.apply(ts.sample), ts.t_s, ts.n)
        if self.estimator is None:
            if self.samples == 1:
                self._first_t = ts.t_s
                odr = self.hello.odr_hz if self.hello is not None else self.config.odr_hz
                # seq (16 bit) and t_us (32 bit) wrap at different times: both small is the boot
                self._joined_late = (ts.sample.seq > JOINED_AT_BOOT_S * (odr or 0.0)
                                     or ts.sample.t_us > BOOT_CLOCK_US)
            return self._try_calibrate(ts)
        if self._search is not None:
            return self._probe(ts)
        if self._gravity is not None:
            return self._probe_window(ts)
        return self._estimate(ts)

    def _estimate(self, ts: TimedSample) -> list[Output]:
        assert self.estimator is not None
        e = self.estimator.update(ts)
        self._estimated += 1
        if self._frame_unmeasured:
            e = replace(e, uncertainty_deg=math.hypot(e.uncertainty_deg, self._reference_sd))
        out: list[Output] = [e]
        t_us = ts.sample.t_us
        if self._frame_unmeasured:
            out.extend(self._measure_frame(ts, e))
        if e.gap:
            dt = ts.t_s - self._prev_t
            if self._searchable() and self._lost_track(dt):
                return self._search_again(ts, Event("gap", t_us, {"dt_s": round(dt, 4), "referencing": True}))
            out.append(Event("gap", t_us, {"dt_s": round(dt, 4)}))
        if e.lost and self._searchable():
            return self._search_again(ts, Event("track_lost", t_us, {
                "reason": e.lost, "angle_deg": round(e.angle_deg, 3),
                "uncertainty_deg": round(e.uncertainty_deg, 3)}))
        self._prev_t = ts.t_s
        impact = e.ringing
        if impact and not self._in_impact:
            out.append(Event("impact", t_us, {"angle_deg": round(e.angle_deg, 3),
                                              "rate_dps": round(e.rate_dps, 2), "saturated": e.saturated}))
        self._in_impact = impact
        if e.still != self._was_still:
            name = "still" if e.still else "moving"
            out.append(Event(name, t_us, {"angle_deg": round(e.angle_deg, 3),
                                          "uncertainty_deg": round(e.uncertainty_deg, 3)}))
            self._was_still = e.still
        if self.closing is not None:
            for v in self.closing.update(ts, e):
                fields = {k: val for k, val in v.to_json().items() if k not in ("event", "t_us")}
                out.append(Event(v.event, v.t_us, fields))
                if v.latched:
                    out.extend(self.rezero(v.t_us))
        return out

    def _searchable(self) -> bool:
        """A door tracked by the product estimator since a first sample: one that can lose its track
        and search for its frame again."""
        return (self.config.kind == "door" and self._estimated > 1 and self.estimator is not None
                and self.calibration is not None and self.estimator.mode == "product")

    def _lost_track(self, dt: float) -> bool:
        """A door's samples stopped for longer than the swing bridges (`swing.MAX_DT_S`): where the
        leaf is after the gap is unknown, even when it was at rest on both sides. A person opens a
        leaf past the strike's reach and leaves it at rest within a fraction of a second
        (2 sqrt(reach / ALPHA_HUMAN) = 0.1 s), and the live soak's 1-9 s gaps hid whole openings:
        bridged, a door held open at 62 deg read closed for minutes (tests/test_track_lost.py)."""
        return dt > SWING_MAX_DT_S

    def _search_again(self, ts: TimedSample, why: Event) -> list[Output]:
        """The door's track is lost: samples were lost while the leaf moved (`gap` with
        `referencing`), or the estimate left the range a leaf on hinges can be in (`track_lost`,
        `AngleEstimate.lost`). Predicted across a gap the angle came out tens of degrees off with a
        confidence it did not have, the closing detector never again saw the leaf reach its frame
        and no closing was decided after one 3 s USB hiccup (tests/test_closing_gaps.py). As after a
        late start, no angle is published until a closing shows the frame again (`FrameSearch`)."""
        assert self.estimator is not None
        self._search = FrameSearch(self.estimator.noise, self.config.radius_m)
        self._held = []
        self._prev_t = ts.t_s
        self._was_still = False
        self._in_impact = False
        return [Pending(ts.sample.t_us, referencing=True), why]

    # -- at a rest of unknown angle ------------------------------------------------------------
    def _event_out(self, ev: Output) -> list[Output]:
        """An event among samples: held with them while they are (lines stay in time order)."""
        if self.referencing and self._held:
            self._held.append(ev)  # type: ignore[arg-type]
            return []
        return [ev]

    def _probe(self, ts: TimedSample) -> list[Output]:
        """Estimator relative to the calibration rest; samples from a rest on are held (their lines
        come with the replay, so every sample still gets exactly one line, in time order)."""
        assert self.estimator is not None and self._search is not None
        e = self.estimator.update(ts)
        out: list[Output] = []
        if e.gap and self._lost_track(ts.t_s - self._prev_t):
            # The swing integral cannot bridge it: what was held no longer relates to any frame
            # found after it (a leaf opened within the gap made the held rest read 58 deg open).
            out = self._unheld()
            self._search = FrameSearch(self.estimator.noise, self.config.radius_m)
        self._prev_t = ts.t_s
        frame_deg = self._search.update(ts, e)
        if not self._held:
            if not e.still:
                return [*out, Pending(ts.sample.t_us, referencing=True)]
            self._anchor_deg = self._search.swing.angle_deg  # the replay starts on a rest
            self._anchor_learned = self.estimator.learned()
        elif e.still and ts.t_s - self._held[0].t_s > MAX_HELD_S:
            out = self._unheld()
            self._anchor_deg = self._search.swing.angle_deg
            self._anchor_learned = self.estimator.learned()
        self._held.append(ts)
        if frame_deg is not None:
            out.extend(self._referenced(ts, frame_deg))
        return out

    def _unheld(self) -> list[Output]:
        """The held samples' lines leave without an angle (with the events among them), in order."""
        held, self._held = self._held, []
        return [Pending(p.sample.t_us, referencing=True) if isinstance(p, TimedSample) else p for p in held]

    def _referenced(self, ts: TimedSample, frame_deg: float) -> list[Output]:
        """The frame is found: a fresh estimator (and closing monitor) over the held samples, started
        at the angle the frame gives the anchor rest; then on as usual."""
        assert self.calibration is not None and self._search is not None
        search, held = self._search, self._held
        self._search, self._held = None, []
        angle = max(0.0, self._anchor_deg - frame_deg)
        sd = search.frame_sd_deg
        self._start(self.calibration, None)
        assert self.estimator is not None
        self.estimator.adopt(self._anchor_learned)
        self.estimator.rezero(angle, sd)
        if self.closing is not None:
            self.closing.swing.angle_deg = angle
        first = next(p for p in held if isinstance(p, TimedSample))
        out: list[Output] = []
        for p in held[:-1]:
            out.extend(self._replay(p))
        if self._search is None:  # the replay kept the track (else it said why: `track_lost`)
            out.append(Event("referenced", ts.sample.t_us, {
                "angle_at_start_deg": round(angle, 3), "uncertainty_deg": round(sd, 3),
                "held_s": round(ts.t_s - first.t_s, 3),
                "held_samples": sum(isinstance(p, TimedSample) for p in held)}))
        out.extend(self._replay(ts))
        return out

    def _replay(self, p: TimedSample | Event) -> list[Output]:
        """A held sample or event once the frame is found; the search again if the track is lost
        during the replay."""
        if not isinstance(p, TimedSample):
            return self._event_out(p)
        return self._probe(p) if self._search is not None else self._estimate(p)

    # -- a window's closed reference ------------------------------------------------------------
    def _measure_frame(self, ts: TimedSample, e: AngleEstimate) -> list[Output]:
        """A window started from an open rest has a closed reference good to its gravity angle's
        error (`absolute_window_sd_deg`, ~2 deg), which the estimator takes as exact: at the frame it
        would read that error with the noise's confidence. The first rest that both the estimator
        and the sash-vertical reading place at the frame is measured instead and becomes the
        estimator's closed rest (§5.4, as a calibration made closed)."""
        assert self.estimator is not None
        if self.estimator.mode != "product":  # the thesis filter has no closed reference to replace
            return []
        self._recent_xy.append((ts.sample.ax, ts.sample.ay))
        n = self._recent_xy.maxlen or 0
        if not (e.still and not e.ringing and len(self._recent_xy) == n):
            return []
        f = (sum(v[0] for v in self._recent_xy) / n, sum(v[1] for v in self._recent_xy) / n)
        side = math.copysign(math.hypot(*f), self.estimator.closed_rest[1])
        angle = gravity_angle_deg(f, (0.0, side))
        gate = WINDOW_CLOSED_SIGMAS
        if abs(angle) > gate * absolute_window_sd_deg(self.estimator.noise, f, angle) or \
                abs(e.angle_deg) > gate * e.uncertainty_deg + gate * FRAME_SD_DEG:
            return []
        self._frame_unmeasured, self._reference_sd = False, 0.0
        before = e.angle_deg
        self.estimator.measure_frame(f, FRAME_SD_DEG)
        return [Event("frame_measured", ts.sample.t_us, {"angle_before_deg": round(before, 3),
                                                         "rest_g": [round(v, 5) for v in f]})]

    # -- a window with a given calibration, before its first rest -------------------------------
    def _probe_window(self, ts: TimedSample) -> list[Output]:
        """Hold the samples the stillness detector is judging (its last n); older ones leave with no
        angle (before the first rest nothing tells the sash's angle). At the first rest a fresh
        estimator starts over them at the angle their gravity gives."""
        assert self.estimator is not None and self._gravity is not None and self.calibration is not None
        e = self.estimator.update(ts)
        found = self._gravity.update(ts, e)
        self._held.append(ts)
        out: list[Output] = []
        while len(self._held) > self._gravity.n:
            p = self._held.pop(0)
            out.append(Pending(p.sample.t_us, referencing=True) if isinstance(p, TimedSample) else p)
        if found is None:
            return out
        angle, sd = found
        held = self._held
        self._gravity, self._held = None, []
        self._start(self.calibration, None)
        assert self.estimator is not None
        self.estimator.rezero(angle, sd)
        for p in held:
            out.extend(self._estimate(p) if isinstance(p, TimedSample) else [p])
        return out

    # -- end of stream -------------------------------------------------------------------------
    def finish(self) -> list[Output]:
        """The stream ended (a trace's end, a worker's stop, a pipeline replaced): the lines of the
        samples still held leave without an angle, so every accepted sample has its line: those
        awaiting the start-up calibration as `calibrating`, those awaiting the frame as
        `referencing`, with the events among them in order. The search itself goes on if samples
        come after: they are held from their next rest."""
        return self._release(math.inf) + self._unheld()

    # -- hooks ---------------------------------------------------------------------------------
    def rezero(self, t_us: int, angle_deg: float = 0.0, sigma_deg: float = REZERO_SD_DEG) -> list[Output]:
        """Called by the closing verdict on a confirmed latched closing; returns the `rezero` event."""
        if self.estimator is None:
            return []
        before = self.estimator.angle_deg
        self.estimator.rezero(angle_deg, sigma_deg)
        return [Event("rezero", t_us, {"angle_before_deg": round(before, 3),
                                       "angle_deg": round(self.estimator.angle_deg, 3)})]

    @property
    def calibrated(self) -> bool:
        return self.estimator is not None

    @property
    def referencing(self) -> bool:
        """Calibrated, but the frame is still being searched for (a door) or a window's first rest
        awaited: no angle is published."""
        return self._search is not None or self._gravity is not None
