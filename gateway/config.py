"""The site config: one TOML file describing the building's doors and the Zenoh side (docs/config.md).

`load_config(path)` parses and validates the whole file before anything starts; every problem is a
`ConfigError("<file>: <key>: <problem>")` so an installer can fix it without reading code. Unknown keys
are errors: a misspelt `held_opn_s` must not silently leave a door on its default.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal
from urllib.parse import parse_qsl

from sensors.mounting import AxisMap, AxisMapError
from sensors.protocol.commands import ODR_HZ

_ID = re.compile(r"[a-z0-9_-]+")
_ZENOH_MODES = ("router", "peer", "client")
# Zenoh link protocols with a host:port address; others (unixsock-stream, serial, ...) are passed as is.
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_OTHER_PROTOCOLS = ("unixsock-stream", "unixpipe", "serial", "vsock")
_SIM_PREFIX = "sim:"
_SIM_OPTIONS = ("seed", "speed")
_IDENTITY_AXES = AxisMap()  # leaf frame = board frame; AxisMap is frozen, so one shared default
_MAX_RADIUS_M = 3.0  # no door or window leaf is wider; a larger value is a unit mistake (mm, cm)
_MAX_DOORS_PER_WORKER = 256  # one process's loop and GIL: more is a typo, not a plan (docs/config.md)


class ConfigError(ValueError):
    """A site config that cannot be used; the message names the file, the key and the problem."""

    def __init__(self, file: str, key: str, problem: str) -> None:
        super().__init__(f"{file}: {key}: {problem}")
        self.file, self.key, self.problem = file, key, problem


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    mode: Literal["router", "peer", "client"] = "router"  # the daemon's own session
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)  # default: an embedded router on loopback
    connect: tuple[str, ...] = ()

    def worker_endpoints(self) -> tuple[str, ...]:
        """Where a worker's client session connects: the embedded router's listeners, or the
        configured routers when the daemon joins an existing Zenoh network."""
        if self.mode == "router":
            return tuple(_reachable(e) for e in self.listen)
        return self.connect


@dataclass(frozen=True, slots=True)
class AlarmThresholds:
    impact_min_g: float | None = None  # None: derived from the board's calibrated noise (events helper)
    fault_checksum_rate: float = 0.01  # fraction of lines with bad checksum over a minute
    closer_slow_sigma: float = 4.0  # closing time this many of the door's own SDs off its normal
    offline_after_s: float = 1.0  # no valid sample for this long -> sensor_offline


@dataclass(frozen=True, slots=True)
class SimPort:
    """A `sim:<scenario>?seed=N&speed=X` port: a virtual board streaming a simulator scenario."""

    scenario: str
    seed: int = 0
    speed: float = 1.0  # 1 = real time


@dataclass(frozen=True, slots=True)
class DoorSpec:
    id: str  # [a-z0-9_-]+, unique; used in keys
    name: str
    kind: Literal["door", "window"]
    port: str  # serial path, or "sim:<scenario>" (optionally "sim:<scenario>?seed=N&speed=X")
    number: int  # the door's number (zone number for alarm centers), unique, 1-999
    baud: int = 115200
    radius_m: float = 0.8
    axis_map: AxisMap = _IDENTITY_AXES
    odr_hz: float = 52.0
    held_open_s: float = 30.0
    access_controlled: bool = False
    grant_window_s: float = 10.0
    thresholds: AlarmThresholds = AlarmThresholds()

    @property
    def sim(self) -> SimPort | None:
        """The virtual board this door reads, or None for a real serial port."""
        return parse_sim_port(self.port) if self.port.startswith(_SIM_PREFIX) else None


@dataclass(frozen=True, slots=True)
class SiteConfig:
    path: Path | None
    site: str  # site id, [a-z0-9_-]+
    zenoh: ZenohSettings
    state_dir: Path
    angle_rate_hz: float = 10.0
    event_history_s: float = 3600.0  # how far back a late subscriber can recover events
    doors: tuple[DoorSpec, ...] = field(default=())
    # The aggregator's [web] and the alarm delivery's [delivery] tables, kept raw: the web package
    # validates them (web/config.py, web/delivery/config.py) so the daemon does not import it.
    # Not compared: a worker's config snapshot (dump_config) leaves them out.
    web: Mapping[str, Any] = field(default_factory=dict, compare=False)
    delivery: Mapping[str, Any] = field(default_factory=dict, compare=False)
    # Doors served by one worker process (gateway/worker_group.py): 1 = a process per door.
    doors_per_worker: int = 1

    def door(self, door_id: str) -> DoorSpec:
        """The door with this id; KeyError naming it if the site has none."""
        for d in self.doors:
            if d.id == door_id:
                return d
        raise KeyError(f"site {self.site!r} has no door {door_id!r}")


def load_config(path: str | Path) -> SiteConfig:
    """Read and validate a site config file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(p), "(file)", f"cannot read: {exc}") from exc
    return parse_config(text, p)


