"""Two gateways over one router, floor 2's cable pulled for 5 s in real network namespaces
(bench/gateways.py's netns mode, shortened): its door goes dark at the aggregator during the cut,
comes back within the bound the Zenoh and TCP timeouts allow after the heal, floor 1 never notices,
no journaled event is missing at the aggregator, and no namespace or veth outlives the rig."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench import gateways

CUT_S = 5.0


def test_floor_cable_cut_in_netns_goes_dark_recovers_and_loses_no_event(tmp_path: Path) -> None:
    why = gateways.netns_unavailable()
    if why:
        pytest.skip(why)
    floors = {"floor1": ["f1a"], "floor2": ["f2a"]}
    with gateways.gateways_rig(tmp_path, floors, "netns") as rig:
        assert rig.agg is not None and rig.net is not None
        made = rig.net.names()
        assert gateways.leftovers(*made) == [*made[0], *made[1]]  # all there while the rig runs
        rig.wait_live(timeout=90.0)  # start-up calibration; slow on a loaded machine
        cut = gateways.link_cut(rig, "floor2", CUT_S)
        tally = gateways.events_check(rig, rig.started - 60.0, [cut])
        # angles sent just before the cut may still be in flight for a moment; none after that
        stray = rig.agg.received(["f2a"], cut.start + 0.5, cut.end)
        floor1_gap = rig.agg.max_gap(["f1a"], cut.start, cut.end)
        floor1_n = len(rig.agg.received(["f1a"], cut.start, cut.end))
        logs = rig.daemon_logs()
    assert stray == [], f"{len(stray)} angles of the cut floor reached the aggregator during the cut"
    bound = gateways.recovery_bound_s(CUT_S)
    assert cut.recover_s["f2a"] <= bound, (cut, bound, logs)
    # floor 1's angles (10 Hz) flowed through the whole cut: no pause near the 1 s offline threshold
    assert floor1_gap < 1.0, floor1_gap
    assert floor1_n >= 5 * CUT_S, floor1_n
    assert tally.during, "no event was journaled during the cut: the loss check would prove nothing"
    assert tally.lost == [], [(e["door"], e["name"], e["seq"]) for e in tally.lost]
    assert gateways.leftovers(*made) == []
