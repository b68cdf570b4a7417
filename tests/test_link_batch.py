"""SerialLink's batches (`batch_s`, the door worker's): a board writing a line every few ms reaches
read() a batch at a time, nothing lost or reordered, and close() does not wait out a batch."""

from __future__ import annotations

import contextlib
import os
import termios
import time
import tty
from collections.abc import Iterator

import pytest

from sensors.link import SerialLink
from sensors.protocol.ascii import encode_sample
from sensors.samples import TimedSample
from tests.test_link import samples, until


@pytest.fixture
def pty() -> Iterator[tuple[int, str]]:
    """A raw pty: (master fd, slave path)."""
    master, slave = os.openpty()
    tty.setraw(slave, termios.TCSANOW)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        with contextlib.suppress(OSError):
            os.close(fd)

BATCH_S = 0.1
LINE_S = 0.005


def _stream(master: int, link: SerialLink, count: int) -> tuple[list[list[TimedSample]], float]:
    """Write `count` sample lines LINE_S apart; the reads that returned samples, in order, and the
    seconds the writing took (a loaded machine sleeps longer)."""
    sent = samples(count)
    reads: list[list[TimedSample]] = []
    t0 = time.monotonic()
    for s in sent:
        os.write(master, encode_sample(s))
        time.sleep(LINE_S)  # a board's pace: the point is what the link makes of it
        got = [m for m in link.read(timeout=0) if isinstance(m, TimedSample)]
        if got:
            reads.append(got)
    span = time.monotonic() - t0
    deadline = time.monotonic() + 5.0
    while sum(map(len, reads)) < count and time.monotonic() < deadline:
        got = [m for m in link.read(timeout=0.5) if isinstance(m, TimedSample)]
        if got:
            reads.append(got)
    return reads, span


def test_a_batching_link_delivers_every_sample_in_order_a_batch_at_a_time(pty: tuple[int, str]) -> None:
    master, path = pty
    with SerialLink(path, hello_on_connect=False, batch_s=BATCH_S) as link:
        until(lambda: link.health().connected, what="connect")
        reads, span = _stream(master, link, 120)
    seqs = [m.sample.seq for r in reads for m in r]
    assert seqs == [s.seq for s in samples(120)]
    # read at most every BATCH_S: about span / BATCH_S batches, not 120 reads
    sizes = [len(r) for r in reads]
    assert len(reads) <= span / BATCH_S * 1.5 + 2, (span, sizes)
    assert max(sizes) >= 0.5 * BATCH_S * 120 / span, (span, sizes)


def test_an_unbatched_link_hands_over_lines_as_they_come(pty: tuple[int, str]) -> None:
    master, path = pty
    with SerialLink(path, hello_on_connect=False) as link:
        until(lambda: link.health().connected, what="connect")
        reads, span = _stream(master, link, 60)
    assert [m.sample.seq for r in reads for m in r] == [s.seq for s in samples(60)]
    assert len(reads) > span / BATCH_S * 1.5 + 2  # the baseline the test above is set against


def test_close_does_not_wait_out_a_batch(pty: tuple[int, str]) -> None:
    master, path = pty
    link = SerialLink(path, hello_on_connect=False, batch_s=0.5)
    until(lambda: link.health().connected, what="connect")
    os.write(master, encode_sample(samples(1)[0]))
    until(lambda: link.health().samples == 1, what="first sample")  # the reader is in its batch wait
    t0 = time.monotonic()
    link.close()
    assert time.monotonic() - t0 < 0.4


@pytest.mark.parametrize("bad", [-0.1, 0.6, "0.1", float("nan")])
def test_batch_out_of_range_is_refused_by_name(bad: object) -> None:
    with pytest.raises(ValueError, match="batch_s"):
        SerialLink("loop://", batch_s=bad)  # type: ignore[arg-type]
