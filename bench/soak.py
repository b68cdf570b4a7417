"""Soak: a busy office door for a simulated day, through the offline path and through the live daemon.

    nice -n 10 .venv/bin/python bench/soak.py offline --hours 24 [--odr 52] [--seed 7]
    nice -n 10 .venv/bin/python bench/soak.py live --hours 4 --speed 40 [--odr 52] [--seed 7]

`offline`: `office-day` (hundreds of passages, closer, air pressure, night setback and sun: the
board's temperature swings) is simulated in 60 s chunks, encoded as the board's bytes and fed to
`sensors.link.BoardStream` (the decoder + time base `replay` and the live link share) into a
`DoorTracker` (the `DoorPipeline` that `replay` runs, plus the event detector the worker runs): the
replay verb's path without its per-sample JSON file (24 h of it would be gigabytes). Per simulated
hour: this process's RSS, the angle error against the simulator's truth (p99 and max of |error|
over every estimate, and at rest), closings the simulator made against `closed` events decided.

`live`: the real daemon with the port `sim:office-day?seed=S&speed=X` (the virtual board in the
worker, accelerated), a subscriber with history and recovery: the worker's RSS over time, the
angle error of every received angle against the truth of the sample it was computed at (the board's
own day re-simulated here from the seed in the board's steps, matched by unwrapped t_us), `closed`
events paired with the simulator's closings by board time, hours counted in board time, how far the
board fell behind its schedule, the link's lost samples, and the door's journal against what the
subscriber got (events lost).

Memory "flat" = the last hour's RSS minus the first full hour's. CI runs neither (they take
minutes); tests/test_faults*.py cover the fault paths quickly.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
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


def unwrap_near(t_us: int, ref: int) -> int:
    """The unwrapped board time nearest `ref` whose low 32 bits are `t_us`."""
    return t_us + round((ref - t_us) / WRAP_US) * WRAP_US


class BoardTruth:
    """The live board's own day, re-simulated hour by hour: the virtual board advances its
    `Simulation` in steps of `sim_step_s` board seconds, and the simulator is not invariant to how
    its time is cut into `run()` calls (the sensor-noise stream feeds the timestamp jitter too, and the
    closer's viscosity follows the temperature once per physics block), so only the same steps give
    the same samples, t_us and leaf. Times are unwrapped (int64 µs) so hours compare and sort."""

    def __init__(self, seed: int, odr: float) -> None:
        from sensors.virtual_board import VirtualBoard

        self.step_s = float(inspect.signature(VirtualBoard).parameters["sim_step_s"].default)
        self.sim = Simulation(scenarios()["office-day"], seed=seed, odr_hz=odr)
        self.last_us = 0  # unwrapped t_us of the last sample simulated

    def hour(self) -> tuple[np.ndarray, np.ndarray, list[int]]:
        """(unwrapped t_us, true angle, unwrapped impact t_us of each closing) of the next hour."""
        t_parts: list[np.ndarray] = []
        a_parts: list[np.ndarray] = []
        impacts: list[tuple[int, int]] = []  # (wrapped impact t_us, samples of the hour so far)
        n = 0
        for _ in range(round(3600.0 / self.step_s)):
            c = self.sim.run(self.step_s)
            t_parts.append(c.t_us)
            a_parts.append(c.angle_deg)
            n += len(c.t_us)
            impacts += [(e["t_impact_us"], n) for e in c.events.get("closings", [])]
        raw = np.concatenate(t_parts).astype(np.int64)
        wraps = np.concatenate(([0], np.cumsum(np.diff(raw) < 0)))
        t = raw + (unwrap_near(int(raw[0]), self.last_us) - raw[0]) + wraps * WRAP_US
        self.last_us = int(t[-1])
        # A closing is reported by the run() that passed its impact: unwrap it near that call's samples.
        return t, np.concatenate(a_parts), [unwrap_near(u, int(t[max(n - 1, 0)])) for u, n in impacts]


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


def live(hours: float, odr: float, seed: int, speed: float) -> list[dict[str, Any]]:
    """Every received angle is compared with the truth of the very sample it was computed at (same
    unwrapped t_us), and hours are the board's hours, not the host's: the daemon starts seconds
    (x speed) after this process, and at 30x a verdict published at the host's hour boundary can
    belong to either board hour."""
    import zenoh

    from gateway import bus, keys

    sys.path.insert(0, str(ROOT / "bench"))
    from scale import free_port  # bench/scale.py

    site = "soak"
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        cfg = Path(tmp) / "site.toml"
        cfg.write_text(f'site = "{site}"\nstate_dir = "{tmp}/state"\n[zenoh]\nlisten = ["{endpoint}"]\n'
                       f'[[door]]\nid = "soak"\nname = "soak"\nkind = "door"\nnumber = 1\n'
                       f'port = "sim:office-day?seed={seed}&speed={speed:g}"\nodr_hz = {odr:g}\n')
        log = (Path(tmp) / "daemon.log").open("wb")
        proc = subprocess.Popen([sys.executable, "-m", "gateway", "run", "--config", str(cfg)],
                                stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
        lock = threading.Lock()
        angles: list[tuple[int, float, bool]] = []  # (unwrapped t_us, angle, still), in arrival order
        newest = [0]  # newest unwrapped t_us received
        # How far the received board time fell behind speed x the host's time since the first angle
        # (the worker, and the virtual board inside it, starved of CPU): board seconds, worst per hour.
        first: list[tuple[float, int]] = []
        lag_max = [0.0]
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
                    newest[0] = t = unwrap_near(a["t_us"], newest[0])
                    angles.append((t, a["angle_deg"], a["still"]))
                    if not first:
                        first.append((now, t))
                    lag_max[0] = max(lag_max[0], (now - first[0][0]) * speed - (t - first[0][1]) / 1e6)

            def on_event(e: dict[str, Any]) -> None:
                with lock:
                    if e["id"] not in events:
                        t = e.get("t_us")
                        e["_t"] = unwrap_near(t, newest[0]) if isinstance(t, int) else newest[0]
                        events[e["id"]] = e

            subs = [session.declare_subscriber(keys.angle(site, "soak"), on_angle),
                    bus.subscribe_events(session, site, on_event)]
            started = time.time()
            truth = BoardTruth(seed, odr)
            settle_us = round(30e6)  # a verdict comes seconds of board time after its impact
            rows: list[dict[str, Any]] = []
            lost_before = 0
            hour_start, pending = 0, 0  # board µs where this hour starts; angles[pending:] unmatched
            for hour in range(1, math.ceil(hours) + 1):
                t_true, a_true, impacts = truth.hour()
                hour_end = int(t_true[-1])
                # Wait for the board to pass the hour (and its last closing to be decided); a stalled
                # daemon gets twice the hour's wall time before the row is written with what came.
                wait_until = time.monotonic() + 2 * 3600.0 / speed + 60.0
                while (newest[0] < hour_end + settle_us and time.monotonic() < wait_until
                       and proc.poll() is None):
                    time.sleep(0.5)
                state: dict[str, Any] = {}
                for r in session.get(keys.state(site, "soak"), timeout=5.0):
                    if r.ok is not None:
                        state = json.loads(r.ok.payload.to_bytes())
                with lock:
                    got = [a for a in angles[pending:] if a[0] <= hour_end]
                    pending += len(got)
                    mine = [e for e in events.values() if hour_start < e["_t"] <= hour_end
                            and e.get("_hour") is None]
                    for e in mine:
                        e["_hour"] = hour
                    lag, lag_max[0] = lag_max[0], 0.0
                t_got = np.array([a[0] for a in got], dtype=np.int64)
                i = np.clip(np.searchsorted(t_true, t_got), 0, len(t_true) - 1)
                hit = t_true[i] == t_got
                err = np.array([a[1] for a in got])[hit] - a_true[i[hit]]
                still = np.array([a[2] for a in got], dtype=bool)[hit]
                names = Counter(e["name"] for e in mine)
                # Holes in the angle stream (angles are due every 1/angle_rate_hz of board time): the
                # samples the link lost; and where the worst errors are, to tell the two apart.
                step = np.diff(t_got) / 1e6 if len(t_got) > 1 else np.zeros(0)
                holes = [(round(float(t_got[k]) / 1e6, 1), round(float(step[k]), 1))
                         for k in np.flatnonzero(step > 1.0)]
                t_hit = t_got[hit]
                worst = (round(float(t_hit[np.argmax(np.abs(err))]) / 1e6, 1) if len(err) else None)
                over5 = float(np.mean(np.abs(err) > 5.0)) if len(err) else math.nan
                verdicts = [e["_t"] for e in mine if e["name"] in ("latched", "ajar")]
                no_verdict = [round(e["_t"] / 1e6, 1) for e in mine if e["name"] == "closed"
                              and not any(0 <= v - e["_t"] <= 15e6 for v in verdicts)]
                paired, extra = match_closings(impacts, [e["_t"] for e in mine if e["name"] == "closed"],
                                               window_us=round(5e6))
                link = state.get("link", {})
                lost_now = int(link.get("lost") or 0)
                row = hour_row(hour, err.tolist(), err[still].tolist(),
                               rss_mb(state["pid"]) if "pid" in state else math.nan, len(impacts), names)
                row.update({"angles": len(got), "angles_unmatched": int((~hit).sum()),
                            "closed_paired": paired, "closed_extra_t_us": extra,
                            "closed_without_verdict_s": no_verdict, "angle_holes_s": holes,
                            "worst_err_at_s": worst, "err_over_5deg": round(over5, 4),
                            "lag_max_board_s": round(lag, 1), "link_lost": lost_now - lost_before,
                            "link_drops_to_date": link.get("drops"),
                            "link_reconnects_to_date": link.get("reconnects")})
                lost_before = lost_now
                rows.append(row)
                print_row(row)
                print(f"       angles {len(got)} ({row['angles_unmatched']} matched no sample); closed "
                      f"paired with a closing within 5 s: {paired}, unpaired at board s "
                      f"{[round(t / 1e6, 1) for t in extra]}; board behind speed x host time by at most "
                      f"{lag:.1f} s ({lag / speed:.2f} s of host time); link: {row['link_lost']} samples "
                      f"lost this hour (seq gaps), since start drops {link.get('drops')}, reconnects "
                      f"{link.get('reconnects')}\n"
                      f"       holes > 1 s in the angles (board s, length s): {holes[:12]}"
                      f"{' ...' if len(holes) > 12 else ''}; worst |err| at board s {worst}, "
                      f"|err| > 5 deg in {100 * over5:.2f} % of angles; closed with no verdict within 15 s "
                      f"at board s {no_verdict}", flush=True)
                hour_start = hour_end
            time.sleep(2.0)
            journal: list[dict[str, Any]] = []
            for r in session.get(f"{keys.journal(site, 'soak')}?since={started - 60}", timeout=10.0):
                if r.ok is not None:
                    journal = json.loads(r.ok.payload.to_bytes())["events"]
            lost = [e for e in journal if e["id"] not in events]
            print(f"live: {hours:g} h at {odr:g} Hz, speed {speed:g}: {time.time() - started:.0f} s wall; "
                  f"journal {len(journal)} events, subscriber {len(events)}, lost {len(lost)} (the journal "
                  f"keeps event_history_s = 3600 s of host time)")
            for s in subs:
                s.undeclare()
        finally:
            if session is not None:
                session.close()
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
            log.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("path", choices=["offline", "live"])
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--odr", type=float, default=52.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--speed", type=float, default=40.0, help="live: simulated seconds per wall second")
    ap.add_argument("--json", type=Path, help="also write the hourly rows here (bench/report.py reads it)")
    args = ap.parse_args()
    print(f"soak {args.path}: office-day seed {args.seed}, {args.hours:g} h at {args.odr:g} Hz")
    if args.path == "offline":
        rows = offline(args.hours, args.odr, args.seed)
    else:
        rows = live(args.hours, args.odr, args.seed, args.speed)
    if len(rows) >= 2:
        print(f"memory: hour 1 {rows[0]['rss_mb']} MB -> hour {rows[-1]['hour']} {rows[-1]['rss_mb']} MB "
              f"({rows[-1]['rss_mb'] - rows[0]['rss_mb']:+.1f} MB); worst |err| "
              f"{max(r['err_max_deg'] for r in rows)} deg, "
              f"worst at rest {max(r['rest_err_max_deg'] for r in rows)}")
    if args.json:
        args.json.write_text(json.dumps({"command": " ".join(sys.argv), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
