"""The serial link to one board: a reader thread on pyserial that survives unplug and replug.

`SerialLink(port)` opens `port` with `serial.serial_for_url`, so a device path, a
`/dev/serial/by-id/...` symlink, a pty and any pyserial URL (`loop://`, `socket://...`) work. A
path naming a *regular file* is read as a recording instead (pyserial cannot configure a file):
paced by the samples' board clock at `file_speed` x real time (default 1.0, so a recording stands in
for a board), or as fast as the consumer takes it with `file_speed=None`. docs/cli.md, "Serial link".

Everything the board sends goes through one `StreamDecoder` and one `Timebase` that live as long
as the link, across reconnects: a line cut by an unplug is counted by the decoder exactly as it
would be when the recording of the same bytes is replayed, and the host time base stays monotonic.
The raw bytes are handed to an optional `raw_tap` before decoding; that is how `record` keeps
lines the decoder drops (a recording is evidence).

Batches (`batch_s`, the door worker's): after each read of a POSIX port the reader thread lets
the port fill for `batch_s` before it reads again (the kernel's buffer holds seconds of a board's
lines), so the thread and the consumer wake once per batch instead of once per line. A sample
then waits up to `batch_s` more; in exchange its processing runs with the batch's others on warm
caches (docs/performance.md: a worker woken for every sample spent 3-4x the CPU per sample).

Shared reader (`reader=PortReader(...)`, the worker groups'): one thread reads the POSIX ports of
many links, with one select over all of them and one batch sleep for all, and wakes its consumer
once per batch (`PortReader.wait`) instead of once per port: a process serving 8 doors then wakes
twice per batch, not sixteen times. Each link keeps its own thread for opening, HELLO, backoff and
reconnecting; while its port is open that thread sleeps, and a read failure the shared reader meets
is handed back to it. Other ports and files are read by the link's own thread as always, and
`PortReader.wait` returns for their messages too.

Overflow policy: the queue between the reader thread and `read()` is bounded (`queue_size`
messages). For a live port the oldest message is dropped and counted under `queue_overflow`
(fresh data matters more than stale data for alarms; the count makes the loss visible). A file
never drops: its reader waits for the consumer, because a file can wait and a board cannot.

The board clock, not the host clock, is the time base (thesis §5.1.1 streams over the serial bus;
§7.1 notes the real rate is up to 10 % off the datasheet), so `rate_hz` is measured on the board
clock; `arrival_rate_hz` is what reached the host per host second.
"""

from __future__ import annotations

import collections
import contextlib
import enum
import errno
import logging
import os
import select
import stat
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import BinaryIO

import serial

from sensors.protocol.commands import Reply, encode_command
from sensors.protocol.decoder import StreamDecoder
from sensors.protocol.timebase import Timebase
from sensors.samples import Comment, Hello, Sample, TimedSample

log = logging.getLogger(__name__)

Message = TimedSample | Hello | Comment | Reply

QUEUE_OVERFLOW = "queue_overflow"  # the link's own drop reason, next to the decoder's and timebase's
READ_CHUNK = 4096
MAX_BATCH_S = 0.5  # well inside what a port's kernel buffer holds of a board's lines
FD_WAIT_S = 1.0  # a descriptor reader's longest sleep: close() wakes it at once (the abort pipe)
_RETRY_ERRNOS = (errno.EAGAIN, errno.EALREADY, errno.EWOULDBLOCK, errno.EINPROGRESS, errno.EINTR)
FILE_LINE_MAX = 512  # a recording is read in pieces no longer than this (pacing granularity)


