"""Several gateways, one router, one aggregator: the router killed and restarted, a gateway's link cut.

    .venv/bin/python bench/gateways.py [--down 3] [--cut 10] [--netns | --forwarder]

Two daemons (`python -m gateway run`, floor 1 and floor 2: two configs, one site, disjoint doors) are
Zenoh clients of one router (a separate process: the router a campus would run, here a Python
session in router mode); the aggregator (`python -m web`) is a client of the same router and knows
every door. How a floor reaches the router:

- `--netns` (the default when running as root with `ip netns` usable): each floor's daemon runs in
  a network namespace of its own (`ip netns exec`), cabled to the root namespace by a veth pair with
  private /30 addresses (a free /24 of 10.231.0.0/16); the router listens on the root-side ends.
  The cut is the root-side end's link set down (the kernel drops every frame both ways and the
  router's connected route to the floor goes: a pulled cable or a dead switch port, no TCP reset,
  no FIN: each side finds out only from its own timers), the heal is the link set up again.
  Namespaces and veths carry a random suffix and are deleted in a `finally` and at exit.
- `--forwarder`: floor 2 reaches the router through an in-process TCP forwarder that is cut by
  closing every connection and refusing new ones (needs no root; both sides see the close at once).

1. The router is killed -9 and restarted `--down` seconds later on the same endpoints.
2. Floor 2's link is cut for `--cut` seconds, then healed.

After each: time until the aggregator's SSE stream carries an angle *published after* the restart
or heal of every affected door (an angle sent before it and held in a socket buffer does not count),
and in the end every door's journal (queried over Zenoh) against the events the aggregator stored
(`GET /api/events`): events lost.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import ipaddress
import itertools
import json
import os
import random
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402

from bench.faults import SITE, Subscriber, busy, free_port  # noqa: E402
from gateway import bus  # noqa: E402
from sensors.sim import Simulation  # noqa: E402
from sensors.virtual_board import VirtualBoard  # noqa: E402
from tests.test_daemon_e2e import Proxy  # noqa: E402 - the cuttable TCP forwarder of the e2e tests

TOKEN = "gateways-bench-viewer-token"
IP = shutil.which("ip") or "/usr/sbin/ip"
POOL = ipaddress.ip_network("10.231.0.0/16")  # RFC 1918; one free /24 of it per run, a /30 per floor
RTO_MIN_S = 0.2  # Linux TCP_RTO_MIN: the first retransmission of a segment lost in the cut
PIPELINE_S = 2.0  # worker's next angle (10 Hz) + aggregator + SSE, on a loaded 2-core machine
# Zenoh's connect/retry/period_max_ms when the config leaves it unset (zenoh DEFAULT_CONFIG.json5):
# a client that lost its router retries after 1, 2, 4, 4, ... s.
ZENOH_RETRY_MAX_MS = 4000


# -- the cables: network namespaces and veth pairs ---------------------------------------------------

class NetnsError(RuntimeError):
    pass


def ip(*args: str, check: bool = True) -> str:
    r = subprocess.run([IP, *args], capture_output=True, text=True, timeout=15)
    if check and r.returncode:
        raise NetnsError(f"`ip {' '.join(args)}` failed: {r.stderr.strip() or r.returncode}")
    return r.stdout


def netns_unavailable() -> str | None:
    """Why the netns mode cannot run on this machine (not root, no iproute2, `ip netns add`
    refused), or None when it can."""
    if os.geteuid() != 0:
        return "not root: creating network namespaces and veth pairs needs CAP_NET_ADMIN/CAP_SYS_ADMIN"
    if not Path(IP).exists():
        return f"iproute2 not found ({IP})"
    probe = f"doorwatch-probe-{secrets.token_hex(3)}"
    try:
        ip("netns", "add", probe)
    except (NetnsError, OSError, subprocess.TimeoutExpired) as exc:
        return f"`ip netns add` does not work here: {exc}"
    ip("netns", "del", probe, check=False)
    return None


def free_subnet() -> ipaddress.IPv4Network:
    """A /24 of POOL that overlaps no address or route of the root namespace (drawn at random, so
    two runs side by side are unlikely to pick the same one)."""
    used = [ipaddress.ip_interface(line.split()[3]).network for line in ip("-o", "-4", "addr").splitlines()]
    for line in ip("-4", "route", "show", "table", "all").splitlines():
        dest = line.split()[0] if line.split() else ""
        if dest in {"local", "broadcast"}:
            dest = line.split()[1]
        with contextlib.suppress(ValueError):
            used.append(ipaddress.ip_network(dest, strict=False))
    candidates = list(POOL.subnets(new_prefix=24))
    random.shuffle(candidates)
    for net in candidates:
        if not any(net.overlaps(u) for u in used if u.prefixlen > 0):  # the default route covers all
            return net
    raise NetnsError(f"no free /24 in {POOL}")


@dataclass
class Cable:
    """One floor's link to the router: its namespace and a veth pair into the root namespace."""

    ns: str
    root_if: str
    ns_if: str
    root_addr: str  # the router listens here
    ns_addr: str

    def prefix(self) -> list[str]:
        return [IP, "netns", "exec", self.ns]

    def cut(self) -> None:
        ip("link", "set", self.root_if, "down")

    def heal(self) -> None:
        ip("link", "set", self.root_if, "up")


