"""Every fault we can provoke, each with what the system did, events lost and time to recover.

    .venv/bin/python bench/faults.py [--loops 5] [--only unplug,corruption,...]

Serial faults run one real worker (`gateway.worker.run_worker`, in a thread) on a virtual board
this script holds, through a real Zenoh router on loopback; process faults run the real daemon
(`python -m gateway run`) on virtual boards held here (so a killed worker's board lives on, like
a real board on its cable). A subscriber application takes every event with history and recovery
(`gateway.bus.subscribe_events`); afterwards every door's journal (`journal?since=`) is compared with
what it got: **events lost** = journaled ids the subscriber never received (0 is the design's promise:
the AdvancedPublisher cache while the worker lives, the journal across worker restarts).
**Recover** = from the end of the fault to the first angle of the door published after it.

tests/test_faults*.py run the same functions with short loops (CI); this script runs them longer.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from gateway import bus, keys  # noqa: E402
from gateway.config import DoorSpec, SiteConfig, ZenohSettings  # noqa: E402
from gateway.worker import run_worker  # noqa: E402
from sensors.sim import Simulation  # noqa: E402
from sensors.sim.scenario import Scenario  # noqa: E402
from sensors.sim.script import Close, Open, Rest  # noqa: E402
from sensors.virtual_board import VirtualBoard  # noqa: E402

SITE = "faults"
WAIT_S = 20.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def resting() -> Scenario:
    def script(ctx):
        yield Rest(3600.0)
    return Scenario("rest", "a closed door at rest", "door", "vertical", script)


def busy() -> Scenario:
    """A door used every few seconds (opened, closed, latched), so events flow during a fault."""
    def script(ctx):
        yield Rest(8.0)  # the start-up calibration wants a rest
        while True:
            yield Open(float(ctx.rng.uniform(40.0, 80.0)), "fast", hold_s=0.5)
            yield Close("closer", "fast")
            yield Rest(float(ctx.rng.uniform(2.0, 4.0)))
    return Scenario("busy", "a door opened every few seconds", "door", "vertical", script, closer=True,
                    finite=False)


@dataclass
class FaultResult:
    fault: str
    did: str  # what the system did, in words built from what was observed
    events_lost: int
    recover_s: float | None  # worst case over the loop
    details: dict[str, Any] = field(default_factory=dict)

    def line(self) -> str:
        rec = "-" if self.recover_s is None else f"{self.recover_s:.2f} s"
        return f"| {self.fault} | {self.did} | {self.events_lost} | {rec} |"


class Subscriber:
    """A monitoring application: events with history and recovery, angles, with receive times."""

    def __init__(self, endpoint: str) -> None:
        deadline = time.monotonic() + WAIT_S
        while True:
            try:
                self.session = zenoh.open(bus.client_config([endpoint]))
                break
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.cond = threading.Condition()
        self.events: dict[str, dict[str, Any]] = {}
        self.angles: list[dict[str, Any]] = []
        self._subs = [
            bus.subscribe_events(self.session, SITE, self._event),
            self.session.declare_subscriber(keys.angle(SITE, keys.ANY, wildcard=True), self._angle),
        ]

    def _event(self, e: dict[str, Any]) -> None:
        with self.cond:
            self.events.setdefault(e["id"], {**e, "_recv": time.time()})
            self.cond.notify_all()

    def _angle(self, sample: zenoh.Sample) -> None:
        a = json.loads(sample.payload.to_bytes())
        with self.cond:
            self.angles.append({**a, "_recv": time.time()})
            self.cond.notify_all()

    def wait(self, pred: Callable[[], Any], what: str, timeout: float = WAIT_S) -> Any:
        with self.cond:
            if not self.cond.wait_for(pred, timeout):
                names = [(e["door"], e["name"]) for e in self.events.values()][-20:]
                raise TimeoutError(f"timed out after {timeout} s waiting for {what}; last events {names}")
            return pred()

    def event(self, name: str, door: str, after: float, timeout: float = WAIT_S) -> dict[str, Any]:
        def found() -> dict[str, Any] | None:
            return next((e for e in sorted(self.events.values(), key=lambda e: e["seq"])
                         if e["name"] == name and e["door"] == door and e["_recv"] > after), None)
        return self.wait(found, f"{name} of {door}", timeout)

    def first_angle_after(self, door: str, t: float, timeout: float = WAIT_S) -> float:
        """Receive time of the first angle of `door` published after host time `t`."""
        def found() -> float | None:
            return next((a["_recv"] for a in self.angles if a["door"] == door and a["time"] > t), None)
        return self.wait(found, f"an angle of {door} after the fault", timeout)

    def names(self, door: str, after: float = 0.0) -> list[str]:
        with self.cond:
            return [e["name"] for e in sorted(self.events.values(), key=lambda e: e["seq"])
                    if e["door"] == door and e["time"] > after]

    def journal(self, door: str, since: float) -> list[dict[str, Any]]:
        for r in self.session.get(f"{keys.journal(SITE, door)}?since={since}", timeout=5.0):
            if r.ok is not None:
                return json.loads(r.ok.payload.to_bytes())["events"]
        raise RuntimeError(f"journal of {door} did not answer")

    def lost(self, doors: list[str], since: float, settle_s: float = 2.0) -> list[dict[str, Any]]:
        """Journaled events (since `since`) the subscriber has still not received `settle_s` from now
        (recovery of a miss runs on the publisher's 1 s heartbeat): [] as soon as it has them all."""
        deadline = time.monotonic() + settle_s
        while True:
            journal = [e for d in doors for e in self.journal(d, since)]
            with self.cond:
                missing = [e for e in journal if e["id"] not in self.events]
            if not missing or time.monotonic() > deadline:
                return missing
            time.sleep(0.25)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.session.close()


def router_session(endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


# -- one worker on a board held here -----------------------------------------------------------------

class WorkerRig:
    """A router, a subscriber and one worker thread reading a virtual board this rig holds."""

    def __init__(self, tmp: Path, scenario: Scenario, *, seed: int = 1, odr: float = 52.0,
                 door_id: str = "d1", **spec: Any) -> None:
        tmp.mkdir(parents=True, exist_ok=True)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.router = router_session(self.endpoint)
        self.sub = Subscriber(self.endpoint)
        sim = Simulation(scenario, seed=seed, odr_hz=odr)
        self.board = VirtualBoard(sim, link_path=tmp / f"{door_id}.tty", fault_seed=seed).start()
        h = sim.header()
        self.site = SiteConfig(path=None, site=SITE, zenoh=ZenohSettings(listen=(self.endpoint,)),
                               state_dir=tmp / "state")
        self.door = DoorSpec(id=door_id, name=door_id, kind=h["kind"], port=str(self.board.port_path),
                             number=1, radius_m=h["radius_m"], odr_hz=odr, **spec)
        self.stop = threading.Event()
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._run, name="worker", daemon=True)
        self.started = time.time()
        self.thread.start()

    def _run(self) -> None:
        try:
            run_worker(self.site, self.door, stop=self.stop)
        except BaseException as exc:  # a fault must never end the worker: the test sees it
            self.errors.append(exc)
            raise

    def state(self) -> dict[str, Any]:
        for r in self.sub.session.get(keys.state(SITE, self.door.id), timeout=5.0):
            if r.ok is not None:
                return json.loads(r.ok.payload.to_bytes())
        raise RuntimeError("no state reply")

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10.0)
        self.board.stop()
        self.sub.close()
        self.router.close()


