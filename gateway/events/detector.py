"""`DoorEventDetector`: one door's pipeline outputs, samples, link reports and grants -> `DoorEvent`s.

    det = DoorEventDetector(door)                         # door: gateway.config.DoorSpec
    for msg in link.read(0.1):
        now = time.time()
        if isinstance(msg, TimedSample):
            events += det.on_sample(msg, now)             # raw board-frame sample: tamper, faults, impact
        for out in pipeline.process(msg):
            events += det.on_output(out, now)             # estimates, pipeline events, Pending
    events += det.on_link(link.health(), now) + det.tick(now)

`gateway.events.tracker.DoorTracker` does exactly this around a `DoorPipeline`. The event names and
their details are docs/events.md. Every threshold comes from the board's calibration, a datasheet
figure or the door's config; the modules beside this one say which.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Any

from gateway.estimation import AngleEstimate, SensorNoise
from gateway.events.closer import BandTimer, CloserNormal
from gateway.events.faults import CHANNELS, INT16_CODES, SATURATION_FRACTION, ChecksumRate, SampleFaults
from gateway.events.impact import ImpactDetector, noise_threshold_g
from gateway.events.orientation import AttitudeWatch
from gateway.events.position import PositionTracker
from gateway.events.vocabulary import DoorEvent
from gateway.pipeline import Event, Pending
from sensors.samples import Hello, TimedSample

if TYPE_CHECKING:
    from gateway.config import DoorSpec
    from sensors.link import LinkHealth

log = logging.getLogger(__name__)

STATE_SCHEMA = "doorwatch-door-state/1"
# Without a calibration yet: LSM6DS3 noise densities (90 ug/sqrt(Hz), 7 mdps/sqrt(Hz)) over the
# chip's noise bandwidth (~0.55 ODR, docs/simulator.md).
ACC_DENSITY_G = 90e-6
GYRO_DENSITY_DPS = 7e-3
# Start-up calibration refused this long (the leaf never rested for the calibration window):
# reported once as failed; the pipeline keeps trying and a later success is calibration_done.
CALIBRATION_PATIENCE_S = 30.0


def datasheet_noise(odr_hz: float, rest: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> SensorNoise:
    band = 0.55 * odr_hz
    a, g = (ACC_DENSITY_G**2) * band, (GYRO_DENSITY_DPS**2) * band
    return SensorNoise(acc_var=(a, a, a), gyro_var=(g, g, g), gyro_offset=(0.0, 0.0, 0.0),
                       gyro_offset_var=(0.0, 0.0, 0.0), rest=rest, rest_var=(0.0, 0.0, 0.0), odr_hz=odr_hz)


class DoorEventDetector:
    def __init__(self, door: DoorSpec, noise: SensorNoise | None = None) -> None:
        """`noise`: the board's leaf-frame statistics (`DoorPipeline.estimator.noise`), if calibrated."""
        self.door = door
        self.thresholds = door.thresholds
        self.position = PositionTracker(door.kind, door.radius_m)
        self.closer = CloserNormal()
        self._band = BandTimer()
        self._checksums = ChecksumRate(door.thresholds.fault_checksum_rate, door.odr_hz)
        self._hello: Hello | None = None
        self.noise: SensorNoise | None = None
        self._impact: ImpactDetector | None = None
        self._attitude: AttitudeWatch | None = None
        self._faults: SampleFaults | None = None
        self._stuck: frozenset[int] = frozenset()  # the stuck channels last reported
        self.calibrated = False
        self.calibrating = False
        # calibrated, the frame still searched for (gateway/pipeline.py FrameSearch): angle unknown
        self.referencing = False
        self._refused_since: float | None = None
        self._failed_reported = False
        self._refusals: set[str] = set()
        self.online: bool | None = None
        self._first_host: float | None = None
        self._last_sample_host: float | None = None
        self._offline_since: float | None = None
        self._opened_host: float | None = None
        self._held_open = False
        self._grants: list[tuple[float, float]] = []  # (granted at, valid until), host clock
        self.alarms: dict[str, dict[str, Any]] = {}  # active alarms/warnings by key
        self.since: float | None = None  # host time of the last position change
        self.last_event: dict[str, Any] | None = None
        self.tampered = False
        self._last_t_s = 0.0
        if noise is not None:
            self.set_calibration(noise)

    # -- calibration -----------------------------------------------------------------------------
    def set_calibration(self, noise: SensorNoise, rest_g: tuple[float, float, float] | None = None) -> None:
        """The board's calibration (leaf frame, like `DoorPipeline.estimator.noise`): the tamper
        reference (`rest_g`, default `noise.rest`) and every noise-derived threshold. Silent: the
        pipeline's `calibrated` output (or `calibration_done`) is what announces a calibration."""
        rest = tuple(float(v) for v in (rest_g if rest_g is not None else noise.rest))
        self.noise = noise
        self._attitude = AttitudeWatch(noise, rest)  # type: ignore[arg-type]
        acc_fs, gyro_fs = self._full_scale()
        sd = tuple(math.sqrt(v) for v in (*noise.acc_var, *noise.gyro_var))
        self._faults = SampleFaults(sd, acc_fs, gyro_fs)
        thr = self.thresholds.impact_min_g
        if thr is None:
            thr = noise_threshold_g(noise.acc_var, acc_fs / INT16_CODES)
        self._impact = ImpactDetector(thr)
        self.calibrated = True
        if self.tampered:  # a new calibration accepts the board where it now is
            self.tampered = False
            self.alarms.pop("tamper", None)

    def _full_scale(self) -> tuple[float, float]:
        h = self._hello
        return (h.acc_fs_g, h.gyro_fs_dps) if h is not None else (16.0, 2000.0)

    def calibration_started(self, host_time: float, **details: Any) -> list[DoorEvent]:
        """A calibration the worker starts itself (the `calibrate` queryable)."""
        self.calibrating = True
        return [self._event("calibration_started", host_time, None, details)]

    def calibration_done(self, noise: SensorNoise, host_time: float, **details: Any) -> list[DoorEvent]:
        self.calibrating = False
        self.alarms.pop("calibration_failed", None)
        self.set_calibration(noise)
        return [self._event("calibration_done", host_time, None, details)]

    def calibration_failed(self, reason: str, host_time: float, **details: Any) -> list[DoorEvent]:
        self.calibrating = False
        return [self._event("calibration_failed", host_time, None, {"reason": reason, **details})]

    def pipeline_refused(self, reason: str, host_time: float) -> list[DoorEvent]:
        """The pipeline cannot use this board as configured: `calibration_failed`, once per reason."""
        if reason in self._refusals:
            return []
        self._refusals.add(reason)
        d = {"source": "startup", "reason": reason}
        self.alarms["calibration_failed"] = {"name": "calibration_failed", "since": host_time, "details": d}
        return [self._event("calibration_failed", host_time, None, d)]

    def set_referencing(self, on: bool, host_time: float) -> None:
        """The pipeline searches for the door's frame (`DoorPipeline.referencing`): whatever the
        restored state said, the leaf's angle is unknown until a closing shows the frame."""
        if on and not self.referencing:
            if self.position.position != "unknown":
                self._set_position("unknown", host_time)
            p = self.position
            p.angle_deg = p.rate_dps = p.uncertainty_deg = None  # an angle from before means nothing now
        self.referencing = on

    # -- inputs ----------------------------------------------------------------------------------
    def on_sample(self, ts: TimedSample, host_time: float) -> list[DoorEvent]:
        """A raw sample as the link delivers it (board frame; the door's axis map is applied here)."""
        out = self._alive(host_time)
        s = ts.sample
        if not self.door.axis_map.is_identity:
            s = self.door.axis_map.apply(s)
        acc, gyro = (s.ax, s.ay, s.az), (s.gx, s.gy, s.gz)
        f = self._faults
        if f is not None:
            was_sat, changes = f.saturated, f.stuck_changes
            f.sample(ts.t_s, (*acc, *gyro))
            if f.saturated != was_sat:
                out += self._fault_flag("saturation", f.saturated, was_sat, s.t_us, host_time, {})
            if f.stuck_changes != changes:
                was_stuck, self._stuck = self._stuck, frozenset(f.stuck)
                for i in sorted(self._stuck | was_stuck):
                    out += self._fault_flag(f"stuck:{CHANNELS[i]}", i in f.stuck, i in was_stuck,
                                            s.t_us, host_time, {"channel": CHANNELS[i]})
        if self._attitude is not None:
            a = self._attitude
            was_bad = a.gravity_bad
            a.sample(ts.t_s, acc, gyro)
            if a.gravity_bad != was_bad:
                out += self._fault_flag("gravity", a.gravity_bad, was_bad, s.t_us, host_time,
                                        {"norm_g": _r(a.norm_g, 4),
                                         "calibrated_norm_g": round(a.rest_norm_g, 4)})
            if a.tampered and not self.tampered:
                self.tampered = True
                d = {"polar_deg": _r(a.polar_deg, 2), "calibrated_polar_deg": round(a.rest_polar_deg, 2),
                     "rest_g": [round(v, 4) for v in acc]}
                out.append(self._event("tamper", host_time, s.t_us, d))
                self.alarms["tamper"] = {"name": "tamper", "since": host_time, "details": d}
                self._set_position("unknown", host_time)
        if self._impact is not None and not self.tampered:
            p = self.position
            armed = p.position in ("closed", "ajar") and p.still
            sat = max(abs(acc[0]), abs(acc[1]), abs(acc[2])) >= SATURATION_FRACTION * self._full_scale()[0]
            done = self._impact.sample(ts.t_s, s.t_us, acc, armed, saturated=sat)
            if done is not None:
                out.append(self._event("impact", host_time, s.t_us, {**done, "position": p.position}))
        return out

    def on_output(self, out: object, host_time: float) -> list[DoorEvent]:
        """One `DoorPipeline` output: `AngleEstimate`, pipeline `Event` or `Pending`."""
        events = self._alive(host_time) if isinstance(out, AngleEstimate | Pending) else []
        if isinstance(out, Pending):
            if not self.calibrating and not self.calibrated:
                self.calibrating = True
                events.append(self._event("calibration_started", host_time, out.t_us, {"source": "startup"}))
        elif isinstance(out, AngleEstimate):
            events += self._estimate(out, host_time)
        elif isinstance(out, Event):
            events += self._pipeline_event(out, host_time)
        events += self._timers(host_time)
        return events

    def on_link(self, health: LinkHealth, host_time: float) -> list[DoorEvent]:
        """A `SerialLink.health()` report: the offline timer and the checksum-error rate."""
        self._first_host = host_time if self._first_host is None else self._first_host
        if health.hello is not None and health.hello != self._hello:
            self._note_hello(health.hello)
        out: list[DoorEvent] = []
        was = self._checksums.bad
        self._checksums.report(host_time, health.samples, health.drops)
        out += self._fault_flag("checksum_rate", self._checksums.bad, was, None, host_time,
                                {"rate": _r(self._checksums.rate, 5), "max_rate": self._checksums.max_rate})
        age = health.last_sample_age_s
        if self.online is not False and age is not None and age > self.thresholds.offline_after_s:
            out += self._go_offline(host_time, host_time - age, link_state=str(health.state),
                                    last_error=health.last_error)
        return out + self._timers(host_time)

    def on_hello(self, hello: Hello) -> None:
        """The board's `$HELLO` (full scales for saturation and stuck-value limits)."""
        self._note_hello(hello)

    def on_grant(self, valid_s: float | None, host_time: float) -> None:
        """An access-control grant (a card accepted): openings starting within it are not forced.
        `valid_s` None or <= 0: the door's `grant_window_s`."""
        v = float(valid_s) if valid_s is not None and math.isfinite(valid_s) and valid_s > 0 else \
            self.door.grant_window_s
        self._grants = [g for g in self._grants if g[1] >= host_time] + [(host_time, host_time + v)]

    def tick(self, host_time: float) -> list[DoorEvent]:
        """Host timers: held-open and offline (call a few times per second)."""
        return self._timers(host_time)

    # -- the parts ---------------------------------------------------------------------------------
    def _note_hello(self, hello: Hello) -> None:
        self._hello = hello
        if self._faults is not None:
            self._faults.set_full_scale(hello.acc_fs_g, hello.gyro_fs_dps)

    def _estimate(self, e: AngleEstimate, host_time: float) -> list[DoorEvent]:
        if not self.calibrated:  # the pipeline had a calibration from the start (a stored one)
            self.calibrated = True
        if self.tampered:
            self.position.angle_deg, self.position.uncertainty_deg = e.angle_deg, e.uncertainty_deg
            return []
        self._last_t_s = e.t_s
        self._band.update(e)
        out: list[DoorEvent] = []
        for c in self.position.on_estimate(e):
            out += self._position_change(c.name, c.t_us, c.details, host_time)
        return out

    def _pipeline_event(self, ev: Event, host_time: float) -> list[DoorEvent]:
        name = ev.name
        if name == "calibrated":
            self.calibrating = False
            self._refused_since = None
            self.alarms.pop("calibration_failed", None)
            if self.noise is None:  # the worker did not hand the noise over: the datasheet's, for now
                rest = ev.fields.get("rest_g", (0.0, 0.0, 1.0))
                self.set_calibration(datasheet_noise(float(ev.fields.get("odr_hz", self.door.odr_hz)),
                                                     tuple(rest)))
            self.calibrated = True
            return [self._event("calibration_done", host_time, ev.t_us, {"source": "startup", **ev.fields})]
        if name == "calibration_refused":
            self._refused_since = host_time if self._refused_since is None else self._refused_since
            if not self._failed_reported and host_time - self._refused_since >= CALIBRATION_PATIENCE_S:
                self._failed_reported = True
                d = {"source": "startup", "reason": ev.fields.get("reason", ""),
                     "waited_s": round(host_time - self._refused_since, 1)}
                self.alarms["calibration_failed"] = {"name": "calibration_failed", "since": host_time,
                                                     "details": d}
                return [self._event("calibration_failed", host_time, ev.t_us, d)]
            return []
        if name in ("latched", "ajar") and not self.tampered:
            duration = self._band.take()
            out: list[DoorEvent] = []
            for c in self.position.on_verdict(name, ev.t_us, ev.fields):
                out += self._position_change(c.name, c.t_us, c.details, host_time)
            if duration is not None and any(e.name in ("latched", "ajar") for e in out):
                out += self._closer(duration, ev.t_us, host_time)
            return out
        if name == "impact" and self._impact is not None and self.position.position in ("closed", "ajar"):
            # the gyro saw a blow the accelerometer test may not (13 Hz, a blow along the hinge)
            self._impact.gyro_hit(self._last_t_s, ev.t_us)
        return []

    def _closer(self, duration_s: float, t_us: int, host_time: float) -> list[DoorEvent]:
        if self.door.kind != "door":
            return []
        odr = self.noise.odr_hz if self.noise is not None else self.door.odr_hz
        timing_sd = math.sqrt(2.0 / 12.0) / odr  # two crossing times, each within one sample period
        d = self.closer.judge(duration_s, self.thresholds.closer_slow_sigma, timing_sd)
        if d is not None:
            self.alarms["closer_slow"] = {"name": "closer_slow", "since": host_time, "details": d}
            return [self._event("closer_slow", host_time, t_us, d)]
        if not self.closer.slow:
            self.alarms.pop("closer_slow", None)
        return []

    def _position_change(self, name: str, t_us: int | None, details: dict[str, Any],
                         host_time: float) -> list[DoorEvent]:
        out = [self._event(name, host_time, t_us, details)]
        if name == "opened":
            self._opened_host = host_time
            if self._impact is not None:
                self._impact.cancel()
            self._band.reset()
            if self.door.access_controlled and details.get("from") in ("closed", "ajar"):
                grant = self.grant_at(host_time)
                if grant is None:
                    d = {"angle_deg": details.get("angle_deg"), "grant_window_s": self.door.grant_window_s}
                    out.append(self._event("forced", host_time, t_us, d))
                    self.alarms["forced"] = {"name": "forced", "since": host_time, "details": d}
                else:
                    out[0].details["granted_s_ago"] = round(host_time - grant[0], 3)
        elif name == "closed":
            self._opened_host = None
            self.alarms.pop("forced", None)
            if self._held_open:
                self._held_open = False
                self.alarms.pop("held_open", None)
                out.append(self._event("held_open_cleared", host_time, t_us, {}))
        if name == "ajar":
            self.alarms["ajar"] = {"name": "ajar", "since": host_time, "details": details}
        elif name in ("latched", "opened"):
            self.alarms.pop("ajar", None)
        self.since = host_time if name in ("opened", "closed") else self.since
        return out

    def grant_at(self, host_time: float) -> tuple[float, float] | None:
        """The access grant (granted at, valid until) in force at `host_time`, if any."""
        for g in reversed(self._grants):
            if g[0] <= host_time <= g[1]:
                return g
        return None

    def _timers(self, host_time: float) -> list[DoorEvent]:
        self._first_host = host_time if self._first_host is None else self._first_host
        out: list[DoorEvent] = []
        if (self._opened_host is not None and not self._held_open and self.position.position == "open"
                and host_time - self._opened_host > self.door.held_open_s):
            self._held_open = True
            d = {"open_s": round(host_time - self._opened_host, 1), "held_open_s": self.door.held_open_s,
                 "angle_deg": _r(self.position.angle_deg, 2)}
            out.append(self._event("held_open", host_time, None, d))
            self.alarms["held_open"] = {"name": "held_open", "since": host_time, "details": d}
        if self.online is not False:
            last = self._last_sample_host if self._last_sample_host is not None else self._first_host
            if host_time - last > self.thresholds.offline_after_s:
                out += self._go_offline(host_time, self._last_sample_host)
        return out

    def _alive(self, host_time: float) -> list[DoorEvent]:
        self._first_host = host_time if self._first_host is None else self._first_host
        self._last_sample_host = host_time
        if self.online is False:
            self.online = True
            self.alarms.pop("sensor_offline", None)
            gap = host_time - self._offline_since if self._offline_since is not None else None
            self._offline_since = None
            return [self._event("sensor_online", host_time, None, {"offline_s": _r(gap, 3)})]
        self.online = True
        return []

    def _go_offline(self, host_time: float, last_sample_host: float | None, **extra: Any) -> list[DoorEvent]:
        self.online = False
        self._offline_since = host_time
        d: dict[str, Any] = {"last_sample_age_s": _r(host_time - last_sample_host, 3)
                             if last_sample_host is not None else None}
        d.update({k: v for k, v in extra.items() if v is not None})
        self.alarms["sensor_offline"] = {"name": "sensor_offline", "since": host_time, "details": d}
        return [self._event("sensor_offline", host_time, None, d)]

    def _fault_flag(self, reason: str, now: bool, was: bool, t_us: int | None, host_time: float,
                    details: dict[str, Any]) -> list[DoorEvent]:
        if now == was:
            return []
        key = f"sensor_fault:{reason}"
        d = {"reason": reason.split(":")[0], **details}
        if now:
            self.alarms[key] = {"name": "sensor_fault", "since": host_time, "details": d}
            return [self._event("sensor_fault", host_time, t_us, d)]
        self.alarms.pop(key, None)
        return [self._event("sensor_fault_cleared", host_time, t_us, d)]

    def _set_position(self, position: str, host_time: float) -> None:
        self.position.position = position  # type: ignore[assignment]
        self.position.latched = None
        self._opened_host = None
        self.since = host_time

    def _event(self, name: str, host_time: float, t_us: int | None, details: dict[str, Any]) -> DoorEvent:
        e = DoorEvent.make(name, host_time, t_us, **details)
        self.last_event = {"name": name, "host_time": host_time}
        return e

    # -- state ---------------------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        p = self.position
        return {
            "door": self.door.id, "name": self.door.name, "kind": self.door.kind, "number": self.door.number,
            "position": p.position, "latched": p.latched, "moving": not p.still if p.angle_deg is not None
            else False, "since": self.since, "angle_deg": _r(p.angle_deg, 2), "rate_dps": _r(p.rate_dps, 2),
            "uncertainty_deg": _r(p.uncertainty_deg, 2), "confirmed": p.confirmed, "t_us": p.t_us,
            "online": self.online, "calibrated": self.calibrated, "calibrating": self.calibrating,
            "referencing": self.referencing, "tampered": self.tampered, "held_open": self._held_open,
            "alarms": sorted(({"key": k, **v} for k, v in self.alarms.items()), key=lambda a: a["key"]),
            "last_event": self.last_event,
        }

    def export_state(self) -> dict[str, Any]:
        """What a worker persists (a superset of the snapshot): restored by `restore`."""
        return {"schema": STATE_SCHEMA, "snapshot": self.snapshot(), "closer": self.closer.to_dict(),
                "last_sample_host": self._last_sample_host, "opened_host": self._opened_host}

    def restore(self, state: dict[str, Any], host_time: float) -> list[DoorEvent]:
        """After a restart: position (a closed leaf's only; see `PositionTracker.restore`), active
        alarms, the closer's normal; a `sensor_offline` when the board has been silent since the
        last run for longer than the offline time. Raises ValueError naming what is wrong."""
        if not isinstance(state, dict) or state.get("schema") != STATE_SCHEMA:
            raise ValueError(f"door state: schema must be {STATE_SCHEMA!r}, not "
                             f"{state.get('schema') if isinstance(state, dict) else type(state).__name__!r}")
        snap = state.get("snapshot")
        if not isinstance(snap, dict):
            raise ValueError("door state: 'snapshot' must be an object")
        self.closer = CloserNormal.from_dict(state.get("closer") or {"n": 0, "mean_log_s": 0.0, "m2": 0.0})
        self.position.restore(str(snap.get("position")), snap.get("latched"))
        self.since = snap.get("since") if isinstance(snap.get("since"), int | float) else None
        self.tampered = bool(snap.get("tampered", False))
        alarms = snap.get("alarms") or []
        self.alarms = {a["key"]: {k: v for k, v in a.items() if k != "key"} for a in alarms
                       if isinstance(a, dict) and isinstance(a.get("key"), str)
                       and not a["key"].startswith("sensor_fault")}  # faults are re-judged from samples
        if snap.get("held_open") and snap.get("position") == "open":
            self.alarms.pop("held_open", None)  # the open leaf is unknown now: re-raised if still open
        self._first_host = host_time
        last = state.get("last_sample_host")
        last = float(last) if isinstance(last, int | float) and math.isfinite(last) else None
        out: list[DoorEvent] = []
        if snap.get("online") is False or last is None or host_time - last > self.thresholds.offline_after_s:
            self.alarms.pop("sensor_offline", None)
            out += self._go_offline(host_time, last, reason="worker restarted")
        else:  # back within the offline time: still online, the timer runs from the last sample
            self.online, self._last_sample_host = True, last
        return out


def _r(v: float | None, nd: int) -> float | None:
    return None if v is None or not math.isfinite(v) else round(v, nd)
