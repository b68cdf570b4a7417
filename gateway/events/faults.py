"""`sensor_fault`: what a working board never sends. Each reason is raised and cleared on its own.

- `saturation`: a channel at full scale for `SATURATION_S` without a break. A blow saturates for
  milliseconds (a kick rings for ~0.1 s); a reading pinned at the rail for a second is a dead chip
  or a full scale set far too low.
- `stuck`: a channel repeating exactly the same value for so many samples that its calibrated white
  noise would do it with probability below `P_STUCK` (the quantised Gaussian's chance of repeating,
  raised to the run length). A channel whose noise is below its LSB cannot be judged and is skipped.
- `checksum_rate`: the fraction of lines with a bad checksum or CRC over the last minute above the
  door's `fault_checksum_rate` (a cable picking up noise, a failing connector).
- `gravity` (from `orientation.py`): the still board's specific force far from its calibrated 1 g.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping

SATURATION_FRACTION = 0.995  # of full scale: clipped (the estimator's figure)
SATURATION_S = 1.0
P_STUCK = 1e-12  # per run start and channel: six channels at 1660 Hz for ten years stay below 1e-2
CHECKSUM_WINDOW_S = 60.0
CHECKSUM_REASONS = ("bad_checksum", "bad_crc")
INT16_CODES = 32768  # LSM6DS3 output words: full scale / 2^15 is one LSB


def p_repeat(sd: float, lsb: float) -> float:
    """Probability that two independent quantised N(mu, sd²) readings are equal (worst-case mu)."""
    if lsb <= 0 or sd <= 0:
        return 1.0
    ratio = sd / lsb
    if ratio > 4.0:  # many codes in play: sum of squared bin probabilities ~ lsb / (2 sd sqrt(pi))
        return min(1.0, 1.0 / (2.0 * ratio * math.sqrt(math.pi)))
    # few codes: worst case mu at a code centre, sum over the codes within 6 sd
    k_max = int(6 * ratio) + 2
    total = 0.0
    for k in range(-k_max, k_max + 1):
        lo, hi = (k - 0.5) / ratio, (k + 0.5) / ratio
        p = 0.5 * (math.erf(hi / math.sqrt(2)) - math.erf(lo / math.sqrt(2)))
        total += p * p
    return total


def stuck_run(sd: float, lsb: float) -> int | None:
    """Identical consecutive samples that prove a channel stuck, or None if noise cannot tell."""
    p = p_repeat(sd, lsb)
    if p >= 0.5:
        return None
    return math.ceil(math.log(P_STUCK) / math.log(p)) + 1


class SampleFaults:
    """Saturation and stuck channels from the leaf-frame samples (six channels: acc xyz, gyro xyz)."""

    def __init__(self, sd: tuple[float, ...], acc_fs_g: float, gyro_fs_dps: float) -> None:
        self.set_full_scale(acc_fs_g, gyro_fs_dps, sd)
        self._sat_since: float | None = None
        self._unsat_since: float | None = None
        self._last: list[float | None] = [None] * 6
        self._runs = [0] * 6
        self.saturated = False
        self.stuck: set[int] = set()
        self.stuck_changes = 0  # counts changes of `stuck`: a caller tells a change without a copy

    def set_full_scale(self, acc_fs_g: float, gyro_fs_dps: float,
                       sd: tuple[float, ...] | None = None) -> None:
        if sd is not None:
            self._sd = sd
        self._limits = (SATURATION_FRACTION * acc_fs_g,) * 3 + (SATURATION_FRACTION * gyro_fs_dps,) * 3
        lsb = (acc_fs_g / INT16_CODES,) * 3 + (gyro_fs_dps / INT16_CODES,) * 3
        self._need = [stuck_run(s, q) for s, q in zip(self._sd, lsb, strict=True)]

    def sample(self, t_s: float, values: tuple[float, ...]) -> None:
        lim = self._limits
        clipped = (max(abs(values[0]), abs(values[1]), abs(values[2])) >= lim[0]
                   or max(abs(values[3]), abs(values[4]), abs(values[5])) >= lim[3])
        if clipped:
            self._unsat_since = None
            self._sat_since = t_s if self._sat_since is None else self._sat_since
            if t_s - self._sat_since >= SATURATION_S:
                self.saturated = True
        else:
            self._sat_since = None
            self._unsat_since = t_s if self._unsat_since is None else self._unsat_since
            if t_s - self._unsat_since >= SATURATION_S:
                self.saturated = False
        runs, last, needs = self._runs, self._last, self._need
        for i in range(6):
            v = values[i]
            if v != last[i]:
                last[i] = v
                if runs[i] != 1:
                    runs[i] = 1
                    if i in self.stuck:
                        self.stuck.discard(i)
                        self.stuck_changes += 1
                continue
            runs[i] += 1
            need = needs[i]
            if need is not None and runs[i] >= need and abs(v) < lim[i] and i not in self.stuck:
                self.stuck.add(i)  # a rail is saturation's business, not stuck's
                self.stuck_changes += 1


CHANNELS = ("acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z")


class ChecksumRate:
    """Bad-checksum lines over all lines the board sent, over the last minute of link reports."""

    def __init__(self, max_rate: float, lines_per_s: float) -> None:
        self.max_rate = max_rate
        self.lines_per_s = lines_per_s  # a full minute's lines: a burst must exceed a minute's allowance
        self._hist: deque[tuple[float, int, int]] = deque()
        self.bad = False
        self.rate: float | None = None

    def report(self, host_time: float, samples: int, drops: Mapping[str, int]) -> None:
        bad = sum(int(drops.get(r, 0)) for r in CHECKSUM_REASONS)
        lines = samples + sum(int(v) for v in drops.values())
        self._hist.append((host_time, bad, lines))
        while len(self._hist) > 2 and self._hist[1][0] <= host_time - CHECKSUM_WINDOW_S:
            self._hist.popleft()
        t0, bad0, lines0 = self._hist[0]
        d_bad, d_lines = bad - bad0, lines - lines0
        if d_bad < 0 or d_lines < 0:  # counters restarted (a new link): start the window again
            self._hist.clear()
            self._hist.append((host_time, bad, lines))
            return
        span = host_time - t0
        self.rate = d_bad / d_lines if d_lines else None
        full = span >= CHECKSUM_WINDOW_S * 0.99
        allowance = self.max_rate * max(d_lines, 0 if full else self.lines_per_s * CHECKSUM_WINDOW_S)
        if d_bad > allowance and d_bad > 0:
            self.bad = True
        elif full and d_bad <= allowance / 2:
            self.bad = False
