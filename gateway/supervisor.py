"""The building daemon's supervisor: one worker process per door, kept alive (docs/config.md).

With `doors_per_worker` N > 1 a process serves a group of up to N doors (gateway/worker_group.py):
the supervisor watches, restarts and reports the group's process as it would a door's, and the
status document still lists every door, each with its group's process. A reload that adds, removes
or changes a door restarts that door's group only; added doors fill the groups a reload restarts
anyway, then new groups.

A door's board or code failing must never take another door down, so every door runs in its own
process (spawned from a forkserver, never forked from this process with its Zenoh threads). The
supervisor only watches: a worker's exit (its process sentinel) or its silence (a shared heartbeat
value that stops changing for `hung_after_s`) schedules a restart after a capped exponential backoff,
reported in the log and on `site/<site>/gateway/status`. The embedded Zenoh router lives here, so
workers come and go without subscribers losing their session.
"""

from __future__ import annotations

import contextlib
import fcntl
import importlib
import json
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.context import BaseContext
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any, Literal

from gateway import logs
from gateway.config import ConfigError, DoorSpec, SiteConfig, dump_config, load_config

log = logging.getLogger(__name__)

STATUS_SCHEMA = 1
DEFAULT_TARGET = "gateway.worker:worker_main"
GROUP_TARGET = "gateway.worker_group:group_main"
GROUP_SEPARATOR = ","  # gateway/worker_group.py GROUP_SEPARATOR: a group's door ids in one argument
# A dot cannot appear in a door id, so the supervisor's files never collide with a door's directory.
SUPERVISOR_DIR = ".gateway"
# Set to a directory: every worker's main thread runs under cProfile and leaves <door>.<pid>.prof there.
PROFILE_ENV = "DOORWATCH_PROFILE_DIR"


def status_key(site: str) -> str:
    return f"site/{site}/gateway/status"


@dataclass(frozen=True, slots=True)
class Backoff:
    """Restart delay after the n-th consecutive failure: initial_s * factor**(n-1), at most max_s.

    A worker that ran `reset_after_s` before failing starts the count again, so one crash a day
    restarts at once while a crash loop settles at one attempt every max_s."""

    initial_s: float = 0.25
    factor: float = 2.0
    max_s: float = 30.0
    reset_after_s: float = 60.0

    def delay(self, failures: int) -> float:
        return min(self.max_s, self.initial_s * self.factor ** max(0, failures - 1))


@dataclass(frozen=True, slots=True)
class Timing:
    hung_after_s: float = 5.0  # a running worker's heartbeat unchanged this long: hung
    startup_grace_s: float = 30.0  # first heartbeat due within this (imports, opening the port)
    stop_timeout_s: float = 5.0  # after `stop` is set, then SIGKILL
    poll_s: float = 0.1  # heartbeat checks; exits wake the loop at once


class ReloadRefused(Exception):
    """A new config that cannot be applied to the running daemon (the old one stays in force)."""


@dataclass(frozen=True, slots=True)
class ReloadPlan:
    added: tuple[str, ...]
    removed: tuple[str, ...]
    changed: tuple[str, ...]
    unchanged: tuple[str, ...]


def plan_reload(old: SiteConfig, new: SiteConfig) -> ReloadPlan:
    """Which doors a reload starts, stops, restarts and leaves alone.

    Site-wide settings a worker reads (state_dir, angle rate, event history) restart every door;
    the site id and the Zenoh settings cannot change under running subscribers: refused."""
    if new.site != old.site:
        raise ReloadRefused(f"site id changed from {old.site!r} to {new.site!r}: restart the daemon")
    if new.zenoh != old.zenoh:
        raise ReloadRefused("[zenoh] settings changed: the router cannot be replaced live; restart")
    if new.doors_per_worker != old.doors_per_worker:
        raise ReloadRefused(f"doors_per_worker changed from {old.doors_per_worker} to "
                            f"{new.doors_per_worker}: every worker would be regrouped; restart the daemon")
    site_wide = (old.state_dir, old.angle_rate_hz, old.event_history_s) != (
        new.state_dir, new.angle_rate_hz, new.event_history_s,
    )
    old_doors = {d.id: d for d in old.doors}
    new_doors = {d.id: d for d in new.doors}
    added = tuple(i for i in new_doors if i not in old_doors)
    removed = tuple(i for i in old_doors if i not in new_doors)
    common = [i for i in new_doors if i in old_doors]
    changed = tuple(i for i in common if site_wide or new_doors[i] != old_doors[i])
    unchanged = tuple(i for i in common if i not in changed)
    return ReloadPlan(added, removed, changed, unchanged)