@contextlib.contextmanager
def worker_rig(tmp: Path, scenario: Scenario | None = None, **kw: Any) -> Iterator[WorkerRig]:
    rig = WorkerRig(tmp, scenario or resting(), **kw)
    try:
        rig.sub.event("calibration_done", rig.door.id, after=0.0, timeout=30.0)
        yield rig
    finally:
        rig.close()


def _alive(rig: WorkerRig) -> str:
    if rig.errors or not rig.thread.is_alive():
        return f"worker DIED: {rig.errors!r}"
    return "worker kept running"


def _after_outage(rig: WorkerRig, d: str, end: float) -> tuple[float, dict[str, Any]]:
    """Seconds from the end of an outage to the door's `sensor_online`, and its state then. An outage
    longer than the swing bridges (0.5 s) loses a door's track: the leaf may have been moved while no
    samples came, so the door is `referencing` (position unknown, no angle) until a closing shows its
    frame (gateway/pipeline.py `_lost_track`); these boards rest, so that is where it stays."""
    on = rig.sub.event("sensor_online", d, after=end - 0.5, timeout=15.0)
    return max(on["_recv"] - end, 0.0), rig.state()


def _track(state: dict[str, Any]) -> str:
    return ("position unknown, no angle (referencing) until a closing shows the frame"
            if state.get("referencing") else f"position {state.get('position')}")


