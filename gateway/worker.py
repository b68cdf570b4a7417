"""One door's worker: serial link -> calibration -> estimator -> closing verdict -> events -> Zenoh.

`worker_main` is the supervisor's process target; `run_worker` is the same loop for one door in
any thread (tests run it in-process). A worker group (gateway/worker_group.py) runs several
`DoorWorker`s in one process on one Zenoh session and one serial reader, turning each once per
batch (`open`, `turn`, `close`). Per loop turn (at most `TICK_S`):

1. messages from the `SerialLink` go through the door's `DoorTracker` (pipeline + event detector);
2. the link's health and the detector's timers (offline, held open) are checked;
3. events are numbered (per-door sequence, persisted ahead), journaled, then published;
   angles are decimated to the site's `angle_rate_hz` plus one on every position change; the state
   snapshot is published when it changes;
4. calibration requests (the `calibrate` queryable), access grants, closing-record queries and
   teaching (label, train: gateway/teach.py) are served; every published verdict gets its closing
   record (gateway/closing/records.py);
5. the heartbeat is beaten and, every `PERSIST_S`, the state is written.

Restart: the stored calibration is reused when the board is the one it was made on (same board id
in its `$HELLO`), the detector's last state is restored and the angle is marked unconfirmed until
a latched closing (doors) or gravity at rest (windows) confirms it (gateway/events/position.py).
A door's rest does not tell its angle (vertical hinge), so the pipeline starts at the frame only
when the restored state says the leaf was closed and at rest (or says nothing, and the board is
seen from its power-up, §5.2) and the board's first second (`AttitudeWatch.WINDOW_S`) shows it
still in its calibrated attitude; otherwise it searches for
the frame (gateway/pipeline.py `FrameSearch`) and no angle is published until a closing shows it.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from gateway import keys, logs
from gateway.bus import DoorBus, dumps, plain, worker_session
from gateway.closing import ClosingMonitor, Verdict
from gateway.closing.monitor import Decision
from gateway.config import DoorSpec, SiteConfig, load_config
from gateway.estimation import AngleEstimate
from gateway.events import DoorEvent, DoorTracker
from gateway.events.orientation import GRAVITY_TOL_G, TAMPER_DEG, AttitudeWatch
from gateway.events.position import open_threshold_deg
from gateway.pipeline import BOOT_CLOCK_US, JOINED_AT_BOOT_S, DoorConfig, DoorPipeline, Event
from gateway.state_store import DoorStore
from gateway.teach import Teacher
from sensors.calibration import CalibrationDocument, CalibrationRefused, StillnessPolicy, calibrate_stationary
from sensors.link import LinkState, PortReader, SerialLink
from sensors.protocol.commands import encode_command
from sensors.samples import Hello, TimedSample

# A door's samples reach the pipeline in batches this long (`SerialLink(batch_s=...)`): a worker
# woken for every sample ran it on cold caches, at 3-4x the CPU per sample (docs/performance.md).
# The batch is added to an event's latency; 20 ms leaves 30 of the 50 ms p99 budget (issue 9) to
# the pipeline, Zenoh and the aggregator.
READ_BATCH_S = 0.02
TICK_S = 0.1  # longest wait for board data: timers, queries and the heartbeat run at least this often
HOUSEKEEPING_S = 0.05  # link health, timers and the state snapshot: at most this often (not per sample)
HEARTBEAT_S = 0.25  # the supervisor wants one at least every 0.5 s
PERSIST_S = 2.0  # state written this often (and on stop): a kill -9 loses at most this much
SESSION_RETRY_S = 1.0
CALIBRATE_DEFAULT_S = 3.0  # like the start-up calibration (gateway/pipeline.py CALIBRATION_S)
CALIBRATE_MIN_S, CALIBRATE_MAX_S = 1.0, 60.0
PROGRESS_S = 1.0
_VOLATILE = ("angle_deg", "rate_dps", "uncertainty_deg", "t_us")  # change every sample: not a "state change"
STOP_TRAINING_WAIT_S = 2.0  # a training still running at stop: its model is stored when it ends


class _FirstRest:
    """A restart's first samples, held until they show whether the board is still in its calibrated
    attitude (the tamper watch's stillness test over its window): only then can a leaf restored as
    closed be taken to be at its frame. With no known position (the state was saved before the
    first estimate, or none was) only §5.2's start applies, as for a start-up calibration: the
    board seen from its power-up (gateway/pipeline.py `JOINED_AT_BOOT_S`, `BOOT_CLOCK_US`)."""

    def __init__(self, door: DoorSpec, noise: Any, *, need_boot: bool) -> None:
        self.axis_map = door.axis_map
        self.odr_hz = door.odr_hz
        self.need_boot = need_boot
        self.booted: bool | None = None
        self.watch = AttitudeWatch(noise, noise.rest)
        self.held: list[object] = []
        self.samples = 0
        self.verdict: str | None = None  # why not at the frame ("" = at the frame), once decided

    def take(self, msgs: list[object]) -> list[object]:
        """[] while deciding; then everything held, in order."""
        for msg in msgs:
            self.held.append(msg)
            if self.verdict is None and isinstance(msg, TimedSample):
                if self.booted is None:
                    self.booted = (msg.sample.seq <= JOINED_AT_BOOT_S * self.odr_hz
                                   and msg.sample.t_us <= BOOT_CLOCK_US)
                s = msg.sample if self.axis_map.is_identity else self.axis_map.apply(msg.sample)
                self.watch.sample(msg.t_s, (s.ax, s.ay, s.az), (s.gx, s.gy, s.gz))
                self.samples += 1
                if self.samples >= self.watch.n:
                    self.verdict = self._judge()
        return self.held if self.verdict is not None else []

    def _judge(self) -> str:
        w = self.watch
        if self.need_boot and not self.booted:
            return "no known position and the board was joined mid-stream"
        if not w.still or w.polar_deg is None or w.norm_g is None:
            return "the leaf moved in the first samples"
        if abs(w.polar_deg - w.rest_polar_deg) > TAMPER_DEG or abs(w.norm_g - w.rest_norm_g) > GRAVITY_TOL_G:
            return "the board's attitude differs from its calibration"
        return ""


@dataclass
class _Calibration:
    """A calibration asked for through the queryable, collecting raw samples."""

    query: zenoh.Query
    seconds: float
    started: float
    samples: list[TimedSample] = field(default_factory=list)
    next_progress: float = 0.0


class DoorWorker:
    """The loop of one door; `run()` returns when `stop` is set."""

    def __init__(self, site: SiteConfig, door: DoorSpec, stop: threading.Event | Any,
                 heartbeat: Callable[[], None] | None = None, *, session: zenoh.Session | None = None,
                 port_reader: PortReader | None = None) -> None:
        """`session` and `port_reader`: a worker group's, shared with its other doors (this door
        declares its keys on the session and never closes it)."""
        self.site, self.door, self.stop = site, door, stop
        self._shared_session = session is not None
        self.port_reader = port_reader
        self._beat = heartbeat
        self.log = logs.door_logger(__name__, door.id, site.site)
        self.store = DoorStore(site.state_dir, door.id, history_s=site.event_history_s)
        self._calibrations: queue.Queue[zenoh.Query] = queue.Queue()
        self._grants: queue.Queue[dict[str, Any]] = queue.Queue()
        self._closing_queries: queue.Queue[zenoh.Query] = queue.Queue()
        self._teach_queries: queue.Queue[zenoh.Query] = queue.Queue()
        self._training_query: zenoh.Query | None = None  # a `train` awaiting its result
        self.teacher = Teacher(self.store.dir)
        self._monitor: ClosingMonitor | None = None  # the pipeline's, once set up for records
        self._verdicts: dict[int, tuple[Decision, Verdict, str]] = {}  # by t_us, until published
        self._snap_lock = threading.Lock()
        self._snapshot: dict[str, Any] = {}
        self._last_state_key: dict[str, Any] | None = None
        self._angle_due: float | None = None  # board time the next decimated angle is due
        self._last_change: tuple[Any, ...] | None = None  # what "a state change" is, for the angle key
        self._last_estimate: AngleEstimate | None = None
        self._calibration: _Calibration | None = None
        self._odr_asked_for: Hello | None = None
        self._next_beat = 0.0
        self._next_persist = 0.0
        self._next_housekeeping = 0.0
        self.session: zenoh.Session | None = session
        self.bus: DoorBus | None = None
        self.board: Any = None
        self.link: SerialLink | None = None
        self.tracker: DoorTracker | None = None
        self._stored: CalibrationDocument | None = None
        self._first_rest: _FirstRest | None = None  # a restart deciding whether the leaf is at its frame
        self._restored_latched: bool | None = None

    # -- lifecycle ------------------------------------------------------------------------------------
    def run(self) -> int:
        try:
            if not self.open():
                return 0  # stopped before the router could be reached
            while not self.stop.is_set():
                self._turn()
            return 0
        finally:
            self.close()

    def open(self) -> bool:
        """Session (unless shared), keys, board, tracker, the restored state; False if stopped first.
        Raises what stops the door (after `close()` is due all the same)."""
        if not self._open_session():
            return False
        self._open_board()
        self._start_tracker()
        self._announce_restore()
        return True

    def turn(self, msgs: list[object]) -> None:
        """One turn over messages read by the caller (a worker group's batch of this door's link)."""
        self._turn(msgs)

    def close(self) -> None:
        """Flush, persist, answer what is pending, and close what this door opened."""
        self._shutdown()

    def _open_session(self) -> bool:
        if self._shared_session:
            assert self.session is not None
            self._declare_bus(self.session)
            return True
        while not self.stop.is_set():
            self.beat()
            try:
                self.session = worker_session(self.site)
            except zenoh.ZError as exc:
                self.log.warning("zenoh router unreachable; retrying", fields={
                    "endpoints": list(self.site.zenoh.worker_endpoints()), "error": str(exc)})
                self.stop.wait(SESSION_RETRY_S)
                continue
            self._declare_bus(self.session)
            return True
        return False

    def _declare_bus(self, session: zenoh.Session) -> None:
        self.bus = DoorBus(session, self.site, self.door, snapshot=self.state_payload,
                           journal=lambda: self.store.journal(time.time()),
                           on_calibrate=self._calibrations.put, on_grant=self._grants.put,
                           on_closing=self._closing_queries.put, on_teach=self._teach_queries.put)

    def _open_board(self) -> None:
        sim = self.door.sim
        port = self.door.port
        if sim is not None:
            # Imported here: a real door's worker never loads the simulator.
            from sensors.sim import Simulation, scenarios
            from sensors.virtual_board import VirtualBoard

            simulation = Simulation(scenarios()[sim.scenario], seed=sim.seed, odr_hz=self.door.odr_hz)
            self.board = VirtualBoard(simulation, speed=sim.speed, baud=self.door.baud).start()
            port = self.board.port_path
            self.log.info("virtual board started", fields={"scenario": sim.scenario, "seed": sim.seed,
                                                           "speed": sim.speed, "pty": port})
        # The link's reader thread, not inline reads: when this loop is starved (an overloaded
        # gateway) the thread keeps emptying the port into the link's queue, so samples are late
        # rather than lost in a full kernel buffer; inline saved no measurable CPU (docs/performance.md).
        # Samples come in batches of READ_BATCH_S: one wake-up of each thread per batch. In a group
        # the group's reader reads every door's port in one thread, with the same batches.
        self.link = SerialLink(port, self.door.baud, batch_s=READ_BATCH_S, reader=self.port_reader)

    def _pipeline(self, calibration: CalibrationDocument | None, *, at_frame: bool = True) -> DoorPipeline:
        config = DoorConfig(kind=self.door.kind, radius_m=self.door.radius_m, axis_map=self.door.axis_map,
                            odr_hz=self.door.odr_hz)
        return DoorPipeline(config, calibration, closing_model=self.teacher.model, at_frame=at_frame)

    def _start_tracker(self) -> None:
        self._stored = self.store.load_calibration()
        if self._stored is not None:
            made = self._stored.times_utc.get("stationary")
            self.log.info("stored calibration loaded", fields={"board": self._stored.board_id, "made": made})
        # Not at the frame until the restored state and the first samples say so (_announce_restore)
        self.tracker = DoorTracker(self.door, self._pipeline(self._stored, at_frame=False))

    def _announce_restore(self) -> None:
        assert self.tracker is not None
        state = self.store.load_state()
        events: list[DoorEvent] = []
        if state is not None:
            try:
                events = self.tracker.detector.restore(state.get("detector") or {}, time.time())
            except ValueError as exc:
                self.log.error("last state not restored", fields={"error": str(exc)})
            else:
                self.log.info("last state restored", fields={
                    "position": self.tracker.detector.position.position,
                    "clean_stop": bool(state.get("clean_stop"))})
        detector = self.tracker.detector
        snap = (state or {}).get("detector", {}).get("snapshot") or {}
        pipeline = self.tracker.pipeline
        last = snap.get("position", "unknown")
        if (pipeline.referencing and not detector.tampered
                and ((last == "closed" and snap.get("moving") is False) or last == "unknown")):
            assert pipeline.estimator is not None
            self._first_rest = _FirstRest(self.door, pipeline.estimator.noise, need_boot=last == "unknown")
            self._restored_latched = detector.position.latched
        else:
            detector.set_referencing(pipeline.referencing, time.time())
        self._publish(events)
        self._refresh_state(force=True)

    def _shutdown(self) -> None:
        try:
            if self.tracker is not None and self.bus is not None:
                # the stream ends: lines of held samples leave without an angle, their events go out
                self._publish(self.tracker.finish(time.time())[1])
        except (OSError, zenoh.ZError) as exc:
            self.log.error("held samples not flushed", fields={"error": str(exc)})
        try:
            if self.tracker is not None:
                self._persist(clean=True)
        except OSError as exc:
            self.log.error("state not persisted", fields={"error": str(exc)})
        pending = self._calibration
        if pending is not None:
            self._reply(pending.query, {"status": "failed", "reason": "worker stopping"})
            pending.query.drop()
        if self._training_query is not None:
            reply = self.teacher.poll(STOP_TRAINING_WAIT_S) or {
                "status": "failed", "reason": "worker_stopping",
                "message": "the worker stopped while training; the model is stored when training ends"}
            self._teach_reply(self._training_query, reply)
        if self.link is not None:
            self.link.close()
        if self.board is not None:
            self.board.stop()
        if self.bus is not None:
            self.bus.close()
        if self.session is not None and not self._shared_session:
            try:
                self.session.close()
            except zenoh.ZError as exc:
                self.log.debug("zenoh session close failed", fields={"error": str(exc)})
        self.log.info("worker stopped")

    def beat(self) -> None:
        now = time.monotonic()
        if self._beat is not None and now >= self._next_beat:
            self._beat()
            self._next_beat = now + HEARTBEAT_S

    # -- one turn -------------------------------------------------------------------------------------
    def _turn(self, msgs: list[object] | None = None) -> None:
        assert self.link is not None and self.tracker is not None
        if msgs is None:
            msgs = self.link.read(timeout=TICK_S)
        now = time.time()
        events: list[DoorEvent] = []
        if self._first_rest is not None:
            msgs = self._first_rest.take(msgs)
            if self._first_rest.verdict is not None:
                self._first_rest_decided(self._first_rest.verdict)
        for msg in msgs:
            if isinstance(msg, Hello):
                events += self._hello(msg)
            if isinstance(msg, TimedSample) and self._calibration is not None:
                self._calibration.samples.append(msg)
            self._sync_monitor()
            outputs, evs = self.tracker.process(msg, now)
            self._sync_monitor()
            events += evs
            for out in outputs:
                if isinstance(out, AngleEstimate):
                    self._last_estimate = out
                    self._angle(out, now)
                elif isinstance(out, Event) and out.name == "calibrated":
                    self._save_startup_calibration()
        housekeeping = time.monotonic() >= self._next_housekeeping or bool(events)
        if housekeeping:
            self._next_housekeeping = time.monotonic() + HOUSEKEEPING_S
            detector = self.tracker.detector
            events += detector.on_link(self.link.health(), now)
            events += detector.tick(now)
        self._publish(events)
        if housekeeping:
            self._refresh_state()
            self._serve_requests(now)
        self.beat()
        if time.monotonic() >= self._next_persist:
            self._persist(clean=False)

    def _first_rest_decided(self, why_not: str) -> None:
        """A restart's first samples are in: at the frame (a fresh pipeline from the stored
        calibration) or the frame search the pipeline was made with."""
        assert self.tracker is not None
        self._first_rest = None
        if why_not or self._stored is None:
            self.log.info("restored closed leaf not taken at its frame: searching for it",
                          fields={"reason": why_not or "no stored calibration"})
            self.tracker.detector.set_referencing(self.tracker.pipeline.referencing, time.time())
            return
        pipeline = self._pipeline(self._stored, at_frame=True)
        if self._restored_latched is not True and pipeline.estimator is not None:
            # closed without a latched verdict: anywhere a latch cannot reach, uniform from the frame
            pipeline.estimator.rezero(0.0, open_threshold_deg(self.door.radius_m) / math.sqrt(3.0))
        self.tracker = DoorTracker(self.door, pipeline, detector=self.tracker.detector)
        self.log.info("restored closed leaf at rest: starting at its frame")

    def _hello(self, hello: Hello) -> list[DoorEvent]:
        """A board's identity: a different board than the stored calibration's is calibrated anew;
        an ODR other than the configured one is asked to change (the board answers with a new HELLO)."""
        assert self.tracker is not None and self.link is not None
        stored = self._stored
        if stored is not None and hello.board_id != stored.board_id:
            self.log.warning("board changed: calibrating anew", fields={
                "stored_board": stored.board_id, "board": hello.board_id})
            self._stored = None
            _, ended = self.tracker.finish(time.time())  # the old board's stream ends here
            self.tracker = DoorTracker(self.door, self._pipeline(None), detector=self.tracker.detector)
            self.tracker.detector.calibrated = False
            self.tracker.detector.set_referencing(False, time.time())
            return ended + self._ask_odr(hello)
        return self._ask_odr(hello)

    def _ask_odr(self, hello: Hello) -> list[DoorEvent]:
        assert self.link is not None
        if not math.isclose(hello.odr_hz, self.door.odr_hz) and self._odr_asked_for != hello:
            self._odr_asked_for = hello
            try:
                self.link.send(encode_command("ODR", f"{self.door.odr_hz:g}"))
            except Exception as exc:  # LinkError: asked again when the board says hello differently
                self.log.warning("cannot set the board's ODR", fields={"error": str(exc)})
        return []

    def _save_startup_calibration(self) -> None:
        assert self.tracker is not None
        pipeline = self.tracker.pipeline
        cal = pipeline.calibration
        if cal is None:
            return
        hello = pipeline.hello
        doc = CalibrationDocument.new(hello.board_id if hello else "unknown", hello).with_section(cal)
        try:
            self.store.save_calibration(doc)
        except OSError as exc:
            self.log.error("calibration not saved", fields={"error": str(exc)})
            return
        self._stored = doc
        self.log.info("calibration made at rest and stored", fields={"board": doc.board_id,
                                                                    "samples": cal.samples})

    def _sync_monitor(self) -> None:
        """The pipeline's closing monitor keeps its decisions (drained here, so never more than one
        closing's) and uses the door's current model; a new pipeline has a new monitor."""
        assert self.tracker is not None
        mon = self.tracker.pipeline.closing
        if mon is None:
            return
        if mon is not self._monitor:
            mon.keep_decisions = True
            mon.model = self.teacher.model
            self._monitor = mon
        if mon.verdicts:
            kind = mon.model.kind if mon.model is not None else "none"
            for d, v in zip(mon.decisions, mon.verdicts, strict=True):
                self._verdicts[v.t_us] = (d, v, kind)
            mon.decisions.clear()
            mon.verdicts.clear()

    # -- publishing -----------------------------------------------------------------------------------
    def _angle(self, e: AngleEstimate, now: float) -> None:
        assert self.tracker is not None and self.bus is not None
        position = self.tracker.detector.position
        change = (position.position, position.latched, e.still, position.confirmed)
        period = 1.0 / self.site.angle_rate_hz
        due = self._angle_due is None or e.t_s >= self._angle_due
        if not due and change == self._last_change:
            return
        if due:
            # A fixed schedule on the board clock, not "a period after the last one": the rate is
            # angle_rate_hz on average whatever the ODR; after a gap it restarts from now (no burst).
            nxt = (self._angle_due or e.t_s) + period
            self._angle_due = nxt if nxt > e.t_s else e.t_s + period
        self._last_change = change
        self.bus.put_angle({
            "schema": keys.ANGLE_SCHEMA, "site": self.site.site, "door": self.door.id, "time": round(now, 6),
            "t_us": e.t_us, "angle_deg": round(e.angle_deg, 3), "rate_dps": round(e.rate_dps, 3),
            "uncertainty_deg": round(e.uncertainty_deg, 3), "position": position.position,
            "confirmed": position.confirmed, "still": e.still,
        })

    def _publish(self, events: list[DoorEvent]) -> None:
        assert self.bus is not None
        for ev in events:
            payload = plain({  # JSON-clean once, for the journal and the wire alike
                "schema": keys.EVENT_SCHEMA, "id": uuid.uuid4().hex, "site": self.site.site,
                "door": self.door.id, "number": self.door.number, "seq": self.store.next_sequence(),
                "time": round(ev.host_time, 6), "t_us": ev.t_us, "name": ev.name, "severity": ev.severity,
                "details": ev.details,
            })
            if ev.name in ("latched", "ajar") and ev.t_us in self._verdicts:
                self._closing_record(payload, *self._verdicts.pop(ev.t_us))
            self.store.append(payload)  # journaled first: a crash after this still has it on disk
            self.bus.put_event(payload)
            level = logging.WARNING if ev.severity != "info" else logging.INFO
            self.log.log(level, "event", fields={"event": ev.name, "seq": payload["seq"],
                                                 "severity": ev.severity})
        self._verdicts.clear()  # verdicts the detector did not publish (a repeat, tamper) get no record

    def _closing_record(self, payload: dict[str, Any], decision: Decision, verdict: Verdict,
                        kind: str) -> None:
        """The verdict's details say which model decided and whether its record was stored."""
        details = payload["details"]
        details["model"] = kind
        mon = self._monitor
        if mon is not None and self.teacher.record(payload, decision, verdict, mon.noise, mon.decision_s):
            details["record"] = True

    def state_payload(self) -> dict[str, Any]:
        """The state snapshot (the `state` key and its queryable); thread-safe."""
        with self._snap_lock:
            return dict(self._snapshot)

    def _refresh_state(self, *, force: bool = False) -> None:
        assert self.tracker is not None and self.link is not None and self.bus is not None
        snap = self.tracker.detector.snapshot()
        health = self.link.health()
        payload = {
            "schema": keys.STATE_SCHEMA, "site": self.site.site, "time": round(time.time(), 6), **snap,
            "link": {"state": str(health.state),
                     "rate_hz": None if health.rate_hz is None else round(health.rate_hz, 2),
                     "samples": health.samples, "reconnects": health.reconnects,
                     "board": health.hello.board_id if health.hello else None,
                     "drops": dict(health.drops), "lost": health.lost_samples},
            "calibration_running": self._calibration is not None, "pid": os.getpid(),
        }
        with self._snap_lock:
            self._snapshot = payload
        key = {k: v for k, v in snap.items() if k not in _VOLATILE}
        if force or key != self._last_state_key:
            self._last_state_key = key
            self.bus.put_state(payload)

    def _persist(self, *, clean: bool) -> None:
        assert self.tracker is not None
        self.store.save_state(plain({"detector": self.tracker.detector.export_state(), "clean_stop": clean,
                                     "saved": time.time()}))
        self._next_persist = time.monotonic() + PERSIST_S

    # -- requests -------------------------------------------------------------------------------------
    def _serve_requests(self, now: float) -> None:
        assert self.tracker is not None
        while True:
            try:
                grant = self._grants.get_nowait()
            except queue.Empty:
                break
            valid = grant.get("valid_s")
            valid_s = float(valid) if isinstance(valid, int | float) and not isinstance(valid, bool) else None
            self.tracker.detector.on_grant(valid_s, now)
            self.log.info("access granted", fields={"valid_s": valid_s, "by": grant.get("source")})
        while True:
            try:
                query = self._calibrations.get_nowait()
            except queue.Empty:
                break
            self._calibrate_request(query, now)
        if self._calibration is not None:
            self._calibration_progress(now)
        self._serve_teaching(now)

    def _serve_teaching(self, now: float) -> None:
        """Closing-record queries and teach queries; a finished training swaps its model in."""
        while True:
            try:
                query = self._closing_queries.get_nowait()
            except queue.Empty:
                break
            body = self.teacher.answer_closing(list(query.parameters))
            self._answer(query, keys.closing(self.site.site, self.door.id),
                         {"schema": keys.CLOSING_SCHEMA, "door": self.door.id, **body})
        while True:
            try:
                query = self._teach_queries.get_nowait()
            except queue.Empty:
                break
            reply = self.teacher.teach(list(query.parameters), now)
            if reply is None:
                self._training_query = query  # answered when the training thread is done
                self.log.info("closing model training started")
            else:
                self._teach_reply(query, reply)
        if self._training_query is not None:
            reply = self.teacher.poll()
            if reply is not None:
                if self._monitor is not None:
                    self._monitor.model = self.teacher.model  # hot swap: the next closing uses it
                self._teach_reply(self._training_query, reply)
                self._training_query = None

    def _teach_reply(self, query: zenoh.Query, body: dict[str, Any]) -> None:
        self._answer(query, keys.teach(self.site.site, self.door.id),
                     {"schema": keys.TEACH_SCHEMA, "door": self.door.id, **body})
        if body.get("status") in ("refused", "failed"):
            self.log.info("teach request not done", fields={"reason": body.get("reason")})

    def _answer(self, query: zenoh.Query, key: str, body: dict[str, Any]) -> None:
        try:
            query.reply(key, dumps(body))
        except zenoh.ZError as exc:  # the asker may have gone
            self.log.debug("reply not sent", fields={"key": key, "error": str(exc)})
        finally:
            query.drop()

    def _reply(self, query: zenoh.Query, body: dict[str, Any]) -> None:
        try:
            query.reply(keys.calibrate(self.site.site, self.door.id),
                        dumps({"schema": keys.CALIBRATE_SCHEMA, "door": self.door.id, **body}))
        except zenoh.ZError as exc:  # the asker may have gone: the calibration itself goes on
            self.log.debug("calibrate reply not sent", fields={"error": str(exc)})

    def _refuse(self, query: zenoh.Query, reason: str, why: str) -> None:
        self._reply(query, {"status": "refused", "reason": reason, "message": why})
        query.drop()
        self.log.info("calibration refused", fields={"reason": reason})

    def _calibrate_request(self, query: zenoh.Query, now: float) -> None:
        assert self.tracker is not None and self.link is not None
        try:
            seconds = _seconds(query.parameters.get("seconds"))
        except ValueError as exc:
            self._refuse(query, "bad_request", str(exc))
            return
        health = self.link.health()
        if self._calibration is not None or self.tracker.detector.calibrating:
            self._refuse(query, "already_running", "a calibration is already running on this door")
            return
        if (health.state is not LinkState.CONNECTED or health.last_sample_age_s is None
                or health.last_sample_age_s > self.door.thresholds.offline_after_s):
            self._refuse(query, "board_offline", f"no samples from the board ({health.state})")
            return
        e = self._last_estimate
        if e is not None and not e.still:
            self._refuse(query, "door_moving", "the leaf is moving; calibrate with it at rest")
            return
        self._calibration = _Calibration(query, seconds, now, next_progress=now + PROGRESS_S)
        self._publish(self.tracker.detector.calibration_started(now, source="query", seconds=seconds))
        self._reply(query, {"status": "started", "seconds": seconds})

    def _calibration_progress(self, now: float) -> None:
        c = self._calibration
        assert c is not None and self.tracker is not None
        e = self._last_estimate
        if e is not None and not e.still:
            self._finish_calibration(now, None, "door_moving: the leaf moved during the calibration")
            return
        if now >= c.next_progress and now - c.started < c.seconds:
            c.next_progress = now + PROGRESS_S
            self._reply(c.query, {"status": "running", "elapsed_s": round(now - c.started, 1),
                                  "seconds": c.seconds, "samples": len(c.samples)})
        if now - c.started < c.seconds:
            return
        pipeline = self.tracker.pipeline
        policy = StillnessPolicy(min_duration_s=0.9 * c.seconds)
        # Raw board-frame samples, like a stored document's stationary section; a bench (six-position)
        # section of the stored document corrects them first, as it will every sample afterwards.
        bench = self._stored.bench if self._stored is not None else None
        try:
            cal = calibrate_stationary(c.samples, hello=pipeline.hello, policy=policy, bench=bench)
        except CalibrationRefused as exc:
            self._finish_calibration(now, None, str(exc))
            return
        self._finish_calibration(now, cal, None)

    def _finish_calibration(self, now: float, cal: Any, failure: str | None) -> None:
        c = self._calibration
        assert c is not None and self.tracker is not None
        self._calibration = None
        detector = self.tracker.detector
        if cal is None:
            self._publish(detector.calibration_failed(failure or "refused", now, source="query"))
            self._reply(c.query, {"status": "failed", "reason": failure})
            c.query.drop()
            return
        hello = self.tracker.pipeline.hello
        base = self._stored if self._stored is not None else CalibrationDocument.new(
            hello.board_id if hello else "unknown", hello)
        doc = base.with_section(cal)
        # The leaf stays where it is: the new estimator starts from the current angle (the calibration
        # was made at rest, so the angle did not change while it ran).
        self._publish(self.tracker.finish(now)[1])  # the replaced pipeline's stream ends here
        old = self.tracker.pipeline
        angle = old.estimator.angle_deg if old.estimator and not old.referencing else 0.0
        # a leaf whose frame is still searched for stays so: its estimator's angle is relative
        pipeline = self._pipeline(doc, at_frame=not old.referencing)
        if pipeline.estimator is not None and angle:
            pipeline.estimator.rezero(angle, max(self._last_estimate.uncertainty_deg, 0.1)
                                      if self._last_estimate else 1.0)
        self.tracker = DoorTracker(self.door, pipeline, detector=detector)
        try:
            self.store.save_calibration(doc)
            self._stored = doc
        except OSError as exc:
            self.log.error("calibration not saved", fields={"error": str(exc)})
        assert pipeline.estimator is not None  # a pipeline made with a stationary section has one
        noise = pipeline.estimator.noise
        result = {"samples": cal.samples, "duration_s": round(cal.duration_s, 3),
                  "odr_hz": round(cal.odr_hz, 3),
                  "gyro_offset_dps": [round(v, 5) for v in cal.gyro_offset_dps.value],
                  "gravity_g": [round(v, 5) for v in cal.gravity_g.value]}
        self._publish(detector.calibration_done(noise, now, source="query", **result))
        self._reply(c.query, {"status": "done", "result": result})
        c.query.drop()
        self.log.info("calibration done", fields={"samples": cal.samples})