WorkerState = Literal["starting", "running", "backoff", "stopping"]


@dataclass(slots=True)
class _Slot:
    """One worker process: a door's, or a group's (`grouped`) serving `doors`."""

    doors: tuple[DoorSpec, ...]
    grouped: bool = False
    process: BaseProcess | None = None
    stop: Any = None  # multiprocessing Event of the current process
    heartbeat: Any = None  # multiprocessing Value('d') the worker changes at least every 0.5 s
    started_at: float = 0.0
    beat_value: float = 0.0
    beat_at: float | None = None  # supervisor clock when the value last changed; None: not yet
    failures: int = 0
    restarts: int = 0
    last_exit: int | None = None
    next_start: float | None = None
    stop_deadline: float | None = None
    then: Literal["remove", "start"] = "remove"  # what follows a requested stop
    replacement: tuple[DoorSpec, ...] | None = None  # the doors it runs next (then == "start")
    since: float = field(default_factory=time.time)

    @property
    def door(self) -> DoorSpec:
        """A single-door worker's door (a group's first)."""
        return self.doors[0]

    @property
    def door_ids(self) -> tuple[str, ...]:
        return tuple(d.id for d in self.doors)

    @property
    def state(self) -> WorkerState:
        if self.stop_deadline is not None:
            return "stopping"
        if self.process is None:
            return "backoff"
        return "running" if self.beat_at is not None else "starting"


def _process_token(pid: int) -> str | None:
    """Something that tells one process from a later one that reuses its pid (Linux: its start time
    in /proc), or None if the process is gone."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        pass  # exists, owned by someone else
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return "alive"  # no procfs: existence is all we can know
    return stat.rsplit(")", 1)[-1].split()[19]  # field 22, starttime (fields counted after the name)


def _worker_entry(
    target: str, config_path: str, door_id: str, stop: Any, heartbeat: Any, log_level: int, log_format: str,
    supervisor: tuple[int, str | None] = (0, None),
) -> None:
    """The worker process's first frame: logging, signals and a parent watch, then the worker itself."""
    logs.configure(log_level, log_format)  # type: ignore[arg-type]
    # The terminal's Ctrl-C and hang-up reach the whole process group; they are the supervisor's to act on.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    # SIGTERM sent to the worker itself (systemd KillMode=control-group): stop cleanly, persisting state.
    # Set from a thread: Event.set takes a lock the interrupted main thread may be holding.
    signal.signal(signal.SIGTERM, lambda *_: threading.Thread(target=stop.set, daemon=True).start())
    # The parent is the forkserver, which outlives a killed supervisor while workers exist: watch the
    # supervisor itself, so an orphan never keeps the port and state files from a new daemon.
    supervisor_pid, token = supervisor

    def watch_supervisor() -> None:
        while not stop.wait(0.5):
            if supervisor_pid and _process_token(supervisor_pid) != token:
                logs.door_logger(__name__, door_id).error("supervisor gone: stopping",
                                                          fields={"supervisor_pid": supervisor_pid})
                stop.set()

    threading.Thread(target=watch_supervisor, name="supervisor-watch", daemon=True).start()
    module_name, _, func_name = target.partition(":")
    profile_dir = os.environ.get(PROFILE_ENV)
    try:
        func = getattr(importlib.import_module(module_name), func_name)
        if profile_dir:
            _profiled(Path(profile_dir) / f"{door_id}.{os.getpid()}.prof", func, config_path, door_id, stop,
                      heartbeat)
        else:
            func(config_path, door_id, stop, heartbeat)
    except SystemExit:
        raise  # the worker's own exit status
    except BaseException:
        logs.door_logger(__name__, door_id).exception("worker failed")
        raise SystemExit(1) from None