def unplug_replug(rig: WorkerRig, loops: int = 3, away_s: float = 2.0) -> FaultResult:
    d = rig.door.id
    t0 = time.time()
    worst = 0.0
    offline = online = 0
    state: dict[str, Any] = {}
    for _ in range(loops):
        cut = time.time()
        rig.board.unplug()
        rig.sub.event("sensor_offline", d, after=cut, timeout=10.0)
        offline += 1
        time.sleep(away_s)
        back = time.time()
        rig.board.replug()
        recover, state = _after_outage(rig, d, back)
        online += 1
        worst = max(worst, recover)
    lost = rig.sub.lost([d], t0)
    return FaultResult("serial unplug/replug", f"{loops} loops: sensor_offline {offline}x, "
                       f"sensor_online {online}x; then {_track(state)}; {_alive(rig)}", len(lost), worst,
                       {"reconnects": state["link"]["reconnects"], "offline": offline,
                        "online": online, "referencing": state.get("referencing")})


def corruption(rig: WorkerRig, rate: float = 0.01, seconds: float = 8.0) -> FaultResult:
    d = rig.door.id
    t0 = time.time()
    before = rig.state()["link"]
    rig.board.corrupt(rate)
    time.sleep(seconds)
    during = rig.state()["link"]
    rig.board.corrupt(0.0)
    end = time.time()
    recover = rig.sub.first_angle_after(d, end) - end
    angles = [a for a in rig.sub.angles if t0 < a["time"] < end]
    gaps = [b["time"] - a["time"] for a, b in itertools.pairwise(angles)]
    faults = [e for e in rig.sub.events.values() if e["name"] == "sensor_fault" and e["time"] > t0]
    drops = {k: v - before.get("drops", {}).get(k, 0) for k, v in during.get("drops", {}).items()
             if v - before.get("drops", {}).get(k, 0)}
    lost = rig.sub.lost([d], t0)
    reasons = sorted({e["details"].get("reason") for e in faults})
    return FaultResult(
        f"{100 * rate:g} % random byte corruption", f"lines dropped {drops}; sensor_fault "
        f"{reasons or 'none'}; angles kept flowing (max gap {max(gaps, default=float('nan')):.2f} s); "
        f"{_alive(rig)}", len(lost), recover,
        {"drops": drops, "fault_reasons": reasons, "max_angle_gap_s": max(gaps, default=None)})


def garbage(rig: WorkerRig, bursts: int = 5, size: int = 2000) -> FaultResult:
    d = rig.door.id
    t0 = time.time()
    before = rig.state()["link"]
    for _ in range(bursts):
        rig.board.garbage(size)
        time.sleep(0.5)
    end = time.time()
    recover = rig.sub.first_angle_after(d, end) - end
    after = rig.state()["link"]
    drops = {k: v - before.get("drops", {}).get(k, 0) for k, v in after.get("drops", {}).items()
             if v - before.get("drops", {}).get(k, 0)}
    lost = rig.sub.lost([d], t0)
    names = rig.sub.names(d, t0)
    return FaultResult(f"garbage bursts ({bursts} x {size} B)", f"decoder resynchronised, drops {drops}; "
                       f"events {names or 'none'}; {_alive(rig)}", len(lost), recover, {"drops": drops})


def stall_mid_line(rig: WorkerRig, seconds: float = 3.0) -> FaultResult:
    d = rig.door.id
    t0 = time.time()
    rig.board.stall(seconds, mid_line=True)
    off = rig.sub.event("sensor_offline", d, after=t0, timeout=10.0)
    end = t0 + seconds
    recover, state = _after_outage(rig, d, end)
    lost = rig.sub.lost([d], t0)
    return FaultResult(f"board stops mid-line ({seconds:g} s)",
                       f"sensor_offline after {off['time'] - t0:.2f} s, sensor_online "
                       f"{recover:.2f} s after it resumed; the half line was dropped; then "
                       f"{_track(state)}; {_alive(rig)}",
                       len(lost), recover, {"referencing": state.get("referencing")})


def wrong_baud(rig: WorkerRig, seconds: float = 5.0) -> FaultResult:
    d = rig.door.id
    t0 = time.time()
    rig.board.wrong_baud(True)
    time.sleep(seconds)
    rig.board.wrong_baud(False)
    end = time.time()
    recover, state = _after_outage(rig, d, end)
    names = rig.sub.names(d, t0)
    lost = rig.sub.lost([d], t0)
    return FaultResult(f"wrong baud ({seconds:g} s)", f"events {names or 'none'}; then {_track(state)}; "
                       f"{_alive(rig)}", len(lost), recover, {"events": names,
                                                              "referencing": state.get("referencing")})