class BoardStream:
    """One board's bytes to host messages: the decoder, then the time base for samples.

    Shared by the live link and `read_trace`, so a recording replays with the same counts.
    """

    def __init__(self, decoder: StreamDecoder | None = None, timebase: Timebase | None = None) -> None:
        self.decoder = decoder if decoder is not None else StreamDecoder()
        self.timebase = timebase if timebase is not None else Timebase()
        self.hello: Hello | None = None
        self._stream_off = False

    def feed(self, data: bytes, rx_s: float | None = None, *, final: bool = False) -> list[Message]:
        """Messages completed by `data`; `final` also decides on bytes held at the end of a stream."""
        decoded = self.decoder.feed(data) if data else []
        if final:
            decoded += self.decoder.flush()
        out: list[Message] = []
        for msg in decoded:
            if isinstance(msg, Sample):
                placed = self.timebase.place(msg, rx_s)
                if placed is not None:  # else counted by the time base
                    out.append(placed)
                continue
            if isinstance(msg, Hello):
                self.hello = msg
                self.timebase.note_hello(msg)  # the ODR in force, for the time base's checks
            elif isinstance(msg, Reply) and msg.ok and msg.command == "STREAM":
                if msg.args[:1] == ("OFF",):
                    self._stream_off = True
                elif self._stream_off:
                    self._stream_off = False
                    self.timebase.expect_gap()  # the board kept counting while the stream was off
            out.append(msg)
        return out

    def drops(self) -> dict[str, int]:
        """Drop counts per reason: the decoder's and the time base's."""
        out: dict[str, int] = {}
        for reason, n in [*self.decoder.stats.drops.items(), *self.timebase.stats.rejected.items()]:
            out[str(reason)] = out.get(str(reason), 0) + n
        return out


class LinkError(RuntimeError):
    """A link operation that cannot be done now (not connected, closed, a file, write failed)."""


class LinkState(enum.StrEnum):
    CONNECTING = "connecting"  # opening the port
    CONNECTED = "connected"  # port open, reader running
    BACKOFF = "backoff"  # port failed; waiting `backoff_s` before the next attempt
    ENDED = "ended"  # a recording file was read to its end
    CLOSED = "closed"  # close() was called


@dataclass(frozen=True)
class LinkHealth:
    """A snapshot of the link, safe to hand to another thread."""

    port: str
    state: LinkState
    connected: bool
    last_sample_age_s: float | None  # host seconds since the last valid sample; None before the first
    rate_hz: float | None  # board sample rate on the board clock over the rate window
    arrival_rate_hz: float | None  # valid samples per host second over the rate window
    samples: int  # valid samples delivered (placed by the time base)
    drops: Mapping[str, int]  # per reason: the decoder's, the time base's and `queue_overflow`
    lost_samples: int  # sequence gaps seen by the time base (samples the board sent that never arrived)
    reconnects: int  # successful opens after the first
    backoff_s: float | None  # the current retry delay while in BACKOFF
    last_error: str | None
    hello: Hello | None  # the last `$HELLO` seen
    bytes_received: int = 0
    resyncs: int = 0  # time base re-anchorings (board reset, clock jump that stayed)
    framing: str | None = None  # "ASCII" or "BIN": how the last sample was framed


