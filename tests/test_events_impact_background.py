"""The impact detector's threshold follows a rattled leaf's background (constant false-alarm rate).

Found by the 24 h office-day soak: air pressure rattling a closed door on its seals read 3.4 mg
against a 3.3 mg threshold made from the calibrated white noise, 37 false `impact` events a day.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.events.impact import BACKGROUND_TAU_S, ImpactDetector, noise_threshold_g

ODR = 52.0


def _stream(seed: int, seconds: float, rattle_g: float, knocks: tuple[float, ...] = (),
            knock_g: float = 0.08) -> list[tuple[float, tuple[float, float, float]]]:
    """A closed leaf at rest: white noise (0.5 mg), a seal rattle at a leaf mode whose amplitude
    grows to `rattle_g` over the first minute (and its frequency wanders), and knocks (a decaying
    ringing of the leaf's first mode) at the given times."""
    rng = np.random.default_rng(seed)
    n = int(seconds * ODR)
    t = np.arange(n) / ODR
    f = 11.0 + 2.0 * np.sin(2 * np.pi * t / 47.0)  # the mode's frequency drifts with the pressure
    phase = 2 * np.pi * np.cumsum(f) / ODR
    amp = rattle_g * np.clip(t / 60.0, 0.0, 1.0) * (0.7 + 0.3 * rng.random(n))
    x = amp * np.sin(phase) + rng.normal(0, 5e-4, n)
    y = 0.3 * amp * np.cos(phase) + rng.normal(0, 5e-4, n)
    z = 1.0 + rng.normal(0, 5e-4, n)
    for k in knocks:
        i = t >= k
        ring = knock_g * np.exp(-(t[i] - k) / 0.15) * np.sin(2 * np.pi * 23.0 * (t[i] - k))
        x[i] += ring
    return [(float(t[j]), (float(x[j]), float(y[j]), float(z[j]))) for j in range(n)]


def _impacts(det: ImpactDetector, stream) -> list[dict]:
    out = []
    for j, (t, acc) in enumerate(stream):
        done = det.sample(t, j, acc, armed=True)
        if done is not None:
            out.append(done)
    done = det.sample(stream[-1][0] + 2.0, len(stream), stream[-1][1], armed=True)
    return out + ([done] if done else [])


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_rattle_above_the_noise_floor_is_no_impact(seed: int) -> None:
    floor = noise_threshold_g((2.5e-7, 2.5e-7, 2.5e-7), 16.0 / 32768)
    stream = _stream(seed, 240.0, rattle_g=0.005)  # 5 mg: 1.5 x the floor
    assert max(math.hypot(a[0], a[1]) for _, a in stream) > floor  # it would have rung
    det = ImpactDetector(floor)
    assert _impacts(det, stream) == []
    assert det.threshold_g > floor  # raised by the background, and reported as such


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_knocks_during_a_rattle_are_still_impacts(seed: int) -> None:
    floor = noise_threshold_g((2.5e-7, 2.5e-7, 2.5e-7), 16.0 / 32768)
    knocks = (90.0, 130.0, 131.0 + 3 * BACKGROUND_TAU_S)
    det = ImpactDetector(floor)
    got = _impacts(det, _stream(seed, 200.0, rattle_g=0.005, knocks=knocks))
    assert len(got) == len(knocks)
    assert all(g["strength_g"] > 2 * g["threshold_g"] > 2 * floor for g in got)


def test_a_quiet_leaf_keeps_the_calibrated_threshold() -> None:
    floor = noise_threshold_g((2.5e-7, 2.5e-7, 2.5e-7), 16.0 / 32768)
    det = ImpactDetector(floor)
    got = _impacts(det, _stream(4, 120.0, rattle_g=0.0, knocks=(60.0,), knock_g=0.01))
    assert det.threshold_g == pytest.approx(floor, rel=0.05)
    assert len(got) == 1  # a 10 mg tap on a quiet leaf is seen


def test_an_opening_forgets_the_background() -> None:
    floor = noise_threshold_g((2.5e-7, 2.5e-7, 2.5e-7), 16.0 / 32768)
    det = ImpactDetector(floor)
    _impacts(det, _stream(5, 150.0, rattle_g=0.005))
    assert det.threshold_g > floor
    det.cancel()
    assert det.threshold_g == floor