def _seconds(raw: str | None) -> float:
    if raw is None or raw == "":
        return CALIBRATE_DEFAULT_S
    try:
        s = float(raw)
    except ValueError:
        raise ValueError(f"seconds must be a number, not {raw!r}") from None
    if not (math.isfinite(s) and CALIBRATE_MIN_S <= s <= CALIBRATE_MAX_S):
        raise ValueError(f"seconds must be between {CALIBRATE_MIN_S:g} and {CALIBRATE_MAX_S:g}, not {raw}")
    return s


def run_worker(site: SiteConfig, door: DoorSpec, *, stop: threading.Event | Any,
               heartbeat: Callable[[], None] | None = None) -> int:
    """Run one door until `stop` is set; 0 then. Errors that stop the door propagate (the supervisor
    restarts the worker)."""
    return DoorWorker(site, door, stop, heartbeat).run()


def worker_main(config_path: str, door_id: str, stop: Any, heartbeat: Any) -> None:
    """The supervisor's process target: `heartbeat` is a shared multiprocessing Value('d') (or a
    callable); the worker writes its monotonic clock into it."""
    site = load_config(config_path)
    code = run_worker(site, site.door(door_id), stop=stop, heartbeat=heartbeat_writer(heartbeat))
    if code:
        raise SystemExit(code)


def heartbeat_writer(heartbeat: Any) -> Callable[[], None] | None:
    """The beat a process target gets: a callable (or None) as is; a shared Value('d') is written
    with the monotonic clock."""
    if heartbeat is None or callable(heartbeat):
        return heartbeat

    def beat() -> None:
        heartbeat.value = time.monotonic()
    return beat
