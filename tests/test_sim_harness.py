"""Helpers for the `flypend-sim` tests: a simulator subprocess on free ports and a
pymavlink ground-station client (system 255, component 190). No tests here.

Every loop is bounded by a deadline; every port is a free loopback port.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections import defaultdict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

mavlink = mavutil.mavlink
READY_TIMEOUT_S = 120.0  # a cold numba cache compiles the physics first
HISTORY_PER_TYPE = 2000
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def parse_summary(line: str) -> dict[str, float]:
    """`flypend-sim stopped: k=v k=v ...` -> {k: float(v)}."""
    _, _, rest = line.partition("stopped:")
    return {k: float(v) for k, v in re.findall(r"(\w+)=([-0-9.]+)", rest)}


class Client:
    """A ground station on one of the simulator's links (udpin: waits for the vehicle)."""

    def __init__(self, port: int, *, signing_key: bytes | None = None, link_id: int = 0) -> None:
        self.port = port
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True, link_id=link_id)
        self.latest: dict[str, Any] = {}
        self.history: dict[str, deque[Any]] = defaultdict(lambda: deque(maxlen=HISTORY_PER_TYPE))
        self.counts: dict[str, int] = defaultdict(int)
        self.texts: list[str] = []
        self.acks: list[Any] = []
        self.log: list[tuple[float, Any]] = []
        self.keep_log = False

    @property
    def mav(self) -> Any:
        return self.conn.mav

    def _take(self, msg: Any) -> None:
        kind = msg.get_type()
        self.latest[kind] = msg
        self.history[kind].append(msg)
        self.counts[kind] += 1
        if kind == "STATUSTEXT":
            self.texts.append(msg.text)
        elif kind == "COMMAND_ACK":
            self.acks.append(msg)
        if self.keep_log:
            self.log.append((time.monotonic(), msg))

    def pump(
        self,
        duration_s: float,
        *,
        until: Callable[[], bool] | None = None,
        every: Callable[[], None] | None = None,
    ) -> bool:
        """Read for duration_s (calling `every` each pass); True as soon as `until()`."""
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            got = False
            while (msg := self.conn.recv_msg()) is not None:
                got = True
                if msg.get_type() != "BAD_DATA":
                    self._take(msg)
            if every is not None:
                every()
            if until is not None and until():
                return True
            if not got:
                time.sleep(0.001)
        return until() if until is not None else True

    def wait_for(
        self,
        kind: str,
        timeout_s: float = 5.0,
        pred: Callable[[Any], bool] | None = None,
        every: Callable[[], None] | None = None,
        since: int | None = None,
    ) -> Any:
        """The next `kind` message (after the `since`-th one) matching `pred`, or None."""
        before = self.counts[kind] if since is None else since
        found: list[Any] = []
        scanned = [before]

        def check() -> bool:
            history = self.history[kind]
            first = self.counts[kind] - len(history)
            for i in range(max(scanned[0], first), self.counts[kind]):
                msg = history[i - first]
                if pred is None or pred(msg):
                    found.append(msg)
                    return True
            scanned[0] = self.counts[kind]
            return False

        self.pump(timeout_s, until=check, every=every)
        return found[0] if found else None

    def command(
        self,
        command: int,
        *params: float,
        timeout_s: float = 3.0,
        every: Callable[[], None] | None = None,
        target_component: int = 1,
    ) -> Any:
        """COMMAND_LONG to (1, target_component); the matching COMMAND_ACK or None."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        n_before = len(self.acks)
        self.mav.command_long_send(1, target_component, command, 0, *p)
        found: list[Any] = []

        def acked() -> bool:
            for ack in self.acks[n_before:]:
                if ack.command == command:
                    found.append(ack)
                    return True
            return False

        self.pump(timeout_s, until=acked, every=every)
        return found[0] if found else None

    def send_setpoint(
        self,
        q_ned=(1.0, 0.0, 0.0, 0.0),
        thrust: float = 0.6,
        mask: int = 7,
        rates=(0.0, 0.0, 0.0),
        target=(1, 1),
    ) -> None:
        self.mav.set_attitude_target_send(
            0, target[0], target[1], mask, list(q_ned), rates[0], rates[1], rates[2], thrust
        )

    def streamer(self, rate_hz: float = 50.0, **setpoint: Any) -> Callable[[], None]:
        """A callable for `every=` that sends set-points at rate_hz."""
        state = {"next": 0.0, "sent": 0, "kwargs": setpoint}

        def tick() -> None:
            now = time.monotonic()
            if now >= state["next"]:
                self.send_setpoint(**state["kwargs"])
                state["sent"] += 1
                state["next"] = now + 1.0 / rate_hz

        tick.state = state  # type: ignore[attr-defined]
        return tick

    def close(self) -> None:
        self.conn.close()


@dataclass
class SimProcess:
    proc: subprocess.Popen
    ready_line: str
    clients: list[Client]
    mocap_port: int | None
    stdout_tail: list[str] = field(default_factory=list)

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 15.0) -> tuple[int, str, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            out, err = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
        for c in self.clients:
            c.close()
        return self.proc.returncode, out, err

    def stop_and_summary(self, sig: int = signal.SIGINT) -> dict[str, float]:
        rc, out, err = self.stop(sig)
        assert rc == 0, (rc, out, err)
        lines = [line for line in out.splitlines() if line.startswith("flypend-sim stopped:")]
        assert len(lines) == 1, out
        return parse_summary(lines[0])


def start_sim(
    *args: str,
    n_clients: int = 1,
    mocap: bool = True,
    signing_keys: list[bytes | None] | None = None,
    extra_mavlink: list[str] | None = None,
) -> SimProcess:
    """`flypend-sim` with one udpout link per client and a mocap port; waits until ready."""
    ports = [free_udp_port() for _ in range(n_clients)]
    keys = signing_keys or [None] * n_clients
    clients = [
        Client(p, signing_key=k, link_id=i)
        for i, (p, k) in enumerate(zip(ports, keys, strict=True))
    ]
    mocap_port = free_udp_port() if mocap else None
    cmd = [sys.executable, "-m", "vehicle_sim.cli"]
    for p in ports:
        cmd += ["--mavlink", f"udpout:127.0.0.1:{p}"]
    for url in extra_mavlink or []:
        cmd += ["--mavlink", url]
    if not ports and not extra_mavlink:
        cmd += ["--mavlink", "off"]
    cmd += ["--mocap-out", f"127.0.0.1:{mocap_port}" if mocap else "off"]
    cmd += list(args)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = _read_ready(proc)
    sim = SimProcess(proc, line, clients, mocap_port)
    for c in clients:
        # udpin can transmit once the vehicle has spoken (its first datagram, even one
        # this client cannot verify, gives the address).
        if not c.pump(10.0, until=lambda c=c: bool(c.conn.clients)):
            sim.stop()
            raise AssertionError("flypend-sim sent nothing")
    return sim


def _read_ready(proc: subprocess.Popen) -> str:
    import selectors

    sel = selectors.DefaultSelector()
    assert proc.stdout is not None
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < deadline:
        if sel.select(timeout=0.2):
            line = proc.stdout.readline()
            if line.startswith("flypend-sim ready:"):
                return line.strip()
            if not line:
                break
        if proc.poll() is not None:
            break
    proc.kill()
    out, err = proc.communicate()
    raise AssertionError(f"flypend-sim did not start: {out!r} {err!r}")


def engage_offboard(client: Client, stream: Callable[[], None], stream_s: float = 1.2) -> None:
    """PX4 engage sequence: stream set-points, OFFBOARD, arm (asserting each ACK)."""
    client.pump(stream_s, every=stream)
    ack = client.command(176, 1, 6, every=stream)
    assert ack is not None and ack.result == MAV_RESULT_ACCEPTED, ack
    ack = client.command(400, 1, every=stream)
    assert ack is not None and ack.result == MAV_RESULT_ACCEPTED, ack


# --- in-process, lockstep: the simulator's own loop without sockets or clocks -------------


class FakeConn:
    """Stands in for a pymavlink connection: datagrams in `inbox`, sent bytes in `outbox`."""

    def __init__(self, url: str, source_system: int = 1, source_component: int = 1, **_: Any):
        self.url = url
        self.mav = mavlink.MAVLink(self, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.inbox: deque[bytes] = deque()
        self.outbox: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.outbox.append(bytes(buf))

    def recv_msg(self) -> Any:
        msg = self.mav.parse_char(b"")
        while msg is None and self.inbox:
            msg = self.mav.parse_char(self.inbox.popleft())
        return msg

    def setup_signing(
        self,
        secret_key,
        sign_outgoing=True,
        allow_unsigned_callback=None,
        initial_timestamp=None,
        link_id=None,
    ) -> None:
        self.mav.signing.secret_key = secret_key
        self.mav.signing.sign_outgoing = sign_outgoing
        self.mav.signing.allow_unsigned_callback = allow_unsigned_callback
        self.mav.signing.link_id = link_id or 0
        self.mav.signing.timestamp = initial_timestamp or 1

    def close(self) -> None:
        pass


class GroundSide:
    """A ground station (255/190) wired to a FakeConn."""

    def __init__(self, conn: FakeConn) -> None:
        self.vehicle_conn = conn
        self.mav = mavlink.MAVLink(self, srcSystem=255, srcComponent=190)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.received: list[Any] = []
        self._read = 0

    def write(self, buf: bytes) -> None:
        self.vehicle_conn.inbox.append(bytes(buf))

    def collect(self) -> list[Any]:
        out = self.vehicle_conn.outbox
        new = []
        for buf in out[self._read :]:
            for msg in self.parser.parse_buffer(buf) or []:
                new.append(msg)
        self._read = len(out)
        self.received.extend(new)
        return new

    def of_type(self, kind: str) -> list[Any]:
        self.collect()
        return [m for m in self.received if m.get_type() == kind]

    def texts(self) -> list[str]:
        return [m.text for m in self.of_type("STATUSTEXT")]

    def last(self, kind: str) -> Any:
        msgs = self.of_type(kind)
        return msgs[-1] if msgs else None

    def command(self, command: int, *params: float) -> None:
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, command, 0, *p)

    def send_setpoint(
        self, q_ned=(1.0, 0.0, 0.0, 0.0), thrust: float = 0.6, mask: int = 7, rates=(0.0, 0.0, 0.0)
    ) -> None:
        self.mav.set_attitude_target_send(0, 1, 1, mask, list(q_ned), *rates, thrust)


class Lockstep:
    """`RealtimeSimulator` built from CLI flags, run without a clock, one fake link."""

    def __init__(self, *flags: str) -> None:
        from vehicle_sim.cli import options_from_args
        from vehicle_sim.realtime import RealtimeSimulator

        options = options_from_args(["--mavlink", "fake", "--mocap-out", "off", *flags])
        self.sim = RealtimeSimulator(options, connect=FakeConn)
        assert self.sim.vehicle is not None
        self.gcs = GroundSide(self.sim.vehicle.links[0].conn)

    @property
    def t_s(self) -> float:
        return self.sim.t_s

    def run(
        self, seconds: float, every: Callable[[float], None] | None = None, period_s: float = 0.02
    ) -> None:
        """Advance `seconds` in passes of 2 ms, calling every(t) each `period_s`."""
        sim = self.sim
        assert sim.vehicle is not None
        end = sim.t_s + seconds - 1e-9
        next_call = sim.t_s
        while sim.t_s < end:
            if every is not None and sim.t_s >= next_call - 1e-9:
                every(sim.t_s)
                next_call += period_s
            sim.vehicle.receive(sim.t_s)
            sim.advance(2)
            sim.vehicle.send_telemetry(sim.t_s, sim.truth)

    def engage_px4(self, thrust: float = 0.6) -> Callable[[float], None]:
        def stream(_t: float) -> None:
            self.gcs.send_setpoint(thrust=thrust)

        self.run(1.1, stream)
        self.gcs.command(176, 1, 6)
        self.run(0.05, stream)
        self.gcs.command(400, 1)
        self.run(0.05, stream)
        return stream