class SerialLink:
    """Read one board through pyserial in a background thread; see the module docstring."""

    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        queue_size: int = 4096,
        backoff_min_s: float = 0.2,
        backoff_max_s: float = 5.0,
        read_timeout_s: float = 0.05,
        write_timeout_s: float = 1.0,
        rate_window_s: float = 2.0,
        file_speed: float | None = 1.0,
        raw_tap: Callable[[bytes], None] | None = None,
        hello_on_connect: bool = True,
        decoder: StreamDecoder | None = None,
        timebase: Timebase | None = None,
        batch_s: float = 0.0,
        reader: PortReader | None = None,
    ) -> None:
        if not isinstance(port, str) or not port:
            raise ValueError(f"serial link: port must be a non-empty path or URL, not {port!r}")
        if isinstance(baud, bool) or not isinstance(baud, int) or baud <= 0:
            raise ValueError(f"serial link {port}: baud must be a positive integer, not {baud!r}")
        if queue_size < 1:
            raise ValueError(f"serial link {port}: queue_size must be at least 1, not {queue_size}")
        if not 0 < backoff_min_s <= backoff_max_s:
            raise ValueError(
                f"serial link {port}: need 0 < backoff_min_s <= backoff_max_s, got {backoff_min_s}, "
                f"{backoff_max_s}"
            )
        if not (isinstance(batch_s, int | float) and 0.0 <= batch_s <= MAX_BATCH_S):
            raise ValueError(f"serial link {port}: batch_s must lie in [0, {MAX_BATCH_S}] s, not {batch_s!r}")
        if file_speed is not None and not file_speed > 0:
            raise ValueError(f"serial link {port}: file_speed must be positive or None, not {file_speed}")
        self.port = port
        self.baud = baud
        self._queue_size = queue_size
        self._backoff_min = backoff_min_s
        self._backoff_max = backoff_max_s
        self._read_timeout = read_timeout_s
        self._write_timeout = write_timeout_s
        self._rate_window = rate_window_s
        self._file_speed = file_speed
        self._raw_tap = raw_tap
        self._hello_on_connect = hello_on_connect
        self._stream = BoardStream(decoder, timebase)
        self._is_file = _is_regular_file(port)
        self._batch_s = float(batch_s)
        self._reader = reader
        # Shared reader: the error it met on this link's port (the link's thread reconnects).
        self._lent_error: serial.SerialException | None = None

        # `_cond` guards the queue; `_lock` guards everything health() reads.
        queue_lock = threading.RLock()
        self._cond = threading.Condition(queue_lock)
        # a shared reader's link thread waits on this one (same lock), so that read()'s own
        # notifications do not wake it for nothing
        self._lender = threading.Condition(queue_lock)
        self._queue: collections.deque[Message] = collections.deque()
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._serial: serial.SerialBase | None = None

        self._state = LinkState.CONNECTING
        self._opens = 0
        self._backoff: float | None = None
        self._last_error: str | None = None
        self._hello: Hello | None = None
        self._samples = 0
        self._overflow = 0
        self._bytes = 0
        self._last_sample_host: float | None = None
        self._window: collections.deque[tuple[float, float, int]] = collections.deque()  # host t, t_s, n

        self._thread = threading.Thread(
            target=self._run_file if self._is_file else self._run_port,
            name=f"serial-link {port}",
            daemon=True,
        )
        self._thread.start()

    # -- consumer side ---------------------------------------------------------------------------

    def read(self, timeout: float = 1.0) -> list[Message]:
        """Every message received so far, waiting up to `timeout` s for the first one.

        Returns [] on timeout, and at once when the link is closed or its recording has ended.
        """
        with self._cond:
            if not self._queue:
                self._cond.wait_for(lambda: bool(self._queue) or self._finished(), timeout)
            items = list(self._queue)
            self._queue.clear()
            self._cond.notify_all()  # a file reader may be waiting for room
        return items

    def send(self, data: bytes) -> None:
        """Write host command bytes (e.g. from `encode_command`); thread-safe, bounded by the write timeout.

        Raises LinkError when the port is not open (the caller decides whether to retry after the
        reconnect), when the source is a recording, or when the write fails or times out.
        """
        if self._is_file:
            raise LinkError(f"{self.port} is a recording file; it takes no commands")
        with self._send_lock:
            port = self._serial
            if port is None or self._state is not LinkState.CONNECTED:
                raise LinkError(f"{self.port}: not connected ({self._state}); command not sent")
            try:
                port.write(data)
            except (serial.SerialException, OSError) as exc:  # the reader notices a dead port too
                raise LinkError(f"{self.port}: write failed: {exc}") from exc

    def health(self) -> LinkHealth:
        now = time.monotonic()
        with self._lock:
            self._trim_window(now)
            rate, arrival = self._rates()
            drops, lost = self._drop_counts()
            return LinkHealth(
                port=self.port,
                state=self._state,
                connected=self._state is LinkState.CONNECTED,
                last_sample_age_s=None if self._last_sample_host is None else now - self._last_sample_host,
                rate_hz=rate,
                arrival_rate_hz=arrival,
                samples=self._samples,
                drops=drops,
                lost_samples=lost,
                reconnects=max(0, self._opens - 1),
                backoff_s=self._backoff if self._state is LinkState.BACKOFF else None,
                last_error=self._last_error,
                hello=self._hello,
                bytes_received=self._bytes,
                resyncs=self._stream.timebase.stats.resyncs,
                framing=None if self._stream.decoder.framing is None else str(self._stream.decoder.framing),
            )

    @property
    def is_file(self) -> bool:
        return self._is_file

    def close(self, timeout: float = 2.0) -> None:
        """Stop the reader and close the port; returns within about `timeout` s whatever the port does."""
        self._stop.set()
        port = self._serial
        if port is not None:
            with contextlib.suppress(serial.SerialException, OSError, AttributeError):
                port.cancel_read()
        with self._cond:
            self._cond.notify_all()
            self._lender.notify_all()
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.warning("%s: reader thread did not stop within %.1f s; abandoning it", self.port, timeout)
        self._close_port()
        with self._lock:
            self._state = LinkState.CLOSED
        with self._cond:
            self._cond.notify_all()

    def __enter__(self) -> SerialLink:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- reader thread: ports --------------------------------------------------------------------

    def _run_port(self) -> None:
        first_failure = True
        while not self._stop.is_set():
            self._set_state(LinkState.CONNECTING)
            try:
                port = serial.serial_for_url(
                    self.port,
                    baudrate=self.baud,
                    timeout=self._read_timeout,
                    write_timeout=self._write_timeout,
                )
            except (serial.SerialException, OSError, ValueError) as exc:
                self._fail(f"cannot open: {exc}", loud=first_failure)
                first_failure = False
                continue
            with self._send_lock:
                self._serial = port
            with self._lock:
                self._opens += 1
                reconnect = self._opens > 1
            self._set_state(LinkState.CONNECTED)
            log.info("%s: %s at %d baud", self.port, "reconnected" if reconnect else "connected", self.baud)
            first_failure = True
            if self._hello_on_connect:
                # After every (re)connect ask who is there: the board may have been swapped or reset.
                try:
                    self.send(encode_command("HELLO"))
                except LinkError as exc:
                    log.debug("%s: HELLO request failed: %s", self.port, exc)
            try:
                self._pump(port)
            except (serial.SerialException, OSError) as exc:
                if not self._stop.is_set():
                    self._close_port()
                    self._fail(f"read failed: {exc}", loud=True)
                    first_failure = False
                continue
            self._close_port()

    def _pump(self, port: serial.SerialBase) -> None:
        """Read until stopped or the port fails (raises)."""
        fd, abort = getattr(port, "fd", None), getattr(port, "pipe_abort_read_r", None)
        if isinstance(fd, int) and isinstance(abort, int):
            self._pump_fd(fd, abort)
            return
        while not self._stop.is_set():
            waiting = port.in_waiting
            data = port.read(min(max(waiting, 1), READ_CHUNK))
            if data:
                self._ingest(data, blocking=False)

    def _pump_fd(self, fd: int, abort: int) -> None:
        """A POSIX port (device, pty): block on its descriptor and pyserial's abort pipe (close()
        writes to it) and take whatever has arrived in one read. pyserial's `read(n)` would cost an
        ioctl, a select and a read per piece of a line, and its timeout a wake-up when nothing came;
        this is one wake-up and one read per burst the board sends."""
        if self._reader is not None:
            self._share(fd, abort)
            return
        batch = self._batch_s
        while not self._stop.is_set():
            data = _read_fd(fd, abort, FD_WAIT_S)
            if data:
                self._ingest(data, blocking=False)
                if batch and _aborted(abort, batch):
                    return

    def _share(self, fd: int, abort: int) -> None:
        """Shared reader: the `PortReader` reads the port until it fails (raised here, so the failure
        is handled like the thread's own) or the link is closed; this thread sleeps meanwhile."""
        reader = self._reader
        assert reader is not None
        with self._cond:
            self._lent_error = None
        reader.attach(self, fd)
        try:
            with self._cond:
                self._lender.wait_for(lambda: self._lent_error is not None or self._stop.is_set())
                error, self._lent_error = self._lent_error, None
        finally:
            reader.detach(fd)  # returns once the reader is out of this descriptor: it may be closed
        if error is not None and not self._stop.is_set():
            raise error

    def _shared_failed(self, error: serial.SerialException) -> None:
        """The shared reader's read of this link's port failed: the link's thread reconnects."""
        with self._cond:
            if self._lent_error is None:
                self._lent_error = error
            self._lender.notify_all()

    def _fail(self, error: str, *, loud: bool) -> None:
        """Record the error and wait out the backoff (interruptible by close())."""
        with self._lock:
            self._last_error = error
            self._backoff = (
                self._backoff_min if self._backoff is None else min(self._backoff * 2, self._backoff_max)
            )
            delay = self._backoff
            self._state = LinkState.BACKOFF
        (log.warning if loud else log.debug)("%s: %s; retrying in %.2f s", self.port, error, delay)
        self._stop.wait(delay)

    def _close_port(self) -> None:
        with self._send_lock:
            port, self._serial = self._serial, None
        if port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                port.close()

    # -- reader thread: recording files ------------------------------------------------------------

    def _run_file(self) -> None:
        try:
            with open(self.port, "rb") as f:
                with self._lock:
                    self._opens = 1
                self._set_state(LinkState.CONNECTED)
                pace = "as fast as consumed" if self._file_speed is None else f"at {self._file_speed:g} x"
                log.info("%s: reading recording %s", self.port, pace)
                self._pump_file(f)
        except OSError as exc:
            with self._lock:
                self._last_error = f"cannot read recording: {exc}"
            log.warning("%s: cannot read recording: %s", self.port, exc)
        if not self._stop.is_set():
            self._set_state(LinkState.ENDED)
            log.info("%s: end of recording", self.port)
        with self._cond:
            self._cond.notify_all()

    def _pump_file(self, f: BinaryIO) -> None:
        wall0: float | None = None
        t0: float | None = None
        while not self._stop.is_set():
            data = f.readline(FILE_LINE_MAX)
            for msg in self._ingest(data, blocking=True, enqueue=False, final=not data):
                if isinstance(msg, TimedSample) and self._file_speed is not None:
                    # Pace by the board clock of the recording: sample k is due t_s/speed after the first.
                    now = time.monotonic()
                    if wall0 is None or t0 is None:
                        wall0, t0 = now, msg.t_s
                    delay = wall0 + (msg.t_s - t0) / self._file_speed - now
                    if delay > 0 and self._stop.wait(delay):
                        return
                self._put(msg, blocking=True)
            if not data:
                return

    # -- shared ------------------------------------------------------------------------------------

    def _ingest(
        self, data: bytes, *, blocking: bool, enqueue: bool = True, final: bool = False
    ) -> list[Message]:
        if data and self._raw_tap is not None:
            try:
                self._raw_tap(data)
            except Exception as exc:  # a broken tap must not kill the link; say so and go on
                log.exception("%s: raw tap failed", self.port)
                with self._lock:
                    self._last_error = f"raw tap failed: {exc!r}"
        now = time.monotonic()
        # A recording's receive times are not the board's: let the time base judge by t_us alone.
        rx = None if self._is_file else now
        with self._lock:
            self._bytes += len(data)
            out = self._stream.feed(data, rx, final=final)
            for msg in out:
                if isinstance(msg, TimedSample):
                    self._samples += 1
                    self._last_sample_host = now
                    self._window.append((now, msg.t_s, msg.n))
                elif isinstance(msg, Hello):
                    self._hello = msg
            if out:
                self._backoff = None  # the connection has proven itself: the next failure starts small
            self._trim_window(now)
        if enqueue and out:
            if blocking:
                for msg in out:
                    self._put(msg, blocking=True)
            else:
                self._put_live(out)
        return out

    def _put_live(self, msgs: list[Message], *, wake_reader: bool = True) -> None:
        """A live port's batch: one lock and one wake-up of the consumer for all of it; the oldest
        messages beyond `queue_size` are dropped and counted, as one at a time would. A shared
        reader wakes its consumer itself, once for all its ports (`wake_reader=False`)."""
        with self._cond:
            self._queue.extend(msgs)
            excess = len(self._queue) - self._queue_size
            if excess > 0:
                for _ in range(excess):
                    self._queue.popleft()
                with self._lock:
                    self._overflow += excess
            self._cond.notify_all()
        if wake_reader and self._reader is not None:
            self._reader.notify()

    def _put(self, msg: Message, *, blocking: bool) -> None:
        with self._cond:
            if blocking:
                self._cond.wait_for(lambda: len(self._queue) < self._queue_size or self._stop.is_set())
                if self._stop.is_set():
                    return
            elif len(self._queue) >= self._queue_size:
                self._queue.popleft()
                with self._lock:
                    self._overflow += 1
            self._queue.append(msg)
            self._cond.notify_all()
        if self._reader is not None:
            self._reader.notify()

    def _finished(self) -> bool:
        return self._state in (LinkState.ENDED, LinkState.CLOSED) or self._stop.is_set()

    def _set_state(self, state: LinkState) -> None:
        with self._lock:
            if self._state is LinkState.CLOSED:
                return
            self._state = state
        with self._cond:
            self._cond.notify_all()

    def _trim_window(self, now: float) -> None:
        while self._window and self._window[0][0] < now - self._rate_window:
            self._window.popleft()

    def _rates(self) -> tuple[float | None, float | None]:
        """(board-clock rate, host arrival rate). The time base's median-slope estimate is preferred;
        until it has enough samples (or just after an ODR change) the rate window stands in."""
        if len(self._window) < 2:
            return self._stream.timebase.rate_hz, None
        (h0, t0, n0), (h1, t1, n1) = self._window[0], self._window[-1]
        rate = self._stream.timebase.rate_hz
        if rate is None and t1 > t0:
            rate = (n1 - n0) / (t1 - t0)
        arrival = (len(self._window) - 1) / (h1 - h0) if h1 > h0 else None
        return rate, arrival

    def _drop_counts(self) -> tuple[dict[str, int], int]:
        drops = self._stream.drops()
        drops[QUEUE_OVERFLOW] = self._overflow
        return drops, self._stream.timebase.stats.lost_samples


