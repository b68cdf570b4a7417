"""The live soak's board (`gateway board`): its `--truth` file is the very realization it streams,
it boots when the host first writes (`--wait-for-host`), its backlog keeps what a briefly stalled
host would otherwise lose, and the bench unwraps t_us against the board's own clock.

Real ptys read with pyserial; boards drawn from several seeds; truth compared with a second
simulation of the same seed advanced in the board's steps, not with constants.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

from gateway.cli import main
from gateway.commands.board import TRUTH_SCHEMA, TruthWriter
from sensors.protocol.commands import encode_command
from sensors.protocol.decoder import StreamDecoder
from sensors.samples import Sample
from sensors.sim import Simulation, scenarios
from sensors.virtual_board import VirtualBoard

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from soak import WRAP_US, TruthFile, unwrap_before, unwrap_near

SEEDS = [int(s) for s in np.random.default_rng(20261215).integers(0, 10_000, 2)]
SCENARIO = "office-day"


def until(check: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def read_samples(port: serial.Serial, decoder: StreamDecoder, n: int, timeout: float = 15.0) -> list[Sample]:
    got: list[Sample] = []

    def more() -> bool:
        got.extend(m for m in decoder.feed(port.read(65536)) if isinstance(m, Sample))
        return len(got) >= n

    until(more, timeout, f"{n} samples")
    return got


def hello_bytes() -> bytes:
    return encode_command("HELLO")


@pytest.mark.parametrize("seed", SEEDS)
def test_truth_is_what_the_board_streams_from_the_host_s_first_word(seed: int, tmp_path: Path) -> None:
    sim = Simulation(scenarios()[SCENARIO], seed=seed, odr_hz=52)
    truth_path = tmp_path / "truth.jsonl"
    writer = TruthWriter(truth_path.open("w"), sim.header())
    board = VirtualBoard(sim, speed=20.0, wait_for_host=True,
                         on_batch=lambda due, spans: writer.batch(board, due, spans))
    board.start()
    try:
        port = serial.Serial(board.port_path, 115200, timeout=0.05)
        time.sleep(0.3)  # a host that opens late: a board waiting for it streams nothing meanwhile
        assert board.stats.samples_sent == 0 and board.stats.bytes_sent == 0
        port.write(hello_bytes())
        got = read_samples(port, StreamDecoder(), 600)
        port.close()
    finally:
        board.stop()
        writer.close()
    truth = TruthFile(truth_path)
    truth.poll()
    assert truth.header is not None and truth.header["schema"] == TRUTH_SCHEMA
    assert truth.header["sim"]["seed"] == seed and truth.header["sim_step_s"] == board.sim_step_s
    t_true, a_true = truth.samples(0, 1 << 62)
    # The board's first sample is the simulation's first: nothing was streamed before the host spoke.
    assert got[0].seq == 0 and got[0].t_us == t_true[0]
    assert [s.t_us for s in got] == t_true[: len(got)].tolist()  # every received sample is in the truth
    # ...and the truth is the same realization: a second simulation in the board's steps.
    ref = Simulation(scenarios()[SCENARIO], seed=seed, odr_hz=52)
    t_ref: list[int] = []
    a_ref: list[float] = []
    while len(t_ref) < len(t_true):
        c = ref.run(board.sim_step_s)
        t_ref += c.t_us.tolist()
        a_ref += c.angle_deg.tolist()
    assert t_true.tolist() == t_ref[: len(t_true)]
    np.testing.assert_allclose(a_true, a_ref[: len(t_true)], atol=1e-4)
    assert truth.cols["sent"][-1] >= len(got) and truth.cols["dropped"][-1] == 0
    # Lateness is measured against the board's schedule: small on a board that kept up.
    assert min(truth.cols["late_s"]) >= 0.0 and np.median(truth.cols["late_s"]) < 0.5


def seq_gaps(samples: list[Sample]) -> int:
    seqs = np.array([s.seq for s in samples])
    return int(((np.diff(seqs) - 1) % 65536).sum())


@pytest.mark.parametrize(("backlog_s", "stall_s"), [(3.0, 0.8), (0.3, 1.2)])
def test_backlog_keeps_whole_sentences_for_a_stalled_host(backlog_s: float, stall_s: float) -> None:
    """At 40x, 0.8 s of host time is ~1 700 sentences, six times what the pty holds: a 3 s backlog
    keeps every one; a 0.3 s backlog overflows and drops whole sentences (never half of one), each
    counted on the board; every sentence not dropped arrives."""
    sim = Simulation(scenarios()[SCENARIO], seed=SEEDS[0], odr_hz=52)
    board = VirtualBoard(sim, speed=40.0, backlog_s=backlog_s, wait_for_host=True).start()
    try:
        port = serial.Serial(board.port_path, 115200, timeout=0.05)
        port.write(hello_bytes())
        decoder = StreamDecoder()
        first = read_samples(port, decoder, 100)
        time.sleep(stall_s)  # the host stalls: the board streams on
        board.stall(60.0, mid_line=False)  # then nothing more is written: the counts stand still
        sent, dropped = board.stats.samples_sent, board.stats.samples_dropped
        rest = read_samples(port, decoder, sent - dropped - len(first))
        port.close()
    finally:
        board.stop()
    got = first + rest
    assert not decoder.stats.drops  # no sentence was cut
    assert got[0].seq == 0 and len(got) == sent - dropped
    # seq counts every sentence from 0: the gaps, and any drops after the last one received, are
    # exactly the sentences the board dropped.
    assert seq_gaps(got) + (sent - 1 - got[-1].seq) == dropped
    if backlog_s > stall_s:
        assert dropped == 0
    else:
        assert dropped > 100


def test_without_a_backlog_the_pty_alone_loses_a_stalled_host_s_samples() -> None:
    """The old soak's loss: at 40x the pty holds ~0.14 s of host time, so a 0.8 s stall loses most
    of it, some sentences cut in half."""
    sim = Simulation(scenarios()[SCENARIO], seed=SEEDS[1], odr_hz=52)
    board = VirtualBoard(sim, speed=40.0, wait_for_host=True).start()
    try:
        port = serial.Serial(board.port_path, 115200, timeout=0.05)
        port.write(hello_bytes())
        decoder = StreamDecoder()
        first = read_samples(port, decoder, 100)
        time.sleep(0.8)
        rest = read_samples(port, decoder, 300)
        port.close()
    finally:
        board.stop()
    assert board.stats.samples_dropped > 1000 and seq_gaps(first + rest) > 1000


@given(t=st.integers(0, 1 << 40), lag=st.integers(0, WRAP_US - 1))
def test_unwrap_before_the_board_clock_is_right_for_any_lag_below_a_wrap(t: int, lag: int) -> None:
    assert int(unwrap_before(np.int64(t % WRAP_US), np.int64(t + lag))) == t


def test_unwrap_near_the_newest_angle_goes_wrong_past_half_a_wrap() -> None:
    # Why the bench no longer unwraps against the newest angle: 40 min behind is one epoch off.
    t = 3 * WRAP_US + 1000
    assert unwrap_near(t % WRAP_US, t + 40 * 60 * 1_000_000) != t
    assert int(unwrap_before(np.int64(t % WRAP_US), np.int64(t + 40 * 60 * 1_000_000))) == t


def test_truth_file_unwraps_across_the_32_bit_wrap(tmp_path: Path) -> None:
    path = tmp_path / "truth.jsonl"
    raw = (np.arange(WRAP_US - 50_000, WRAP_US + 50_000, 19_231) % WRAP_US).tolist()
    lines = [{"schema": TRUTH_SCHEMA}] + [
        {"wall": 100.0 + k, "late_s": 0.01, "steps": k + 1, "t_us": raw[k:k + 2],
         "angle_deg": [0.0, 1.0][: len(raw[k:k + 2])],
         "closings": [{"t_impact_us": raw[k], "outcome": "latched"}] if k == 4 else [],
         "sent": k + 2, "dropped": 0, "unsent": 0}
        for k in range(0, len(raw), 2)]
    path.write_text("".join(json.dumps(x) + "\n" for x in lines))
    truth = TruthFile(path)
    truth.poll()
    t, _ = truth.samples(0, 1 << 62)
    assert np.all(np.diff(t) > 0) and t[0] == WRAP_US - 50_000 and t[-1] > WRAP_US
    assert truth.closings == [(int(t[4]), "latched")]
    assert truth.board_clock_at(np.array([100.5, 104.0])).tolist() == [t[1], t[5]]


def test_board_verb_refuses_bad_flags_and_an_unwritable_truth(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["board", SCENARIO, "--backlog-s", "-1"]) == 2
    assert "--backlog-s must be a finite number >= 0" in capsys.readouterr().err
    assert main(["board", SCENARIO, "--backlog-s", "inf"]) == 2  # an unbounded FIFO is no board's
    assert main(["board", SCENARIO, "--truth", str(tmp_path / "no" / "such" / "dir" / "t.jsonl")]) == 1
    assert "cannot write the truth file" in capsys.readouterr().err


def test_truth_writer_survives_a_full_disk() -> None:
    sim = Simulation(scenarios()[SCENARIO], seed=SEEDS[0], odr_hz=52)
    board = VirtualBoard(sim)
    writer = TruthWriter(open("/dev/full", "w"), sim.header())  # noqa: SIM115 - every write: ENOSPC
    writer.batch(board, time.monotonic(), [sim.run(0.02)])
    writer.batch(board, time.monotonic(), [sim.run(0.02)])  # silently skipped once failed
    assert writer.failed is not None and writer.failed.errno == 28
    writer.close()
