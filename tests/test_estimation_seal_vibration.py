"""A closed door that air pressure shakes on its seals keeps its calibration and its angle.

Found by `bench/soak.py offline` (office-day, from 4694 s): a pressure difference held the closed
door on its seals and shook it at ~12 Hz (true rate up to 0.07 deg/s, 3-4 mg peak to peak on the
leaf normal). The stillness test then called about half the samples moving, in runs shorter than a
second. Each run restarted the door's rest mean, so one rest's information was applied dozens of
times a minute, and each ZUPT after a run corrected the integrated vibration through omega's
correlation with the gyro scale: over hours the calibration states wandered by 1.5-2 prior sigmas
and the angle at rest with them (2-3.4 deg between closings).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.estimation import AngleEstimator
from gateway.estimation.hinge_ekf import CALIBRATION, KG, OX, OY
from sensors.samples import Sample, TimedSample
from tests.test_estimation_models import noise_for, synth_leaf

ODR = 52.0
SHAKE_FROM_S = 15.0  # after an opening to 70 deg and back


def _shaken(seed: int, seconds: float) -> tuple[list[TimedSample], np.ndarray]:
    samples, truth = synth_leaf([(2.0, 2.0, 70.0), (6.0, 2.5, 0.0)], seconds, seed=seed, fs=ODR)
    rng = np.random.default_rng(seed + 100)
    f0 = 12.0 * (1.0 + 0.03 * rng.standard_normal())  # a leaf mode on its seals
    out = []
    for s in samples:
        t, x = s.t_s, s.sample
        if t > SHAKE_FROM_S:
            env = 0.6 + 0.4 * math.sin(2.0 * math.pi * t / 7.0)  # gusts
            ph = 2.0 * math.pi * f0 * t
            x = Sample(x.seq, x.t_us, x.ax + 1.75e-3 * env * math.sin(ph), x.ay, x.az, x.gx, x.gy,
                       x.gz + 0.07 * env * math.cos(ph))
        out.append(TimedSample(x, t, s.n))
    return out, truth


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_door_shaken_on_its_seals_keeps_its_calibration_and_angle(seed: int) -> None:
    samples, truth = _shaken(seed, 200.0)
    est = AngleEstimator("door", 0.8, noise_for(fs=ODR), "product")
    rests: list[float] = []
    apply_rest = est.ekf.update_rest

    def counted(fx: float, fy: float, var: tuple[float, float]) -> bool:
        rests.append(est.ekf.x[OX])
        return apply_rest(fx, fy, var)

    est.ekf.update_rest = counted  # type: ignore[method-assign]
    before = None
    moving = 0
    n_shake = 0
    worst = 0.0
    for s, th in zip(samples, truth, strict=True):
        e = est.update(s)
        if s.t_s <= SHAKE_FROM_S:
            continue
        if before is None:
            before = est.ekf.x.copy(), np.sqrt(np.diag(est.ekf.P)), len(rests)
        n_shake += 1
        moving += not e.still
        worst = max(worst, abs(e.angle_deg - th))
    assert before is not None
    x0, sd0, rests0 = before
    assert moving > 0.3 * n_shake  # the stillness test flickers as it did in the soak
    # One rest: its mean is applied at most once (the old estimator: ~50 times in these 185 s).
    assert len(rests) - rests0 <= 1
    # The calibration states stay where the opening put them: the old estimator moved the gyro
    # scale by 0.1-0.4 % here (a third of its prior sigma in 3 minutes, growing all day).
    change = np.abs(est.ekf.x[CALIBRATION] - x0[CALIBRATION]) / sd0[CALIBRATION]
    assert abs(est.ekf.x[KG] - x0[KG]) < 5e-4, est.ekf.x[KG] - x0[KG]
    assert change.max() < 0.05, change
    # and the offsets are not made overconfident by the repeated rest mean
    sd = np.sqrt(np.diag(est.ekf.P))
    assert sd[OX] > 0.5 * sd0[OX] and sd[OY] > 0.5 * sd0[OY]
    assert worst < 0.3


def _drifting(samples: list[TimedSample], mg_per_s: float) -> list[TimedSample]:
    """The accelerometer's zero-g levels drift with the room's temperature while the door shakes
    (office: ~3 degC in 10 min at 0.5 mg/degC, 2.5 µg/s; 10 µg/s here, a sunny facade)."""
    out = []
    for s in samples:
        x, d = s.sample, max(0.0, s.t_s - SHAKE_FROM_S) * mg_per_s * 1e-3
        out.append(TimedSample(Sample(x.seq, x.t_us, x.ax + d, x.ay - d, x.az, x.gx, x.gy, x.gz), s.t_s, s.n))
    return out


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_a_shaken_door_does_not_read_its_offsets_drift_as_opening(seed: int) -> None:
    # Found by the 24 h office-day soak (hour 10): while the stillness test flickered, alpha's
    # noise alone made the motion "show", 85 % of the accelerometer samples were used, and their
    # residual against the drifting offsets turned the angle 5 deg a minute: the closed door read
    # 40 deg open for 12 hours and no closing was detected.
    samples, truth = _shaken(seed, 200.0)
    samples = _drifting(samples, 0.01)
    est = AngleEstimator("door", 0.8, noise_for(fs=ODR), "product")
    worst = 0.0
    for s, th in zip(samples, truth, strict=True):
        e = est.update(s)
        if s.t_s > SHAKE_FROM_S:
            worst = max(worst, abs(e.angle_deg - th))
    assert worst < 0.3, worst
