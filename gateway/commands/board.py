"""`board SCENARIO`: a virtual board on a pty, streaming a simulated scenario (docs/cli.md, "board")."""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import IO

import numpy as np

from sensors.protocol.commands import ODR_HZ
from sensors.sim import SimChunk, Simulation, scenarios
from sensors.virtual_board import VirtualBoard

TRUTH_SCHEMA = "doorwatch.board-truth/1"

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "board",
        help="run a virtual board on a pty (prints the port path)",
        description=(
            "Stream a simulated scenario through a pty that any serial program opens like a real "
            "board; answers the host commands. Prints the port path, then runs until Ctrl-C."
        ),
    )
    p.add_argument("scenario", help="scenario name (`python -m gateway sim list` shows them)")
    p.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
    p.add_argument("--odr", type=float, metavar="HZ", help=f"boot output data rate, one of {_odrs()}")
    p.add_argument("--link", metavar="PATH",
                   help="also offer the port at this stable path (a symlink, like /dev/serial/by-id/...)")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="x real time (default 1)")
    p.add_argument("--board-id", default=None, help="board id in HELLO (default: SIM<seed>)")
    p.add_argument("--backlog-s", type=float, default=0.0, metavar="S",
                   help="keep output the host has not read for up to S wall seconds before dropping "
                        "it (default 0: only what the pty buffers, like a CDC board)")
    p.add_argument("--wait-for-host", action="store_true",
                   help="boot (board time 0, $HELLO) when the host first writes to the port, not at once")
    p.add_argument("--truth", type=Path, metavar="PATH",
                   help="write the simulator's truth of every streamed sample here, as JSON lines")
    p.set_defaults(func=run)


def _odrs() -> str:
    return ", ".join(f"{hz:g}" for hz in ODR_HZ)


def run(args: argparse.Namespace) -> int:
    library = scenarios()
    if args.scenario not in library:
        known = ", ".join(sorted(library))
        print(f"board: unknown scenario {args.scenario!r}; known: {known}", file=sys.stderr)
        return 2
    if args.odr is not None and args.odr not in ODR_HZ:
        print(f"board: --odr {args.odr:g} is not an LSM6DS3 rate ({_odrs()})", file=sys.stderr)
        return 2
    if not args.speed > 0:
        print(f"board: --speed must be positive, not {args.speed:g}", file=sys.stderr)
        return 2
    if args.seed < 0:
        print(f"board: --seed must be >= 0, not {args.seed}", file=sys.stderr)
        return 2
    if not (math.isfinite(args.backlog_s) and args.backlog_s >= 0):
        print(f"board: --backlog-s must be a finite number >= 0, not {args.backlog_s:g}", file=sys.stderr)
        return 2
    simulation = Simulation(library[args.scenario], seed=args.seed, odr_hz=args.odr)
    truth: TruthWriter | None = None
    if args.truth is not None:
        try:
            truth = TruthWriter(args.truth.open("w", encoding="utf-8"), simulation.header())
        except OSError as exc:
            print(f"board: cannot write the truth file {args.truth}: {exc}", file=sys.stderr)
            return 1
    board = VirtualBoard(
        simulation,
        link_path=args.link,
        speed=args.speed,
        board_id=args.board_id,
        backlog_s=args.backlog_s,
        wait_for_host=args.wait_for_host,
        on_batch=None if truth is None else lambda due, spans: truth.batch(board, due, spans),
    )
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        board.start()
    except OSError as exc:
        where = f" at {args.link}" if args.link else ""
        print(f"board: cannot create the port{where}: {exc}", file=sys.stderr)
        return 1
    try:
        print(board.port_path, flush=True)
        log.info("board %s: scenario %s, seed %d, %g Hz, %g x real time on %s (pty %s)",
                 board.board_id, args.scenario, args.seed, simulation.odr_hz, args.speed,
                 board.port_path, board.slave_path)
        stop.wait()
    finally:
        board.stop()
        if truth is not None:
            truth.close()
    return 0


class TruthWriter:
    """The `--truth` file (docs/cli.md, "board"): a header line, then one line per batch of
    simulation steps the board thread streamed, written by that thread after the batch's sentences
    went out. Flushed per line, so a reader tailing the file is never more than a batch behind."""

    def __init__(self, out: IO[str], sim_header: dict[str, object]) -> None:
        self.out = out
        self.sim_header = sim_header
        self.failed: OSError | None = None
        self._headed = False
        self._steps = 0  # simulation steps streamed so far

    def batch(self, board: VirtualBoard, due: float, spans: Sequence[SimChunk]) -> None:
        if not self._headed:  # here, on the board's thread: no batch can come before it
            self._headed = True
            self._line({"schema": TRUTH_SCHEMA, "sim": self.sim_header, "speed": board.speed,
                        "sim_step_s": board.sim_step_s, "backlog_s": board.backlog_s,
                        "pty": board.slave_path if board.plugged else None,
                        "wall0": round(board.started_at, 6),
                        "clock": "CLOCK_MONOTONIC", "unix_time": round(time.time(), 3)})
        # Step k is due at started_at + k x sim_step_s / speed: how late the batch's oldest step is.
        late = due - (board.started_at + (self._steps + 1) * board.sim_step_s / board.speed)
        self._steps += len(spans)
        st = board.stats
        self._line({
            "wall": round(due, 6), "late_s": round(late, 4), "steps": self._steps,
            "t_us": [int(t) for span in spans for t in span.t_us],
            "angle_deg": np.round(np.concatenate([span.angle_deg for span in spans]), 4).tolist(),
            "closings": [{"t_impact_us": c["t_impact_us"], "outcome": c["outcome"]}
                         for span in spans for c in span.events.get("closings", [])],
            "sent": st.samples_sent, "dropped": st.samples_dropped, "unsent": st.samples_unsent,
        })

    def _line(self, record: dict[str, object]) -> None:
        if self.failed is not None:
            return
        try:
            self.out.write(json.dumps(record, separators=(",", ":")) + "\n")
            self.out.flush()
        except OSError as exc:  # a full disk stops the truth, not the board
            self.failed = exc
            log.error("board: truth file no longer written: %s", exc)

    def close(self) -> None:
        try:
            self.out.close()
        except OSError as exc:
            log.error("board: truth file not closed cleanly: %s", exc)