class Namespaces:
    """A namespace per floor; `close()` (idempotent; also at interpreter exit) kills what still runs
    in them and deletes namespaces and veths."""

    def __init__(self, floors: list[str]) -> None:
        self.suffix = secrets.token_hex(3)
        self.subnet = free_subnet()
        self.cables: dict[str, Cable] = {}
        self._made_ns: list[str] = []
        self._made_if: list[str] = []
        atexit.register(self.close)
        try:
            for k, (floor, net) in enumerate(zip(floors, self.subnet.subnets(new_prefix=30), strict=False)):
                root_addr, ns_addr = (str(h) for h in net.hosts())
                # interface names are at most 15 bytes
                c = Cable(f"doorwatch-{self.suffix}-{floor}", f"dw{self.suffix}r{k}", f"dw{self.suffix}n{k}",
                          root_addr, ns_addr)
                ip("netns", "add", c.ns)
                self._made_ns.append(c.ns)
                ip("link", "add", c.root_if, "type", "veth", "peer", "name", c.ns_if, "netns", c.ns)
                self._made_if.append(c.root_if)
                ip("addr", "add", f"{root_addr}/30", "dev", c.root_if)
                ip("link", "set", c.root_if, "up")
                ip("-n", c.ns, "addr", "add", f"{ns_addr}/30", "dev", c.ns_if)
                ip("-n", c.ns, "link", "set", c.ns_if, "up")
                ip("-n", c.ns, "link", "set", "lo", "up")
                self.cables[floor] = c
        except BaseException:
            self.close()
            raise

    def names(self) -> tuple[list[str], list[str]]:
        return list(self._made_ns), list(self._made_if)

    def close(self) -> None:
        for ns in self._made_ns:
            # a worker left behind by a daemon that died uncleanly: ours, found by the namespace
            for _ in range(50):
                pids = [int(p) for p in ip("netns", "pids", ns, check=False).split()]
                if not pids:
                    break
                for pid in pids:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(pid, signal.SIGKILL)
                time.sleep(0.1)
            ip("netns", "del", ns, check=False)  # takes the namespace's veth end, and so the pair
        for name in self._made_if:
            ip("link", "del", name, check=False)  # already gone with its peer, unless moving it failed
        self._made_ns, self._made_if = [], []


def leftovers(namespaces: list[str], links: list[str]) -> list[str]:
    """Those of these namespaces and interfaces that still exist."""
    present_ns = {line.split()[0] for line in ip("netns", "list").splitlines() if line.strip()}
    present_if = {line.split(":")[1].strip().split("@")[0] for line in ip("-o", "link").splitlines()}
    return [n for n in namespaces if n in present_ns] + [n for n in links if n in present_if]


# -- the cables without root: loopback, one of them through a cuttable forwarder ---------------------

class Forwarder(Proxy):
    """The e2e tests' cuttable forwarder, but one that outlives its upstream: while the router is
    down a connection attempt is refused (closed) and the next one tried, as a switch would."""

    def _accept(self, s: socket.socket) -> None:
        while True:
            try:
                client, _ = s.accept()
            except OSError:
                return  # cut
            try:
                upstream = socket.create_connection(("127.0.0.1", self.target), timeout=2.0)
                upstream.settimeout(None)
            except OSError:
                client.close()
                continue
            with self.lock:
                self.conns += [client, upstream]
            threading.Thread(target=self._pump, args=(client, upstream), daemon=True).start()


