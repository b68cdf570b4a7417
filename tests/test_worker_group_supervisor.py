"""The supervisor with `doors_per_worker` > 1: one process per group of doors, a crash restarts the
whole group and only it, the status document stays per door, and a reload restarts only the groups
whose doors were added, removed or changed. A scripted group target (below) stands in for the real
one so each failure can be caused on purpose; the real group runs in tests/test_worker_group.py."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from gateway.config import SiteConfig, load_config, parse_config
from gateway.supervisor import ReloadRefused, plan_reload
from tests.test_supervisor import Running, Status, door, pids, running_pid, scripted_worker, site, wait_until
from tests.test_supervisor import running as supervisor_running  # noqa: F401  (a fixture)

GROUP_TARGET = "tests.test_worker_group_supervisor:scripted_group"


def scripted_group(config_path: str, door_ids: str, stop: Any, heartbeat: Any) -> None:
    """The scripted worker of tests/test_supervisor.py for each door of the group, in one process:
    every door records the process's start; a `crash` file of any door ends the whole process."""
    site = load_config(config_path)
    ids = door_ids.split(",")
    homes = []
    for door_id in ids:
        home = site.state_dir / door_id
        home.mkdir(parents=True, exist_ok=True)
        with (home / "starts").open("a") as f:
            f.write(f"{os.getpid()} {site.door(door_id).name} {door_ids}\n")
        homes.append(home)
    while not stop.wait(0.05):
        if any((h / "crash").exists() for h in homes):
            os._exit(3)
        heartbeat.value = time.monotonic()
    for home in homes:
        with (home / "stops").open("a") as f:
            f.write(f"{os.getpid()}\n")


assert scripted_worker  # the single-door target the supervisor keeps for doors_per_worker = 1


@pytest.fixture
def running(supervisor_running: Callable[..., Running]) -> Callable[..., Running]:  # noqa: F811
    """tests/test_supervisor.py's supervisors, with the scripted group target."""
    return lambda config: supervisor_running(config, group_target=GROUP_TARGET)


def grouped(tmp_path: Path, ids: str, per_worker: int = 2) -> SiteConfig:
    doors = (door(d, n) for n, d in enumerate(ids, start=1))
    return replace(site(tmp_path, *doors), doors_per_worker=per_worker)


def test_doors_share_a_process_per_group_and_a_crash_restarts_only_that_group(
        tmp_path: Path, running: Callable[..., Running]) -> None:
    config = grouped(tmp_path, "abcde")
    r = running(config)
    status = Status(config)
    try:
        wait_until(lambda: all(running_pid(status.query(), d) for d in "abcde"), "every door's group beats")
        first = status.query()
        by_door = {d: running_pid(first, d) for d in "abcde"}
        assert by_door["a"] == by_door["b"] != by_door["c"] == by_door["d"] != by_door["e"]
        assert len(set(by_door.values())) == 3
        group = {d: first["workers"][d]["group"] for d in "abe"}
        assert group["a"] == group["b"] != group["e"]
        (config.state_dir / "c" / "crash").touch()
        exited = [status.event("worker_exited", d)["details"] for d in "cd"]
        assert all(e["exitcode"] == 3 and e["group"] == ["c", "d"] for e in exited)
        (config.state_dir / "c" / "crash").unlink()
        status.event("worker_restarted", "c")
        status.event("worker_restarted", "d")
        wait_until(lambda: running_pid(status.query(), "c") not in (None, by_door["c"]), "c's group back")
        after = status.query()
        assert running_pid(after, "c") == running_pid(after, "d")
        assert {d: running_pid(after, d) for d in "abe"} == {d: by_door[d] for d in "abe"}
        assert after["workers"]["a"]["restarts"] == 0 and after["workers"]["d"]["restarts"] == 1
    finally:
        status.close()
    assert r.stop() == 0
    assert all(pids(config, d, "stops") for d in "abcde")  # every door stopped cleanly


def test_reload_restarts_only_the_groups_it_touches(tmp_path: Path, running: Callable[..., Running]) -> None:
    config = grouped(tmp_path, "abcdef")  # groups: ab, cd, ef
    r = running(config)
    status = Status(config)
    try:
        wait_until(lambda: all(pids(config, d) for d in "abcdef"), "every group started")
        start = {d: pids(config, d)[0] for d in "abcdef"}
        # b changed (its group ab restarts), c removed (cd restarts with d alone), g added: it joins
        # a group restarting anyway (not a new process beside them), ef untouched
        new = replace(config, doors=(door("a", 1), door("b", 2, "Back door"), door("d", 4), door("e", 5),
                                     door("f", 6), door("g", 7)))
        r.sup.request_reload(new)
        assert status.event("reloaded")["details"] == {"added": ["g"], "removed": ["c"], "changed": ["b"]}
        status.event("worker_removed", "c")
        for d in "abdg":
            status.event("worker_replaced", d)
        wait_until(lambda: all(running_pid(status.query(), d) for d in "abdefg"), "every door beats again")
        now = status.query()
        assert set(now["workers"]) == set("abdefg")
        assert pids(config, "c", "stops") == [start["c"]] and len(pids(config, "c")) == 1
        assert {running_pid(now, d) for d in "ef"} == {start["e"]}  # untouched group, same process
        assert len(pids(config, "e")) == 1
        assert running_pid(now, "a") == running_pid(now, "b") != start["a"]
        assert running_pid(now, "g") in (running_pid(now, "a"), running_pid(now, "d"))
        restarted_b = (config.state_dir / "b" / "starts").read_text().splitlines()[1]
        assert restarted_b.split()[1:3] == ["Back", "door"]
    finally:
        status.close()
    r.stop()


def test_doors_per_worker_is_validated_dumped_and_not_changed_by_a_reload(tmp_path: Path) -> None:
    head = f'site = "t"\nstate_dir = "{tmp_path}"\n'
    assert parse_config(head).doors_per_worker == 1  # default: a process per door, as before
    config = parse_config(head + "doors_per_worker = 8\n")
    assert config.doors_per_worker == 8
    from gateway.config import dump_config

    assert parse_config(dump_config(config)).doors_per_worker == 8  # the workers' snapshot keeps it
    for bad in ("0", "1.5", "true", "257"):
        with pytest.raises(ValueError, match="doors_per_worker: expected an integer 1-256"):
            parse_config(head + f"doors_per_worker = {bad}\n")
    with pytest.raises(ReloadRefused, match="doors_per_worker changed from 8 to 4"):
        plan_reload(config, replace(config, doors_per_worker=4))


def test_one_door_per_worker_keeps_door_keyed_processes(tmp_path: Path,
                                                        running: Callable[..., Running]) -> None:
    config = site(tmp_path, door("a", 1), door("b", 2))
    r = running(config)
    status = Status(config)
    try:
        wait_until(lambda: running_pid(status.query(), "a") and running_pid(status.query(), "b"), "both beat")
        doc = status.query()
        assert running_pid(doc, "a") != running_pid(doc, "b")
        assert "group" not in doc["workers"]["a"]
        assert set(r.sup.slots) == {"a", "b"}
        os.kill(running_pid(doc, "a"), signal.SIGKILL)
        assert "group" not in status.event("worker_exited", "a")["details"]
    finally:
        status.close()
    r.stop()
