"""A door's track across lost samples, and the hinge's range as a check on it.

Found by the live soak at 40x (bench/soak.py live): gaps of 1-9 s in the samples (the worker
starved) made the angle run away to ~10^4 deg for hours. Predicted across seconds, the jerk model's
variance let the hinge tilt's weak angle information drag the angle anywhere; a leaf opened within
a gap read closed; a fresh filter after a re-found frame had forgotten the gyro bias's drift and
integrated a rattled closed door below its frame. Now a gap on an unmoved leaf is bridged (angle
kept, not confirmed), a leaf outside [0, 180] deg has lost its track and searches for the frame
again, and a search that a gap interrupts starts over.
"""

from __future__ import annotations

import numpy as np
import pytest

from gateway.config import DoorSpec
from gateway.estimation import AngleEstimate
from gateway.estimation.estimator import LEAF_RANGE_DEG
from gateway.events import DoorTracker
from gateway.pipeline import DoorConfig, DoorPipeline, Event
from sensors.link import BoardStream
from sensors.protocol.ascii import encode_hello, encode_sample
from sensors.sim import Simulation, scenarios

ODR = 52.0


def _tracker(sim: Simulation) -> DoorTracker:
    h = sim.header()
    door = DoorSpec(id="t", name="t", kind="door", port="sim:office-day", number=1,
                    radius_m=h["radius_m"], odr_hz=ODR)
    return DoorTracker(door, DoorPipeline(DoorConfig.from_header(h)))


def _run(sim: Simulation, minutes: int, holes_per_h: float, seed: int, hole=None):
    """An office day through BoardStream + DoorTracker with random holes of 1-9 s in the samples;
    `hole(minute, true angles)`: a sample span of that minute to drop as well (the first one only)."""
    rng = np.random.default_rng(seed)
    tracker, stream = _tracker(sim), BoardStream()
    truth: dict[int, float] = {}
    result = {"err": [], "est": [], "events": [], "outputs": [], "closings": [], "hidden": None}
    t = 0.0
    for minute in range(minutes):
        ch = sim.run(60.0)
        angle = ch.angle_deg
        truth.update(zip(ch.t_us.tolist(), angle.tolist(), strict=True))
        keep = np.ones(len(ch.samples), bool)
        for _ in range(rng.poisson(holes_per_h / 60.0)):
            start = int(rng.integers(0, len(keep)))
            keep[start:start + int(rng.uniform(1.0, 9.0) * ODR)] = False
        if hole is not None and result["hidden"] is None:
            span = hole(minute, angle)
            if span is not None:
                keep[span[0]:span[1]] = False
                result["hidden"] = (int(ch.t_us[span[0]]), int(ch.t_us[span[1]]))
        # A closing is where the true angle comes down to the frame from an opening (the simulator's
        # own `t_impact_us` marks the end of a push, not the leaf's arrival); clean = no hole within 3 s.
        for i in np.flatnonzero((angle[1:] < 0.5) & (angle[:-1] >= 0.5)) + 1:
            if angle[max(0, i - int(10 * ODR)):i].max() > 10.0:
                lo, hi = i - int(3 * ODR), i + int(3 * ODR)
                clean = lo >= 0 and hi < len(keep) and bool(keep[lo:hi].all())
                result["closings"].append((int(ch.t_us[i]), clean))
        data = (encode_hello(sim.hello) if minute == 0 else b"") + b"".join(
            encode_sample(s) for s, k in zip(ch.samples, keep, strict=True) if k)
        for msg in stream.feed(data, rx_s=0.0):
            t = max(t, getattr(msg, "t_s", t))
            outputs, events = tracker.process(msg, t)
            for o in outputs:
                if isinstance(o, AngleEstimate):
                    result["err"].append((o.t_us, o.angle_deg - truth[o.t_us], o.angle_deg))
                    result["est"].append(o)
                elif isinstance(o, Event):
                    result["outputs"].append(o)
            result["events"] += [(e.name, e.t_us, e.details) for e in events]
    result["truth"] = truth
    return result


def _hidden_opening(angle: np.ndarray) -> tuple[int, int] | None:
    """Sample span from 0.2 s before an opening that starts from a closed rest to 0.5 s after the
    leaf is at rest open again, when that span is shorter than 9 s."""
    n = len(angle)
    w = int(0.5 * ODR)
    for i in range(w, n - w):
        if abs(angle[i]) < 0.2 and angle[i + 1] > 0.3 and np.ptp(angle[i - w:i]) < 0.05:
            for j in range(i + 1, min(n - w, i + int(9 * ODR))):
                if angle[j] > 20.0 and np.ptp(angle[j:j + w]) < 0.05:
                    return i - int(0.2 * ODR), j + w
    return None