def t_us_jumps(rig: WorkerRig, jumps: tuple[int, ...] = (10_000_000, -5_000_000, 2**31)) -> FaultResult:
    d = rig.door.id
    t0 = time.time()
    before = rig.state()["link"]
    worst = 0.0
    for j in jumps:
        at = time.time()
        rig.board.jump_t_us(j)
        time.sleep(1.0)
        worst = max(worst, rig.sub.first_angle_after(d, at) - at)
    after = rig.state()
    names = rig.sub.names(d, t0)
    lost = rig.sub.lost([d], t0)
    return FaultResult(f"t_us jumps {[f'{j / 1e6:+g} s' for j in jumps]}",
                       f"position stays {after['position']}; events {names or 'none'}; link "
                       f"{after['link']['state']}; {_alive(rig)}", len(lost), worst,
                       {"events": names, "before": before, "position": after["position"]})


# -- the daemon on boards held here --------------------------------------------------------------------

class DaemonRig:
    """`python -m gateway run` on `doors` virtual boards held by this process (their ptys live on
    when a worker dies). `router="embedded"` (default) or `"external"`: a separate router process the
    daemon joins as a client, which can be killed and restarted."""

    def __init__(self, tmp: Path, doors: int = 2, *, scenario: Scenario | None = None, odr: float = 52.0,
                 router: str = "embedded") -> None:
        self.tmp = tmp
        tmp.mkdir(parents=True, exist_ok=True)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.router_proc: subprocess.Popen[bytes] | None = None
        if router == "external":
            self.start_router()
        self.boards = []
        text = f'site = "{SITE}"\nstate_dir = "{tmp}/state"\n[zenoh]\n'
        text += (f'mode = "client"\nconnect = ["{self.endpoint}"]\n' if router == "external"
                 else f'listen = ["{self.endpoint}"]\n')
        for i in range(doors):
            sim = Simulation(scenario or busy(), seed=100 + i, odr_hz=odr)
            b = VirtualBoard(sim, link_path=tmp / f"d{i}.tty", fault_seed=i).start()
            self.boards.append(b)
            text += (f'[[door]]\nid = "d{i}"\nname = "door {i}"\nkind = "door"\nnumber = {i + 1}\n'
                     f'port = "{b.port_path}"\nodr_hz = {odr:g}\n')
        self.config = tmp / "site.toml"
        self.config.write_text(text)
        self.log_path = tmp / "daemon.log"
        self._log = self.log_path.open("wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "gateway", "run", "--config", str(self.config)],
                                     stdout=self._log, stderr=subprocess.STDOUT, cwd=ROOT)
        self.doors = [f"d{i}" for i in range(doors)]
        self.sub = Subscriber(self.endpoint)
        self.started = time.time()

    def start_router(self) -> None:
        code = ("import json,signal,zenoh,sys;c=zenoh.Config();c.insert_json5('mode','\"router\"');"
                f"c.insert_json5('listen/endpoints',json.dumps(['{self.endpoint}']));"
                "c.insert_json5('scouting/multicast/enabled','false');s=zenoh.open(c);"
                "print('up',flush=True);signal.pause()")
        self.router_proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
        assert self.router_proc.stdout is not None
        if self.router_proc.stdout.readline().strip() != b"up":
            raise RuntimeError("external router did not start")

    def kill_router(self) -> None:
        assert self.router_proc is not None
        self.router_proc.kill()
        self.router_proc.wait(5)

    def pid(self, door: str) -> int | None:
        for r in self.sub.session.get(f"site/{SITE}/gateway/status", timeout=5.0):
            if r.ok is not None:
                return json.loads(r.ok.payload.to_bytes())["workers"][door]["pid"]
        return None

    def wait_calibrated(self) -> None:
        for d in self.doors:
            self.sub.wait(lambda d=d: any(a["door"] == d for a in self.sub.angles), f"angles of {d}", 40.0)

    def close(self) -> int:
        self.sub.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            code = self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(5)
        self._log.close()
        for b in self.boards:
            b.stop()
        if self.router_proc is not None and self.router_proc.poll() is None:
            self.router_proc.kill()
            self.router_proc.wait(5)
        return code


