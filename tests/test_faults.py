"""Faults provoked on a real worker (serial link, board clock) and on the real daemon (worker
SIGKILL, Zenoh router restart): the worker never dies, and every journaled event reaches a
subscriber (bench/faults.py runs the same faults longer and prints the table)."""

from __future__ import annotations

from pathlib import Path

from bench import faults


def test_link_faults_unplug_loop_mid_line_stall_wrong_baud(tmp_path: Path) -> None:
    with faults.worker_rig(tmp_path, seed=3) as rig:
        unplug = faults.unplug_replug(rig, loops=2, away_s=1.5)
        stall = faults.stall_mid_line(rig, seconds=2.5)
        baud = faults.wrong_baud(rig, seconds=3.0)
        assert not rig.errors and rig.thread.is_alive()
    assert unplug.details["offline"] == unplug.details["online"] == 2
    assert unplug.details["reconnects"] >= 2
    for r in (unplug, stall, baud):
        assert r.events_lost == 0, r
        assert r.recover_s is not None
        # seconds without samples: the resting leaf may have been moved meanwhile, its track is lost
        assert r.details["referencing"] is True, r
    assert "sensor_offline" in baud.details["events"]  # nothing valid arrives at the wrong baud


def test_data_faults_corruption_garbage_and_clock_jumps(tmp_path: Path) -> None:
    with faults.worker_rig(tmp_path, seed=4) as rig:
        corrupt = faults.corruption(rig, rate=0.01, seconds=6.0)
        burst = faults.garbage(rig, bursts=4, size=2000)
        jumps = faults.t_us_jumps(rig)
        assert not rig.errors and rig.thread.is_alive()
    # 1 % of bytes is about half the lines: far above the 1 % checksum-rate threshold
    assert "checksum_rate" in corrupt.details["fault_reasons"]
    assert corrupt.details["drops"].get("bad_checksum", 0) > 0
    assert corrupt.details["max_angle_gap_s"] < 1.0  # the valid half of the lines still makes angles
    assert sum(burst.details["drops"].values()) > 0
    # a clock that jumps (forwards, backwards, half the wrap) on a door at rest is not a movement:
    # no opening and no impact (alarms); the door stays closed (a repeated `closed` after the gap
    # has been seen with some seeds: reported in docs/performance.md, not asserted either way)
    assert jumps.details["position"] == "closed"
    assert not {"opened", "impact", "forced"} & set(jumps.details["events"])
    for r in (corrupt, burst, jumps):
        assert r.events_lost == 0, r


def test_worker_sigkill_loop_loses_no_event_and_spares_the_other_door(tmp_path: Path) -> None:
    with faults.daemon_rig(tmp_path, doors=2) as rig:
        r = faults.sigkill_loop(rig, loops=2, gap_s=1.5)
    assert r.events_lost == 0, r.details["lost"]
    assert r.recover_s is not None


def test_zenoh_router_restart_loses_no_event(tmp_path: Path) -> None:
    with faults.daemon_rig(tmp_path, doors=2, router="external") as rig:
        r = faults.router_restart(rig, down_s=3.0)
    assert r.events_lost == 0, r.details["lost"]
    assert r.recover_s is not None