def _rest_span(angle: np.ndarray, seconds: float) -> tuple[int, int] | None:
    """A span of `seconds` inside a closed rest at least 2 s longer than it."""
    n, m, pad = len(angle), int(seconds * ODR), int(ODR)
    for i in range(pad, n - m - pad, int(ODR)):
        if np.ptp(angle[i - pad:i + m + pad]) < 0.02 and abs(angle[i]) < 0.1:
            return i, i + m
    return None


def test_a_short_gap_at_rest_keeps_the_angle_and_its_confidence() -> None:
    """0.4 s lost from a closed rest (shorter than the swing bridges): the angle stays and its
    uncertainty does not grow with the jerk model (a 5 s gap predicted left 12 600 deg)."""
    sim = Simulation(scenarios()["office-day"], seed=3, odr_hz=ODR)
    r = _run(sim, 4, 0.0, 3, hole=lambda minute, angle: _rest_span(angle, 0.4) if minute >= 2 else None)
    assert r["hidden"] is not None
    gap = next(o for o in r["outputs"] if o.name == "gap")
    assert set(gap.fields) == {"dt_s"}
    at = next(i for i, e in enumerate(r["est"]) if e.gap)
    before, after = r["est"][at - 1], r["est"][at]
    assert abs(after.angle_deg - before.angle_deg) < 0.05
    assert after.uncertainty_deg < before.uncertainty_deg + 0.05
    assert not any(o.name in ("track_lost", "referenced") for o in r["outputs"])


def test_a_long_gap_at_rest_loses_the_track_until_a_closing() -> None:
    """5 s lost from a closed rest: the leaf could have been opened and left (a person does it in
    a fraction of a second), so no angle is published until a closing shows the frame."""
    sim = Simulation(scenarios()["office-day"], seed=3, odr_hz=ODR)
    r = _run(sim, 8, 0.0, 3, hole=lambda minute, angle: _rest_span(angle, 5.0) if minute >= 2 else None)
    assert r["hidden"] is not None
    _, end = r["hidden"]
    gap = next(o for o in r["outputs"] if o.name == "gap")
    assert gap.fields["referencing"] is True and gap.t_us >= end
    referenced = next(o for o in r["outputs"] if o.name == "referenced")
    assert not [t for t, _, _ in r["err"] if gap.t_us <= t < referenced.t_us - 60_000_000]
    after = [abs(e) for t, e, _ in r["err"] if t > referenced.t_us]
    assert after and max(after) < 1.5


@pytest.mark.parametrize("seed", [4, 12, 21])
def test_random_gaps_never_leave_the_hinge_and_closings_are_decided(seed: int) -> None:
    """25 holes an hour (the live soak's starved worker) for 25 minutes of an office day."""
    sim = Simulation(scenarios()["office-day"], seed=seed, odr_hz=ODR)
    r = _run(sim, 25, 25.0, seed)
    angles = np.array([a for _, _, a in r["err"]])
    errs = np.abs(np.array([e for _, e, _ in r["err"]]))
    k = 4.0  # a published angle is within the hinge's range, to a few of its sigmas
    assert angles.min() > -k and angles.max() < LEAF_RANGE_DEG + k
    assert np.percentile(errs, 99) < 2.0, np.percentile(errs, 99)
    impacts = [d["t_impact_us"] for name, _, d in r["events"] if name in ("latched", "ajar")]
    clean = [t for t, ok in r["closings"] if ok]
    assert len(clean) >= 5
    decided = sum(any(abs(i - t) < 500_000 for i in impacts) for t in clean)
    assert decided >= len(clean) - 1, (decided, len(clean))  # one may be the frame search's


def test_a_leaf_opened_within_a_gap_is_not_called_closed() -> None:
    """A hole over a whole opening (closed at rest before it, open at rest after): no angle until
    the closing that follows shows the frame; then the angle is right again."""
    sim = Simulation(scenarios()["office-day"], seed=7, odr_hz=ODR)
    r = _run(sim, 20, 0.0, 7, hole=lambda minute, angle: _hidden_opening(angle) if minute >= 3 else None)
    assert r["hidden"] is not None
    _, end = r["hidden"]
    gap = next(o for o in r["outputs"] if o.name == "gap" and o.t_us >= end)
    assert gap.fields.get("referencing") is True
    referenced = next(o for o in r["outputs"] if o.name == "referenced" and o.t_us > gap.t_us)
    # nothing published between: not the closed leaf's 0 deg the bridged filter had
    assert not [t for t, _, _ in r["err"] if gap.t_us <= t < referenced.t_us - 60_000_000]
    after = [abs(e) for t, e, _ in r["err"] if t > gap.t_us]
    assert after and max(after) < 2.0
    assert any(name == "latched" and t > referenced.t_us for name, t, _ in r["events"] if t is not None)
