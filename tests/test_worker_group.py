"""Worker groups in-process: several doors on one Zenoh session, one `PortReader` and one loop,
against a real router on loopback and virtual boards on ptys. Each door keeps its own keys, events
and state; a board pulled from one door, or a door that fails outright, leaves the others running."""

from __future__ import annotations

import itertools
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from gateway import keys
from gateway.config import DoorSpec, SiteConfig, ZenohSettings
from gateway.worker_group import WorkerGroup, group_doors, restart_delay
from sensors.link import PortReader, SerialLink
from sensors.protocol.ascii import encode_sample
from sensors.samples import Sample
from sensors.sim import Simulation
from sensors.virtual_board import VirtualBoard
from tests.test_worker import SITE, Listener, free_port, resting, router


class Group:
    """A WorkerGroup on a thread, over virtual boards the test holds."""

    def __init__(self, site: SiteConfig, doors: list[DoorSpec], boards: list[VirtualBoard]) -> None:
        self.boards = boards
        self.stop = threading.Event()
        self.beats: list[float] = []
        self.result: list[int] = []
        self.group = WorkerGroup(site, doors, self.stop,
                                 heartbeat=lambda: self.beats.append(time.monotonic()))
        self.thread = threading.Thread(target=lambda: self.result.append(self.group.run()), daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(15.0)
        assert not self.thread.is_alive(), "group did not stop within 15 s"
        for b in self.boards:
            b.stop()


@pytest.fixture
def net(tmp_path: Path) -> Iterator[dict[str, Any]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    r = router(endpoint)
    listener = Listener(endpoint)
    site = SiteConfig(path=None, site=SITE, zenoh=ZenohSettings(listen=(endpoint,)),
                      state_dir=tmp_path / "state", doors_per_worker=4)
    groups: list[Group] = []

    def start(seeds: list[int], extra: list[DoorSpec] = ()) -> Group:  # type: ignore[assignment]
        boards, doors = [], []
        for i, seed in enumerate(seeds, start=1):
            sim = Simulation(resting(), seed=seed, odr_hz=52.0)
            board = VirtualBoard(sim, link_path=tmp_path / f"d{i}.tty").start()
            boards.append(board)
            doors.append(DoorSpec(id=f"d{i}", name=f"D{i}", kind="door", port=str(board.port_path), number=i,
                                  odr_hz=52.0))
        g = Group(site, [*doors, *extra], boards)
        groups.append(g)
        return g

    yield {"start": start, "listener": listener, "site": site}
    for g in groups:
        if g.thread.is_alive():
            g.close()
    listener.close()
    r.close()


def test_each_door_of_a_group_is_its_own_and_a_lost_board_stops_only_its_door(net: dict[str, Any]) -> None:
    group = net["start"]([21, 22, 23])
    listen: Listener = net["listener"]
    for d in ("d1", "d2", "d3"):
        listen.event("calibration_done", d)
    listen.wait(lambda: {a["door"] for a in listen.angles} == {"d1", "d2", "d3"}, "angles of every door")
    states = {d: listen.query(keys.state(SITE, d))[0] for d in ("d1", "d2", "d3")}
    assert {s["door"] for s in states.values()} == {"d1", "d2", "d3"}
    assert {s["pid"] for s in states.values()} == {os.getpid()}  # one process
    assert {s["link"]["board"] for s in states.values()} == {"SIM00021", "SIM00022", "SIM00023"}
    # the reader thread is the group's: no door's link has a reader thread of its own reading
    assert [t.name for t in threading.enumerate()].count("group-reader") == 1

    group.boards[1].unplug()
    off = listen.event("sensor_offline", "d2", timeout=5.0)
    unplugged = time.time()
    listen.wait(lambda: {a["door"] for a in listen.angles if a["time"] > unplugged + 1.0} == {"d1", "d3"},
                "angles of the other doors while d2 is unplugged")
    assert "sensor_offline" not in listen.names("d1") + listen.names("d3")
    group.boards[1].replug()
    listen.event("sensor_online", "d2", after=off["seq"], timeout=15.0)
    # the outage outlasted the gap a track survives (gateway/pipeline.py): d2 searches for its frame
    # and publishes no angle until a closing; its samples flow again through the group's reader
    samples = listen.query(keys.state(SITE, "d2"))[0]["link"]["samples"]
    deadline = time.monotonic() + 5.0
    while listen.query(keys.state(SITE, "d2"))[0]["link"]["samples"] <= samples + 52:  # a queryable: polled
        assert time.monotonic() < deadline, "d2's samples did not flow again after the replug"
        time.sleep(0.2)
    for d in ("d1", "d2", "d3"):
        (journal,) = listen.query(keys.journal(SITE, d))
        seqs = [e["seq"] for e in journal["events"]]
        assert seqs == sorted(seqs) and {e["door"] for e in journal["events"]} == {d}
    group.close()
    assert group.result == [0]
    assert max(b - a for a, b in itertools.pairwise(group.beats)) < 0.5
    for d in ("d1", "d2", "d3"):  # each door persisted its own state on the way out
        assert (net["site"].state_dir / d / "state.json").exists()


def test_a_failing_door_restarts_with_backoff_and_the_others_run_on(
        net: dict[str, Any], caplog: pytest.LogCaptureFixture) -> None:
    # a scenario the config validation would refuse: this door's worker raises when it opens its board
    broken = DoorSpec(id="bad", name="BAD", kind="door", port="sim:no-such-scenario", number=9, odr_hz=52.0)
    caplog.set_level(logging.ERROR, logger="gateway.worker_group")
    net["start"]([24], extra=[broken])
    listen: Listener = net["listener"]
    listen.event("calibration_done", "d1")

    def failures() -> list[logging.LogRecord]:
        message = "door failed in its worker group: restarting it"
        return [r for r in caplog.records if r.getMessage() == message]

    deadline = time.monotonic() + 10.0
    while len(failures()) < 3:  # log records carry no event to await
        assert time.monotonic() < deadline, f"the broken door failed {len(failures())} times in 10 s"
        time.sleep(0.05)
    delays = [r.fields["restart_in_s"] for r in failures()[:3]]  # type: ignore[attr-defined]
    assert delays == [restart_delay(1), restart_delay(2), restart_delay(3)] == [0.25, 0.5, 1.0]
    assert all(r.door == "bad" for r in failures())  # type: ignore[attr-defined]
    t = time.time()
    listen.wait(lambda: any(a["door"] == "d1" and a["time"] > t for a in listen.angles), "d1's angles go on")


def test_group_doors_names_its_doors_in_order(tmp_path: Path) -> None:
    a, b = (DoorSpec(id=i, name=i, kind="door", port=f"/dev/{i}", number=n) for n, i in ((1, "a"), (2, "b")))
    site = SiteConfig(path=None, site="t", zenoh=ZenohSettings(), state_dir=tmp_path, doors=(a, b))
    assert group_doors(site, "b,a") == [b, a]
    with pytest.raises(KeyError, match="no door 'c'"):
        group_doors(site, "a,c")
    with pytest.raises(ValueError, match="no door ids"):
        group_doors(site, ",")


def test_port_reader_serves_many_links_with_one_wake_up_per_batch(tmp_path: Path) -> None:
    """Three ptys through one reader thread: every sample arrives on its own link, a batch wakes
    the consumer once, and a closed link leaves the others reading."""
    boards_fds = []
    paths = []
    for _ in range(3):
        master, slave = os.openpty()
        paths.append(os.ttyname(slave))
        boards_fds.append((master, slave))
    reader = PortReader(batch_s=0.05)
    links = [SerialLink(p, 115200, reader=reader, hello_on_connect=False) for p in paths]
    try:
        deadline = time.monotonic() + 5.0
        while not all(link.health().connected for link in links):
            assert time.monotonic() < deadline, "links did not connect"
            time.sleep(0.01)
        time.sleep(0.1)  # each link's thread hands its port to the reader after connecting
        got: list[list[Any]] = [[] for _ in links]
        for k, (master, _) in enumerate(boards_fds):
            for seq in range(5):
                s = Sample(seq=seq, t_us=seq * 19231, ax=0.0, ay=0.0, az=1.0, gx=0.0, gy=0.0, gz=0.0)
                os.write(master, encode_sample(s))
            del k
        wakes = 0
        deadline = time.monotonic() + 5.0
        while sum(len(g) for g in got) < 15:
            assert time.monotonic() < deadline, f"only {[len(g) for g in got]} samples arrived"
            if reader.wait(1.0):
                wakes += 1
            for g, link in zip(got, links, strict=True):
                g.extend(link.read(timeout=0.0))
        assert [[m.sample.seq for m in g] for g in got] == [list(range(5))] * 3
        assert wakes <= 3  # written at once: one pass (or a few, as the ptys fill), not one per port
        links[0].close()
        master = boards_fds[1][0]
        os.write(master, encode_sample(Sample(seq=5, t_us=5 * 19231, ax=0.0, ay=0.0, az=1.0, gx=0.0, gy=0.0,
                                              gz=0.0)))
        assert reader.wait(2.0)
        assert [m.sample.seq for m in links[1].read(timeout=0.0)] == [5]
    finally:
        for link in links:
            link.close()
        reader.close()
        for master, slave in boards_fds:
            os.close(master)
            os.close(slave)


def test_daemon_runs_groups_and_restarts_a_killed_group_with_its_doors(tmp_path: Path) -> None:
    """`python -m gateway run` with doors_per_worker = 2 and three sim doors: two processes; kill -9
    of one brings both its doors back (calibration reused), the other group's door never stops."""
    from tests.test_daemon_e2e import door_toml, stop_process

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "building.toml"
    config.write_text(f'site = "{SITE}"\nstate_dir = "{tmp_path / "state"}"\ndoors_per_worker = 2\n'
                      f'[zenoh]\nlisten = ["{endpoint}"]\n'
                      + "".join(door_toml(d, n, f"sim:office-day?seed={n + 30}") for n, d in
                                enumerate(("a", "b", "c"), start=1)))
    log = tmp_path / "daemon.log"
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "gateway", "run", "--config", str(config)],
                                stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path)
    listen = None
    try:
        deadline = time.monotonic() + 20.0
        while listen is None:
            try:
                listen = Listener(endpoint)
            except zenoh.ZError:
                assert time.monotonic() < deadline and proc.poll() is None, log.read_text()[-3000:]
                time.sleep(0.2)
        for d in ("a", "b", "c"):
            listen.event("calibration_done", d, timeout=40.0)
        pid = {d: listen.query(keys.state(SITE, d))[0]["pid"] for d in ("a", "b", "c")}
        assert pid["a"] == pid["b"] != pid["c"]
        killed = time.time()
        os.kill(pid["a"], signal.SIGKILL)
        for d in ("a", "b"):
            listen.wait(lambda d=d: any(s["door"] == d and s["pid"] not in (pid["a"], None)
                                        and s["time"] > killed for s in listen.states),
                        f"{d} back in a new process", timeout=15.0)
            listen.wait(lambda d=d: any(a["door"] == d and a["time"] > killed + 0.5 for a in listen.angles),
                        f"{d}'s angles after the restart", timeout=15.0)
        with listen.cond:
            c_times = [a["time"] for a in listen.angles if a["door"] == "c" and a["time"] > killed - 1.0]
        assert max(b - a for a, b in itertools.pairwise(c_times)) < 1.0  # c never stopped
        assert listen.query(keys.state(SITE, "c"))[0]["pid"] == pid["c"]
        assert not [e for e in listen.events if e["door"] in ("a", "b") and e["time"] > killed
                    and e["name"].startswith("calibration")]  # stored calibrations reused
    finally:
        if listen is not None:
            listen.close()
        code = stop_process(proc)
    assert code == 0, log.read_text()[-3000:]
