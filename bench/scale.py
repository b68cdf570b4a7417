"""Many doors on one gateway: CPU, memory, latency and samples lost through the real daemon.

    flock /tmp/cpu-bench.lock nice -n 5 .venv/bin/python bench/scale.py --doors 8,64,128 --odr 104 \
        --seconds 30 --sse --doors-per-worker 8,1
    .venv/bin/python bench/scale.py --doors 4 --odr 104 --seconds 20 --profile   # where a worker's CPU goes

For every (doors, ODR, doors per worker) cell: N prerecorded boards (`office-day` after a 15 s
rest, one seed per door, each board's whole stream simulated in one vectorized run and encoded
before the cell) run in separate *board processes* on ptys with stable link paths, one thread per
16 boards writing each `$IMU` line when the board's clock says it is due (and answering `HELLO`),
so what the workers cost is the workers' alone and 64 or 128 boards fit beside them (a live
simulation per board cost ~4 % of a core at 104 Hz). `python -m gateway run` (the real supervisor,
forkserver and workers; `doors_per_worker` from `--doors-per-worker`) reads them through config
ports that are those paths, exactly like real boards on /dev/serial/by-id/... After every door has
calibrated, over a window of `--seconds`:

- CPU per worker process and per door: utime + stime from /proc/<pid>/stat over the window, and
  all workers together as a share of one core; the supervisor (with the embedded Zenoh router)
  and the board processes too.
- PSS per worker and in total (/proc/<pid>/smaps_rollup): shared pages (the forkserver's preloaded
  imports) are split between the processes that share them, so the total is the real footprint.
- Latency board write -> angle at a Zenoh subscriber: the board process notes the host time at
  which it actually wrote each sample (how late the writes ran against the board clock is printed
  too: up to one sample period by design, more if the board process was starved; `t_us` -> write
  time, per door); every angle payload carries the
  `t_us` of the sample it was computed from, so its receive time minus that write time is the
  end-to-end latency (publication included). Same for events with a `t_us` (opened, closed,
  latched, ...) at an `AdvancedSubscriber` (`gateway.bus.subscribe_events`). p50/p99/max, and as
  a multiple of the sample period.
- Samples lost: lines the board could not write because the pty was full (the worker not reading
  fast enough), and the link's own count when the state snapshot carries one.
- Events lost: every door's journal (`journal?since=`) against the ids the subscriber got.

The event latency at an SSE client of the aggregator is measured when `web/` exists (see
`--sse`), else this prints the latency at the Zenoh event subscriber only and says so.
"""

from __future__ import annotations

import argparse
import array
import contextlib
import dataclasses
import itertools
import json
import math
import multiprocessing
import os
import pstats
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

SITE = "scale"
TICKS = os.sysconf("SC_CLK_TCK")
PAGE_KB = os.sysconf("SC_PAGE_SIZE") // 1024
DOORS_PER_BOARD_PROCESS = 16  # prerecorded boards: a process writes 16 boards' lines in ~3 % of a core


# -- /proc --------------------------------------------------------------------------------------------

