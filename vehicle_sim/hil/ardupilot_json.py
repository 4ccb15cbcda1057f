"""ArduPilot SITL's JSON physics backend: flypend-sim is the physics, SITL the vehicle.

SITL (`arducopter --model JSON:HOST`) sends one servo packet per frame to UDP 9002
(+10 per instance), from an ephemeral port, and waits for one state line back before its
next frame: lockstep, so SITL's clock is the physics' clock.

Servo packet, little-endian, packed: uint16 magic (18458: 16 channels, 29569: 32
channels), uint16 frame_rate (Hz), uint32 frame_count (+1 per frame, restarts with
SITL), uint16 pwm[16 | 32] (µs, SERVO1..N).

State line: a JSON object between newlines with `timestamp` (s), `imu.gyro` (rad/s, FRD),
`imu.accel_body` (m/s², FRD specific force), `position` and `velocity` (NED) and
`quaternion` (w, x, y, z, NED -> FRD). SITL's parser reads each vector at a fixed offset
after `"key":`, so the line has no spaces; it parses the last complete line of what it
received, hence the leading newline. SITL resends a frame it got no answer to after about
a second: a repeated frame_count gets the same answer again, without a physics step. A
frame_count that goes back is a restarted SITL: the physics carries on.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass

from gcs.core.knock import Knock
from vehicle_sim.hil.knock_port import KnockPort, knock_port_counters
from vehicle_sim.hil.motor_model import ARDUPILOT_CURVE, MotorLayout, ThrustCurve
from vehicle_sim.hil.physics import (
    FirmwareState,
    HilPhysics,
    RealTimeCap,
    physics_params,
    warm_up,
)
from vehicle_sim.mocap_out import MocapOut
from vehicle_sim.params import SimParams

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 9002
MAGIC_16 = 18458
MAGIC_32 = 29569
_HEADER = struct.Struct("<HHI")
PACKET_BYTES = {MAGIC_16: _HEADER.size + 2 * 16, MAGIC_32: _HEADER.size + 2 * 32}
MIN_FRAME_RATE_HZ = 100
MAX_FRAME_RATE_HZ = 10_000


@dataclass(frozen=True)
class ServoPacket:
    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]


class BadPacketError(ValueError):
    """A datagram that is not a servo packet (dropped and counted)."""


def parse_servo_packet(data: bytes) -> ServoPacket:
    if len(data) < _HEADER.size:
        raise BadPacketError(f"{len(data)} bytes")
    magic, rate, count = _HEADER.unpack_from(data)
    size = PACKET_BYTES.get(magic)
    if size is None:
        raise BadPacketError(f"magic {magic}")
    if len(data) != size:
        raise BadPacketError(f"{len(data)} bytes for magic {magic}")
    if not MIN_FRAME_RATE_HZ <= rate <= MAX_FRAME_RATE_HZ:
        raise BadPacketError(f"frame rate {rate} Hz")
    channels = (size - _HEADER.size) // 2
    pwm = struct.unpack_from(f"<{channels}H", data, _HEADER.size)
    return ServoPacket(rate, count, pwm)


def encode_servo_packet(packet: ServoPacket) -> bytes:
    """The firmware's half (for tests and scripted peers)."""
    magic = MAGIC_16 if len(packet.pwm_us) == 16 else MAGIC_32
    if len(packet.pwm_us) not in (16, 32):
        raise ValueError(f"16 or 32 channels, got {len(packet.pwm_us)}")
    return _HEADER.pack(magic, packet.frame_rate_hz, packet.frame_count) + struct.pack(
        f"<{len(packet.pwm_us)}H", *packet.pwm_us
    )


def _vec(v) -> str:
    return "[" + ",".join(f"{float(x):.7g}" for x in v) + "]"


def encode_state(state: FirmwareState) -> bytes:
    return (
        f'\n{{"timestamp":{state.t_s:.9f},"imu":{{"gyro":{_vec(state.gyro_frd_rad_s)},'
        f'"accel_body":{_vec(state.accel_frd_m_s2)}}},"position":{_vec(state.pos_ned_m)},'
        f'"velocity":{_vec(state.vel_ned_m_s)},"quaternion":{_vec(state.quat_ned_frd_wxyz)}}}\n'
    ).encode()