class PortReader:
    """One thread that reads the POSIX ports of many `SerialLink(reader=...)`s; see the module docstring.

    After a pass that read anything it sleeps `batch_s` (the ports' kernel buffers hold seconds of
    a board's lines), so every port is read once per batch; `wait()` wakes the consumer once per
    such pass. A port whose read fails is handed back to its link (which closes it, backs off and
    reconnects) and leaves the others alone."""

    def __init__(self, batch_s: float = 0.0, *, name: str = "port-reader") -> None:
        if not (isinstance(batch_s, int | float) and 0.0 <= batch_s <= MAX_BATCH_S):
            raise ValueError(f"port reader: batch_s must lie in [0, {MAX_BATCH_S}] s, not {batch_s!r}")
        self._batch_s = float(batch_s)
        self._ports: dict[int, SerialLink] = {}
        self._ports_lock = threading.Lock()  # held by the thread while it reads: detach waits for it
        self._ready = threading.Condition()
        self._fresh = False
        self._closed = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def wait(self, timeout: float) -> bool:
        """Until messages were queued on any link since the last call (True), at most `timeout` s."""
        with self._ready:
            if not self._fresh:
                self._ready.wait_for(lambda: self._fresh or self._closed.is_set(), timeout)
            fresh, self._fresh = self._fresh, False
        return fresh

    def notify(self) -> None:
        """Messages were queued (a link's own thread, or this reader's pass)."""
        with self._ready:
            self._fresh = True
            self._ready.notify_all()

    def attach(self, link: SerialLink, fd: int) -> None:
        with self._ports_lock:
            self._ports[fd] = link
        self._poke()

    def detach(self, fd: int) -> None:
        """Forget `fd`; when this returns the reader is not reading it (its owner may close it)."""
        with self._ports_lock:
            self._ports.pop(fd, None)
        self._poke()

    def close(self, timeout: float = 2.0) -> None:
        self._closed.set()
        self._poke()
        self._thread.join(timeout)
        with self._ready:
            self._ready.notify_all()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _poke(self) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self._wake_w, b"\0")

    def _drain_wake(self) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            os.read(self._wake_r, 4096)

    def _run(self) -> None:
        while not self._closed.is_set():
            with self._ports_lock:
                fds = list(self._ports)
            try:
                ready, _, _ = select.select([self._wake_r, *fds], [], [], FD_WAIT_S)
            except OSError as exc:  # a descriptor closed under the select (EBADF): look again
                if exc.errno not in (errno.EBADF, *_RETRY_ERRNOS):
                    log.error("port reader: select failed: %s", exc)
                    self._closed.wait(0.1)
                continue
            if self._wake_r in ready:
                self._drain_wake()
            if self._pass([fd for fd in ready if fd != self._wake_r]):
                self.notify()
                if self._batch_s:
                    self._closed.wait(self._batch_s)

    def _pass(self, ready: list[int]) -> bool:
        """Read every ready port once; True if any link queued messages."""
        delivered = False
        with self._ports_lock:
            for fd in ready:
                link = self._ports.get(fd)
                if link is None:
                    continue  # detached since the select
                try:
                    data = os.read(fd, READ_CHUNK)
                except OSError as exc:
                    if exc.errno in _RETRY_ERRNOS:
                        continue
                    self._failed(fd, link, serial.SerialException(f"read failed: {exc}"))
                    continue
                if not data:
                    self._failed(fd, link, serial.SerialException(
                        "device reports readiness to read but returned no data "
                        "(device disconnected or multiple access on port?)"))
                    continue
                try:
                    out = link._ingest(data, blocking=False, enqueue=False)
                except Exception as exc:  # one link's fault must not stop the others' reads
                    log.exception("%s: decoding failed", link.port)
                    self._failed(fd, link, serial.SerialException(f"decoding failed: {exc!r}"))
                    continue
                if out:
                    link._put_live(out, wake_reader=False)
                    delivered = True
        return delivered

    def _failed(self, fd: int, link: SerialLink, error: serial.SerialException) -> None:
        self._ports.pop(fd, None)  # a dead port stays readable: never select it again
        link._shared_failed(error)


