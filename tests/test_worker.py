"""The door worker in-process against a real Zenoh router on loopback and virtual boards on ptys:
angle against the simulator's truth, events, the state queryable for a late joiner, the journal,
pty loss and return, the calibrate queryable, restart with the stored calibration."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from gateway import bus, keys
from gateway.config import DoorSpec, SiteConfig, ZenohSettings
from gateway.worker import run_worker
from sensors.sim import Simulation, scenarios
from sensors.sim.scenario import Scenario
from sensors.sim.script import Open, Rest
from sensors.virtual_board import VirtualBoard

SITE = "t"
WAIT_S = 20.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def router(endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


class Listener:
    """A subscriber application: events (with history and recovery), angles and states of a site."""

    def __init__(self, endpoint: str, site: str = SITE, *, gossip: bool = True) -> None:
        self.site = site
        conf = bus.client_config([endpoint])
        if not gossip:
            conf.insert_json5("scouting/gossip/enabled", "false")
        self.session = zenoh.open(conf)
        self.cond = threading.Condition()
        self.events: list[dict[str, Any]] = []
        self.angles: list[dict[str, Any]] = []
        self.states: list[dict[str, Any]] = []
        self._subs = [
            bus.subscribe_events(self.session, site, lambda e: self._add(self.events, e)),
            self.session.declare_subscriber(keys.angle(site, keys.ANY, wildcard=True),
                                            lambda s: self._add(self.angles, _json(s))),
            self.session.declare_subscriber(keys.state(site, keys.ANY, wildcard=True),
                                            lambda s: self._add(self.states, _json(s))),
        ]

    def _add(self, into: list[dict[str, Any]], item: dict[str, Any]) -> None:
        with self.cond:
            into.append(item)
            self.cond.notify_all()

    def wait(self, pred: Callable[[], Any], what: str, timeout: float = WAIT_S) -> Any:
        with self.cond:
            if not self.cond.wait_for(pred, timeout):
                raise AssertionError(f"timed out after {timeout} s waiting for {what}; events: "
                                     f"{[(e['door'], e['name']) for e in self.events]}")
            return pred()

    def event(self, name: str, door: str | None = None, after: int = -1, timeout: float = WAIT_S) -> dict:
        def found() -> dict | None:
            return next((e for e in self.events if e["name"] == name and e["seq"] > after
                         and (door is None or e["door"] == door)), None)
        return self.wait(found, f"event {name} of {door or 'any door'}", timeout)

    def names(self, door: str) -> list[str]:
        with self.cond:
            return [e["name"] for e in self.events if e["door"] == door]

    def query(self, key: str, parameters: str = "", timeout: float = 5.0) -> list[dict[str, Any]]:
        out = []
        selector = f"{key}?{parameters}" if parameters else key
        # No consolidation: a calibration answers several times on one key (progress, then result).
        for reply in self.session.get(selector, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE):
            ok = reply.ok
            out.append(json.loads((ok.payload if ok is not None else reply.err.payload).to_string()))
        return out

    def close(self) -> None:
        self.session.close()


def _json(sample: zenoh.Sample) -> dict[str, Any]:
    return json.loads(sample.payload.to_string())


class TruthSim:
    """A `Simulation` that keeps its truth (board t_us -> leaf angle) while a virtual board streams it."""

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim
        self.lock = threading.Lock()
        self.t_us: list[int] = []
        self.angle: list[float] = []

    hello = property(lambda self: self.sim.hello)
    odr_hz = property(lambda self: self.sim.odr_hz)
    full_scale = property(lambda self: self.sim.full_scale)

    def set_odr(self, hz: float) -> None:
        self.sim.set_odr(hz)

    def set_full_scale(self, acc_g: float, gyro_dps: float) -> None:
        self.sim.set_full_scale(acc_g, gyro_dps)

    def run(self, seconds: float):
        chunk = self.sim.run(seconds)
        with self.lock:
            self.t_us.extend(int(t) for t in chunk.t_us)
            self.angle.extend(float(a) for a in chunk.angle_deg)
        return chunk

    def truth_at(self, t_us: int) -> float:
        with self.lock:
            return float(np.interp(t_us, self.t_us, self.angle))


def resting(name: str = "rest") -> Scenario:
    """A door at rest for ten minutes (calibration and restart tests need no motion)."""
    def script(ctx):
        yield Rest(600.0)
    return Scenario(name, "a closed door at rest", "door", "vertical", script)


class Door:
    """A worker thread for one door, reading a virtual board the test holds (so it can pull the plug)."""

    def __init__(self, site: SiteConfig, door: DoorSpec, board: VirtualBoard) -> None:
        self.site, self.door, self.board = site, door, board
        self.stop = threading.Event()
        self.beats: list[float] = []
        self.result: list[int] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        self.result.append(run_worker(self.site, self.door, stop=self.stop,
                                      heartbeat=lambda: self.beats.append(time.monotonic())))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10.0)
        assert not self.thread.is_alive(), "worker did not stop within 10 s"
        self.board.stop()


@pytest.fixture
def net(tmp_path: Path) -> Iterator[dict[str, Any]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    r = router(endpoint)
    listener = Listener(endpoint)
    doors: list[Door] = []
    site = SiteConfig(path=None, site=SITE, zenoh=ZenohSettings(listen=(endpoint,)),
                      state_dir=tmp_path / "state")

    def start(sim: Simulation | TruthSim, door_id: str = "d1", speed: float = 1.0, **spec: Any) -> Door:
        inner = sim.sim if isinstance(sim, TruthSim) else sim
        h = inner.header()
        board = VirtualBoard(sim, link_path=tmp_path / f"{door_id}.tty", speed=speed).start()
        d = DoorSpec(id=door_id, name=door_id.upper(), kind=h["kind"], port=str(board.port_path),
                     number=len(doors) + 1, radius_m=h["radius_m"], odr_hz=float(h["odr_hz"]), **spec)
        door = Door(site, d, board)
        doors.append(door)
        return door

    yield {"start": start, "listener": listener, "endpoint": endpoint, "site": site}
    for d in doors:
        if d.thread.is_alive():
            d.close()
    listener.close()
    r.close()


@pytest.mark.parametrize("seed", [11, 12])
def test_angle_events_and_late_joiner(net: dict[str, Any], seed: int) -> None:
    truth = TruthSim(Simulation(scenarios()["door-open-60-moderate"], seed=seed, odr_hz=52.0))
    door = net["start"](truth, speed=3.0)
    listen: Listener = net["listener"]
    latched = listen.event("latched", "d1", timeout=30.0)
    names = listen.names("d1")
    assert names[:2] == ["calibration_started", "calibration_done"]
    assert names.index("opened") < names.index("closed") < names.index("latched")
    assert not {"impact", "tamper", "forced", "sensor_fault", "sensor_offline", "ajar"} & set(names)
    seqs = [e["seq"] for e in listen.events]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert len({e["id"] for e in listen.events}) == len(listen.events)

    with listen.cond:
        angles = list(listen.angles)
    errors = np.array([a["angle_deg"] - truth.truth_at(a["t_us"]) for a in angles])
    assert np.max(np.abs(errors)) < 2.0, f"max |error| {np.max(np.abs(errors)):.2f} deg"
    assert max(a["angle_deg"] for a in angles) > 40.0  # it did see the opening
    # decimated to angle_rate_hz (board clock) plus extras on position changes
    t = np.array([a["t_us"] for a in angles]) / 1e6
    assert len(angles) <= (t[-1] - t[0]) * net["site"].angle_rate_hz + 10

    late = Listener(net["endpoint"])
    try:
        (state,) = late.query(keys.state(SITE, "d1"))
        assert state["schema"] == keys.STATE_SCHEMA
        assert state["position"] == "closed" and state["latched"] is True and state["online"] is True
        (journal,) = late.query(keys.journal(SITE, "d1"), f"after_seq={latched['seq'] - 2}")
        assert [e["seq"] for e in journal["events"]] == [latched["seq"] - 1, latched["seq"]]
        (bad,) = late.query(keys.journal(SITE, "d1"), "after_seq=x")
        assert "after_seq must be a number" in bad["error"]
    finally:
        late.close()
    door.close()
    assert door.result == [0]
    gaps = np.diff(door.beats)
    assert gaps.max() < 0.5


def test_pty_loss_is_offline_then_online(net: dict[str, Any]) -> None:
    door = net["start"](Simulation(resting(), seed=5, odr_hz=52.0))
    listen: Listener = net["listener"]
    listen.event("calibration_done", "d1")
    unplugged = time.time()
    door.board.unplug()
    off = listen.event("sensor_offline", "d1", timeout=5.0)
    assert off["time"] - unplugged <= 1.5
    (refusal,) = listen.query(keys.calibrate(SITE, "d1"))
    assert refusal["status"] == "refused" and refusal["reason"] == "board_offline"
    replugged = time.time()
    door.board.replug()
    listen.event("sensor_online", "d1", after=off["seq"], timeout=15.0)
    # Seconds without samples: the leaf may have been moved meanwhile, so its position is unknown
    # and no angle is published until a closing shows the frame (gateway/pipeline.py `_lost_track`).
    listen.wait(lambda: any(st.get("online") is True and st.get("referencing") is True
                            and st.get("position") == "unknown" for st in listen.states[-3:]),
                "the door searching for its frame after the replug")
    assert not any(a["time"] > replugged + 0.5 for a in listen.angles)
    door.close()


def test_calibrate_queryable_progress_result_and_refusal(net: dict[str, Any], tmp_path: Path) -> None:
    net["start"](Simulation(resting(), seed=6, odr_hz=52.0))
    listen: Listener = net["listener"]
    listen.event("calibration_done", "d1")
    stored = tmp_path / "state" / "d1" / "calibration.json"
    before = stored.read_text()
    replies: list[dict[str, Any]] = []
    asker = threading.Thread(target=lambda: replies.extend(
        listen.query(keys.calibrate(SITE, "d1"), "seconds=2", timeout=10.0)))
    asker.start()
    listen.wait(lambda: any(e["name"] == "calibration_started" and e["details"].get("source") == "query"
                            for e in listen.events), "the queried calibration to start")
    (busy,) = listen.query(keys.calibrate(SITE, "d1"))
    assert busy["status"] == "refused" and busy["reason"] == "already_running"
    asker.join(15.0)
    statuses = [r["status"] for r in replies]
    assert statuses[0] == "started" and statuses[-1] == "done" and "running" in statuses
    assert replies[-1]["result"]["samples"] >= 2 * 52 * 0.9
    done = listen.event("calibration_done", "d1", after=max(e["seq"] for e in listen.events
                                                             if e["name"] == "calibration_started"))
    assert done["details"]["source"] == "query"
    assert stored.read_text() != before
    (bad,) = listen.query(keys.calibrate(SITE, "d1"), "seconds=1000")
    assert bad["reason"] == "bad_request" and "between" in bad["message"]


def test_restart_reuses_calibration_and_never_reuses_a_sequence_number(net: dict[str, Any]) -> None:
    listen: Listener = net["listener"]
    first = net["start"](Simulation(resting(), seed=7, odr_hz=52.0))
    listen.event("calibration_done", "d1")
    listen.wait(lambda: len(listen.angles) > 5, "angles")
    first.close()
    last_seq = max(e["seq"] for e in listen.events)
    n_events = len(listen.events)
    restarted = time.time()
    second = net["start"](Simulation(resting(), seed=7, odr_hz=52.0))  # the same board (id SIM00007)
    listen.wait(lambda: any(a["time"] > restarted for a in listen.angles), "angles after the restart")
    first_after = next(a for a in listen.angles if a["time"] > restarted)
    # a stored calibration: an angle at once, marked unconfirmed until a closing or gravity confirms it
    assert first_after["time"] - restarted < 2.5
    assert first_after["confirmed"] is False
    time.sleep(0.5)
    after = listen.events[n_events:]
    assert not any(e["name"].startswith("calibration") for e in after), [e["name"] for e in after]
    assert all(e["seq"] > last_seq for e in after)
    second.close()


def test_checksum_errors_are_a_sensor_fault(net: dict[str, Any]) -> None:
    door = net["start"](Simulation(resting(), seed=9, odr_hz=52.0))
    listen: Listener = net["listener"]
    listen.event("calibration_done", "d1")
    door.board.corrupt(0.003)  # per byte: about one line in six fails its checksum, far above 1 %
    # Corruption may also trip other sample checks first (a flipped bit that keeps its checksum);
    # the checksum-rate fault is the one this must raise.
    fault = listen.wait(lambda: next((e for e in listen.events if e["name"] == "sensor_fault"
                                      and e["details"].get("reason") == "checksum_rate"), None),
                        "a checksum-rate sensor_fault", timeout=20.0)
    assert fault["details"]["rate"] > 0.01
    (state,) = listen.query(keys.state(SITE, "d1"))
    assert any(a["key"] == "sensor_fault:checksum_rate" for a in state["alarms"])
    door.close()


def test_calibrate_refused_while_the_door_moves(net: dict[str, Any]) -> None:
    def script(ctx):
        yield Rest(4.0)
        yield Open(90.0, "slow", hold_s=60.0, release=False)

    net["start"](Simulation(Scenario("slow-open", "a slow opening", "door", "vertical", script), seed=10,
                            odr_hz=52.0))
    listen: Listener = net["listener"]
    listen.event("opened", "d1")  # decided while the leaf is on its way: it still moves
    (refusal,) = listen.query(keys.calibrate(SITE, "d1"))
    assert refusal["status"] == "refused" and refusal["reason"] == "door_moving"
    assert not [e for e in listen.events if e["name"] == "calibration_started"
                and e["details"].get("source") == "query"]


def test_another_board_on_the_door_is_calibrated_anew(net: dict[str, Any], tmp_path: Path) -> None:
    listen: Listener = net["listener"]
    first = net["start"](Simulation(resting(), seed=13, odr_hz=52.0))
    listen.event("calibration_done", "d1")
    first.close()
    stored = tmp_path / "state" / "d1" / "calibration.json"
    assert json.loads(stored.read_text())["board_id"] == "SIM00013"
    n = len(listen.events)
    net["start"](Simulation(resting(), seed=14, odr_hz=52.0))  # a replacement board (SIM00014)
    done = listen.wait(lambda: next((e for e in listen.events[n:] if e["name"] == "calibration_done"), None),
                       "a calibration of the new board")
    assert done["details"].get("source") == "startup"
    # stored in the same turn as the calibration, before its event went out
    assert json.loads(stored.read_text())["board_id"] == "SIM00014"