class LoopbackCable:
    """A floor on loopback: straight to the router, or (cuttable) through a Forwarder."""

    def __init__(self, router_port: int, cuttable: bool) -> None:
        self.forwarder = Forwarder(router_port) if cuttable else None
        port = self.forwarder.port if self.forwarder else router_port
        self.connect = f"tcp/127.0.0.1:{port}"

    def prefix(self) -> list[str]:
        return []

    def cut(self) -> None:
        if self.forwarder is None:
            raise ValueError("this floor's link goes straight to the router: nothing to cut")
        self.forwarder.cut()

    def heal(self) -> None:
        assert self.forwarder is not None
        self.forwarder.restore()


# -- the parts ---------------------------------------------------------------------------------------

class Router:
    """A Zenoh router in its own process, restartable on the same endpoints."""

    def __init__(self, endpoints: list[str]) -> None:
        self.endpoints = endpoints
        self.proc: subprocess.Popen[bytes] | None = None
        self.start()

    def start(self) -> None:
        code = ("import json,signal,zenoh;c=zenoh.Config();c.insert_json5('mode','\"router\"');"
                f"c.insert_json5('listen/endpoints',json.dumps({self.endpoints!r}));"
                "c.insert_json5('scouting/multicast/enabled','false');s=zenoh.open(c);"
                "print('up',flush=True);signal.pause()")
        self.proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
        assert self.proc.stdout is not None
        if self.proc.stdout.readline().strip() != b"up":
            self.proc.kill()
            self.proc.wait(5)
            raise RuntimeError(f"router did not start on {self.endpoints}")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)


def door_tables(ids: list[str], ports: list[str], first_number: int) -> str:
    return "".join(f'[[door]]\nid = "{d}"\nname = "{d}"\nkind = "door"\nnumber = {first_number + i}\n'
                   f'port = "{p}"\nodr_hz = 52\n' for i, (d, p) in enumerate(zip(ids, ports, strict=True)))


class Aggregator:
    """`python -m web` plus an SSE client noting, per door, every angle's receive and publish time."""

    def __init__(self, tmp: Path, connect: str, doors: str) -> None:
        self.port = free_port()
        cfg = tmp / "web.toml"
        cfg.write_text(f'site = "{SITE}"\nstate_dir = "{tmp}/web-state"\n'
                       f'[web]\nlisten = "127.0.0.1:{self.port}"\ndatabase = "{tmp}/web.sqlite3"\n'
                       f'[[web.token]]\nname = "bench"\nrole = "viewer"\ntoken = "{TOKEN}"\n'
                       f'[zenoh]\nmode = "client"\nconnect = ["{connect}"]\n' + doors)
        self.log = (tmp / "web.log").open("wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "web", "--config", str(cfg)], stdout=self.log,
                                     stderr=subprocess.STDOUT, cwd=ROOT)
        self.base = f"http://127.0.0.1:{self.port}"
        self.angles: dict[str, list[tuple[float, float]]] = {}  # door -> [(received, published)]
        self.cond = threading.Condition()
        self._stop = threading.Event()
        threading.Thread(target=self._sse, daemon=True).start()

    def _sse(self) -> None:
        url = f"{self.base}/api/events/stream?angles=true&token={TOKEN}"
        while not self._stop.is_set():
            try:
                with httpx.stream("GET", url, timeout=httpx.Timeout(5.0, read=None)) as r:
                    for line in r.iter_lines():
                        if line.startswith("data:"):
                            item = json.loads(line[5:])
                            if item.get("type") == "angle":
                                with self.cond:
                                    self.angles.setdefault(item["door"], []).append(
                                        (time.time(), float(item["time"])))
                                    self.cond.notify_all()
            except (httpx.HTTPError, OSError, json.JSONDecodeError, KeyError, TypeError, ValueError):
                self._stop.wait(0.5)

    def first_angle_after(self, door: str, t: float, timeout: float = 60.0, *,
                          published: bool = True) -> float:
        """Receive time of the first angle of `door` published (or, `published=False`, received)
        after host time `t`."""
        def found() -> float | None:
            return next((rx for rx, tx in self.angles.get(door, []) if (tx if published else rx) > t), None)
        with self.cond:
            if not self.cond.wait_for(lambda: found() is not None, timeout):
                raise TimeoutError(f"the aggregator saw no angle of {door} within {timeout} s")
            x = found()
            assert x is not None
            return x

    def received(self, doors: list[str], t0: float, t1: float) -> list[float]:
        with self.cond:
            return sorted(rx for d in doors for rx, _ in self.angles.get(d, []) if t0 <= rx <= t1)

    def max_gap(self, doors: list[str], t0: float, t1: float) -> float:
        """Longest pause between a door's angles received in [t0, t1] (its edges included)."""
        gaps = []
        for d in doors:
            xs = [t0, *self.received([d], t0, t1), t1]
            gaps += [b - a for a, b in itertools.pairwise(xs)]
        return max(gaps, default=float("nan"))

    def event_ids(self, since: float) -> set[str]:
        ids: set[str] = set()
        cursor = None
        while True:
            params: dict[str, Any] = {"since": since, "limit": 1000, "order": "asc"}
            if cursor:
                params["cursor"] = cursor
            r = httpx.get(f"{self.base}/api/events", params=params,
                          headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10.0)
            r.raise_for_status()
            body = r.json()
            ids |= {e["id"] for e in body["events"]}
            cursor = body.get("next_cursor")
            if not cursor or not body["events"]:
                return ids

    def close(self) -> None:
        self._stop.set()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        self.log.close()