def parse_config(text: str, path: Path | None = None) -> SiteConfig:
    """Validate config text; relative paths in it are resolved against the file's directory."""
    file = str(path) if path is not None else "<config>"
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(file, "(syntax)", f"not valid TOML: {exc}") from exc
    return _Parser(file, path).site(raw)


def parse_sim_port(port: str) -> SimPort:
    """`sim:<scenario>[?seed=N&speed=X]` -> SimPort; ValueError naming what is wrong."""
    if not port.startswith(_SIM_PREFIX):
        raise ValueError(f"{port!r} is not a sim: port")
    body = port[len(_SIM_PREFIX):]
    scenario, _, query = body.partition("?")
    if not scenario:
        raise ValueError(f"{port!r}: no scenario name after 'sim:'")
    options: dict[str, str] = {}
    for key, value in parse_qsl(query, keep_blank_values=True, strict_parsing=False):
        if key not in _SIM_OPTIONS:
            raise ValueError(f"{port!r}: unknown option {key!r} (known: {', '.join(_SIM_OPTIONS)})")
        if key in options:
            raise ValueError(f"{port!r}: option {key!r} given twice")
        options[key] = value
    if query and not options:
        raise ValueError(f"{port!r}: cannot read options {query!r}; expected seed=N&speed=X")
    seed, speed = 0, 1.0
    if "seed" in options:
        try:
            seed = int(options["seed"])
        except ValueError:
            raise ValueError(f"{port!r}: seed {options['seed']!r} is not an integer") from None
        if seed < 0:
            raise ValueError(f"{port!r}: seed must be >= 0")
    if "speed" in options:
        try:
            speed = float(options["speed"])
        except ValueError:
            raise ValueError(f"{port!r}: speed {options['speed']!r} is not a number") from None
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"{port!r}: speed must be a positive number (1 = real time)")
    return SimPort(scenario, seed, speed)


def dump_config(config: SiteConfig) -> str:
    """The config as TOML that `parse_config` reads back to an equal SiteConfig (paths made absolute).

    The supervisor hands its workers this snapshot of the config it accepted, so a worker restarted
    after the file was edited (and not yet reloaded, or refused) still runs the accepted version."""
    lines = [
        f"site = {_toml(config.site)}",
        f"state_dir = {_toml(str(config.state_dir.resolve()))}",
        f"angle_rate_hz = {_toml(config.angle_rate_hz)}",
        f"event_history_s = {_toml(config.event_history_s)}",
        f"doors_per_worker = {_toml(config.doors_per_worker)}",
        "",
        "[zenoh]",
        f"mode = {_toml(config.zenoh.mode)}",
        f"listen = {_toml(list(config.zenoh.listen))}",
        f"connect = {_toml(list(config.zenoh.connect))}",
    ]
    for d in config.doors:
        lines += ["", "[[door]]"]
        for name in ("id", "name", "kind", "port", "number", "baud", "radius_m"):
            lines.append(f"{name} = {_toml(getattr(d, name))}")
        lines.append(f"axis_map = {_toml(str(d.axis_map))}")
        for name in ("odr_hz", "held_open_s", "access_controlled", "grant_window_s"):
            lines.append(f"{name} = {_toml(getattr(d, name))}")
        lines.append("[door.thresholds]")
        for name in AlarmThresholds.__slots__:
            value = getattr(d.thresholds, name)
            if value is not None:  # absent = derived (TOML has no null)
                lines.append(f"{name} = {_toml(value)}")
    return "\n".join(lines) + "\n"


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, str):
        # TOML basic string: escape the quote, the backslash and every control character
        body = "".join(
            "\\" + c if c in "\"\\" else (f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F else c)
            for c in value
        )
        return f'"{body}"'
    raise TypeError(f"no TOML rendering for {type(value).__name__}")


