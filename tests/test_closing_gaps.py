"""Samples lost while a door moves: the angle is searched for again, and closings are still decided.

Found by the live soak at 30x (bench/soak.py live, hour 3): after a few seconds of lost samples
during a swing, 11 of the next 12 closings got `closed` but no verdict. Predicted across the gap
the angle came out ~12 deg off with a sub-degree confidence, the swing integral inherited the
rotation it never saw, and the closing detector never again saw the leaf reach its frame. Now a
door whose leaf moved across a gap publishes no angle until a closing shows the frame again.
"""

from __future__ import annotations

import numpy as np
import pytest

from gateway.config import DoorSpec
from gateway.events import DoorTracker
from gateway.pipeline import DoorConfig, DoorPipeline
from sensors.link import BoardStream
from sensors.protocol.ascii import encode_hello, encode_sample
from sensors.sim import Simulation, scenarios

ODR = 52.0
MINUTES = 14
GAP_S = 3.0  # a USB hub resetting, a worker stalled on an overloaded gateway


def _day(seed: int):
    sim = Simulation(scenarios()["office-day"], seed=seed, odr_hz=ODR)
    samples, angle, closings = [], [], []
    for _ in range(MINUTES):
        ch = sim.run(60.0)
        samples += ch.samples
        angle += ch.angle_deg.tolist()
        closings += [(c["t_impact_us"] / 1e6, c["outcome"]) for c in ch.events.get("closings", [])]
    return sim, samples, np.array(angle), closings


def _gaps(samples, angle: np.ndarray) -> list[float]:
    """Board times (s) of two gaps: one starting mid-opening (moving before it), one starting
    1 s before a held-open leaf begins to close (still before, turning after)."""
    t = np.array([s.t_us for s in samples]) / 1e6
    rate = np.gradient(angle, t)
    opening = int(np.argmax((angle > 30.0) & (rate > 10.0)))
    closing = next(i for i in range(opening + 1, len(t) - 1)
                   if rate[i] < -2.0 and angle[i] > 30.0 and t[i] > t[opening] + 60.0
                   and np.all(np.abs(rate[max(0, i - int(1.5 * ODR)):i - 2]) < 0.5))
    return [float(t[opening]), float(t[closing]) - 1.0]


@pytest.mark.parametrize("seed", [7, 11])
def test_closings_after_samples_lost_mid_swing_are_decided(seed: int) -> None:
    sim, samples, angle, closings = _day(seed)
    gaps = _gaps(samples, angle)
    kept = [s for s in samples if not any(g <= s.t_us / 1e6 < g + GAP_S for g in gaps)]
    h = sim.header()
    door = DoorSpec(id="g", name="g", kind="door", port="sim:office-day", number=1,
                    radius_m=h["radius_m"], odr_hz=ODR)
    tracker = DoorTracker(door, DoorPipeline(DoorConfig.from_header(h)))
    stream = BoardStream()
    verdicts: list[tuple[str, float]] = []
    referencing_gaps = 0
    t = 0.0
    for msg in stream.feed(encode_hello(sim.hello) + b"".join(encode_sample(s) for s in kept), rx_s=0.0):
        t = max(t, getattr(msg, "t_s", t))
        outputs, events = tracker.process(msg, t)
        referencing_gaps += sum(getattr(o, "name", "") == "gap" and o.fields.get("referencing", False)
                                for o in outputs)
        verdicts += [(e.name, t) for e in events if e.name in ("latched", "ajar")]
    # board time -> the pipeline's time base: the first sample is at t_s 0
    t0 = samples[0].t_us / 1e6
    after = [(c - t0, outcome) for c, outcome in closings if c > gaps[1] + GAP_S + 10.0]
    assert len(after) >= 3, after  # the scenario gives closings to decide after the second gap
    for c, outcome in after:
        got = [v for v in verdicts if 0.0 <= v[1] - c <= 3.0]
        assert got and got[0][0] == outcome, (c, outcome, verdicts)
    assert referencing_gaps == 2  # both gaps lost the leaf's track, and said so
