"""Several doors in one worker process (`doors_per_worker` > 1; docs/config.md, "Worker groups").

A worker process per door pays its wake-ups once per door: at 104 Hz with 20 ms batches, 64
processes each woke (two threads) 50 times a second, and the cold caches after every sleep cost
several times the per-sample work (docs/performance.md, "Scale"). A group serves its doors with one
Zenoh session, one `PortReader` thread for all their serial ports and one loop: per batch the
reader wakes once, then the loop once, and every door's `DoorWorker.turn` runs on the batch's
warm caches.

Each door keeps everything that is its own: its `DoorWorker` (keys, journal, queryables,
calibration, teaching, persistence), its `SerialLink` (reconnects, backoff, health) and its state
directory. A door that raises is closed (its state persisted) and restarted inside the group after
the supervisor's backoff, while the others go on; a board that fails is its link's business and
stops nobody. What a group shares, it loses together: a crash or a hang of the process takes all
its doors down until the supervisor restarts it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from gateway import logs
from gateway.bus import worker_session
from gateway.config import DoorSpec, SiteConfig, load_config
from gateway.worker import HEARTBEAT_S, READ_BATCH_S, SESSION_RETRY_S, TICK_S, DoorWorker, heartbeat_writer
from sensors.link import PortReader

# A failed door's restart inside its group: the supervisor's policy for a process (gateway/supervisor.py).
RESTART_INITIAL_S, RESTART_FACTOR, RESTART_MAX_S, RESTART_RESET_AFTER_S = 0.25, 2.0, 30.0, 60.0
GROUP_SEPARATOR = ","  # door ids in a group's argument; ids never contain one


def restart_delay(failures: int) -> float:
    return min(RESTART_MAX_S, RESTART_INITIAL_S * RESTART_FACTOR ** max(0, failures - 1))


@dataclass
class _Member:
    door: DoorSpec
    worker: DoorWorker | None = None
    started: float = 0.0
    failures: int = 0
    next_start: float | None = 0.0  # monotonic time the door is (re)started; None while it runs


class WorkerGroup:
    """The loop of several doors; `run()` returns when `stop` is set."""

    def __init__(self, site: SiteConfig, doors: list[DoorSpec] | tuple[DoorSpec, ...],
                 stop: threading.Event | Any, heartbeat: Callable[[], None] | None = None) -> None:
        if not doors:
            raise ValueError("a worker group needs at least one door")
        self.site, self.stop = site, stop
        self._beat = heartbeat
        self._next_beat = 0.0
        self.members = [_Member(d) for d in doors]
        self.log = logs.door_logger(__name__, GROUP_SEPARATOR.join(d.id for d in doors), site.site)
        self.session: zenoh.Session | None = None
        self.reader: PortReader | None = None

    def run(self) -> int:
        try:
            if not self._open_session():
                return 0  # stopped before the router could be reached
            self.reader = PortReader(READ_BATCH_S, name="group-reader")
            while not self.stop.is_set():
                self._start_due()
                self.reader.wait(TICK_S)
                for m in self.members:
                    if m.worker is not None and not self.stop.is_set():
                        self._turn(m)
                self.beat()
            return 0
        finally:
            self._shutdown()

    def beat(self) -> None:
        now = time.monotonic()
        if self._beat is not None and now >= self._next_beat:
            self._beat()
            self._next_beat = now + HEARTBEAT_S

    def _open_session(self) -> bool:
        while not self.stop.is_set():
            self.beat()
            try:
                self.session = worker_session(self.site)
                return True
            except zenoh.ZError as exc:
                self.log.warning("zenoh router unreachable; retrying", fields={
                    "endpoints": list(self.site.zenoh.worker_endpoints()), "error": str(exc)})
                self.stop.wait(SESSION_RETRY_S)
        return False

    def _start_due(self) -> None:
        now = time.monotonic()
        for m in self.members:
            due = m.worker is None and m.next_start is not None and now >= m.next_start
            if due and not self.stop.is_set():
                self._start(m)
                self.beat()  # opening a door (its board, its stored state) takes a moment

    def _start(self, m: _Member) -> None:
        assert self.session is not None
        worker = DoorWorker(self.site, m.door, self.stop, session=self.session, port_reader=self.reader)
        m.worker, m.started, m.next_start = worker, time.monotonic(), None
        try:
            worker.open()
        except Exception as exc:
            self._failed(m, exc)

    def _turn(self, m: _Member) -> None:
        worker = m.worker
        assert worker is not None and worker.link is not None
        try:
            worker.turn(worker.link.read(timeout=0.0))
        except Exception as exc:
            self._failed(m, exc)

    def _failed(self, m: _Member, exc: BaseException) -> None:
        """One door's fault: it stops (state persisted) and restarts after a backoff; the group goes on."""
        ran_s = time.monotonic() - m.started
        m.failures = 1 if ran_s >= RESTART_RESET_AFTER_S else m.failures + 1
        delay = restart_delay(m.failures)
        door_log = logs.door_logger(__name__, m.door.id, self.site.site)
        door_log.error("door failed in its worker group: restarting it", exc_info=exc, fields={
            "error": repr(exc), "ran_s": round(ran_s, 3), "failures": m.failures, "restart_in_s": delay})
        worker, m.worker = m.worker, None
        m.next_start = time.monotonic() + delay
        if worker is not None:
            try:
                worker.close()
            except Exception:
                door_log.exception("door not closed cleanly")

    def _shutdown(self) -> None:
        for m in self.members:
            worker, m.worker = m.worker, None
            if worker is not None:
                try:
                    worker.close()
                except Exception:  # the other doors still persist their state
                    logs.door_logger(__name__, m.door.id, self.site.site).exception("door not closed cleanly")
        if self.reader is not None:
            self.reader.close()
        if self.session is not None:
            try:
                self.session.close()
            except zenoh.ZError as exc:
                self.log.debug("zenoh session close failed", fields={"error": str(exc)})
        self.log.info("worker group stopped")


def group_doors(site: SiteConfig, door_ids: str) -> list[DoorSpec]:
    """The doors named by a group's argument ("front,back,dock-2"), in that order."""
    ids = [i for i in door_ids.split(GROUP_SEPARATOR) if i]
    if not ids:
        raise ValueError(f"no door ids in {door_ids!r}")
    return [site.door(i) for i in ids]


def run_group(site: SiteConfig, doors: list[DoorSpec], *, stop: threading.Event | Any,
              heartbeat: Callable[[], None] | None = None) -> int:
    """Run the doors until `stop` is set; 0 then."""
    return WorkerGroup(site, doors, stop, heartbeat).run()


def group_main(config_path: str, door_ids: str, stop: Any, heartbeat: Any) -> None:
    """The supervisor's process target for a group: `door_ids` joined by GROUP_SEPARATOR; the
    heartbeat as in gateway/worker.py `worker_main`."""
    site = load_config(config_path)
    code = run_group(site, group_doors(site, door_ids), stop=stop, heartbeat=heartbeat_writer(heartbeat))
    if code:
        raise SystemExit(code)
