"""PX4's Simulator MAVLink API: flypend-sim is the simulator, PX4 the vehicle.

- `px4-tcp[:PORT]`: PX4 SITL (`simulator_mavlink`) connects as a TCP client to
  127.0.0.1:4560 (+instance); flypend-sim listens and accepts it.
- `px4-serial:DEVICE[:BAUD]`: a PX4 board in HITL (SYS_HITL 1) on its USB or serial
  link. The same messages go over the wire, and everything else the board sends is
  forwarded to the `--mavlink` endpoints (and what they send back, to the board), so a
  ground station talks to the board through flypend-sim.

Every `SENSOR_PERIOD_STEPS` physics steps (4 ms, PX4's IMU_INTEG_RATE 250 Hz) the
simulator sends HIL_SENSOR (IMU; the magnetometer in every `MAG_EVERY`-th, the barometer
in every `SLOW_EVERY`-th),
HIL_GPS every `GPS_EVERY` and HIL_STATE_QUATERNION every `SLOW_EVERY`. PX4 answers with
HIL_ACTUATOR_CONTROLS: controls[0..3] are the motor outputs 0..1 (zero while disarmed),
`flags` bit 0 says PX4 runs in lockstep. In lockstep (SITL) the simulator waits after
each HIL_SENSOR for the controls stamped with that sensor time before stepping on, so
PX4's clock is the physics' clock. PX4 publishes no outputs in some states (OFFBOARD
before its first set-point): after `LOCKSTEP_WAIT_S` without an answer the simulator
runs in real time, applying the latest controls, until PX4 answers again. Without
lockstep (a real board runs on its own clock) the simulator runs in real time and applies
the latest controls.
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections.abc import Callable

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from vehicle_sim.hil.knock_port import (
    KnockPort,
    ack_bytes,
    answer_knock,
    is_knock,
    knock_port_counters,
)
from vehicle_sim.hil.motor_model import PX4_CURVE, MotorLayout
from vehicle_sim.hil.options import HilOptions
from vehicle_sim.hil.physics import HilPhysics, RealTimeCap, warm_up
from vehicle_sim.hil.px4_sensors import Px4SensorEncoder
from vehicle_sim.mocap_out import MocapOut
from vehicle_sim.params import SimParams

SENSOR_PERIOD_STEPS = 4
MAG_EVERY = 2  # 125 Hz
SLOW_EVERY = 5  # barometer, ground truth: 50 Hz
GPS_EVERY = 25  # 10 Hz
HIL_ACTUATOR_CONTROLS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
MODE_FLAG_ARMED = 128
LOCKSTEP_FLAG = 1
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
# wall time to wait for PX4's answer to one HIL_SENSOR before running on in real time
LOCKSTEP_WAIT_S = 0.05


class TcpServerLink:
    """The listening end PX4 SITL connects to; one client at a time."""

    def __init__(self, host: str, port: int) -> None:
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.server.bind((host, port))
            self.server.listen(1)
        except OSError:
            self.server.close()
            raise
        self.address = self.server.getsockname()[:2]
        self.conn: socket.socket | None = None

    def wait_connected(self, should_stop: Callable[[], bool]) -> bool:
        while not should_stop():
            ready, _, _ = select.select([self.server], [], [], 0.1)
            if ready:
                self.conn, _ = self.server.accept()
                self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.conn.setblocking(False)
                return True
        return False

    def fileno(self) -> int:
        assert self.conn is not None
        return self.conn.fileno()

    def read(self) -> bytes | None:
        """Bytes available now (b"" if none); None when the peer closed the link."""
        assert self.conn is not None
        try:
            data = self.conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            return None
        return data if data else None

    def write(self, data: bytes) -> bool:
        assert self.conn is not None
        try:
            self.conn.sendall(data)
        except OSError:
            return False
        return True

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
        self.server.close()


class SerialLink:
    """A board's USB or serial port (or a pty), raw 8N1, non-blocking."""

    def __init__(self, device: str, baud: int) -> None:
        import serial  # pyserial, a pymavlink dependency

        self.port = serial.Serial(device, baud, timeout=0, write_timeout=1.0)
        self.address = None

    def wait_connected(self, should_stop: Callable[[], bool]) -> bool:
        return not should_stop()

    def fileno(self) -> int:
        return self.port.fileno()

    def read(self) -> bytes | None:
        try:
            return self.port.read(65536)
        except Exception:
            return None

    def write(self, data: bytes) -> bool:
        try:
            self.port.write(data)
        except Exception:
            return False
        return True

    def close(self) -> None:
        self.port.close()