# -- the rig -----------------------------------------------------------------------------------------

class GatewaysRig:
    """A router, one daemon per floor (doors on virtual boards held here), the aggregator and a
    Zenoh subscriber. `mode` is "netns" or "forwarder"; in forwarder mode only the last floor's
    link can be cut."""

    def __init__(self, tmp: Path, floors: dict[str, list[str]], mode: str) -> None:
        if mode not in {"netns", "forwarder"}:
            raise ValueError(f"mode must be 'netns' or 'forwarder', not {mode!r}")
        self.tmp, self.floors, self.mode = tmp, floors, mode
        self.boards: list[VirtualBoard] = []
        self.daemons: list[subprocess.Popen[bytes]] = []
        self._logs: list[Any] = []
        self.net: Namespaces | None = None
        self.router: Router | None = None
        self.agg: Aggregator | None = None
        self.sub: Subscriber | None = None
        port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"  # the aggregator's and the subscriber's way in
        self.cables: dict[str, Cable | LoopbackCable] = {}
        connects: dict[str, str] = {}
        if mode == "netns":
            self.net = Namespaces(list(floors))
            self.cables.update(self.net.cables)
            connects = {f: f"tcp/{c.root_addr}:{port}" for f, c in self.net.cables.items()}
            self.router = Router([self.endpoint, *connects.values()])
        else:
            self.router = Router([self.endpoint])
            last = list(floors)[-1]
            for f in floors:
                cable = LoopbackCable(port, cuttable=f == last)
                self.cables[f], connects[f] = cable, cable.connect
        all_doors, number = "", 1
        for floor, ids in floors.items():
            ports = []
            for i, d in enumerate(ids):
                b = VirtualBoard(Simulation(busy(), seed=200 + number + i, odr_hz=52.0),
                                 link_path=tmp / f"{d}.tty").start()
                self.boards.append(b)
                ports.append(str(b.port_path))
            tables = door_tables(ids, ports, number)
            all_doors += tables
            cfg = tmp / f"{floor}.toml"
            cfg.write_text(f'site = "{SITE}"\nstate_dir = "{tmp}/{floor}"\n'
                           f'[zenoh]\nmode = "client"\nconnect = ["{connects[floor]}"]\n' + tables)
            log = (tmp / f"{floor}.log").open("wb")
            self._logs.append(log)
            cmd = [*self.cables[floor].prefix(), sys.executable, "-m", "gateway", "run", "--config", str(cfg)]
            self.daemons.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT))
            number += len(ids)
        self.agg = Aggregator(tmp, self.endpoint, all_doors)
        self.sub = Subscriber(self.endpoint)
        self.started = time.time()

    @property
    def doors(self) -> list[str]:
        return [d for ids in self.floors.values() for d in ids]

    def describe(self) -> str:
        if self.net is None:
            return ("forwarder: the floors on loopback, the last one through a TCP forwarder; "
                    "cut = every forwarded connection closed, new ones refused")
        c = list(self.net.cables.values())
        return (f"netns: {', '.join(x.ns for x in c)}; veth pairs in {self.net.subnet} "
                f"(router on {', '.join(x.root_addr for x in c)}); cut = root-side veth link down")

    def wait_live(self, timeout: float = 90.0) -> float:
        """Seconds until every door's angles reach the aggregator."""
        assert self.agg is not None
        for d in self.doors:
            self.agg.first_angle_after(d, self.started, timeout=timeout, published=False)
        return time.time() - self.started

    def close(self) -> None:
        if self.sub is not None:
            self.sub.close()
        if self.agg is not None:
            self.agg.close()
        for p in self.daemons:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.daemons:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for log in self._logs:
            log.close()
        for b in self.boards:
            b.stop()
        for c in self.cables.values():
            if isinstance(c, LoopbackCable) and c.forwarder is not None:
                with contextlib.suppress(Exception):
                    c.forwarder.cut()
        if self.router is not None:
            self.router.kill()
        if self.net is not None:
            self.net.close()

    def daemon_logs(self) -> str:
        return "\n".join(f"--- {f}.log\n{(self.tmp / f'{f}.log').read_text()[-2000:]}" for f in self.floors)