def cpu_s(pid: int) -> float:
    """utime + stime of a process (all its threads), in seconds; 0 if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / TICKS


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds per thread name (Zenoh's runtime threads are named; Python's carry the process name)."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            raw = (task / "stat").read_text()
        except OSError:
            continue
        name = raw[raw.index("(") + 1: raw.rindex(")")]
        fields = raw.rsplit(")", 1)[1].split()
        kind = "main" if task.name == str(pid) else name.rstrip("0123456789-")
        out[kind] = out.get(kind, 0.0) + (int(fields[11]) + int(fields[12])) / TICKS
    return out


def memory_kb(pid: int) -> dict[str, int]:
    """Pss, Rss, Pss_Anon ... from smaps_rollup, in kB."""
    out: dict[str, int] = {}
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]:
            name, _, rest = line.partition(":")
            out[name.strip()] = int(rest.split()[0])
    except OSError:
        pass
    return out


def children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def percentile(values: Sequence[float], q: float) -> float:
    if not values:
        return math.nan
    ordered = sorted(values)
    k = min(len(ordered) - 1, max(0, math.ceil(q / 100.0 * len(ordered)) - 1))
    return ordered[k]


# -- board processes ----------------------------------------------------------------------------------

def settled_office_day() -> Any:
    """office-day after a long first rest: every door calibrates at its closed start (the bench
    measures the steady state, not the first-closing referencing of a door whose start-up rest was
    cut short)."""
    from sensors.sim import scenarios
    from sensors.sim.script import Rest

    office = scenarios()["office-day"]

    def settled_first(ctx: Any) -> Any:
        yield Rest(15.0)
        yield from office.script(ctx)

    return dataclasses.replace(office, script=settled_first)


@dataclass
class PrerecordedBoard:
    """One board's whole stream, simulated and encoded before the run: a pty and the `$IMU` lines,
    each written when the board's clock says it is due. A live simulation per door cost ~4 % of a
    core at 104 Hz (64 doors: more than this machine has); writing lines costs a fraction of that."""

    path: str
    hello: bytes
    blob: bytes  # every sample line, back to back
    ends: array.array  # ends[k]: the end of line k in blob
    t_us: array.array  # line k's board clock
    master: int = -1
    slave: int = -1
    next: int = 0  # the next line to write
    host: bytearray = field(default_factory=bytearray)
    sent_t: array.array = field(default_factory=lambda: array.array("q"))  # t_us written whole ...
    sent_at: array.array = field(default_factory=lambda: array.array("d"))  # ... and when (time.time())
    due: int = 0  # lines that fell due (written or not)
    late_s: array.array = field(default_factory=lambda: array.array("d"))  # how late each write was

    @classmethod
    def simulate(cls, path: str, seed: int, odr: float, seconds: float) -> PrerecordedBoard:
        from sensors.protocol.ascii import encode_hello, encode_sample
        from sensors.sim import Simulation

        sim = Simulation(settled_office_day(), seed=seed, odr_hz=odr)
        hello = encode_hello(sim.hello._replace(board_id=f"SCALE{seed:05d}"))
        # one run(): vectorized, ~0.1 % of a core per board-second (20 ms steps cost 5x that)
        raw = sim.run(seconds).samples
        # as after a reset (the old bench's boot): seq and t_us from 0, so the worker sees a power-up
        seq0, t0 = raw[0].seq, raw[0].t_us
        samples = [x._replace(seq=(x.seq - seq0) & 0xFFFF, t_us=x.t_us - t0) for x in raw]
        lines = [encode_sample(x) for x in samples]
        ends = array.array("q", itertools.accumulate(len(x) for x in lines))
        return cls(path, hello, b"".join(lines), ends, array.array("q", (x.t_us for x in samples)))

    def plug(self) -> None:
        import termios
        import tty

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave, termios.TCSANOW)  # no echo, no CR/LF translation before pyserial sets it up
        os.set_blocking(self.master, False)
        tmp = f"{self.path}.tmp"
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.path)

    def listen(self) -> None:
        """Host commands: `$CMD,HELLO` is answered (the link asks on every connect); others are not
        needed by the bench and are ignored."""
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return
        self.host.extend(data)
        while (end := self.host.find(b"\n")) >= 0:
            line, self.host[:] = bytes(self.host[:end]), self.host[end + 1:]
            if b"HELLO" in line and self.next:  # before the boot the board is silent
                self._write(self.hello)

    def boot(self) -> None:
        self._write(self.hello)

    def stream(self, wall0: float, now: float, wall: float) -> None:
        """Write every line due by `now` (monotonic; line k is due at wall0 + its t_us)."""
        k0 = self.next
        t_us, n = self.t_us, len(self.t_us)
        k1 = k0
        limit = (now - wall0) * 1e6
        while k1 < n and t_us[k1] <= limit:
            k1 += 1
        if k1 == k0:
            return
        self.next, self.due = k1, self.due + (k1 - k0)
        start = self.ends[k0 - 1] if k0 else 0
        # line by line, like a UART: a full pty refuses some lines whole, never a piece of one
        for k in range(k0, k1):
            end = self.ends[k]
            if self._write(self.blob[start:end]):
                self.sent_t.append(t_us[k])
                self.sent_at.append(wall)
                self.late_s.append(now - wall0 - t_us[k] / 1e6)
            start = end

    def _write(self, data: bytes) -> bool:
        try:
            return os.write(self.master, data) == len(data)
        except (BlockingIOError, OSError):
            return False

    def close(self) -> None:
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def boards_main(conn: Connection, paths: list[str], seeds: list[int], odr: float, stream_s: float) -> None:
    """A board process: prerecorded boards on ptys, one thread writing every board's due lines once
    per sample period, and noting when it wrote which sample.

    Commands on `conn`: "go" -> every board boots (`$HELLO`, seq and t_us from 0); "mark" ->
    [(samples due, lines written)] per board; "stop" -> the write logs [(t_us array, write time
    array)] per board and the lateness of the writes, then exit."""
    boards = [PrerecordedBoard.simulate(p, s, odr, stream_s) for p, s in zip(paths, seeds, strict=True)]
    for b in boards:
        b.plug()
    # Silent until "go": a worker that joins a stream already running is, rightly, not trusted to be
    # at the closed frame (gateway/pipeline.py: referenced by its first closing), so every board
    # boots once its worker has the port open, like a board powered up with its gateway.
    conn.send("ready")
    lock = threading.Lock()
    stop = threading.Event()
    wall0: list[float] = []

    def writer() -> None:
        period = 1.0 / odr
        tick = wall0[0]
        while not stop.is_set():
            tick += period
            delay = tick - time.monotonic()
            if delay > 0:
                stop.wait(delay)
            now, wall = time.monotonic(), time.time()
            with lock:
                for b in boards:
                    b.listen()
                    b.stream(wall0[0], now, wall)

    thread = threading.Thread(target=writer, daemon=True)
    while True:
        msg = conn.recv()
        if msg == "go":
            for b in boards:  # what the hosts asked before the boot went unanswered
                b.listen()
                b.host.clear()
            wall0.append(time.monotonic())
            for b in boards:
                b.boot()
            thread.start()
            conn.send("going")
        elif msg == "mark":
            with lock:
                conn.send([(b.due, len(b.sent_t)) for b in boards])
        elif msg == "stop":
            stop.set()
            if thread.is_alive():
                thread.join(5)
            late = sorted(x for b in boards for x in b.late_s)
            conn.send(([(b.sent_t.tobytes(), b.sent_at.tobytes()) for b in boards],
                       (percentile(late, 99), late[-1] if late else math.nan,
                        sum(b.next >= len(b.t_us) for b in boards))))
            for b in boards:
                b.close()
            return


@dataclass
class BoardFleet:
    paths: list[str]
    procs: list[Any] = field(default_factory=list)
    conns: list[Connection] = field(default_factory=list)
    late_p99_s: float = math.nan  # how late the boards' writes were against their clocks
    late_max_s: float = math.nan
    ran_out: int = 0  # boards whose prerecorded stream ended before the stop

    @classmethod
    def start(cls, tmp: Path, doors: int, odr: float, stream_s: float) -> BoardFleet:
        ctx = multiprocessing.get_context("spawn")
        fleet = cls([str(tmp / f"board-{i}") for i in range(doors)])
        for lo in range(0, doors, DOORS_PER_BOARD_PROCESS):
            hi = min(doors, lo + DOORS_PER_BOARD_PROCESS)
            parent, child = ctx.Pipe()
            seeds = list(range(lo + 1, hi + 1))
            p = ctx.Process(target=boards_main, args=(child, fleet.paths[lo:hi], seeds, odr, stream_s),
                            name=f"boards-{lo}", daemon=True)
            p.start()
            fleet.procs.append(p)
            fleet.conns.append(parent)
        for c in fleet.conns:
            if not c.poll(120) or c.recv() != "ready":
                raise RuntimeError("board process did not start")
        return fleet

    def go(self) -> None:
        for c in self.conns:
            c.send("go")
        for c in self.conns:
            c.recv()

    def mark(self) -> list[tuple[int, int]]:
        for c in self.conns:
            c.send("mark")
        return [x for c in self.conns for x in c.recv()]

    def stop(self) -> list[dict[int, float]]:
        """Every board's write log; raises EOFError if a board process died (the others are
        stopped all the same, and none is left running)."""
        dead: Exception | None = None
        for c in self.conns:
            try:
                c.send("stop")
            except (BrokenPipeError, OSError) as exc:
                dead = dead or exc
        out: list[dict[int, float]] = []
        late: list[tuple[float, float]] = []
        for c in self.conns:
            try:
                logs, (p99, worst, ran_out) = c.recv()
            except (EOFError, OSError, TypeError, ValueError) as exc:
                dead = dead or exc
                continue
            late.append((p99, worst))
            self.ran_out += ran_out
            try:
                for t_raw, w_raw in logs:
                    t, w = array.array("q"), array.array("d")
                    t.frombytes(t_raw)
                    w.frombytes(w_raw)
                    out.append(dict(zip(t, w, strict=True)))
            except (TypeError, ValueError) as exc:  # a reply of the protocol's earlier step
                dead = dead or exc
        for p in self.procs:
            p.join(10)
            if p.is_alive():
                p.kill()
        if late:
            self.late_p99_s = max(x[0] for x in late)
            self.late_max_s = max(x[1] for x in late)
        if dead is not None:
            raise EOFError(f"a board process died: {dead!r}")
        return out

    def cpu_s(self) -> float:
        return sum(cpu_s(p.pid) for p in self.procs)


# -- the daemon ---------------------------------------------------------------------------------------

SSE_TOKEN = "scale-bench-viewer-token"


def write_config(tmp: Path, endpoint: str, ports: list[str], odr: float, web_port: int | None = None,
                 doors_per_worker: int = 1) -> Path:
    text = f'site = "{SITE}"\nstate_dir = "{tmp}/state"\ndoors_per_worker = {doors_per_worker}\n'
    if web_port is not None:  # the aggregator (`python -m web`), a process of its own
        text += (f'[web]\nlisten = "127.0.0.1:{web_port}"\ndatabase = "{tmp}/web.sqlite3"\n'
                 f'[[web.token]]\nname = "bench"\nrole = "viewer"\ntoken = "{SSE_TOKEN}"\n')
    text += f'[zenoh]\nlisten = ["{endpoint}"]\n'
    for i, port in enumerate(ports):
        text += (f'[[door]]\nid = "d{i}"\nname = "door {i}"\nkind = "door"\nnumber = {i + 1}\n'
                 f'port = "{port}"\nodr_hz = {odr:g}\n')
    cfg = tmp / "site.toml"
    cfg.write_text(text)
    return cfg


@dataclass
class Received:
    angles: list[tuple[str, int, float, float]] = field(default_factory=list)  # door, t_us, pub time, recv
    events: dict[str, dict[str, Any]] = field(default_factory=dict)  # id -> payload + "_recv"
    sse: dict[str, float] = field(default_factory=dict)  # event id -> receive time at the SSE client
    lock: threading.Lock = field(default_factory=threading.Lock)

    def wait_angles(self, doors: int, *, deadline: float) -> None:
        """Until every door has published angles (the estimator runs: the steady state is measured)."""
        while True:
            with self.lock:
                seen = {a[0] for a in self.angles[-20 * doors:]}
            if len(seen) >= doors or time.monotonic() > deadline:
                return
            time.sleep(0.5)


@dataclass
class Cell:
    doors: int
    odr: float
    seconds: float
    doors_per_worker: int
    worker_cpu: dict[int, float]  # by worker process (a group's serves several doors)
    supervisor_cpu: float
    boards_cpu: float
    pss_kb: dict[int, int]
    rss_kb: dict[int, int]
    forkserver_pss_kb: int
    supervisor_pss_kb: int
    angle_lat_ms: list[float]
    angle_worker_ms: list[float]
    event_lat_ms: list[float]
    sse_lat_ms: list[float] | None
    aggregator_cpu: float | None
    events_journal: int
    events_missed: int
    lines_discarded: int
    link_lost: int | None
    threads: dict[str, float]
    load: tuple[float, float]
    boards_late_p99_ms: float
    boards_late_max_ms: float
    boards_ran_out: int

    def row(self) -> dict[str, Any]:
        period_ms = 1000.0 / self.odr
        cpu = list(self.worker_cpu.values())
        pss = list(self.pss_kb.values())
        total = sum(cpu)

        def lat(v: list[float]) -> dict[str, Any]:
            return {"n": len(v), "p50_ms": round(percentile(v, 50), 1), "p99_ms": round(percentile(v, 99), 1),
                    "max_ms": round(max(v), 1) if v else math.nan,
                    "p99_periods": round(percentile(v, 99) / period_ms, 2)}

        return {
            "doors": self.doors, "odr_hz": self.odr, "window_s": round(self.seconds, 1),
            "doors_per_worker": self.doors_per_worker, "worker_processes": len(cpu),
            "workers_cpu_pct_of_core": round(100 * total, 1),
            "cpu_per_door_pct": round(100 * total / max(1, self.doors), 2),
            "cpu_per_worker_pct": round(100 * total / max(1, len(cpu)), 2),
            "cpu_per_worker_max_pct": round(100 * max(cpu, default=0), 2),
            "supervisor_router_cpu_pct": round(100 * self.supervisor_cpu, 1),
            "board_processes_cpu_pct": round(100 * self.boards_cpu, 1),
            "pss_per_worker_mb": round(sum(pss) / max(1, len(pss)) / 1024, 1),
            "pss_per_worker_max_mb": round(max(pss, default=0) / 1024, 1),
            "rss_per_worker_mb": round(sum(self.rss_kb.values()) / max(1, len(self.rss_kb)) / 1024, 1),
            "pss_total_mb": round((sum(pss) + self.forkserver_pss_kb + self.supervisor_pss_kb) / 1024, 1),
            "angle_latency": lat(self.angle_lat_ms),
            "angle_write_to_publish": lat(self.angle_worker_ms),
            "event_latency_zenoh": lat(self.event_lat_ms),
            "event_latency_sse": None if self.sse_lat_ms is None else lat(self.sse_lat_ms),
            "aggregator_cpu_pct": None if self.aggregator_cpu is None
            else round(100 * self.aggregator_cpu, 1),
            "events_journal": self.events_journal, "events_missed": self.events_missed,
            "samples_discarded_pty_full": self.lines_discarded, "link_lost_samples": self.link_lost,
            "worker_threads_cpu_pct": {k: round(100 * v, 1) for k, v in sorted(
                self.threads.items(), key=lambda kv: -kv[1])},
            "loadavg_before_after": self.load,
            "boards_write_late_p99_ms": round(self.boards_late_p99_ms, 1),
            "boards_write_late_max_ms": round(self.boards_late_max_ms, 1),
            "boards_stream_ended": self.boards_ran_out,
        }


def sse_client(url: str, got: Received, stop: threading.Event) -> None:
    """An SSE client of the aggregator: the receive time of every event frame, by event id."""
    import httpx

    while not stop.is_set():
        try:
            with httpx.stream("GET", url, timeout=httpx.Timeout(5.0, read=None)) as r:
                for line in r.iter_lines():
                    if stop.is_set():
                        return
                    if line.startswith("data:"):
                        now = time.time()
                        item = json.loads(line[5:])
                        if item.get("type") == "event":
                            with got.lock:
                                got.sse.setdefault(item["event"]["id"], now)
        except (httpx.HTTPError, OSError):
            stop.wait(0.5)  # the aggregator is not up yet


def run_cell(doors: int, odr: float, seconds: float, *, profile: Path | None = None,
             sse: bool = False, doors_per_worker: int = 1) -> Cell:
    import zenoh

    from gateway import bus, keys

    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="scale-") as tmp_s:
        tmp = Path(tmp_s)
        # long enough for the boot, the calibrations (at most 60 + 0.5 s a door) and the window
        fleet = BoardFleet.start(tmp, doors, odr, stream_s=seconds + 100 + 0.5 * doors)
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        web_port = free_port() if sse else None
        cfg = write_config(tmp, endpoint, fleet.paths, odr, web_port, doors_per_worker)
        env = dict(os.environ)
        if profile is not None:
            env["DOORWATCH_PROFILE_DIR"] = str(profile)
        log = (tmp / "daemon.log").open("wb")
        proc = subprocess.Popen([sys.executable, "-m", "gateway", "run", "--config", str(cfg)],
                                stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=env)
        session = None
        got = Received()
        agg = None
        sse_stop = threading.Event()
        if web_port is not None:
            agg_log = (tmp / "web.log").open("wb")
            agg = subprocess.Popen([sys.executable, "-m", "web", "--config", str(cfg)], stdout=agg_log,
                                   stderr=subprocess.STDOUT, cwd=ROOT)
            url = f"http://127.0.0.1:{web_port}/api/events/stream?token={SSE_TOKEN}"
            threading.Thread(target=sse_client, args=(url, got, sse_stop), daemon=True).start()
        try:
            deadline = time.monotonic() + 30
            while session is None:
                try:
                    session = zenoh.open(bus.client_config([endpoint]))
                except zenoh.ZError:
                    if time.monotonic() > deadline or proc.poll() is not None:
                        raise RuntimeError("daemon router never came up:\n"
                                           + (tmp / "daemon.log").read_text()[-3000:]) from None
                    time.sleep(0.2)

            def on_angle(sample: zenoh.Sample) -> None:
                now = time.time()
                p = json.loads(sample.payload.to_bytes())
                with got.lock:
                    got.angles.append((p["door"], p["t_us"], p["time"], now))

            def on_event(p: dict[str, Any]) -> None:
                now = time.time()
                with got.lock:
                    if p["id"] not in got.events:
                        got.events[p["id"]] = {**p, "_recv": now}

            subs = [session.declare_subscriber(keys.angle(SITE, keys.ANY, wildcard=True), on_angle),
                    bus.subscribe_events(session, SITE, on_event)]
            try:
                wait_connected(session, doors, deadline=time.monotonic() + 60 + 0.5 * doors)
                fleet.go()
                door_pids = wait_calibrated(session, doors, deadline=time.monotonic() + 60 + 0.5 * doors)
                pids = sorted(set(door_pids.values()))  # worker processes
                got.wait_angles(doors, deadline=time.monotonic() + 30)
            except RuntimeError as exc:
                tail = (tmp / "daemon.log").read_text()[-4000:]
                raise RuntimeError(f"{exc}\ndaemon log:\n{tail}") from None
            time.sleep(1.0)  # calibration's own burst of publications settles
            t0 = time.time()
            marks0 = fleet.mark()
            c0 = {p: cpu_s(p) for p in pids}
            th0 = {p: thread_cpu(p) for p in pids}
            s0, b0, m0 = cpu_s(proc.pid), fleet.cpu_s(), time.monotonic()
            a0 = cpu_s(agg.pid) if agg is not None else 0.0
            time.sleep(seconds)
            elapsed = time.monotonic() - m0
            c1 = {p: cpu_s(p) for p in pids}
            th1 = {p: thread_cpu(p) for p in pids}
            s1, b1 = cpu_s(proc.pid), fleet.cpu_s()
            a1 = cpu_s(agg.pid) if agg is not None else 0.0
            marks1 = fleet.mark()
            t1 = time.time()
            mem = {p: memory_kb(p) for p in pids}
            forkservers = [c for c in children(proc.pid) if c not in pids]
            fs_pss = sum(memory_kb(c).get("Pss", 0) for c in forkservers)
            sup_pss = memory_kb(proc.pid).get("Pss", 0)
            states = {d: query_one(session, keys.state(SITE, d)) for d in door_pids}
            time.sleep(1.0)  # events decided at the end of the window reach the subscriber
            journal_ids: set[str] = set()
            for d in door_pids:
                j = query_one(session, keys.journal(SITE, d) + f"?since={t0}")
                journal_ids |= {e["id"] for e in (j or {}).get("events", []) if e["time"] <= t1}
            for s in subs:
                s.undeclare()
        finally:
            sse_stop.set()
            if agg is not None:
                agg.send_signal(signal.SIGTERM)
                try:
                    agg.wait(20)
                except subprocess.TimeoutExpired:
                    agg.kill()
            if session is not None:
                session.close()
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
            log.close()
            writes = fleet.stop()
    threads: dict[str, float] = {}
    for p in pids:
        for k, v in th1[p].items():
            threads[k] = threads.get(k, 0.0) + (v - th0[p].get(k, 0.0)) / elapsed / len(pids)
    angle_lat, angle_pub, event_lat = [], [], []
    for door, t_us, pub, recv in got.angles:
        if not t0 <= recv <= t1:
            continue
        w = writes[int(door[1:])].get(t_us)
        if w is not None:
            angle_lat.append(1000 * (recv - w))
            angle_pub.append(1000 * (pub - w))
    for ev in got.events.values():
        if ev.get("t_us") is not None and t0 <= ev["_recv"] <= t1:
            w = writes[int(ev["door"][1:])].get(ev["t_us"])
            if w is not None:
                event_lat.append(1000 * (ev["_recv"] - w))
    sse_lat: list[float] | None = None
    if agg is not None:
        sse_lat = []
        for ev in got.events.values():
            recv = got.sse.get(ev["id"])
            if ev.get("t_us") is not None and recv is not None and t0 <= ev["_recv"] <= t1:
                w = writes[int(ev["door"][1:])].get(ev["t_us"])
                if w is not None:
                    sse_lat.append(1000 * (recv - w))
    discarded = sum((a1 - a0) - (l1 - l0) for (a0, l0), (a1, l1) in zip(marks0, marks1, strict=True))
    lost_values = [(s or {}).get("link", {}).get("lost") for s in states.values()]
    link_lost = sum(v for v in lost_values if isinstance(v, int)) if any(
        isinstance(v, int) for v in lost_values) else None
    return Cell(
        doors=doors, odr=odr, seconds=elapsed, doors_per_worker=doors_per_worker,
        worker_cpu={p: (c1[p] - c0[p]) / elapsed for p in pids},
        supervisor_cpu=(s1 - s0) / elapsed, boards_cpu=(b1 - b0) / elapsed,
        pss_kb={d: m.get("Pss", 0) for d, m in mem.items()},
        rss_kb={d: m.get("Rss", 0) for d, m in mem.items()},
        forkserver_pss_kb=fs_pss, supervisor_pss_kb=sup_pss,
        angle_lat_ms=angle_lat, angle_worker_ms=angle_pub, event_lat_ms=event_lat, sse_lat_ms=sse_lat,
        aggregator_cpu=None if agg is None else (a1 - a0) / elapsed,
        events_journal=len(journal_ids), events_missed=len(journal_ids - set(got.events)),
        lines_discarded=discarded, link_lost=link_lost, threads=threads,
        load=(round(load0, 2), round(os.getloadavg()[0], 2)),
        boards_late_p99_ms=1000 * fleet.late_p99_s, boards_late_max_ms=1000 * fleet.late_max_s,
        boards_ran_out=fleet.ran_out,
    )


def query_one(session: Any, selector: str) -> dict[str, Any] | None:
    for r in session.get(selector, timeout=5.0):
        if r.ok is not None:
            return json.loads(r.ok.payload.to_bytes())
    return None


def wait_connected(session: Any, doors: int, *, deadline: float) -> None:
    """Until every worker reports its serial link connected (its board still silent)."""
    from gateway import keys

    while True:
        up = set()
        for r in session.get(keys.state(SITE, keys.ANY, wildcard=True), timeout=3.0):
            if r.ok is not None:
                st = json.loads(r.ok.payload.to_bytes())
                if st.get("link", {}).get("state") == "connected":
                    up.add(st["door"])
        if len(up) == doors:
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"links not connected in time: {len(up)} of {doors}")
        time.sleep(0.5)


def wait_calibrated(session: Any, doors: int, *, deadline: float) -> dict[str, int]:
    """Worker pid per door once every door reports calibrated."""
    from gateway import keys

    pids: dict[str, int] = {}
    while len(pids) < doors:
        if time.monotonic() > deadline:
            missing = sorted(set(f"d{i}" for i in range(doors)) - set(pids))
            raise RuntimeError(f"doors not calibrated in time: {missing[:10]}")
        for r in session.get(keys.state(SITE, keys.ANY, wildcard=True), timeout=3.0):
            if r.ok is not None:
                st = json.loads(r.ok.payload.to_bytes())
                if st.get("calibrated"):
                    pids[st["door"]] = st["pid"]
        time.sleep(0.5)
    return pids


def print_cell(row: dict[str, Any]) -> None:
    a, e, w = row["angle_latency"], row["event_latency_zenoh"], row["angle_write_to_publish"]
    print(f"{row['doors']:4d} doors @ {row['odr_hz']:g} Hz, {row['doors_per_worker']} per worker "
          f"({row['worker_processes']} processes, {row['window_s']} s): "
          f"workers {row['workers_cpu_pct_of_core']:.1f} % of a core "
          f"({row['cpu_per_door_pct']:.2f} %/door, {row['cpu_per_worker_pct']:.2f} %/worker process, "
          f"max {row['cpu_per_worker_max_pct']:.2f}); "
          f"supervisor+router {row['supervisor_router_cpu_pct']:.1f} %; "
          f"boards {row['board_processes_cpu_pct']:.1f} %")
    print(f"      PSS {row['pss_per_worker_mb']} MB/worker (max {row['pss_per_worker_max_mb']}, "
          f"RSS {row['rss_per_worker_mb']}), total {row['pss_total_mb']} MB incl. forkserver + supervisor")
    print(f"      angle latency write->subscriber p50 {a['p50_ms']} p99 {a['p99_ms']} max {a['max_ms']} ms "
          f"(p99 = {a['p99_periods']} sample periods, n={a['n']}); "
          f"write->publish p50 {w['p50_ms']} p99 {w['p99_ms']}")
    print(f"      event latency write->Zenoh subscriber p50 {e['p50_ms']} p99 {e['p99_ms']} "
          f"max {e['max_ms']} ms (n={e['n']}); events journal {row['events_journal']} "
          f"missed {row['events_missed']}; samples discarded (pty full) "
          f"{row['samples_discarded_pty_full']}, link lost {row['link_lost_samples']}")
    sse = row["event_latency_sse"]
    if sse is None:
        print("      event latency at an SSE client: not measured (run with --sse)")
    else:
        print(f"      event latency write->SSE client of the aggregator p50 {sse['p50_ms']} "
              f"p99 {sse['p99_ms']} max {sse['max_ms']} ms (n={sse['n']}); "
              f"aggregator CPU {row['aggregator_cpu_pct']} %")
    print(f"      worker threads (% of a core per worker process): {row['worker_threads_cpu_pct']}; "
          f"loadavg {row['loadavg_before_after']}")
    print(f"      boards' writes late against their clocks p99 {row['boards_write_late_p99_ms']} "
          f"max {row['boards_write_late_max_ms']} ms (latencies count from the actual write); "
          f"streams ended early {row['boards_stream_ended']}")


def print_profile(directory: Path, top: int = 25) -> None:
    files = sorted(directory.glob("*.prof"))
    if not files:
        print("no worker profile written")
        return
    stats = pstats.Stats(str(files[0]))
    for f in files[1:]:
        stats.add(str(f))
    print(f"cProfile of {len(files)} worker main threads (cumulative, top {top}):")
    stats.sort_stats("cumulative").print_stats(top)
    stats.sort_stats("tottime").print_stats(top)


def baseline_import() -> str:
    """What a cold worker import costs (the forkserver pays it once): seconds and MB of a fresh process."""
    code = ("import time,resource;t=time.perf_counter();import gateway.worker;"
            "print(round(time.perf_counter()-t,2), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss//1024)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    secs, mb = out.stdout.split()
    bare_code = "import resource;print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss//1024)"
    bare = subprocess.run([sys.executable, "-c", bare_code], capture_output=True, text=True, check=True)
    return (f"baseline: `import gateway.worker` in a cold interpreter {secs} s, max RSS {mb} MB "
            f"(bare interpreter {bare.stdout.strip()} MB)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--doors", default="8", help="comma-separated door counts (default 8)")
    ap.add_argument("--odr", default="104", help="comma-separated ODRs in Hz (default 104)")
    ap.add_argument("--seconds", type=float, default=30.0, help="measurement window per cell")
    ap.add_argument("--profile", action="store_true", help="cProfile the workers' main threads and print it")
    ap.add_argument("--sse", action="store_true",
                    help="also run the aggregator (python -m web) and time events at an SSE client")
    ap.add_argument("--doors-per-worker", default="1",
                    help="comma-separated doors_per_worker values (worker groups; 1: a process a door)")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON here (bench/report.py reads it)")
    args = ap.parse_args()
    print(baseline_import())
    from daemon_load import baseline as tracker_baseline  # bench/daemon_load.py

    for odr in (float(x) for x in args.odr.split(",")):
        tracker, _ = tracker_baseline(odr, 60.0)
        print(f"baseline: DoorTracker alone (pipeline + detector, tight loop over 60 s of office-day) "
              f"{100 * tracker:.2f} % of a core per door at {odr:g} Hz "
              f"-> {64 * tracker * 100:.0f} % for 64 doors")
    print(f"machine: {os.cpu_count()} cores, loadavg {os.getloadavg()}")
    rows = []
    per_worker = [int(x) for x in args.doors_per_worker.split(",")]
    cells = [(odr, n, g) for odr in (float(x) for x in args.odr.split(","))
             for n in (int(x) for x in args.doors.split(",")) for g in per_worker]
    for odr, n, group in cells:
        profile = Path(tempfile.mkdtemp(prefix="scale-prof-")) if args.profile else None
        try:
            cell = run_cell(n, odr, args.seconds, profile=profile, sse=args.sse, doors_per_worker=group)
        except (TimeoutError, EOFError, BrokenPipeError, RuntimeError) as exc:
            # the bench's own boards (or the daemon) could not start on this machine: the cell
            # is not measured, the others still are
            print(f"  {n:>2} doors @ {odr:g} Hz, {group} per worker: not measured ({type(exc).__name__}: "
                  f"{str(exc).splitlines()[0] if str(exc) else 'a board process died'}); "
                  f"loadavg {os.getloadavg()}", flush=True)
            continue
        row = cell.row()
        rows.append(row)
        print_cell(row)
        if profile is not None:
            print_profile(profile)
        sys.stdout.flush()
    if args.json:
        args.json.write_text(json.dumps({"command": " ".join(sys.argv), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