def _profiled(path: Path, func: Callable[..., None], *args: Any) -> None:
    """Run the worker's main thread under cProfile and write its stats to `path` when it returns
    (bench/scale.py --profile: where a worker's CPU goes). Diagnostics only: it slows the worker."""
    import cProfile

    profiler = cProfile.Profile()
    try:
        profiler.runcall(func, *args)
    finally:
        path.parent.mkdir(parents=True, exist_ok=True)
        profiler.dump_stats(path)


class Supervisor:
    """Keeps one worker per door of `config` running; `run()` is the daemon's main loop.

    Thread-safe requests (`request_stop`, `request_reload`) wake the loop; signal handlers use them."""

    def __init__(
        self,
        config: SiteConfig,
        *,
        target: str = DEFAULT_TARGET,
        group_target: str = GROUP_TARGET,
        backoff: Backoff = Backoff(),
        timing: Timing = Timing(),
        context: BaseContext | None = None,
        log_format: logs.LogFormat = "text",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.target = target
        self.group_target = group_target
        self.backoff = backoff
        self.timing = timing
        self.log_format = log_format
        self.clock = clock
        grouped = config.doors_per_worker > 1
        self.ctx = context if context is not None else _default_context(group_target if grouped else target)
        # Keyed by door id (one door per worker) or by group name ("group-3")
        self.slots: dict[str, _Slot] = {}
        self._groups_made = 0
        self._lock = threading.Lock()  # guards slots/config against the status queryable's thread
        # Plain flags, not threading.Events: a signal handler runs between two bytecodes of the main
        # thread, possibly inside an Event's lock, and must never wait on it.
        self._stop_requested = False
        self._reload_requested = False
        self._reload_source: SiteConfig | None = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._session: Any = None
        self._status_pub: Any = None
        self._status_queryable: Any = None
        self._lock_file: Any = None
        self.snapshot_path = config.state_dir / SUPERVISOR_DIR / "config.toml"
        self.log = logs.door_logger(__name__, None, config.site)

    # -- requests (any thread, signal handlers) ----------------------------------------------------

    def request_stop(self) -> None:
        self._stop_requested = True
        self._wake()

    def request_reload(self, config: SiteConfig | None = None) -> None:
        """Reload from the config file (or apply `config`, for embedding and tests)."""
        self._reload_source = config
        self._reload_requested = True
        self._wake()

    def _wake(self) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self._wake_w, b"\0")

    # -- lifecycle ---------------------------------------------------------------------------------

    def run(self, *, ready: Callable[[], None] | None = None) -> int:
        """Start everything, supervise until a stop is requested, stop everything; the exit status."""
        try:
            self.start()
        except (OSError, RuntimeError) as exc:
            self.log.error("cannot start", fields={"error": str(exc)})
            self.close()
            return 1
        if ready is not None:
            ready()
        try:
            while not self._stop_requested:
                if self._reload_requested:
                    self._reload_requested = False
                    try:
                        self._reload()
                    except Exception:  # a reload bug must not take the running doors down
                        self.log.exception("reload failed: keeping the running config")
                self.poll()
                self._sleep()
        finally:
            self.shutdown()
        return 0

    def start(self) -> None:
        self._take_state_dir()
        self._write_snapshot(self.config)
        self._open_zenoh()
        self.log.info(
            "supervisor started",
            fields={"doors": len(self.config.doors), "zenoh_mode": self.config.zenoh.mode,
                    "endpoints": list(self.config.zenoh.worker_endpoints()), "pid": os.getpid()},
        )
        with self._lock:
            if self.config.doors_per_worker == 1:
                for door in self.config.doors:
                    self.slots[door.id] = _Slot((door,))
                    self._spawn(self.slots[door.id])
            else:
                self._new_groups(self.config.doors)
        self._publish("started")

    def _new_groups(self, doors: tuple[DoorSpec, ...] | list[DoorSpec]) -> list[str]:
        """Start slots for `doors` in groups of doors_per_worker, in config order; their keys."""
        n = self.config.doors_per_worker
        keys: list[str] = []
        for lo in range(0, len(doors), n):
            self._groups_made += 1
            key = f"group-{self._groups_made}"
            self.slots[key] = _Slot(tuple(doors[lo:lo + n]), grouped=True)
            self._spawn(self.slots[key])
            keys.append(key)
        return keys

    def shutdown(self) -> None:
        """Stop every worker (stop event, then SIGKILL after stop_timeout_s), then close Zenoh."""
        self.log.info("stopping", fields={"workers": len(self.slots)})
        deadline = self.clock() + self.timing.stop_timeout_s
        with self._lock:
            slots = list(self.slots.values())
        for slot in slots:
            if slot.stop is not None:
                _set_event(slot.stop)
        for slot in slots:
            p = slot.process
            if p is None:
                continue
            p.join(max(0.0, deadline - self.clock()))
            if p.is_alive():
                self._door_log(slot).warning("worker did not stop in time: killed",
                                             fields={"pid": p.pid, "timeout_s": self.timing.stop_timeout_s})
                p.kill()
                p.join(2.0)
            self._door_log(slot).info("worker stopped", fields={"exitcode": p.exitcode})
            slot.last_exit, slot.process = p.exitcode, None
        self._publish("stopped")
        with self._lock:
            self.slots.clear()
        self.close()

    def close(self) -> None:
        for handle in (self._status_queryable, self._status_pub):
            if handle is not None:
                with contextlib.suppress(Exception):
                    handle.undeclare()
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()
        self._session = self._status_pub = self._status_queryable = None
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._wake_r = self._wake_w = -1

    # -- the loop ----------------------------------------------------------------------------------

    def poll(self) -> None:
        """One look at every worker: exits, silences, due restarts, finished stops."""
        now = self.clock()
        events: list[tuple[str, str, dict[str, Any]]] = []
        with self._lock:
            for key, slot in list(self.slots.items()):
                try:
                    for name, details, doors in self._poll_slot(key, slot, now):
                        extra = {"group": list(doors)} if slot.grouped else {}
                        events += [(name, d, {**details, **extra}) for d in doors]
                except Exception:  # a fault around one door must not end the supervision of the others
                    self._door_log(slot).exception("supervising this worker failed")
        for name, door_id, details in events:
            self._publish(name, door_id, details)

    def _poll_slot(self, key: str, slot: _Slot, now: float,
                   ) -> list[tuple[str, dict[str, Any], tuple[str, ...]]]:
        """Status events: (name, details, the doors they concern)."""
        out: list[tuple[str, dict[str, Any], tuple[str, ...]]] = []
        p = slot.process
        if slot.stop_deadline is not None:  # a stop we asked for (reload)
            if p is not None and p.is_alive() and now < slot.stop_deadline:
                return out
            if p is not None and p.is_alive():
                self._door_log(slot).warning("worker did not stop in time: killed", fields={"pid": p.pid})
                p.kill()
                p.join(2.0)
            if p is not None:
                slot.last_exit = p.exitcode
                self._door_log(slot).info("worker stopped", fields={"exitcode": p.exitcode})
            slot.process, slot.stop_deadline = None, None
            if slot.then == "remove" or not slot.replacement:
                del self.slots[key]
                out.append(("worker_removed", {"exitcode": slot.last_exit}, slot.door_ids))
            else:
                old = slot.door_ids
                slot.doors, slot.replacement, slot.failures = slot.replacement, None, 0
                self._spawn(slot)
                gone = tuple(d for d in old if d not in slot.door_ids)
                if gone:  # doors a reload removed from a group that goes on with the others
                    out.append(("worker_removed", {"exitcode": slot.last_exit}, gone))
                out.append(("worker_replaced", {"pid": slot.process.pid if slot.process else None},
                            slot.door_ids))
            return out
        if p is None:  # backing off
            if slot.next_start is not None and now >= slot.next_start:
                slot.next_start = None
                slot.restarts += 1
                self._spawn(slot)
                out.append(("worker_restarted", {"restarts": slot.restarts, "pid": slot.process.pid
                                                  if slot.process else None}, slot.door_ids))
            return out
        beat = slot.heartbeat.value
        if beat != slot.beat_value:
            if slot.beat_at is None:
                startup_s = round(now - slot.started_at, 3)
                self._door_log(slot).info("worker running", fields={"pid": p.pid, "startup_s": startup_s})
            slot.beat_value, slot.beat_at = beat, now
        if not p.is_alive():
            p.join(0)
            why = {"exitcode": p.exitcode, **_exit_reason(p.exitcode)}
            out.append(self._failed(slot, now, "worker_exited", why))
            return out
        silent_for = now - (slot.beat_at if slot.beat_at is not None else slot.started_at)
        allowed = self.timing.hung_after_s if slot.beat_at is not None else self.timing.startup_grace_s
        if silent_for > allowed:
            p.kill()  # it does not answer its heartbeat; it will not answer a stop request either
            p.join(2.0)
            why = {"silent_s": round(silent_for, 3), "started": slot.beat_at is not None, "pid": p.pid}
            out.append(self._failed(slot, now, "worker_hung", why))
        return out

    def _failed(
        self, slot: _Slot, now: float, name: str, why: dict[str, Any],
    ) -> tuple[str, dict[str, Any], tuple[str, ...]]:
        ran_s = now - slot.started_at
        slot.failures = 1 if ran_s >= self.backoff.reset_after_s else slot.failures + 1
        delay = self.backoff.delay(slot.failures)
        slot.last_exit = slot.process.exitcode if slot.process is not None else None
        slot.process, slot.stop, slot.heartbeat = None, None, None
        slot.next_start, slot.since = now + delay, time.time()
        details = {**why, "ran_s": round(ran_s, 3), "failures": slot.failures,
                   "restart_in_s": round(delay, 3)}
        message = "worker exited" if name == "worker_exited" else "worker hung: killed"
        self._door_log(slot).warning(message, fields=details)
        return name, details, slot.door_ids

    def _spawn(self, slot: _Slot) -> None:
        slot.stop = self.ctx.Event()
        # No lock: a worker killed inside a locked write would leave the supervisor blocked on its read;
        # an aligned 8-byte store is atomic on every platform this runs on.
        slot.heartbeat = self.ctx.Value("d", 0.0, lock=False)
        slot.beat_value, slot.beat_at = 0.0, None
        level = logging.getLogger().getEffectiveLevel()
        target = self.group_target if slot.grouped else self.target
        name = f"doors-{slot.door_ids[0]}+{len(slot.doors) - 1}" if slot.grouped else f"door-{slot.door.id}"
        process = self.ctx.Process(
            target=_worker_entry,
            args=(target, str(self.snapshot_path), GROUP_SEPARATOR.join(slot.door_ids), slot.stop,
                  slot.heartbeat, level, self.log_format, (os.getpid(), _process_token(os.getpid()))),
            name=name,
            daemon=True,  # an exception in the supervisor must not leave workers behind
        )
        now = self.clock()
        try:
            process.start()
        except OSError as exc:  # out of processes or descriptors: retry later, like a crash
            slot.failures += 1
            slot.process, slot.stop, slot.heartbeat = None, None, None
            delay = self.backoff.delay(slot.failures)
            slot.next_start, slot.started_at = now + delay, now
            self._door_log(slot).error("cannot start worker", fields={
                "error": str(exc), "failures": slot.failures, "restart_in_s": delay})
            return
        slot.process, slot.started_at, slot.since = process, now, time.time()
        ports = [d.port for d in slot.doors] if slot.grouped else slot.door.port
        self._door_log(slot).info("worker started", fields={"pid": process.pid, "port": ports})

    def _sleep(self) -> None:
        """Until a worker exits, a request arrives, a restart is due or the next heartbeat check."""
        now = self.clock()
        timeout = self.timing.poll_s
        with self._lock:
            waits: list[Any] = [self._wake_r]
            for slot in self.slots.values():
                if slot.process is not None:
                    waits.append(slot.process.sentinel)
                if slot.next_start is not None:
                    timeout = min(timeout, max(0.0, slot.next_start - now))
        ready = multiprocessing.connection.wait(waits, timeout)
        if self._wake_r in ready:
            with contextlib.suppress(BlockingIOError, OSError):
                os.read(self._wake_r, 4096)

    # -- reload ------------------------------------------------------------------------------------

    def _reload(self) -> None:
        new = self._reload_source
        self._reload_source = None
        if new is None:
            if self.config.path is None:
                self.log.error("reload refused", fields={"error": "the running config has no file"})
                self._publish("reload_refused", details={"error": "no config file"})
                return
            try:
                new = load_config(self.config.path)
            except ConfigError as exc:
                self.log.error("reload refused: keeping the running config", fields={"error": str(exc)})
                self._publish("reload_refused", details={"error": str(exc)})
                return
        try:
            plan = plan_reload(self.config, new)
        except ReloadRefused as exc:
            self.log.error("reload refused: keeping the running config", fields={"error": str(exc)})
            self._publish("reload_refused", details={"error": str(exc)})
            return
        try:
            self._write_snapshot(new)
        except OSError as exc:
            self.log.error("reload refused: cannot write the config snapshot", fields={"error": str(exc)})
            self._publish("reload_refused", details={"error": str(exc)})
            return
        self.apply(new, plan)

    def apply(self, new: SiteConfig, plan: ReloadPlan) -> None:
        """Start added doors, stop removed ones, restart changed ones; unchanged workers keep running."""
        now = self.clock()
        new_doors = {d.id: d for d in new.doors}
        with self._lock:
            self.config = new
            if new.doors_per_worker > 1:
                self._apply_groups(new, plan, now)
            else:
                self._apply_doors(new_doors, plan, now)
        self.log.info("reloaded", fields={"added": list(plan.added), "removed": list(plan.removed),
                                          "changed": list(plan.changed), "unchanged": len(plan.unchanged)})
        self._publish("reloaded", details={"added": list(plan.added), "removed": list(plan.removed),
                                           "changed": list(plan.changed)})

    def _apply_doors(self, new_doors: dict[str, DoorSpec], plan: ReloadPlan, now: float) -> None:
        for door_id in plan.removed:
            self._retire(self.slots[door_id], now, then="remove")
        for door_id in plan.changed:
            self._retire(self.slots[door_id], now, then="start", replacement=(new_doors[door_id],))
        for door_id in plan.unchanged:
            self.slots[door_id].doors = (new_doors[door_id],)  # equal, but the new object is the current one
        for door_id in plan.added:
            if door_id in self.slots:  # removed by an earlier reload, still stopping: start after it
                self.slots[door_id].then, self.slots[door_id].replacement = "start", (new_doors[door_id],)
                continue
            slot = self.slots[door_id] = _Slot((new_doors[door_id],))
            self._spawn(slot)

    def _apply_groups(self, new: SiteConfig, plan: ReloadPlan, now: float) -> None:
        """A group with a removed or changed door restarts (with its other doors); the others are not
        touched. Added doors go where their old process still runs (a door re-added while its removal
        is in progress: never two processes on one port), then into groups restarting anyway, then
        into new groups."""
        new_doors = {d.id: d for d in new.doors}
        n = new.doors_per_worker
        gone, changed = set(plan.removed), set(plan.changed)
        for slot in self.slots.values():
            stopping = slot.stop_deadline is not None
            current = (slot.replacement or ()) if stopping else slot.doors
            nxt = tuple(new_doors[d.id] for d in current if d.id not in gone)
            if stopping:
                slot.then, slot.replacement = ("start", nxt) if nxt else ("remove", None)
            elif len(nxt) != len(current) or any(d.id in changed for d in current):
                self._retire(slot, now, then="start" if nxt else "remove", replacement=nxt or None)
            else:
                slot.doors = nxt  # equal, but the new objects are the current ones
        added = [new_doors[i] for i in plan.added]
        for door in list(added):
            owner = next((s for s in self.slots.values() if s.stop_deadline is not None
                          and door.id in s.door_ids), None)
            if owner is not None:
                owner.then, owner.replacement = "start", (*(owner.replacement or ()), door)
                added.remove(door)
        for slot in self.slots.values():
            while added and slot.stop_deadline is not None and slot.then == "start" \
                    and len(slot.replacement or ()) < n:
                slot.replacement = (*(slot.replacement or ()), added.pop(0))
        self._new_groups(added)

    def _retire(self, slot: _Slot, now: float, *, then: Literal["remove", "start"],
                replacement: tuple[DoorSpec, ...] | None = None) -> None:
        slot.then, slot.replacement = then, replacement
        slot.next_start = None
        if slot.process is None:  # backing off: nothing to stop
            slot.stop_deadline = now
            return
        _set_event(slot.stop)
        slot.stop_deadline = now + self.timing.stop_timeout_s
        self._door_log(slot).info("stopping worker", fields={"pid": slot.process.pid, "then": then})

    # -- state directory, snapshot, zenoh, status --------------------------------------------------

    def _take_state_dir(self) -> None:
        """One daemon per state directory: two would fight over the same ports and state files."""
        directory = self.config.state_dir / SUPERVISOR_DIR
        directory.mkdir(parents=True, exist_ok=True)
        handle = (directory / "lock").open("a+")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise RuntimeError(f"{self.config.state_dir}: another gateway daemon is running on it") from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        self._lock_file = handle

    def _write_snapshot(self, config: SiteConfig) -> None:
        """The accepted config for workers (re)started from now on; replaced atomically."""
        self.snapshot_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.snapshot_path.with_suffix(".tmp")
        tmp.write_text(dump_config(config), encoding="utf-8")
        os.replace(tmp, self.snapshot_path)

    def _open_zenoh(self) -> None:
        import zenoh

        z = self.config.zenoh
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(z.mode))
        if z.mode != "client":
            conf.insert_json5("listen/endpoints", json.dumps(list(z.listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(z.connect)))
        # Explicit endpoints only: two daemons on one LAN must not merge by multicast discovery.
        conf.insert_json5("scouting/multicast/enabled", "false")
        try:
            self._session = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise RuntimeError(f"cannot open the Zenoh {z.mode} session: {exc}") from exc
        key = status_key(self.config.site)
        self._status_pub = self._session.declare_publisher(key)
        self._status_queryable = self._session.declare_queryable(key, self._answer_status)

    def _answer_status(self, query: Any) -> None:
        with contextlib.suppress(Exception):  # a query racing the shutdown
            query.reply(status_key(self.config.site), json.dumps(self.status()))

    def status(self, event: str = "status", door: str | None = None,
               details: dict[str, Any] | None = None) -> dict[str, Any]:
        """The status document published on `site/<site>/gateway/status` (docs/config.md)."""
        workers: dict[str, dict[str, Any]] = {}
        with self._lock:
            for key, s in self.slots.items():
                entry: dict[str, Any] = {
                    "state": s.state,
                    "pid": s.process.pid if s.process is not None else None,
                    "restarts": s.restarts,
                    "failures": s.failures,
                    "last_exit": s.last_exit,
                    "since": s.since,
                }
                if s.grouped:
                    entry["group"] = key
                # a door re-added while its group stops is listed with that group (it starts after it)
                waiting = [d.id for d in (s.replacement or ()) if d.id not in s.door_ids]
                for door_id in (*s.door_ids, *waiting):
                    workers[door_id] = dict(entry)
        doc: dict[str, Any] = {"schema": STATUS_SCHEMA, "site": self.config.site, "time": time.time(),
                               "event": event, "pid": os.getpid()}
        if door is not None:
            doc["door"] = door
        doc["details"] = details or {}
        doc["workers"] = workers
        return doc

    def _publish(self, event: str, door: str | None = None, details: dict[str, Any] | None = None) -> None:
        if self._status_pub is None:
            return
        try:
            self._status_pub.put(json.dumps(self.status(event, door, details)))
        except Exception as exc:  # status is a report: failing to send it must not stop supervision
            self.log.warning("status not published", fields={"error": str(exc), "event": event})

    def _door_log(self, slot: _Slot) -> logs.DoorLogger:
        return logs.door_logger(__name__, GROUP_SEPARATOR.join(slot.door_ids), self.config.site)


def _exit_reason(exitcode: int | None) -> dict[str, Any]:
    if exitcode is not None and exitcode < 0:
        with contextlib.suppress(ValueError):
            return {"signal": signal.Signals(-exitcode).name}
    return {}


def _default_context(target: str) -> BaseContext:
    """Forkserver with the worker's imports preloaded: a restart forks a warm interpreter in
    milliseconds instead of re-importing numpy and zenoh, yet never inherits the router's threads."""
    ctx = multiprocessing.get_context("forkserver")
    module = target.partition(":")[0]
    ctx.set_forkserver_preload([module])  # a group's module imports the door worker's
    return ctx


def _set_event(event: Any, timeout_s: float = 1.0) -> None:
    """Set a process-shared Event without risking the loop: a worker killed -9 while inside the
    Event's lock leaves it held forever, and the supervisor must not hang on a dead door."""
    t = threading.Thread(target=event.set, name="set-stop", daemon=True)
    t.start()
    t.join(timeout_s)