@contextlib.contextmanager
def gateways_rig(tmp: Path, floors: dict[str, list[str]], mode: str) -> Iterator[GatewaysRig]:
    rig: GatewaysRig | None = None
    try:
        rig = GatewaysRig(tmp, floors, mode)
        yield rig
    finally:
        if rig is not None:
            rig.close()


# -- the faults --------------------------------------------------------------------------------------

@dataclass
class Outage:
    what: str
    start: float
    end: float
    recover_s: dict[str, float]  # door -> first angle published after `end`, received, minus `end`
    first_rx_s: dict[str, float] = field(default_factory=dict)  # any angle received after `end`

    def worst(self) -> float:
        return max(self.recover_s.values())


def router_restart(rig: GatewaysRig, down_s: float) -> Outage:
    assert rig.router is not None and rig.agg is not None
    killed = time.time()
    rig.router.kill()
    time.sleep(down_s)
    rig.router.start()
    back = time.time()
    rec = {d: rig.agg.first_angle_after(d, back) - back for d in rig.doors}
    return Outage(f"router killed -9, restarted after {down_s:g} s", killed, back, rec)


def link_cut(rig: GatewaysRig, floor: str, cut_s: float) -> Outage:
    assert rig.agg is not None
    cable = rig.cables[floor]
    cut = time.time()
    cable.cut()
    try:
        time.sleep(cut_s)
    finally:
        cable.heal()
    healed = time.time()
    timeout = recovery_bound_s(cut_s) * 3 + 30.0  # a measurement, not the check: wait well past the bound
    doors = rig.floors[floor]
    rec = {d: rig.agg.first_angle_after(d, healed, timeout) - healed for d in doors}
    rx = {d: rig.agg.first_angle_after(d, healed, timeout, published=False) - healed for d in doors}
    return Outage(f"{floor}'s link cut for {cut_s:g} s, healed", cut, healed, rec, rx)


def recovery_bound_s(cut_s: float) -> float:
    """The longest a cut floor may stay dark at the aggregator after the heal, from the timeouts the
    daemons' Zenoh sessions run with (gateway.bus.client_config):

    - the session outlived the cut (the cut is shorter than the lease): the next TCP retransmission
      of what was lost in the cut; with the RTO doubling from RTO_MIN_S that comes at most
      cut + RTO_MIN_S after the heal;
    - the lease expired (during the cut, or after the heal if no retransmission came first): at most
      lease - cut after the heal, then the client's reconnection: the retry period (at most
      ZENOH_RETRY_MAX_MS) plus one connect attempt (bus.CONNECT_TIMEOUT_MS);

    plus PIPELINE_S for the next angle to cross worker, router, aggregator and SSE."""
    conf = bus.client_config(["tcp/127.0.0.1:7447"])
    lease_s = float(json.loads(conf.get_json("transport/link/tx/lease"))) / 1000.0
    retry = json.loads(conf.get_json("connect/retry"))
    retry_max_s = float((retry or {}).get("period_max_ms", ZENOH_RETRY_MAX_MS)) / 1000.0
    survived = cut_s + RTO_MIN_S
    expired = max(0.0, lease_s - cut_s) + retry_max_s + bus.CONNECT_TIMEOUT_MS / 1000.0
    return max(survived, expired) + PIPELINE_S


