"""A virtual board: a pty that pyserial opens like a real port, streaming a `Simulation`.

The board side holds the pty master; the host opens the slave path (or the stable `link_path`
symlink, the way udev offers `/dev/serial/by-id/...`). A single thread owns every file descriptor:
it paces the simulation on the monotonic clock (`speed` x real time), writes sample sentences
(ASCII, or binary frames after `$CMD,FMT,BIN`), answers host commands (docs/architecture.md, host
commands), and applies the faults requested from other threads (unplug, replug, stalls,
corruption, garbage, wrong baud, clock jumps), so no descriptor is ever closed under a `select`.

Like a USB CDC board, output nobody reads is discarded (and counted) rather than blocking the board:
at once when the pty's buffer is full, or, with `backlog_s`, after it has waited that long in the
board's own FIFO (an accelerated board needs one: the pty holds ~5 s of a 52 Hz board at 1x but only
5/speed s of host time, so a host stalled for a blink would lose samples no real board would).
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import logging
import os
import queue
import select
import termios
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from sensors.protocol.ascii import encode_hello, encode_sample
from sensors.protocol.binary import encode_sample_frame
from sensors.protocol.commands import (
    MAX_COMMAND_LINE,
    Command,
    CommandName,
    Framing,
    Rejected,
    ack,
    parse_command,
)
from sensors.samples import Hello, Sample

log = logging.getLogger(__name__)

ACTION_TIMEOUT_S = 5.0


class SampleSpan(Protocol):
    samples: list[Sample]


class BoardSimulation(Protocol):
    """What a virtual board streams: `sensors.sim.Simulation`, or any stand-in with these members
    (a test's bench table, say)."""

    @property
    def hello(self) -> Hello: ...  # board id, firmware, IMU, ODR and full scales in force

    @property
    def odr_hz(self) -> float: ...

    @property
    def full_scale(self) -> tuple[float, float]: ...  # (acc g, gyro dps)

    def set_odr(self, hz: float) -> None: ...

    def set_full_scale(self, acc_g: float, gyro_dps: float) -> None: ...

    def run(self, seconds: float) -> SampleSpan: ...  # the samples taken in the next `seconds`


@dataclasses.dataclass
class BoardStats:
    """What the board did, for tests and fault suites (read after stop() or approximately live)."""

    samples_sent: int = 0  # sentences written for the host (those dropped below included)
    bytes_sent: int = 0
    bytes_discarded: int = 0  # written while nobody read the port, or while unplugged
    samples_unsent: int = 0  # simulated while unplugged, stalled or STREAM OFF
    samples_dropped: int = 0  # sentences the host was too slow for (pty full, or backlog_s waited)
    late_max_s: float = 0.0  # wall seconds the board thread ran behind its own schedule, worst
    commands: int = 0
    bad_commands: int = 0
    corrupted_bytes: int = 0
    garbage_bytes: int = 0
    plugs: int = 0


class VirtualBoard:
    """One simulated board behind a pty; `start()`, then open `port_path` with pyserial."""

    def __init__(
        self,
        simulation: BoardSimulation,
        *,
        link_path: str | os.PathLike[str] | None = None,
        speed: float = 1.0,
        board_id: str | None = None,
        baud: int = 115200,
        fault_seed: int = 0,
        tick_s: float = 0.01,
        sim_step_s: float = 0.02,
        on_wire: Callable[[bytes], None] | None = None,
        backlog_s: float = 0.0,
        wait_for_host: bool = False,
        on_batch: Callable[[float, Sequence[SampleSpan]], None] | None = None,
    ) -> None:
        if not speed > 0:
            raise ValueError(f"virtual board: speed must be positive, not {speed!r}")
        if not sim_step_s > 0:
            raise ValueError(f"virtual board: sim_step_s must be positive, not {sim_step_s!r}")
        if not backlog_s >= 0:
            raise ValueError(f"virtual board: backlog_s must be >= 0, not {backlog_s!r}")
        _termios_speed(baud)  # refuse a baud no tty can be set to, before any pty exists
        self.simulation = simulation
        self.link_path = os.fspath(link_path) if link_path is not None else None
        self.speed = float(speed)
        hello = simulation.hello
        self.board_id = board_id if board_id is not None else hello.board_id
        self.baud = baud
        self.tick_s = tick_s
        # The simulation always advances in whole steps of this many board seconds, whatever the
        # wall-clock jitter: the stream is then reproducible from the seed alone.
        self.sim_step_s = sim_step_s
        self.stats = BoardStats()
        self.on_wire = on_wire  # sees every byte that went into the pty (tests: "exactly as received")
        # Sees every batch of simulation steps (the monotonic time the batch was due, its spans, in
        # order) after their sentences were written or dropped: the truth of what was streamed.
        self.on_batch = on_batch
        self.backlog_s = float(backlog_s)
        self._fifo: deque[tuple[float, bytes]] = deque()  # (monotonic time queued, bytes not yet in the pty)
        # Boot (board time 0, `$HELLO`) only when the host first writes, as a board powered by the
        # host's USB port starts with it: nothing is streamed into a pty nobody has opened yet.
        self._awaiting_host = bool(wait_for_host)
        # What RESET restores: the configuration the board booted with.
        self._boot_fs = (hello.acc_fs_g, hello.gyro_fs_dps)
        self._boot_odr = float(hello.odr_hz)
        self._binary = False
        self._streaming = True
        self._rng = np.random.default_rng(fault_seed)

        # Fault state (changed only by the board thread, through _actions).
        self._corruption_rate = 0.0
        self._garble = False  # forced wrong-baud emulation
        self._stall_until: float | None = None
        self._stall_mid_line = False
        self._t_offset_us = 0
        self._seq_origin = 0  # RESET: seq and t_us restart, so subtract their values at the reset
        self._t_origin_us = 0
        self._rebase_next = False

        self._master: int | None = None
        self._slave: int | None = None
        self._slave_path: str | None = None
        self._host_buf = bytearray()
        self._actions: queue.Queue[tuple[Callable[[], None], threading.Event]] = queue.Queue()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._steps_done = 0  # simulation steps run so far
        self._wall0 = 0.0
        self._host_baud_ok = True

    # -- lifecycle ---------------------------------------------------------------------------------

    @property
    def slave_path(self) -> str:
        """The pty's own path (/dev/pts/N); changes at every replug."""
        if self._slave_path is None:
            raise RuntimeError("virtual board is not plugged in (start() it, or replug())")
        return self._slave_path

    @property
    def port_path(self) -> str:
        """What a host should open: the stable link path if one was asked for, else the pty."""
        return self.link_path if self.link_path is not None else self.slave_path

    @property
    def started_at(self) -> float:
        """The monotonic time board time 0 is paced from (step k is due at started_at + k x
        sim_step_s / speed): `start()`, or with `wait_for_host` the host's first bytes."""
        return self._wall0

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def start(self) -> VirtualBoard:
        if self._thread is not None:
            raise RuntimeError("virtual board already started")
        self._plug()
        self._wall0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name=f"virtual-board {self.board_id}", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread (bounded) and unplug; idempotent."""
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.warning("virtual board %s: thread did not stop within %.1f s", self.board_id, timeout)
        self._unplug()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> VirtualBoard:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- faults (callable from any thread; applied by the board thread before they return) ---------

    def unplug(self) -> None:
        """The cable is pulled: the pty closes and the link symlink disappears. Simulated time goes on."""
        self._do(self._unplug)

    def replug(self, *, reset: bool = False) -> None:
        """A new pty at the same link path; `reset=True` also reboots the board (seq, t_us restart)."""

        def act() -> None:
            self._unplug()
            if reset:
                self._reboot()
            self._plug()
            self._send_hello()

        self._do(act)

    def stall(self, seconds: float, *, mid_line: bool = True) -> None:
        """Go silent for `seconds` of wall time, after half of the next line when `mid_line`.

        The simulation keeps running; its samples during the stall are lost on the board (the host
        sees a sequence gap), like firmware that hung and came back.
        """

        def act() -> None:
            self._stall_until = time.monotonic() + seconds
            self._stall_mid_line = mid_line

        self._do(act)

    def corrupt(self, rate: float) -> None:
        """Flip bits in each written byte with probability `rate` (0 turns corruption off)."""
        if not 0.0 <= rate <= 1.0:
            raise ValueError(f"virtual board: corruption rate must be in [0, 1], not {rate}")
        self._do(lambda: setattr(self, "_corruption_rate", float(rate)))

    def garbage(self, n_bytes: int) -> None:
        """Write a burst of `n_bytes` random bytes now (line noise, a bootloader banner...)."""

        def act() -> None:
            burst = self._rng.integers(0, 256, n_bytes, dtype=np.uint8).tobytes()
            self.stats.garbage_bytes += len(burst)
            self._write(burst, mutable=False)

        self._do(act)

    def wrong_baud(self, on: bool = True) -> None:
        """Garble the stream as a host at the wrong baud would see it.

        Independently of this switch the board garbles by itself when the host configured the pty
        at a baud other than the board's (read back from the slave's termios).
        """
        self._do(lambda: setattr(self, "_garble", bool(on)))

    def jump_t_us(self, delta_us: int) -> None:
        """Shift the board clock of every later sample by `delta_us` (negative goes back in time)."""

        def act() -> None:
            self._t_offset_us += int(delta_us)

        self._do(act)

    def reset(self) -> None:
        """Reboot as after `$CMD,RESET`: defaults restored, seq and t_us restart, `$HELLO` sent."""

        def act() -> None:
            self._reboot()
            self._send_hello()

        self._do(act)

    def _do(self, action: Callable[[], None]) -> None:
        if self._thread is None or not self._thread.is_alive():
            action()
            return
        done = threading.Event()
        self._actions.put((action, done))
        self._wake()
        if not done.wait(ACTION_TIMEOUT_S):
            raise TimeoutError(f"virtual board {self.board_id}: board thread did not apply the action")

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    # -- the pty -------------------------------------------------------------------------------------

    def _plug(self) -> None:
        master, slave = os.openpty()
        # Raw at once: until pyserial configures the slave, the line discipline must neither echo host
        # bytes back nor translate CR/LF in either direction.
        tty.setraw(slave, termios.TCSANOW)
        attrs = termios.tcgetattr(slave)
        attrs[4] = attrs[5] = _termios_speed(self.baud)
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        fcntl.fcntl(master, fcntl.F_SETFD, fcntl.FD_CLOEXEC)
        fcntl.fcntl(slave, fcntl.F_SETFD, fcntl.FD_CLOEXEC)
        self._master, self._slave = master, slave
        self._slave_path = os.ttyname(slave)
        self._host_buf.clear()
        self._host_baud_ok = True
        if self.link_path is not None:
            if os.path.lexists(self.link_path) and not os.path.islink(self.link_path):
                # Never replace a real file or device someone named by mistake.
                self._unplug()
                raise FileExistsError(f"virtual board: {self.link_path} exists and is not a symlink")
            # Atomic replace, so a host polling the path never sees a half-made link.
            tmp = f"{self.link_path}.{os.getpid()}.tmp"
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            os.symlink(self._slave_path, tmp)
            os.replace(tmp, self.link_path)
        self.stats.plugs += 1
        log.info("virtual board %s: plugged in at %s", self.board_id, self.port_path)

    def _unplug(self) -> None:
        if self.link_path is not None and self._master is not None:
            with contextlib.suppress(OSError):
                if os.readlink(self.link_path) == self._slave_path:  # only our own link
                    os.unlink(self.link_path)
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.stats.bytes_discarded += sum(len(b) for _, b in self._fifo)  # the cable took them
        self._fifo.clear()
        if self._master is not None:
            log.info("virtual board %s: unplugged", self.board_id)
        self._master = self._slave = None

    # -- the board thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        if not self._awaiting_host:
            self._send_hello()  # firmware says hello at boot
        try:
            while not self._stop.is_set():
                self._apply_actions()
                if not self._awaiting_host:
                    self._stream_due()
                self._wait_and_listen(self.tick_s)
        except Exception:  # a broken simulation must not leave a half-alive board behind
            log.exception("virtual board %s: stopped by an error", self.board_id)
            self._unplug()

    def _apply_actions(self) -> None:
        while True:
            try:
                action, done = self._actions.get_nowait()
            except queue.Empty:
                return
            try:
                action()
            finally:
                done.set()

    def _wait_and_listen(self, timeout: float) -> None:
        fds = [self._wake_r] + ([self._master] if self._master is not None else [])
        try:
            ready, _, _ = select.select(fds, [], [], timeout)
        except (OSError, ValueError):
            return
        if self._wake_r in ready:
            with contextlib.suppress(BlockingIOError):
                os.read(self._wake_r, 4096)
        if self._master is not None and self._master in ready:
            try:
                data = os.read(self._master, 4096)
            except BlockingIOError:
                return
            except OSError as exc:
                if exc.errno != errno.EIO:  # EIO: no host has the port open; nothing to read
                    raise
                return
            self._host_bytes(data)

    def _stream_due(self) -> None:
        now = time.monotonic()
        self._flush()
        due = int((now - self._wall0) * self.speed / self.sim_step_s)
        if due <= self._steps_done:
            return
        # When the oldest step of this batch fell due: how far this thread ran behind its schedule.
        late = now - (self._wall0 + (self._steps_done + 1) * self.sim_step_s / self.speed)
        self.stats.late_max_s = max(self.stats.late_max_s, late)
        spans = [self.simulation.run(self.sim_step_s) for _ in range(due - self._steps_done)]
        samples = [s for span in spans for s in span.samples]
        self._steps_done = due
        stalled = self._stall_until is not None and now < self._stall_until
        if self._stall_until is not None and not stalled:
            self._stall_until = None
        for raw in samples:
            if self._rebase_next:
                self._seq_origin, self._t_origin_us, self._rebase_next = raw.seq, raw.t_us, False
            s = self._board_view(raw)
            if not self._streaming or self._master is None:
                self.stats.samples_unsent += 1
                continue
            if self._stall_mid_line:
                # Stop mid-line: half of the first line of the stall, then silence until it ends.
                line = self._encode(s)
                self._write(line[: max(1, len(line) // 2)])
                self._stall_mid_line = False
                self.stats.samples_unsent += 1
                continue
            if stalled:
                self.stats.samples_unsent += 1
                continue
            if not self._write(self._encode(s)):
                self.stats.samples_dropped += 1
            self.stats.samples_sent += 1
        if self.on_batch is not None:
            self.on_batch(now, spans)

    def _board_view(self, raw: Sample) -> Sample:
        """The sample as this board reports it: its clock since the last reset plus any injected jump.
        (The simulation already quantises and saturates at the configured full scales.)"""
        if not (self._seq_origin or self._t_origin_us or self._t_offset_us):
            return raw
        return raw._replace(
            seq=(raw.seq - self._seq_origin) & 0xFFFF,
            t_us=(raw.t_us - self._t_origin_us + self._t_offset_us) & 0xFFFFFFFF,
        )

    def _encode(self, s: Sample) -> bytes:
        if self._binary:
            acc_fs, gyro_fs = self.simulation.full_scale
            return encode_sample_frame(s, acc_fs, gyro_fs)
        return encode_sample(s)

    def _hello(self) -> Hello:
        return self.simulation.hello._replace(board_id=self.board_id)

    def _send_hello(self) -> None:
        self._write(encode_hello(self._hello()))

    def _reboot(self) -> None:
        if tuple(self.simulation.full_scale) != self._boot_fs:
            self.simulation.set_full_scale(*self._boot_fs)
        if float(self.simulation.odr_hz) != self._boot_odr:
            self.simulation.set_odr(self._boot_odr)
        self._binary = False
        self._streaming = True
        self._t_offset_us = 0
        self._rebase_next = True  # the next sample the simulation makes is seq 0, t_us 0 on the wire

    # -- writing -------------------------------------------------------------------------------------

    def _write(self, data: bytes, *, mutable: bool = True) -> bool:
        """Write `data` whole, or queue it (with `backlog_s`); False when it was discarded, in part
        or whole (a sentence cut short is lost as surely as a dropped one)."""
        if self._master is None:
            self.stats.bytes_discarded += len(data)
            return False
        if mutable:
            data = self._mangle(data)
        if self.backlog_s > 0:
            now = time.monotonic()
            if self._fifo and now - self._fifo[0][0] > self.backlog_s:
                self.stats.bytes_discarded += len(data)  # full: the host left it waiting too long
                return False
            self._fifo.append((now, data))
            self._flush()
            return True
        return self._put(data) == len(data)

    def _flush(self) -> None:
        """Move the backlog into the pty as far as the host has made room (whole or cut, in order)."""
        while self._fifo and self._master is not None:
            queued, data = self._fifo[0]
            n = self._put(data, count_rest=False)
            if n < len(data):
                self._fifo[0] = (queued, data[n:])
                return
            self._fifo.popleft()

    def _put(self, data: bytes, *, count_rest: bool = True) -> int:
        """os.write into the pty master; the bytes it took (the rest is counted as discarded unless
        the caller keeps it)."""
        assert self._master is not None
        try:
            n = os.write(self._master, data)
        except BlockingIOError:
            n = 0  # the host is not reading: a CDC board's TX buffer overflows the same way
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            n = 0
        self.stats.bytes_sent += n
        if count_rest:
            self.stats.bytes_discarded += len(data) - n
        if n and self.on_wire is not None:
            self.on_wire(data[:n])
        return n

    def _mangle(self, data: bytes) -> bytes:
        self._check_host_baud()
        if self._garble or not self._host_baud_ok:
            # A UART sampling at the wrong rate: bytes come out as unrelated values, some not at all.
            keep = self._rng.random(len(data)) >= 0.3
            return self._rng.integers(0, 256, int(keep.sum()), dtype=np.uint8).tobytes()
        if self._corruption_rate > 0:
            arr = np.frombuffer(data, dtype=np.uint8).copy()
            hit = self._rng.random(arr.size) < self._corruption_rate
            n = int(hit.sum())
            if n:
                arr[hit] ^= self._rng.integers(1, 256, n, dtype=np.uint8)
                self.stats.corrupted_bytes += n
            return arr.tobytes()
        return data

    def _check_host_baud(self) -> None:
        """Emulate a baud mismatch: compare the speed the host set on the slave with the board's.

        Checked before every write (one tcgetattr), so not a byte escapes a host that just opened
        the port at the wrong speed."""
        if self._slave is None:
            return
        try:
            attrs = termios.tcgetattr(self._slave)
        except termios.error:
            return
        self._host_baud_ok = attrs[5] == _termios_speed(self.baud)

    # -- host commands ---------------------------------------------------------------------------------

    def _host_bytes(self, data: bytes) -> None:
        if self._awaiting_host:
            self._awaiting_host = False
            self._wall0 = time.monotonic()  # boot now: board time 0
            self._send_hello()
        self._host_buf.extend(data)
        while True:
            end = self._host_buf.find(b"\n")
            if end < 0:
                if len(self._host_buf) > MAX_COMMAND_LINE:
                    self._host_buf.clear()
                    self.stats.bad_commands += 1
                return
            line = bytes(self._host_buf[: end + 1])
            del self._host_buf[: end + 1]
            if line.strip():
                self._command(line)

    def _command(self, line: bytes) -> None:
        self.stats.commands += 1
        cmd = parse_command(line)
        if cmd is None:  # not a command sentence, or a bad checksum: a board stays silent
            self.stats.bad_commands += 1
        elif isinstance(cmd, Rejected):
            self.stats.bad_commands += 1
            self._write(cmd.nak())
        else:
            self._answer(cmd)

    def _answer(self, cmd: Command) -> None:
        """Apply a valid command and answer it as the firmware does (docs/architecture.md, host commands)."""
        name = cmd.name
        if name is CommandName.HELLO:
            self._send_hello()
            return
        if name is CommandName.RESET:
            self._write(ack(cmd))
            self._reboot()
            self._send_hello()
            return
        if name is CommandName.ODR:
            self.simulation.set_odr(float(cmd.odr_hz))
        elif name is CommandName.FS:
            self.simulation.set_full_scale(float(cmd.acc_fs_g), float(cmd.gyro_fs_dps))
        elif name is CommandName.FMT:
            self._binary = cmd.framing is Framing.BIN
        elif name is CommandName.STREAM:
            self._streaming = cmd.stream_on
        self._write(ack(cmd))
        if name in (CommandName.ODR, CommandName.FS, CommandName.FMT):
            self._send_hello()  # so a reader always knows the rate and the full scales


def _termios_speed(baud: int) -> int:
    try:
        return int(getattr(termios, f"B{baud}"))
    except AttributeError:
        raise ValueError(f"virtual board: {baud} baud has no termios constant") from None
