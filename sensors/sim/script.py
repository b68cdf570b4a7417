"""What happens to a leaf, as a script of actions, and the driver that turns it into physics input.

A scenario's script is a generator of actions; it may be endless (office day). The driver turns
each action into `Drive`s for `LeafDynamics`, one piece at a time, looking at the leaf's actual
state in between (a person reacts to where the leaf is, not to where a plan said it would be),
and records the ground-truth events (closings, knocks, pulls, tamper) as they happen.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from sensors.sim.dynamics import ContactEvent, Drive, LeafDynamics
from sensors.sim.params import LeafParams
from sensors.sim.people import Person, draw_peak_dps, duration_for_peak, min_jerk

PIECE_S = 2.0  # long holds and rests are fed in pieces so memory stays flat


@dataclass(frozen=True, slots=True)
class Rest:
    seconds: float


@dataclass(frozen=True, slots=True)
class Open:
    """Open to `target_deg` (unlatching first if closed), hold, optionally let go."""

    target_deg: float
    speed: str = "moderate"
    hold_s: float = 0.0
    release: bool = True
    catch_pause_s: float = 1.0  # window: time to lift the restrictor catch


@dataclass(frozen=True, slots=True)
class Fling:
    """Swing the leaf toward `target_deg` and let go halfway, at full speed: it coasts freely."""

    target_deg: float
    speed: str = "fast"


@dataclass(frozen=True, slots=True)
class Close:
    """Close: 'closer' lets the closer do it from where the leaf is; 'push' closes by hand."""

    how: Literal["closer", "push"] = "closer"
    speed: str = "moderate"
    settle_max_s: float = 40.0


@dataclass(frozen=True, slots=True)
class Knock:
    kind: Literal["knock", "kick"] = "knock"
    count: int = 3
    interval_s: float = 0.25


@dataclass(frozen=True, slots=True)
class Pull:
    """Pull (+1) or push (-1) the handle of a latched leaf without turning it."""

    direction: int = 1
    seconds: float = 1.0


@dataclass(frozen=True, slots=True)
class Tamper:
    """The board is torn off the leaf."""


@dataclass(frozen=True, slots=True)
class Air:
    """Pressure difference across the leaf (HVAC, stack effect), Pa; positive pushes it open."""

    pascal: float


Action = Rest | Open | Fling | Close | Knock | Pull | Tamper | Air


@dataclass
class ScriptContext:
    rng: np.random.Generator
    leaf: LeafParams
    time_s: Callable[[], float]
    theta_deg: Callable[[], float]


Script = Callable[[ScriptContext], Iterator[Action]]


@dataclass
class Driver:
    dyn: LeafDynamics
    rng: np.random.Generator
    actions: Iterator[Action]
    closings: list[dict[str, Any]] = field(default_factory=list)
    knocks: list[dict[str, Any]] = field(default_factory=list)
    pulls: list[dict[str, Any]] = field(default_factory=list)
    movements: list[dict[str, Any]] = field(default_factory=list)
    tamper_step: int | None = None
    done: bool = False

    def __post_init__(self) -> None:
        self._pieces: Iterator[Drive] | None = None
        self._hand_on: Person | None = None  # a person still holding the handle from the last action
        self._bias = 0.0  # extra torque the current person learnt to add (N·m)

    def _person(self) -> tuple[Person, bool]:
        """(person, ramp in): whoever still holds the handle, else someone new reaching for it."""
        if self._hand_on is not None:
            person, self._hand_on = self._hand_on, None
            return person, False
        self._bias = 0.0
        return Person.draw(self.rng), True

    @property
    def dt(self) -> float:
        return self.dyn.dt

    def steps(self, seconds: float) -> int:
        return max(1, round(seconds / self.dt))

    def next_drive(self) -> Drive | None:
        """The next piece of input, or None when the script has ended."""
        while True:
            if self._pieces is not None:
                piece = next(self._pieces, None)
                if piece is not None:
                    return piece
                self._pieces = None
            if self.done:
                return None
            action = next(self.actions, None)
            if action is None:
                self.done = True
                return None
            self._pieces = self._expand(action)

    # -- actions -> drives -----------------------------------------------------------------------

    def _expand(self, a: Action) -> Iterator[Drive]:
        if isinstance(a, Rest):
            return self._passive(a.seconds)
        if isinstance(a, Open):
            return self._open(a)
        if isinstance(a, Close):
            return self._close(a)
        if isinstance(a, Fling):
            return self._fling(a)
        if isinstance(a, Knock):
            return self._knock(a)
        if isinstance(a, Pull):
            return self._pull(a)
        if isinstance(a, Tamper):
            return self._tamper()
        if isinstance(a, Air):
            return self._air(a)
        raise TypeError(f"unknown action {a!r}")

    def _passive(self, seconds: float) -> Iterator[Drive]:
        left = self.steps(seconds)
        while left > 0:
            n = min(left, self.steps(PIECE_S))
            left -= n
            yield Drive(n)

    def _air(self, a: Air) -> Iterator[Drive]:
        leaf = self.dyn.leaf
        height = 2.05 if leaf.kind == "door" else leaf.width_m * 1.2
        self.dyn.air_torque = a.pascal * leaf.width_m * height * leaf.com_m
        return iter(())

    def _tamper(self) -> Iterator[Drive]:
        self.tamper_step = self.dyn.step_index
        return iter(())

    def _hand(
        self,
        person: Person,
        n: int,
        ref: np.ndarray,
        vel: np.ndarray,
        ramp_in: bool,
        ramp_out: bool,
        direction: float = 0.0,
    ) -> Drive:
        """A person holding the handle over `n` steps following (ref, vel), moving in `direction`."""
        dyn, leaf = self.dyn, self.dyn.leaf
        kp, kd = person.gains(leaf.radius_m, leaf.inertia)
        # Anticipate the static load along the path (closer, gravity, and the hinge friction felt
        # while moving): shift the equilibrium point so the hand supplies it.
        probe = ref[:: max(1, n // 50)]
        drag = -direction * leaf.hinge_friction_nm
        load = np.array([dyn._passive(float(x), 0.0) + drag for x in probe])
        load = np.interp(np.arange(n), np.arange(n)[:: max(1, n // 50)][: len(load)], load)
        eq = ref - person.anticipation * load / kp + self._bias / kp
        env = np.ones(n)
        ramp = min(n, self.steps(0.12))
        if ramp_in:
            env[:ramp] = np.linspace(0.0, 1.0, ramp)
        if ramp_out:
            env[-ramp:] = np.minimum(env[-ramp:], np.linspace(1.0, 0.0, ramp))
        t = (dyn.step_index + np.arange(n)) * self.dt
        tremor = person.tremor_n * leaf.radius_m * np.sin(2 * math.pi * person.tremor_hz * t) * env
        return Drive(
            n,
            eq.tolist(),
            vel.tolist(),
            (kp * env).tolist(),
            (kd * env).tolist(),
            person.strength_n * leaf.radius_m,
            tremor.tolist(),
        )

    def _move(
        self, person: Person, target: float, peak: float, *, ramp_in: bool, correct: bool = True
    ) -> Iterator[Drive]:
        th0 = self.dyn.theta
        duration = duration_for_peak(target - th0, peak)
        n = self.steps(duration + 0.25)  # the hand settles a little after the path ends
        t = (np.arange(n) + 1) * self.dt
        ref, vel = min_jerk(th0, target, duration, t)
        self.movements.append(
            {"step": self.dyn.step_index, "from_rad": th0, "to_rad": target, "peak_dps": math.degrees(peak)}
        )
        yield self._hand(person, n, ref, vel, ramp_in, False, math.copysign(1.0, target - th0))
        # Seeing the leaf fall short (a heavy sash, a stiff closer), people push on until it is there.
        kp, _ = person.gains(self.dyn.leaf.radius_m, self.dyn.leaf.inertia)
        for _ in range(6 if correct else 0):
            err = target - self.dyn.theta
            if abs(err) < math.radians(1.5) or target < 0.0:
                break
            m = self.steps(float(self.rng.uniform(0.3, 0.6)))
            if abs(self.dyn.omega) < math.radians(3.0):  # judged once the leaf has come to a stop
                self._bias += 0.8 * kp * err
            yield self._hand(
                person, m, np.full(m, target), np.zeros(m), False, False, math.copysign(1.0, err)
            )

    def _hold(self, person: Person, target: float, seconds: float, release: bool) -> Iterator[Drive]:
        left = self.steps(seconds) if seconds > 0 else 0
        while left > 0:
            n = min(left, self.steps(PIECE_S))
            left -= n
            yield self._hand(person, n, np.full(n, target), np.zeros(n), False, release and left == 0)
        if release and seconds <= 0:
            n = self.steps(0.12)
            yield self._hand(person, n, np.full(n, target), np.zeros(n), False, True)

    def _open(self, a: Open) -> Iterator[Drive]:
        dyn, leaf, rng = self.dyn, self.dyn.leaf, self.rng
        person, first = self._person()
        peak = math.radians(draw_peak_dps(rng, a.speed))
        target = math.radians(a.target_deg)
        target = min(target, leaf.max_open_rad - math.radians(2.0))
        if dyn.latched:
            dyn.retracted = True  # the handle is turned: the bolt draws in
            dyn.latched = False
            yield Drive(self.steps(float(rng.uniform(0.2, 0.5))))
        if leaf.lock_rad is not None and dyn.theta < leaf.lock_rad < target and not dyn.lock_held_open:
            # Thesis §5.4: the restrictor stops the sash at ~15 deg until it is released.
            yield from self._move(
                person, leaf.lock_rad + math.radians(3.0), peak, ramp_in=first, correct=False
            )
            yield self._hand(
                person,
                self.steps(a.catch_pause_s),
                np.full(self.steps(a.catch_pause_s), leaf.lock_rad + math.radians(3.0)),
                np.zeros(self.steps(a.catch_pause_s)),
                False,
                False,
            )
            dyn.lock_held_open = True
            first = False
        yield from self._move(person, target, peak, ramp_in=first)
        if dyn.theta > leaf.latch.contact_rad:
            dyn.retracted = False  # handle let go: the bolt springs out again
        yield from self._hold(person, target, a.hold_s, a.release)
        if not a.release:
            self._hand_on = person

    def _fling(self, a: Fling) -> Iterator[Drive]:
        dyn, rng = self.dyn, self.rng
        person = Person.draw(rng)
        if dyn.latched:
            dyn.retracted, dyn.latched = True, False
            yield Drive(self.steps(float(rng.uniform(0.2, 0.5))))
        peak = math.radians(draw_peak_dps(rng, a.speed))
        th0, target = dyn.theta, math.radians(a.target_deg)
        duration = duration_for_peak(target - th0, peak)
        n = self.steps(duration / 2)  # let go at the middle of the path, at peak speed
        t = (np.arange(n) + 1) * self.dt
        ref, vel = min_jerk(th0, target, duration, t)
        self.movements.append(
            {
                "step": dyn.step_index,
                "from_rad": th0,
                "to_rad": target,
                "peak_dps": math.degrees(peak),
                "fling": True,
            }
        )
        drive = self._hand(person, n, ref, vel, True, False)
        ramp = min(n, self.steps(0.05))
        for j in range(ramp):
            f = 1.0 - (j + 1) / ramp
            i = n - ramp + j
            drive.kp[i] *= f  # type: ignore[index]
            drive.kd[i] *= f  # type: ignore[index]
        yield drive
        dyn.retracted = False

    def _close(self, a: Close) -> Iterator[Drive]:
        dyn, leaf, rng = self.dyn, self.dyn.leaf, self.rng
        start = dyn.step_index
        from_rad = dyn.theta
        if a.how == "push" or leaf.closer is None:
            person, ramp_in = self._person()
            peak = math.radians(draw_peak_dps(rng, a.speed))
            push_to = -math.radians(float(rng.uniform(3.0, 6.0)))
            yield from self._move(person, push_to, peak, ramp_in=ramp_in)
        elif self._hand_on is not None:  # whoever held it lets go; the closer takes over
            person, _ = self._person()
            yield from self._hold(person, dyn.theta, 0.0, True)
            press = self.steps(float(rng.uniform(0.3, 0.6)))
            yield self._hand(person, press, np.full(press, push_to), np.zeros(press), False, False)
            if leaf.kind == "window" and dyn.theta <= leaf.latch.snap_rad:
                dyn.latched = True  # the handle is turned while the sash is pressed shut
            yield from self._hold(person, push_to, 0.0, True)
        settle = self.steps(1.0)
        deadline = dyn.step_index + self.steps(a.settle_max_s)
        # The first touch is read as soon as it happened: the contacts kept are bounded, and a leaf
        # rattled on its seals while it settles fills them within seconds (the impact of a push
        # closing was reported at the end of a 20 s settle, 20 s after the leaf hit the frame).
        touch = self._first_touch(start)
        while dyn.step_index < deadline:
            yield Drive(self.steps(0.25))
            touch = touch or self._first_touch(start)
            last_change = dyn.stuck_changes[-1][0]
            if dyn.stuck and dyn.step_index - last_change >= settle:
                break
        if touch is not None:
            first_touch, speed = touch.step, abs(touch.omega)
        else:  # stalled short without touching anything (weak closer)
            first_touch, speed = dyn.stuck_changes[-1][0], 0.0
        self.closings.append(
            {
                "start_step": start,
                "impact_step": first_touch,
                "outcome": "latched" if dyn.latched else "ajar",
                "from_deg": math.degrees(from_rad),
                "rest_angle_deg": math.degrees(dyn.theta),
                "speed_dps": math.degrees(speed),
                "how": a.how if leaf.closer is not None else "push",
            }
        )

    def _first_touch(self, since: int) -> ContactEvent | None:
        return next((c for c in self.dyn.contacts
                     if c.step >= since and c.name in ("frame", "strike", "lip", "bolt")), None)

    def _knock(self, a: Knock) -> Iterator[Drive]:
        dyn, leaf, rng = self.dyn, self.dyn.leaf, self.rng
        n = self.steps(a.count * a.interval_s + 0.5)
        torque = np.zeros(n)
        modal = np.zeros(n)
        side = float(rng.choice((-1.0, 1.0)))  # which face is hit
        for k in range(a.count):
            if a.kind == "knock":
                peak, dur = float(rng.uniform(80.0, 300.0)), float(rng.uniform(0.002, 0.005))
            else:
                peak, dur = float(rng.uniform(400.0, 1500.0)), float(rng.uniform(0.006, 0.015))
            t0 = k * a.interval_s * float(rng.uniform(0.85, 1.15)) + 0.05
            i0 = int(t0 / self.dt)
            m = max(2, round(dur / self.dt))
            pulse = peak * np.sin(np.pi * (np.arange(m) + 0.5) / m)
            arm = leaf.width_m * float(rng.uniform(0.3, 0.9))
            torque[i0 : i0 + m] += side * pulse[: n - i0] * arm
            modal[i0 : i0 + m] += pulse[: n - i0] * leaf.knock_participation
            self.knocks.append(
                {
                    "step": dyn.step_index + i0,
                    "kind": a.kind,
                    "force_n": peak,
                    "duration_s": dur,
                    "direction": "open" if side > 0 else "close",
                }
            )
        yield Drive(n, torque_ext=torque.tolist(), modal_ext=modal.tolist())

    def _pull(self, a: Pull) -> Iterator[Drive]:
        dyn, rng = self.dyn, self.rng
        person = Person.draw(rng)
        n = self.steps(a.seconds)
        target = dyn.theta + a.direction * math.radians(6.0)
        self.pulls.append(
            {"step": dyn.step_index, "steps": n, "direction": "pull" if a.direction > 0 else "push"}
        )
        ref = np.full(n, target)
        drive = self._hand(person, n, ref, np.zeros(n), True, True)
        drive.theta_ref = [target] * n  # pulling against the bolt: no anticipation of a load
        yield drive