@dataclass
class EventTally:
    journal: list[dict[str, Any]]
    during: list[dict[str, Any]]  # journaled while an outage lasted
    lost: list[dict[str, Any]]  # journaled, never stored by the aggregator


def events_check(rig: GatewaysRig, since: float, outages: list[Outage], settle_s: float = 20.0) -> EventTally:
    """Every door's journal against the aggregator's store, waiting up to `settle_s` for its
    catch-up after the last heal (it resumes on the publishers' heartbeat and the journal query)."""
    assert rig.agg is not None and rig.sub is not None
    deadline = time.monotonic() + settle_s
    while True:
        journal = [e for d in rig.doors for e in rig.sub.journal(d, since)]
        stored = rig.agg.event_ids(since - 1.0)
        lost = [e for e in journal if e["id"] not in stored]
        if not lost or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    during = [e for e in journal if any(o.start <= e["time"] <= o.end for o in outages)]
    return EventTally(journal, during, lost)


def rounded(xs: dict[str, float]) -> dict[str, float]:
    return {d: round(v, 2) for d, v in xs.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--down", type=float, default=3.0, help="seconds the router stays dead")
    ap.add_argument("--cut", type=float, default=10.0, help="seconds floor 2's link stays cut")
    how = ap.add_mutually_exclusive_group()
    how.add_argument("--netns", action="store_const", const="netns", dest="mode",
                     help="floors in network namespaces, cut = veth link down (default when possible)")
    how.add_argument("--forwarder", action="store_const", const="forwarder", dest="mode",
                     help="floors on loopback, floor 2 through a cuttable TCP forwarder (no root needed)")
    args = ap.parse_args()
    if args.down < 0 or args.cut <= 0:
        ap.error("--down must be >= 0 and --cut > 0 seconds")
    why = netns_unavailable()
    if args.mode == "netns" and why:
        ap.error(f"--netns: {why}")
    mode = args.mode or ("forwarder" if why else "netns")
    # SIGTERM (a CI runner giving up) unwinds like Ctrl-C: the rig's finally removes namespaces
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    floors = {"floor1": ["f1a", "f1b"], "floor2": ["f2a", "f2b"]}
    with tempfile.TemporaryDirectory(prefix="gateways-") as tmp_s, \
            gateways_rig(Path(tmp_s), floors, mode) as rig:
        assert rig.agg is not None
        print(f"mode {rig.describe()}" + (f" (netns not possible: {why})" if why else ""))
        t0 = rig.started
        print(f"2 gateways x 2 doors + aggregator up; every door live at the aggregator after "
              f"{rig.wait_live():.1f} s")
        # 1. the router dies and comes back
        restart = router_restart(rig, args.down)
        print(f"{restart.what}: every door's angles (published after the restart) at the aggregator "
              f"again within {restart.worst():.2f} s of the restart ({rounded(restart.recover_s)})")
        # 2. floor 2's link is cut and healed
        time.sleep(2.0)
        cut = link_cut(rig, "floor2", args.cut)
        stray = rig.agg.received(floors["floor2"], cut.start + 0.5, cut.end)
        print(f"floor 2 link cut for {args.cut:g} s: {len(stray)} of its angles reached the aggregator "
              f"during the cut (after its first 0.5 s); healed: its angles published after the heal at "
              f"the aggregator within {cut.worst():.2f} s ({rounded(cut.recover_s)}; first angle of any "
              f"age {rounded(cut.first_rx_s)}; bound from the Zenoh and TCP timeouts "
              f"{recovery_bound_s(args.cut):.1f} s); floor 1 unaffected: longest angle gap "
              f"{rig.agg.max_gap(floors['floor1'], cut.start, cut.end):.2f} s")
        tally = events_check(rig, t0 - 60, [restart, cut])
        lost = tally.lost
        print(f"events: {len(tally.journal)} journaled by the two gateways ({len(tally.during)} while the "
              f"router was down or the link cut), {len(tally.journal) - len(lost)} stored by the "
              f"aggregator, lost {len(lost)}" + (f": {[(e['door'], e['name'], e['seq']) for e in lost]}"
                                                 if lost else ""))
        made = rig.net.names() if rig.net is not None else ([], [])
    if rig.net is not None:
        left = leftovers(*made)
        print(f"cleanup: {len(made[0])} namespaces and {len(made[1])} veth pairs made, "
              + (f"left behind: {left}" if left else "none left"))


if __name__ == "__main__":
    main()
