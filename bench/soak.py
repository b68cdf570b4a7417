"""Soak: a busy office door for a simulated day, through the offline path and through the live daemon.

    nice -n 10 .venv/bin/python bench/soak.py offline --hours 24 [--odr 52] [--seed 7]
    nice -n 10 .venv/bin/python bench/soak.py live --hours 4 --speed 40 [--odr 52] [--seed 7] [--backlog-s 5]

`offline`: `office-day` (hundreds of passages, closer, air pressure, night setback and sun: the
board's temperature swings) is simulated in 60 s chunks, encoded as the board's bytes and fed to
`sensors.link.BoardStream` (the decoder + time base `replay` and the live link share) into a
`DoorTracker` (the `DoorPipeline` that `replay` runs, plus the event detector the worker runs): the
replay verb's path without its per-sample JSON file (24 h of it would be gigabytes). Per simulated
hour: this process's RSS, the angle error against the simulator's truth (p99 and max of |error|
over every estimate, and at rest), closings the simulator made against `closed` events decided.

`live`: the real daemon reading a virtual board in a process of its own (`python -m gateway board
office-day --seed S --speed X --wait-for-host --backlog-s 5 --truth FILE`, docs/cli.md "board"):
the board boots when the worker first writes to its pty, keeps up to 5 s of host time of output the
worker has not read yet (what the pty alone holds at 1x; at 40x it holds 0.14 s), and writes the
truth of every sample it streams. A subscriber with history and recovery gets the angles and
events. Per board hour: the worker's RSS and CPU, the board's CPU, the angle error of every
received angle against the truth of the very sample it was computed at (t_us unwrapped against the
board's clock when the angle arrived), `closed` events paired with the simulator's closings, the
samples the board streamed, dropped (the worker read too late) and the link lost (seq gaps), how
late the board ran against its schedule and how far the angles trailed the board (host s; x speed
= board s); at the end the door's journal against what the subscriber got (events lost).

Memory "flat" = the last hour's RSS minus the first full hour's. CI runs neither (they take
minutes); tests/test_faults*.py cover the fault paths quickly.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from gateway.config import DoorSpec  # noqa: E402
from gateway.estimation import AngleEstimate  # noqa: E402
from gateway.events import DoorTracker  # noqa: E402
from gateway.pipeline import DoorConfig, DoorPipeline  # noqa: E402
from sensors.link import BoardStream  # noqa: E402
from sensors.protocol.ascii import encode_hello, encode_sample  # noqa: E402
from sensors.sim import Simulation, scenarios  # noqa: E402

PAGE = os.sysconf("SC_PAGE_SIZE")
CHUNK_S = 60.0
TICK_S = 0.05  # gateway/worker.py HOUSEKEEPING_S


def rss_mb(pid: int | None = None) -> float:
    statm = Path(f"/proc/{pid or 'self'}/statm").read_text().split()
    return int(statm[1]) * PAGE / 2**20


class Truth:
    """t_us -> true leaf angle over the last few chunks (estimates refer to their own sample's t_us)."""

    def __init__(self, keep: int = 3) -> None:
        self.chunks: list[dict[int, float]] = []
        self.keep = keep

    def add(self, t_us: np.ndarray, angle: np.ndarray) -> None:
        self.chunks.append(dict(zip(t_us.tolist(), angle.tolist(), strict=True)))
        del self.chunks[:-self.keep]

    def at(self, t_us: int) -> float | None:
        for c in reversed(self.chunks):
            if t_us in c:
                return c[t_us]
        return None


def hour_row(hour: int, errs: list[float], rest: list[float], rss: float, closings: int,
             names: Counter[str]) -> dict[str, Any]:
    e = np.abs(np.asarray(errs)) if errs else np.array([math.nan])
    r = np.abs(np.asarray(rest)) if rest else np.array([math.nan])
    return {"hour": hour, "rss_mb": round(rss, 1), "err_p99_deg": round(float(np.percentile(e, 99)), 2),
            "err_max_deg": round(float(e.max()), 2), "rest_err_max_deg": round(float(r.max()), 2),
            "closings_sim": closings, "closed": names["closed"], "latched": names["latched"],
            "opened": names["opened"], "events": dict(names)}


def print_row(row: dict[str, Any]) -> None:
    print(f"  h{row['hour']:>2}: RSS {row['rss_mb']:6.1f} MB  |err| p99 {row['err_p99_deg']:5.2f} "
          f"max {row['err_max_deg']:6.2f} deg (at rest max {row['rest_err_max_deg']:5.2f})  "
          f"closings {row['closings_sim']:3d} -> closed {row['closed']:3d} latched {row['latched']:3d}  "
          f"others {({k: v for k, v in row['events'].items() if k not in ('closed', 'latched', 'opened')})}",
          flush=True)


def offline(hours: float, odr: float, seed: int) -> list[dict[str, Any]]:
    sim = Simulation(scenarios()["office-day"], seed=seed, odr_hz=odr)
    h = sim.header()
    door = DoorSpec(id="soak", name="soak", kind="door", port="sim:office-day", number=1,
                    radius_m=h["radius_m"], odr_hz=odr)
    tracker = DoorTracker(door, DoorPipeline(DoorConfig.from_header(h)))
    stream = BoardStream()
    truth = Truth()
    rows: list[dict[str, Any]] = []
    errs: list[float] = []
    rest: list[float] = []
    names: Counter[str] = Counter()
    closings = 0
    t_board = next_tick = 0.0
    pending = encode_hello(sim.hello)
    t0 = time.process_time()
    for k in range(round(hours * 3600.0 / CHUNK_S)):
        chunk = sim.run(CHUNK_S)
        truth.add(chunk.t_us, chunk.angle_deg)
        closings += len(chunk.events.get("closings", []))
        data = pending + b"".join(encode_sample(s) for s in chunk.samples)
        pending = b""
        for msg in stream.feed(data, rx_s=t_board):
            t_s = getattr(msg, "t_s", t_board)
            t_board = max(t_board, t_s)
            outputs, events = tracker.process(msg, t_board)
            names.update(e.name for e in events)
            if t_board >= next_tick:  # the detector's timers, as often as the worker runs them
                names.update(e.name for e in tracker.detector.tick(t_board))
                next_tick = t_board + TICK_S
            for o in outputs:
                if isinstance(o, AngleEstimate):
                    true = truth.at(o.t_us)
                    if true is not None:
                        errs.append(o.angle_deg - true)
                        if o.still:
                            rest.append(o.angle_deg - true)
        if (k + 1) * CHUNK_S % 3600.0 == 0:
            rows.append(hour_row(len(rows) + 1, errs, rest, rss_mb(), closings, names))
            print_row(rows[-1])
            errs, rest, names, closings = [], [], Counter(), 0
    cpu = time.process_time() - t0
    print(f"offline: {hours:g} h at {odr:g} Hz in {cpu:.0f} s of CPU ({hours * 3600 / cpu:.0f}x real time); "
          f"decoder drops {dict(stream.decoder.stats.drops)}, time base {stream.timebase.stats}")
    return rows


WRAP_US = 1 << 32  # the board's t_us is a 32-bit µs counter (wraps every 71.6 min)
BACKLOG_S = 5.0  # about what the pty holds of a 52 Hz board at 1x (~19 kB of 66-byte sentences: 5.5 s)


def unwrap_near(t_us: int, ref: int) -> int:
    """The unwrapped board time nearest `ref` whose low 32 bits are `t_us`."""
    return t_us + round((ref - t_us) / WRAP_US) * WRAP_US


def unwrap_before(t_us: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The latest unwrapped board time at or before `ref` whose low 32 bits are `t_us`: right for a
    sample the board had already streamed when the board's clock read `ref`, however far (< 71.6
    min) the host lagged behind it."""
    t = np.asarray(t_us, dtype=np.int64)
    return t + np.floor_divide(np.asarray(ref, dtype=np.int64) - t, WRAP_US) * WRAP_US


class TruthFile:
    """The `board --truth` file (docs/cli.md, "board"), read as the board writes it: every sample
    the board streamed (its t_us unwrapped in order, its true angle), the simulator's closings,
    and per batch the host time it fell due, how late the board was, and the board's counters.
    Samples are kept until `trim()`; the per-batch columns (a few per 0.01 s) for the whole run."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.header: dict[str, Any] | None = None
        self._f: Any = None
        self._rest = b""
        self._epoch = 0  # wraps seen so far
        self._last_raw = -1
        self.t: list[np.ndarray] = []  # unwrapped t_us of the samples, per batch
        self.angle: list[np.ndarray] = []
        self.closings: list[tuple[int, str]] = []  # (unwrapped impact t_us, outcome)
        cols = ("wall", "late_s", "first_us", "newest_us", "sent", "dropped", "unsent")
        self.cols: dict[str, list[float]] = {c: [] for c in cols}

    def poll(self) -> None:
        if self._f is None:
            if not self.path.exists():
                return
            self._f = self.path.open("rb")
        data = self._rest + self._f.read()
        *lines, self._rest = data.split(b"\n")
        for line in lines:
            rec = json.loads(line)
            if self.header is None:
                self.header = rec
                continue
            self._batch(rec)

    def _batch(self, rec: dict[str, Any]) -> None:
        raw = np.asarray(rec["t_us"], dtype=np.int64)
        newest = self.newest_us
        if len(raw):
            # A dense stream (one sample per 1/ODR s): a wrap shows as t_us going backwards.
            prev = np.concatenate(([self._last_raw], raw)) if self._last_raw >= 0 else raw
            steps = np.diff(prev)
            wraps = np.cumsum(steps < -(WRAP_US // 2))
            if self._last_raw < 0:
                wraps = np.concatenate(([0], wraps))
            t = raw + (self._epoch + wraps) * WRAP_US
            self._epoch += int(wraps[-1])
            self._last_raw = int(raw[-1])
            self.t.append(t)
            self.angle.append(np.asarray(rec["angle_deg"], dtype=float))
            newest = int(t[-1])
        self.closings += [(int(unwrap_before(np.int64(c["t_impact_us"]), np.int64(newest))), c["outcome"])
                          for c in rec["closings"]]
        c = self.cols
        c["wall"].append(rec["wall"])
        c["late_s"].append(rec["late_s"])
        c["first_us"].append(int(self.t[-1][0]) if len(raw) else newest)
        c["newest_us"].append(newest)
        for k in ("sent", "dropped", "unsent"):
            c[k].append(rec[k])

    @property
    def newest_us(self) -> int:
        return int(self.cols["newest_us"][-1]) if self.cols["newest_us"] else -1

    @property
    def first_us(self) -> int:
        return int(self.t[0][0]) if self.t else -1

    def board_clock_at(self, host_s: np.ndarray) -> np.ndarray:
        """The board's newest streamed t_us at each host monotonic time (a sample's batch falls due
        before its sentences are written, so a received sample is at or before this)."""
        i = np.searchsorted(np.asarray(self.cols["wall"]), host_s, side="right") - 1
        return np.asarray(self.cols["newest_us"], dtype=np.int64)[np.clip(i, 0, None)]

    def due_at(self, t_us: np.ndarray) -> np.ndarray:
        """The host time each sample's batch fell due at the board."""
        i = np.searchsorted(np.asarray(self.cols["first_us"], dtype=np.int64), t_us, side="right") - 1
        return np.asarray(self.cols["wall"])[np.clip(i, 0, None)]

    def counters(self, t_us: int) -> dict[str, float]:
        """The board's cumulative counters after the batch that streamed board time `t_us`."""
        first = np.asarray(self.cols["first_us"], dtype=np.int64)
        i = max(int(np.searchsorted(first, t_us, side="right")) - 1, 0)
        return {k: self.cols[k][i] for k in ("sent", "dropped", "unsent")}

    def samples(self, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
        """(t_us, true angle) of the samples streamed in [lo, hi)."""
        if not self.t:
            return np.zeros(0, np.int64), np.zeros(0)
        t, a = np.concatenate(self.t), np.concatenate(self.angle)
        keep = (t >= lo) & (t < hi)
        return t[keep], a[keep]

    def late_max(self, lo: int, hi: int) -> float:
        first = np.asarray(self.cols["first_us"], dtype=np.int64)
        late = np.asarray(self.cols["late_s"])[(first >= lo) & (first < hi)]
        return float(late.max()) if len(late) else math.nan

    def trim(self, before: int) -> None:
        while self.t and self.t[0][-1] < before:
            del self.t[0], self.angle[0]

    def close(self) -> None:
        if self._f is not None:
            self._f.close()


def fresh_and_old(events: dict[str, dict[str, Any]], lock: threading.Lock) -> list[dict[str, Any]]:
    """The events already given their unwrapped board time, taken under the lock (the subscriber's
    callback adds to the dict meanwhile)."""
    with lock:
        return [e for e in events.values() if "_t" in e]


def match_closings(impacts: list[int], closed_us: list[int], window_us: int) -> tuple[int, list[int]]:
    """Pair each `closed` event (unwrapped t_us) with the nearest unpaired simulated impact within
    `window_us`; returns (closings paired, the `closed` times paired with none)."""
    free = sorted(impacts)
    paired, extra = 0, []
    for t in sorted(closed_us):
        near = min(free, key=lambda i: abs(i - t), default=None)
        if near is not None and abs(near - t) <= window_us:
            free.remove(near)
            paired += 1
        else:
            extra.append(t)
    return paired, extra


def cpu_s(pid: int | None) -> float:
    """User + system CPU seconds of a live process (nan when it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError, TypeError):
        return math.nan
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def start_board(tmp: Path, seed: int, odr: float, speed: float,
                backlog_s: float) -> tuple[subprocess.Popen[bytes], str]:
    """`python -m gateway board` in its own process (its physics off the worker's GIL), booting when
    the worker first writes to the port, writing its truth to tmp/truth.jsonl; returns (process, pty)."""
    board = subprocess.Popen(
        [sys.executable, "-m", "gateway", "board", "office-day", "--seed", str(seed), "--odr", f"{odr:g}",
         "--speed", f"{speed:g}", "--backlog-s", f"{backlog_s:g}", "--wait-for-host",
         "--truth", str(tmp / "truth.jsonl")],
        stdout=subprocess.PIPE, stderr=(tmp / "board.log").open("wb"), cwd=ROOT)
    assert board.stdout is not None
    ready, _, _ = select.select([board.stdout], [], [], 30.0)
    line = board.stdout.readline().decode().strip() if ready else ""
    if not line.startswith("/"):
        board.kill()
        why = (tmp / "board.log").read_text()[-2000:]
        raise RuntimeError(f"the board did not print its port within 30 s: {why}")
    return board, line


def live(hours: float, odr: float, seed: int, speed: float, backlog_s: float) -> list[dict[str, Any]]:
    """The board runs in its own process (`gateway board`, as a real board is its own device) and
    writes the truth of every sample it streams; every received angle is compared with the truth of
    the very sample it was computed at (same unwrapped t_us), and hours are the board's hours."""
    import zenoh

    from gateway import bus, keys

    sys.path.insert(0, str(ROOT / "bench"))
    from scale import free_port  # bench/scale.py

    site = "soak"
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp_name:
        tmp = Path(tmp_name)
        board, pty = start_board(tmp, seed, odr, speed, backlog_s)
        truth = TruthFile(tmp / "truth.jsonl")
        sim = Simulation(scenarios()["office-day"], seed=seed, odr_hz=odr).header()
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        cfg = tmp / "site.toml"
        # The leaf's radius and the board's axes as an installer measures them (the simulator's).
        cfg.write_text(f'site = "{site}"\nstate_dir = "{tmp}/state"\n[zenoh]\nlisten = ["{endpoint}"]\n'
                       f'[[door]]\nid = "soak"\nname = "soak"\nkind = "door"\nnumber = 1\n'
                       f'port = "{pty}"\nodr_hz = {odr:g}\nradius_m = {sim["radius_m"]}\n'
                       f'axis_map = "{sim["axis_map"]}"\n')
        log = (tmp / "daemon.log").open("wb")
        proc = subprocess.Popen([sys.executable, "-m", "gateway", "run", "--config", str(cfg)],
                                stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
        lock = threading.Lock()
        angles: list[tuple[int, float, bool, float]] = []  # (raw t_us, angle, still, host s), arrival order
        events: dict[str, dict[str, Any]] = {}
        session = None
        try:
            deadline = time.monotonic() + 30
            while session is None:
                try:
                    session = zenoh.open(bus.client_config([endpoint]))
                except zenoh.ZError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)

            def on_angle(sample: zenoh.Sample) -> None:
                a = json.loads(sample.payload.to_bytes())
                now = time.monotonic()
                with lock:
                    angles.append((a["t_us"], a["angle_deg"], a["still"], now))

            def on_event(e: dict[str, Any]) -> None:
                now = time.monotonic()
                with lock:
                    if e["id"] not in events:
                        e["_host"] = now
                        events[e["id"]] = e

            subs = [session.declare_subscriber(keys.angle(site, "soak"), on_angle),
                    bus.subscribe_events(session, site, on_event)]
            started = time.time()
            settle_us = round(30e6)  # a verdict comes seconds of board time after its impact
            rows: list[dict[str, Any]] = []
            lost_before, pids, worker_pid = 0, set(), None
            cpu_before = {"worker": 0.0, "board": cpu_s(board.pid)}
            host_before = time.monotonic()
            counters_before = {"sent": 0, "dropped": 0, "unsent": 0}
            deadline = time.monotonic() + 60
            while truth.first_us < 0:  # the board boots when the worker first writes to it
                truth.poll()
                if time.monotonic() > deadline or proc.poll() is not None or board.poll() is not None:
                    raise RuntimeError(f"the board never booted: {(tmp / 'daemon.log').read_text()[-2000:]}")
                time.sleep(0.2)
            t0 = truth.first_us
            for hour in range(1, math.ceil(hours) + 1):
                lo, hi = t0 + (hour - 1) * 3_600_000_000, t0 + hour * 3_600_000_000
                # Wait for the board to pass the hour and the daemon's angles to follow it (and the
                # hour's last closing to be decided); a stalled daemon gets twice the hour's wall time.
                wait_until = time.monotonic() + 2 * 3600.0 / speed + 60.0
                while time.monotonic() < wait_until and proc.poll() is None and board.poll() is None:
                    truth.poll()
                    with lock:
                        last = angles[-1] if angles else None
                    # (the board's newest t_us now is at or after its clock when the angle came)
                    newest = np.int64(truth.newest_us)
                    if (newest >= hi + settle_us and last is not None
                            and unwrap_before(np.int64(last[0]), newest) >= hi + settle_us):
                        break
                    time.sleep(0.5)
                truth.poll()
                state: dict[str, Any] = {}
                for r in session.get(keys.state(site, "soak"), timeout=5.0):
                    if r.ok is not None:
                        state = json.loads(r.ok.payload.to_bytes())
                if "pid" in state and state["pid"] != worker_pid:  # a new worker (or the first):
                    worker_pid, cpu_before["worker"] = state["pid"], 0.0  # its CPU from its start
                    pids.add(worker_pid)
                with lock:
                    arrived, angles[:] = list(angles), []
                got_t = unwrap_before(np.array([a[0] for a in arrived], dtype=np.int64),
                                      truth.board_clock_at(np.array([a[3] for a in arrived])))
                mine = got_t < hi
                with lock:
                    angles[:0] = [a for a, m in zip(arrived, mine, strict=True) if not m]  # next hour's
                    fresh = [e for e in events.values() if "_t" not in e]
                for e in fresh:  # events: unwrapped against the board's clock when they arrived
                    ref = truth.board_clock_at(np.array([e["_host"]]))[0]
                    t_ev = e.get("t_us")
                    e["_t"] = int(unwrap_before(np.int64(t_ev), ref) if isinstance(t_ev, int) else ref)
                # (an event that arrived since `fresh` was taken waits for the next hour's pass)
                mine_ev = [e for e in fresh_and_old(events, lock) if e.get("_hour") is None and e["_t"] < hi]
                for e in mine_ev:
                    e["_hour"] = hour
                got = [a for a, m in zip(arrived, mine, strict=True) if m]
                t_got = got_t[mine]
                t_true, a_true = truth.samples(lo, hi)
                i = np.clip(np.searchsorted(t_true, t_got), 0, max(len(t_true) - 1, 0))
                hit = (t_true[i] == t_got) if len(t_true) else np.zeros(len(t_got), bool)
                err = np.array([a[1] for a in got])[hit] - a_true[i[hit]]
                still = np.array([a[2] for a in got], dtype=bool)[hit]
                # How far behind the board the product ran: from a sample's batch falling due on the
                # board to its angle at this subscriber (host s; x speed = board s).
                delay = np.array([a[3] for a in got]) - truth.due_at(t_got) if len(t_got) else np.zeros(0)
                names = Counter(e["name"] for e in mine_ev)
                step = np.diff(t_got) / 1e6 if len(t_got) > 1 else np.zeros(0)
                holes = [(round(float(t_got[k] - t0) / 1e6, 1), round(float(step[k]), 1))
                         for k in np.flatnonzero(step > 1.0)]
                t_hit = t_got[hit]
                worst = round(float(t_hit[np.argmax(np.abs(err))] - t0) / 1e6, 1) if len(err) else None
                over5 = float(np.mean(np.abs(err) > 5.0)) if len(err) else math.nan
                verdicts = [e["_t"] for e in mine_ev if e["name"] in ("latched", "ajar")]
                no_verdict = [round((e["_t"] - t0) / 1e6, 1) for e in mine_ev if e["name"] == "closed"
                              and not any(0 <= v - e["_t"] <= 15e6 for v in verdicts)]
                impacts = [t for t, _ in truth.closings if lo <= t < hi]
                paired, extra = match_closings(impacts, [e["_t"] for e in mine_ev if e["name"] == "closed"],
                                               window_us=round(5e6))
                link = state.get("link", {})
                lost_now = int(link.get("lost") or 0)
                counters = truth.counters(hi - 1)
                host_now = time.monotonic()
                cpu_now = {"worker": cpu_s(worker_pid), "board": cpu_s(board.pid)}
                cpu_pct = {k: round(100 * (cpu_now[k] - cpu_before[k]) / (host_now - host_before), 1)
                           for k in cpu_now}
                row = hour_row(hour, err.tolist(), err[still].tolist(),
                               rss_mb(state["pid"]) if "pid" in state else math.nan, len(impacts), names)
                row.update({"samples_board": len(t_true),
                            "board_dropped": int(counters["dropped"] - counters_before["dropped"]),
                            "board_unsent": int(counters["unsent"] - counters_before["unsent"]),
                            "link_lost": lost_now - lost_before,
                            "board_late_max_s": round(truth.late_max(lo, hi), 3),
                            "angle_delay_p99_s": round(float(np.percentile(delay, 99)), 3) if got else None,
                            "angle_delay_max_s": round(float(delay.max()), 3) if got else None,
                            "cpu_worker_pct": cpu_pct["worker"], "cpu_board_pct": cpu_pct["board"],
                            "worker_pids_to_date": len(pids),
                            "angles": len(got), "angles_unmatched": int((~hit).sum()),
                            "closed_paired": paired,
                            "closed_extra_s": [round((t - t0) / 1e6, 1) for t in extra],
                            "closed_without_verdict_s": no_verdict, "angle_holes_s": holes,
                            "worst_err_at_s": worst, "err_over_5deg": round(over5, 4),
                            "link_drops_to_date": link.get("drops"),
                            "link_reconnects_to_date": link.get("reconnects")})
                lost_before, counters_before, cpu_before, host_before = lost_now, counters, cpu_now, host_now
                truth.trim(hi)
                rows.append(row)
                print_row(row)
                # The link sees the board's drops as seq gaps; a worker that was down sees none of
                # what the board dropped meanwhile: the larger of the two is what the product lost.
                lost_total = max(row["link_lost"], row["board_dropped"] + row["board_unsent"])
                row["samples_lost"] = lost_total
                print(f"       samples: board streamed {row['samples_board']}, dropped on the board "
                      f"{row['board_dropped']} (the host too slow for its backlog), unsent "
                      f"{row['board_unsent']}, "
                      f"lost on the link {row['link_lost']} (seq gaps)"
                      f"{f'  ** {lost_total} SAMPLES LOST **' if lost_total else ', none lost'}\n"
                      f"       behind: board {row['board_late_max_s']:.3f} s late at worst; angle delay "
                      f"from the board p99 {row['angle_delay_p99_s']} / max {row['angle_delay_max_s']} s "
                      f"(x{speed:g} = board s); CPU worker {cpu_pct['worker']} %, board {cpu_pct['board']} % "
                      f"of a core; worker processes so far {len(pids)}\n"
                      f"       angles {len(got)} ({row['angles_unmatched']} matched no sample); closed "
                      f"paired with a closing within 5 s: {paired}, unpaired at board s "
                      f"{row['closed_extra_s']}; "
                      f"link drops {link.get('drops')}, reconnects {link.get('reconnects')}\n"
                      f"       holes > 1 s in the angles (board s, length s): {holes[:12]}"
                      f"{' ...' if len(holes) > 12 else ''}; worst |err| at board s {worst}, "
                      f"|err| > 5 deg in {100 * over5:.2f} % of angles; closed with no verdict within 15 s "
                      f"at board s {no_verdict}", flush=True)
                if proc.poll() is not None or board.poll() is not None:
                    print(f"live: stopped after hour {hour}: daemon exit {proc.poll()}, "
                          f"board exit {board.poll()}")
                    break
            time.sleep(2.0)
            journal: list[dict[str, Any]] = []
            for r in session.get(f"{keys.journal(site, 'soak')}?since={started - 60}", timeout=10.0):
                if r.ok is not None:
                    journal = json.loads(r.ok.payload.to_bytes())["events"]
            lost = [e for e in journal if e["id"] not in events]
            counts = ("samples_board", "board_dropped", "board_unsent", "link_lost", "samples_lost")
            totals = {k: sum(r[k] for r in rows) for k in counts}
            print(f"live: {hours:g} h at {odr:g} Hz, speed {speed:g}, board backlog {backlog_s:g} s: "
                  f"{time.time() - started:.0f} s wall; samples streamed {totals['samples_board']}, "
                  f"dropped on the board {totals['board_dropped']}, unsent {totals['board_unsent']}, "
                  f"lost on the link {totals['link_lost']}: {totals['samples_lost']} samples lost; journal "
                  f"{len(journal)} events, subscriber "
                  f"{len(events)}, lost {len(lost)} (the journal keeps event_history_s = 3600 s of host "
                  "time)")
            for s in subs:
                s.undeclare()
        finally:
            if session is not None:
                session.close()
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
            log.close()
            board.send_signal(signal.SIGTERM)
            board.wait(10)
            truth.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("path", choices=["offline", "live"])
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--odr", type=float, default=52.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--speed", type=float, default=40.0, help="live: simulated seconds per wall second")
    ap.add_argument("--backlog-s", type=float, default=BACKLOG_S,
                    help="live: wall seconds of output the board keeps for a host that is slow to read "
                         f"(default {BACKLOG_S:g}: what the pty holds of a 52 Hz board at 1x)")
    ap.add_argument("--json", type=Path, help="also write the hourly rows here (bench/report.py reads it)")
    args = ap.parse_args()
    print(f"soak {args.path}: office-day seed {args.seed}, {args.hours:g} h at {args.odr:g} Hz")
    if args.path == "offline":
        rows = offline(args.hours, args.odr, args.seed)
    else:
        rows = live(args.hours, args.odr, args.seed, args.speed, args.backlog_s)
    if len(rows) >= 2:
        print(f"memory: hour 1 {rows[0]['rss_mb']} MB -> hour {rows[-1]['hour']} {rows[-1]['rss_mb']} MB "
              f"({rows[-1]['rss_mb'] - rows[0]['rss_mb']:+.1f} MB); worst |err| "
              f"{max(r['err_max_deg'] for r in rows)} deg, "
              f"worst at rest {max(r['rest_err_max_deg'] for r in rows)}")
    if args.json:
        args.json.write_text(json.dumps({"command": " ".join(sys.argv), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