def _reachable(endpoint: str) -> str:
    """A listen endpoint as a client can dial it: a wildcard address is reached on loopback."""
    proto, _, addr = endpoint.partition("/")
    host, sep, port = addr.rpartition(":")
    if proto in _IP_PROTOCOLS and sep:
        if host == "0.0.0.0":
            return f"{proto}/127.0.0.1:{port}"
        if host == "[::]":
            return f"{proto}/[::1]:{port}"
    return endpoint


def _endpoint_problem(endpoint: str, *, listening_for_workers: bool) -> str | None:
    proto, sep, addr = endpoint.partition("/")
    if not sep or not proto or not addr:
        return f"{endpoint!r} is not a Zenoh endpoint: expected '<protocol>/<address>' (tcp/127.0.0.1:7447)"
    if proto not in _IP_PROTOCOLS + _OTHER_PROTOCOLS:
        known = ", ".join(_IP_PROTOCOLS + _OTHER_PROTOCOLS)
        return f"{endpoint!r}: unknown protocol {proto!r} (known: {known})"
    if proto in _IP_PROTOCOLS:
        hostport = addr.split("?", 1)[0].split("#", 1)[0]
        host, sep, port = hostport.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            return f"{endpoint!r}: expected host:port with a port 0-65535"
        if listening_for_workers and int(port) == 0:
            return f"{endpoint!r}: the router's port must be fixed (the workers connect to it), not 0"
    return None