class Px4HilPhysics:
    """PX4's simulator link (TCP or serial) around a `HilPhysics`."""

    def __init__(
        self,
        options: HilOptions,
        *,
        layout: MotorLayout | None = None,
        mocap: MocapOut | None = None,
        base_params: SimParams | None = None,
        log: Callable[[str], None] = print,
        physics_options: dict | None = None,
        max_speed: float | None = 1.0,
    ) -> None:
        self.options = options
        self.cap = RealTimeCap(max_speed)
        self.layout = layout or MotorLayout(options.frame)
        self.mocap = mocap
        self.base_params = base_params or SimParams()
        self._log = log
        mode = options.mode
        self.link: TcpServerLink | SerialLink
        if mode.name == "px4-tcp":
            self.link = TcpServerLink(mode.host, mode.port)
        else:
            self.link = SerialLink(mode.device, mode.baud)
        self.address = self.link.address
        self.encoder = Px4SensorEncoder()
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.forward: list = []
        self.knock_ports: list[KnockPort] = []
        self.board_sysid = 1
        try:
            for url in options.mavlink:
                if mode.name == "px4-serial":
                    self.forward.append(mavutil.mavlink_connection(url, source_system=255))
                else:
                    self.knock_ports.append(KnockPort(url, self._knock_now, log))
        except Exception:
            self.close()
            raise
        self.physics = HilPhysics(
            self.base_params,
            self.layout,
            PX4_CURVE,
            mocap=mocap,
            knocks=options.knocks,
            log=log,
            **(physics_options or {}),
        )
        warm_up(self.base_params)
        self.controls = (0.0, 0.0, 0.0, 0.0)
        self.armed = False
        self.lockstep = False
        self._controls_usec = -1
        self._last_rx_s: float | None = None
        self.outcome = "running"
        self.counters = {
            "sensors": 0,
            "controls": 0,
            "bad_data": 0,
            "to_gcs": 0,
            "to_board": 0,
            "write_errors": 0,
            "lockstep_stalls": 0,
            "knocks_refused": 0,
        }

    def _knock_now(self, impulse_Ns: float, axis: str, target: str) -> str | None:
        return self.physics.knock_now(impulse_Ns, axis, target)

    # --- incoming ----------------------------------------------------------------------

    def _take(self, data: bytes) -> None:
        try:
            messages = self._parser.parse_buffer(data) or []
        except Exception:
            self.counters["bad_data"] += 1
            return
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                self.counters["bad_data"] += 1
                continue
            self._last_rx_s = time.monotonic()
            if msg.get_msgId() == HIL_ACTUATOR_CONTROLS:
                controls = tuple(float(c) for c in msg.controls[:4])
                if not all(math.isfinite(c) for c in controls):
                    self.counters["bad_data"] += 1
                    continue
                self.controls = controls
                self.armed = bool(msg.mode & MODE_FLAG_ARMED)
                self.lockstep = bool(msg.flags & LOCKSTEP_FLAG)
                self._controls_usec = int(msg.time_usec)
                self.counters["controls"] += 1
                continue
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.board_sysid = msg.get_srcSystem()
            if self.forward:
                buf = msg.get_msgbuf()
                for conn in self.forward:
                    try:
                        conn.write(buf)
                        self.counters["to_gcs"] += 1
                    except OSError:
                        self.counters["write_errors"] += 1

    def _read_link(self, timeout_s: float) -> bool:
        """Wait up to timeout_s for the firmware (and the forwarded ground stations);
        False when the firmware's link closed."""
        fds = [self.link.fileno()]
        fds += [fd for port in self.knock_ports if (fd := port.fileno()) is not None]
        for conn in self.forward:
            fd = getattr(conn, "fd", None) or getattr(getattr(conn, "port", None), "fileno", None)
            if isinstance(fd, int):
                fds.append(fd)
        ready, _, _ = select.select(fds, [], [], max(0.0, timeout_s))
        if self.link.fileno() in ready:
            data = self.link.read()
            if data is None:
                return False
            if data:
                self._take(data)
        self._pump_gcs()
        return True

    def _pump_gcs(self) -> None:
        now = time.monotonic()
        for port in self.knock_ports:
            port.poll(now)
        for conn in self.forward:
            for _ in range(100):
                try:
                    msg = conn.recv_msg()
                except Exception:
                    self.counters["bad_data"] += 1
                    break
                if msg is None:
                    break
                if msg.get_type() == "BAD_DATA":
                    self.counters["bad_data"] += 1
                    continue
                if is_knock(msg):
                    self._answer_knock(conn, msg)
                    continue
                if self.link.write(msg.get_msgbuf()):
                    self.counters["to_board"] += 1
                else:
                    self.counters["write_errors"] += 1

    def _answer_knock(self, conn, msg) -> None:
        """The station's knock, taken out of the board's stream and answered as the board."""
        result = answer_knock(msg, self._knock_now, self._log)
        if result != ACCEPTED:
            self.counters["knocks_refused"] += 1
        try:
            conn.write(ack_bytes(msg, result, self.board_sysid, 1))
        except OSError:
            self.counters["write_errors"] += 1

    # --- outgoing ----------------------------------------------------------------------

    def _send_sensors(self, time_usec: int) -> None:
        state = self.physics.firmware_state()
        n = self.counters["sensors"]
        out = self.encoder.hil_sensor(
            time_usec, state, with_mag=n % MAG_EVERY == 0, with_baro=n % SLOW_EVERY == 0
        )
        if n % GPS_EVERY == 0:
            out += self.encoder.hil_gps(time_usec, state)
        if n % SLOW_EVERY == 0:
            out += self.encoder.hil_state_quaternion(time_usec, state)
        if not self.link.write(out):
            self.counters["write_errors"] += 1
        self.counters["sensors"] += 1

    # --- the loop ----------------------------------------------------------------------

    def run(self, should_stop: Callable[[], bool]) -> str:
        if not self.link.wait_connected(should_stop):
            self.outcome = "stopped"
            return self.outcome
        self._log(f"sim: {self.options.mode.name} connected")
        physics = self.physics
        period_s = SENSOR_PERIOD_STEPS * physics.dt_s
        next_wall = time.monotonic()
        timeout = self.options.silence_timeout_s
        starved = False
        while not should_stop():
            # PX4's clock starts one sensor period in: time 0 would read as "unset"
            time_usec = round((physics.t_s + period_s) * 1e6)
            if self.lockstep and not starved:
                self.cap.wait(physics.t_s)
            self._send_sensors(time_usec)
            if self.lockstep and not starved:
                deadline = time.monotonic() + LOCKSTEP_WAIT_S
                while self._controls_usec < time_usec and not should_stop():
                    left = deadline - time.monotonic()
                    if left <= 0.0:
                        # PX4 publishes no outputs in some states (a mode without
                        # set-points): run in real time until its controls come back
                        starved = True
                        self.counters["lockstep_stalls"] += 1
                        next_wall = time.monotonic()
                        break
                    if not self._read_link(left):
                        return self._lost()
            else:
                next_wall += period_s
                while True:
                    wait = next_wall - time.monotonic()
                    if not self._read_link(max(0.0, wait)):
                        return self._lost()
                    if wait <= 0.0:
                        break
                if next_wall < time.monotonic() - 0.5:
                    next_wall = time.monotonic()  # a host pause: slip, do not race
                if starved and self._controls_usec >= time_usec:
                    starved = False
            if self._last_rx_s is not None and time.monotonic() - self._last_rx_s > timeout:
                return self._lost()
            physics.command(self.controls if self.armed else (0.0, 0.0, 0.0, 0.0))
            physics.advance(SENSOR_PERIOD_STEPS)
        self.outcome = "stopped"
        return self.outcome

    def _lost(self) -> str:
        self._log(
            f"sim: firmware silent for {self.options.silence_timeout_s:g} s at "
            f"t={self.physics.t_s:.3f} s (or its link closed); stopping"
        )
        self.outcome = "firmware_lost"
        return self.outcome

    def summary(self) -> str:
        p = self.physics
        items = {
            "outcome": self.outcome,
            "sim_s": f"{p.t_s:.3f}",
            **self.counters,
            "lockstep": int(self.lockstep),
            **knock_port_counters(self.knock_ports),
            "stand_released_s": (
                f"{p.stand_released_at_s:.3f}" if p.stand_released_at_s is not None else "no"
            ),
            "fell_s": f"{p.fell_at_s:.3f}" if p.fell_at_s is not None else "no",
            "knocks": p.knocks_delivered,
            "mocap_frames": self.mocap.frames_sent if self.mocap else 0,
        }
        return " ".join(f"{k}={v}" for k, v in items.items())

    def close(self) -> None:
        self.link.close()
        for conn in self.forward:
            conn.close()
        for port in self.knock_ports:
            port.close()
        if self.mocap is not None:
            self.mocap.close()


__all__ = ["Px4HilPhysics", "SerialLink", "TcpServerLink"]