class ArduPilotJsonPhysics:
    """The UDP end of SITL's JSON backend around a `HilPhysics`."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        base_params: SimParams | None = None,
        layout: MotorLayout | None = None,
        curve: ThrustCurve = ARDUPILOT_CURVE,
        mocap: MocapOut | None = None,
        knocks: tuple[Knock, ...] = (),
        silence_timeout_s: float = 5.0,
        log: Callable[[str], None] = print,
        physics_options: dict | None = None,
        max_speed: float | None = 1.0,
        knock_urls: tuple[str, ...] = (),
        resend_guard_s: float = 0.5,
    ) -> None:
        self.physics_options = physics_options or {}
        self.cap = RealTimeCap(max_speed)
        self.base_params = base_params or SimParams()
        self.layout = layout or MotorLayout()
        self.curve = curve
        self.mocap = mocap
        self.knocks = knocks
        self.silence_timeout_s = silence_timeout_s
        self._log = log
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()[:2]
        self.knock_ports: list[KnockPort] = []
        try:
            for url in knock_urls:
                self.knock_ports.append(KnockPort(url, self._knock_now, log))
        except Exception:
            self.close()
            raise
        self.physics: HilPhysics | None = None
        self._last_count: int | None = None
        self._last_reply = b""
        self._last_rx_s: float | None = None
        self._answered_at_s = -math.inf
        self.resend_guard_s = resend_guard_s
        self.outcome = "running"
        self.pwm_max_us = 0
        self.counters = {
            "frames": 0,
            "bad_packets": 0,
            "repeats": 0,
            "crossed_resends": 0,
            "restarts": 0,
            "skipped_frames": 0,
            "rate_changes": 0,
            "send_errors": 0,
        }
        warm_up(self.base_params)

    # --- one datagram ------------------------------------------------------------------

    def handle(self, data: bytes, addr) -> bytes | None:
        """Step the physics for one servo packet; the state line to send back, or None."""
        try:
            packet = parse_servo_packet(data)
        except BadPacketError:
            self.counters["bad_packets"] += 1
            return None
        if self._last_count is not None and packet.frame_count == self._last_count:
            if time.monotonic() - self._answered_at_s < self.resend_guard_s:
                # SITL resent the frame while our answer was on its way (it resends after
                # 1 s without one). A second answer would wait in its socket and make it
                # apply every state one frame late from then on, one more per copy.
                self.counters["crossed_resends"] += 1
                return None
            self.counters["repeats"] += 1
            return self._last_reply
        if self.physics is None:
            self.physics = HilPhysics(
                physics_params(self.base_params, 1.0 / packet.frame_rate_hz),
                self.layout,
                self.curve,
                mocap=self.mocap,
                knocks=self.knocks,
                log=self._log,
                **self.physics_options,
            )
        elif packet.frame_count < self._last_count:
            # SITL restarted: its clock starts again, the world (and the mocap's clock)
            # carries on; SITL skips the one frame whose time step looks too large.
            self.counters["restarts"] += 1
            self._log(f"sim: firmware restarted (frame {packet.frame_count})")
        elif packet.frame_count > self._last_count + 1:
            self.counters["skipped_frames"] += packet.frame_count - self._last_count - 1
        physics = self.physics
        frame_dt_s = 1.0 / packet.frame_rate_hz
        if not math.isclose(frame_dt_s, physics.dt_s, rel_tol=1e-9):
            # SITL walks its frame rate towards SIM_RATE_HZ 1 Hz per frame
            self.counters["rate_changes"] += 1
            physics.set_step(frame_dt_s)
        motors = packet.pwm_us[:4]
        self.pwm_max_us = max(self.pwm_max_us, *motors)
        physics.command(motors)
        physics.advance(1)
        self.counters["frames"] += 1
        self._last_count = packet.frame_count
        self._last_reply = encode_state(physics.firmware_state())
        return self._last_reply

    def _knock_now(self, impulse_Ns: float, axis: str, target: str) -> str | None:
        if self.physics is None:
            return "knock refused: the firmware has not started the physics"
        return self.physics.knock_now(impulse_Ns, axis, target)

    # --- the loop ----------------------------------------------------------------------

    def run(self, should_stop: Callable[[], bool], poll_s: float = 0.1) -> str:
        """Serve until `should_stop()` or the firmware falls silent: 'stopped' or
        'firmware_lost'."""
        fds = [self.sock, *(fd for port in self.knock_ports if (fd := port.fileno()) is not None)]
        while not should_stop():
            ready, _, _ = select.select(fds, [], [], poll_s)
            now = time.monotonic()
            for port in self.knock_ports:
                port.poll(now)
            if self.sock not in ready:
                ready = []
            if not ready:
                if self._last_rx_s is not None and now - self._last_rx_s > self.silence_timeout_s:
                    self._log(
                        f"sim: firmware silent for {now - self._last_rx_s:.1f} s after frame "
                        f"{self._last_count}; stopping"
                    )
                    self.outcome = "firmware_lost"
                    return self.outcome
                continue
            # drain what is queued, answering each frame in order
            for _ in range(64):
                try:
                    data, addr = self.sock.recvfrom(4096)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self.counters["bad_packets"] += 1
                    break
                reply = self.handle(data, addr)
                if reply is None:
                    continue
                if self.physics is not None:
                    self.cap.wait(self.physics.t_s)
                self._last_rx_s = now
                try:
                    self.sock.sendto(reply, addr)
                except OSError:
                    self.counters["send_errors"] += 1
                self._answered_at_s = time.monotonic()
        self.outcome = "stopped"
        return self.outcome

    def summary(self) -> str:
        p = self.physics
        items = {
            "outcome": self.outcome,
            "sim_s": f"{p.t_s:.3f}" if p else "0.000",
            **self.counters,
            "stand_released_s": (
                f"{p.stand_released_at_s:.3f}" if p and p.stand_released_at_s is not None else "no"
            ),
            "fell_s": f"{p.fell_at_s:.3f}" if p and p.fell_at_s is not None else "no",
            "knocks": p.knocks_delivered if p else 0,
            **knock_port_counters(self.knock_ports),
            "motor_pwm_max_us": self.pwm_max_us,
            "mocap_frames": self.mocap.frames_sent if self.mocap else 0,
        }
        return " ".join(f"{k}={v}" for k, v in items.items())

    def close(self) -> None:
        self.sock.close()
        for port in self.knock_ports:
            port.close()
        if self.mocap is not None:
            self.mocap.close()