class _Parser:
    """Walks the TOML tree; every value check reports the dotted key it was found under."""

    def __init__(self, file: str, path: Path | None) -> None:
        self.file = file
        self.base = path.resolve().parent if path is not None else Path.cwd()
        self.path = path.resolve() if path is not None else None

    def error(self, key: str, problem: str) -> ConfigError:
        return ConfigError(self.file, key, problem)

    # -- tables ------------------------------------------------------------------------------------

    def table(self, raw: Any, key: str, allowed: tuple[str, ...], required: tuple[str, ...] = ()) -> dict:
        if not isinstance(raw, Mapping):
            raise self.error(key or "(top level)", f"expected a table, got {_typename(raw)}")
        for k in raw:
            if k not in allowed:
                where = f"{key}.{k}" if key else k
                hint = _closest(k, allowed)
                raise self.error(where, f"unknown key{hint} (allowed: {', '.join(allowed)})")
        for k in required:
            if k not in raw:
                raise self.error(f"{key}.{k}" if key else k, "missing (required)")
        return dict(raw)

    def raw_table(self, raw: Any, key: str) -> dict:
        """A table some other package validates: only its being a table is checked here."""
        if not isinstance(raw, Mapping):
            raise self.error(key, f"expected a table, got {_typename(raw)}")
        return dict(raw)

    def site(self, raw: Any) -> SiteConfig:
        top = self.table(
            raw, "",
            ("site", "state_dir", "angle_rate_hz", "event_history_s", "doors_per_worker", "zenoh", "door",
             "web", "delivery"),
            required=("site", "state_dir"),
        )
        site = self.ident(top["site"], "site")
        state_dir = self.state_dir(top["state_dir"])
        angle_rate = self.positive(top.get("angle_rate_hz", 10.0), "angle_rate_hz")
        history = self.positive(top.get("event_history_s", 3600.0), "event_history_s")
        per_worker = top.get("doors_per_worker", 1)
        if not _is_int(per_worker) or not 1 <= per_worker <= _MAX_DOORS_PER_WORKER:
            raise self.error("doors_per_worker",
                             f"expected an integer 1-{_MAX_DOORS_PER_WORKER}, got {per_worker!r}")
        zenoh = self.zenoh(top.get("zenoh", {}))
        doors_raw = top.get("door", [])
        if not isinstance(doors_raw, list):
            raise self.error("door", "expected [[door]] tables (an array of tables)")
        doors = tuple(self.door(d, i) for i, d in enumerate(doors_raw, start=1))
        self.unique(doors, angle_rate)
        web, delivery = (self.raw_table(top.get(k, {}), k) for k in ("web", "delivery"))
        return SiteConfig(self.path, site, zenoh, state_dir, angle_rate, history, doors, web, delivery,
                          int(per_worker))

    def zenoh(self, raw: Any) -> ZenohSettings:
        t = self.table(raw, "zenoh", ("mode", "listen", "connect"))
        defaults = ZenohSettings()
        mode = t.get("mode", defaults.mode)
        if mode not in _ZENOH_MODES:
            raise self.error("zenoh.mode", f"{mode!r} is not one of {', '.join(_ZENOH_MODES)}")
        listen = self.endpoints(t.get("listen", list(defaults.listen)), "zenoh.listen", mode == "router")
        connect = self.endpoints(t.get("connect", list(defaults.connect)), "zenoh.connect", False)
        if mode == "router" and not listen:
            raise self.error("zenoh.listen", "an embedded router needs at least one endpoint for the workers")
        if mode != "router" and not connect:
            raise self.error(
                "zenoh.connect",
                f"mode {mode!r} joins an existing Zenoh router: give at least one endpoint to connect to",
            )
        return ZenohSettings(mode, listen, connect)

    def endpoints(self, raw: Any, key: str, listening_for_workers: bool) -> tuple[str, ...]:
        if not isinstance(raw, list) or not all(isinstance(e, str) for e in raw):
            raise self.error(key, f"expected a list of endpoint strings, got {_typename(raw)}")
        for e in raw:
            problem = _endpoint_problem(e, listening_for_workers=listening_for_workers)
            if problem:
                raise self.error(key, problem)
        if len(set(raw)) != len(raw):
            raise self.error(key, "an endpoint is listed twice")
        return tuple(raw)

    def door(self, raw: Any, index: int) -> DoorSpec:
        key = f"door[{index}]"
        allowed = (
            "id", "name", "kind", "port", "number", "baud", "radius_m", "axis_map", "odr_hz",
            "held_open_s", "access_controlled", "grant_window_s", "thresholds",
        )
        if isinstance(raw, Mapping) and isinstance(raw.get("id"), str) and _ID.fullmatch(raw["id"]):
            key = f"door[{raw['id']}]"  # name the door by its id once it has a readable one
        t = self.table(raw, key, allowed, required=("id", "name", "kind", "port", "number"))
        defaults = _DOOR_DEFAULTS
        door_id = self.ident(t["id"], f"{key}.id")
        name = t["name"]
        if not isinstance(name, str) or not name.strip():
            raise self.error(f"{key}.name", "expected a non-empty string (shown to people in alarms)")
        kind = t["kind"]
        if kind not in ("door", "window"):
            raise self.error(f"{key}.kind", f"{kind!r} is neither 'door' nor 'window'")
        port = self.port(t["port"], f"{key}.port", kind)
        number = t["number"]
        if not _is_int(number) or not 1 <= number <= 999:
            raise self.error(f"{key}.number", f"expected an integer 1-999, got {number!r}")
        baud = t.get("baud", defaults.baud)
        if not _is_int(baud) or baud <= 0:
            raise self.error(f"{key}.baud", f"expected a positive integer, got {baud!r}")
        radius = self.positive(t.get("radius_m", defaults.radius_m), f"{key}.radius_m")
        if radius > _MAX_RADIUS_M:
            raise self.error(
                f"{key}.radius_m",
                f"{radius} m from the hinge is wider than any leaf (max {_MAX_RADIUS_M} m); metres, not mm",
            )
        axis_text = t.get("axis_map", str(defaults.axis_map))
        if not isinstance(axis_text, str):
            raise self.error(f"{key}.axis_map", f"want a string like '+x+y+z', not {_typename(axis_text)}")
        try:
            axis_map = AxisMap.parse(axis_text)
        except AxisMapError as exc:
            raise self.error(f"{key}.axis_map", str(exc)) from None
        odr = self.number(t.get("odr_hz", defaults.odr_hz), f"{key}.odr_hz")
        if odr not in ODR_HZ:
            rates = ", ".join(str(r) for r in ODR_HZ)
            raise self.error(f"{key}.odr_hz", f"{odr} Hz is not an LSM6DS3 rate ({rates})")
        held_open = self.positive(t.get("held_open_s", defaults.held_open_s), f"{key}.held_open_s")
        access = t.get("access_controlled", defaults.access_controlled)
        if not isinstance(access, bool):
            raise self.error(f"{key}.access_controlled", f"expected true or false, got {access!r}")
        grant = self.positive(t.get("grant_window_s", defaults.grant_window_s), f"{key}.grant_window_s")
        thresholds = self.thresholds(t.get("thresholds", {}), f"{key}.thresholds")
        return DoorSpec(
            door_id, name.strip(), kind, port, int(number), int(baud), radius, axis_map, odr, held_open,
            access, grant, thresholds,
        )

    def thresholds(self, raw: Any, key: str) -> AlarmThresholds:
        allowed = ("impact_min_g", "fault_checksum_rate", "closer_slow_sigma", "offline_after_s")
        t = self.table(raw, key, allowed)
        d = AlarmThresholds()
        impact = t.get("impact_min_g", d.impact_min_g)
        if impact is not None:
            impact = self.positive(impact, f"{key}.impact_min_g")
            if impact > 16.0:
                raise self.error(f"{key}.impact_min_g", f"{impact} g is above the LSM6DS3's 16 g full scale")
        rate_key = f"{key}.fault_checksum_rate"
        rate = self.positive(t.get("fault_checksum_rate", d.fault_checksum_rate), rate_key)
        if rate > 1.0:
            raise self.error(rate_key, f"{rate} is a fraction of lines: expected 0 < x <= 1")
        sigma = self.positive(t.get("closer_slow_sigma", d.closer_slow_sigma), f"{key}.closer_slow_sigma")
        offline = self.positive(t.get("offline_after_s", d.offline_after_s), f"{key}.offline_after_s")
        return AlarmThresholds(impact, rate, sigma, offline)

    # -- values ------------------------------------------------------------------------------------

    def ident(self, raw: Any, key: str) -> str:
        if not isinstance(raw, str) or not _ID.fullmatch(raw):
            raise self.error(key, f"{raw!r}: use lower-case letters, digits, '_' or '-' (it is used in keys)")
        return raw

    def number(self, raw: Any, key: str) -> float:
        if isinstance(raw, bool) or not isinstance(raw, int | float) or not math.isfinite(raw):
            raise self.error(key, f"expected a number, got {raw!r}")
        return float(raw)

    def positive(self, raw: Any, key: str) -> float:
        value = self.number(raw, key)
        if value <= 0:
            raise self.error(key, f"must be > 0, got {raw!r}")
        return value

    def state_dir(self, raw: Any) -> Path:
        if not isinstance(raw, str) or not raw.strip():
            raise self.error("state_dir", "expected a directory path string")
        p = Path(raw).expanduser()
        return p if p.is_absolute() else (self.base / p)

    def port(self, raw: Any, key: str, kind: str) -> str:
        if not isinstance(raw, str) or not raw.strip():
            raise self.error(key, "expected a serial port path or 'sim:<scenario>'")
        if not raw.startswith(_SIM_PREFIX):
            return raw
        try:
            sim = parse_sim_port(raw)
        except ValueError as exc:
            raise self.error(key, str(exc)) from None
        from sensors.sim import scenarios  # the simulator is only loaded for configs that use it

        library = scenarios()
        if sim.scenario not in library:
            hint = _closest(sim.scenario, tuple(library))
            raise self.error(key, f"unknown scenario {sim.scenario!r}{hint}")
        sim_kind = library[sim.scenario].kind
        if sim_kind != kind:
            raise self.error(key, f"scenario {sim.scenario!r} simulates a {sim_kind}, but kind is {kind!r}")
        return raw

    def unique(self, doors: tuple[DoorSpec, ...], angle_rate: float) -> None:
        seen_id: set[str] = set()
        seen_number: dict[int, str] = {}
        seen_port: dict[str, str] = {}
        for d in doors:
            key = f"door[{d.id}]"
            if d.id in seen_id:
                raise self.error(f"{key}.id", f"door id {d.id!r} is used twice")
            seen_id.add(d.id)
            if d.number in seen_number:
                other = seen_number[d.number]
                raise self.error(f"{key}.number", f"number {d.number} is also door {other!r}'s")
            seen_number[d.number] = d.id
            if d.sim is None:
                if d.port in seen_port:
                    raise self.error(f"{key}.port", f"{d.port!r} is also door {seen_port[d.port]!r}'s port")
                seen_port[d.port] = d.id
            if angle_rate > d.odr_hz:
                raise self.error(
                    "angle_rate_hz", f"{angle_rate} Hz is above door {d.id!r}'s sample rate {d.odr_hz} Hz"
                )


_DOOR_DEFAULTS = DoorSpec("", "", "door", "", 0)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _typename(v: Any) -> str:
    names = {dict: "a table", list: "a list", str: "a string", bool: "a boolean"}
    return names.get(type(v), type(v).__name__)


def _closest(word: str, options: tuple[str, ...]) -> str:
    import difflib

    match = difflib.get_close_matches(word, options, n=1)
    return f" (did you mean {match[0]!r}?)" if match else ""