def _read_fd(fd: int, abort: int, timeout: float) -> bytes | None:
    """What a POSIX port has (up to READ_CHUNK bytes) once it is readable within `timeout` s; b""
    when nothing came, None when close() wrote to pyserial's abort pipe. Raises SerialException as
    pyserial's own read does: a read error, or a vanished device (always readable, reads nothing)."""
    try:
        ready, _, _ = select.select([fd, abort], [], [], timeout)
        if abort in ready:
            os.read(abort, 1000)
            return None
        if not ready:
            return b""
        data = os.read(fd, READ_CHUNK)
    except OSError as exc:
        if exc.errno in _RETRY_ERRNOS:
            return b""
        raise serial.SerialException(f"read failed: {exc}") from exc
    if not data:
        raise serial.SerialException(
            "device reports readiness to read but returned no data "
            "(device disconnected or multiple access on port?)")
    return data


def _aborted(abort: int, timeout: float) -> bool:
    """Sleep up to `timeout` s unless close() writes to pyserial's abort pipe (True then)."""
    try:
        ready, _, _ = select.select([abort], [], [], timeout)
    except OSError as exc:
        if exc.errno in _RETRY_ERRNOS:
            return False
        raise serial.SerialException(f"wait failed: {exc}") from exc
    if ready:
        os.read(abort, 1000)
        return True
    return False


def _is_regular_file(path: str) -> bool:
    if "://" in path:
        return False
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except OSError:
        return False