@contextlib.contextmanager
def daemon_rig(tmp: Path, **kw: Any) -> Iterator[DaemonRig]:
    rig = DaemonRig(tmp, **kw)
    try:
        rig.wait_calibrated()
        yield rig
    finally:
        code = rig.close()
        if code != 0:
            raise RuntimeError(f"daemon exit status {code}:\n{rig.log_path.read_text()[-3000:]}")


def sigkill_loop(rig: DaemonRig, loops: int = 3, gap_s: float = 2.0) -> FaultResult:
    d = rig.doors[0]
    t0 = time.time()
    worst = 0.0
    pids = []
    for _ in range(loops):
        pid = rig.pid(d)
        assert pid is not None
        pids.append(pid)
        killed = time.time()
        os.kill(pid, signal.SIGKILL)
        worst = max(worst, rig.sub.first_angle_after(d, killed, timeout=30.0) - killed)
        time.sleep(gap_s)
    others = [o for o in rig.doors if o != d]
    other_gap = max((b["_recv"] - a["_recv"] for o in others for a, b in _pairs(
        [x for x in rig.sub.angles if x["door"] == o and x["time"] > t0])), default=None)
    lost = rig.sub.lost(rig.doors, t0, settle_s=3.0)
    names = rig.sub.names(d, t0)
    return FaultResult(f"worker SIGKILL loop ({loops}x)", f"restarted by the supervisor each time "
                       f"({len(set(pids))} pids); events around it {sorted(set(names))}; other doors' "
                       f"longest angle gap {other_gap if other_gap is None else round(other_gap, 2)} s",
                       len(lost), worst, {"lost": [(e["door"], e["name"], e["seq"]) for e in lost]})


def _pairs(xs: list[dict[str, Any]]) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    return list(itertools.pairwise(xs))


def router_restart(rig: DaemonRig, down_s: float = 5.0) -> FaultResult:
    t0 = time.time()
    rig.kill_router()
    killed = time.time()
    time.sleep(down_s)
    rig.start_router()
    back = time.time()
    recovers = [rig.sub.first_angle_after(d, back, timeout=40.0) - back for d in rig.doors]
    lost = rig.sub.lost(rig.doors, t0, settle_s=4.0)
    during = [e for d in rig.doors for e in rig.sub.journal(d, killed) if e["time"] <= back]
    got = [e for e in during if e["id"] in rig.sub.events]
    return FaultResult(f"Zenoh router killed -9, restarted after {down_s:g} s",
                       f"workers and subscriber reconnected by themselves; {len(during)} events decided "
                       f"while it was down, {len(got)} of them delivered after the restart (publisher cache "
                       f"recovery)", len(lost), max(recovers),
                       {"lost": [(e["door"], e["name"], e["seq"]) for e in lost], "during": len(during)})


SERIAL = {"unplug": unplug_replug, "corruption": corruption, "garbage": garbage, "stall": stall_mid_line,
          "baud": wrong_baud, "t_us": t_us_jumps}


def main() -> None:
    import tempfile

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--loops", type=int, default=5)
    ap.add_argument("--only", default="", help="comma-separated: " + ",".join([*SERIAL, "sigkill", "router"]))
    args = ap.parse_args()
    only = set(filter(None, args.only.split(",")))
    results: list[FaultResult] = []
    with tempfile.TemporaryDirectory(prefix="faults-") as tmp:
        # Outages (longer than the swing bridges) leave a resting door `referencing`, with no angle
        # until a closing: the data faults, which time the angles' recovery, get a rig of their own.
        for name, group in (("data", ("corruption", "garbage", "t_us")),
                            ("outage", ("unplug", "stall", "baud"))):
            todo = [k for k in group if not only or k in only]
            if not todo:
                continue
            with worker_rig(Path(tmp) / name) as rig:
                for k in todo:
                    fn = SERIAL[k]
                    r = fn(rig, loops=args.loops) if k == "unplug" else fn(rig)
                    results.append(r)
                    print(r.line(), flush=True)
        if not only or "sigkill" in only:
            with daemon_rig(Path(tmp) / "kill", doors=2) as drig:
                results.append(sigkill_loop(drig, loops=args.loops))
                print(results[-1].line(), flush=True)
        if not only or "router" in only:
            with daemon_rig(Path(tmp) / "router", doors=2, router="external") as drig:
                results.append(router_restart(drig))
                print(results[-1].line(), flush=True)
    print("\n| fault | what the system did | events lost | time to recover (worst) |\n|---|---|---|---|")
    for r in results:
        print(r.line())


if __name__ == "__main__":
    main()
