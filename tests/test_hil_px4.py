"""`flypend-sim --hil px4-tcp` and `px4-serial`: PX4's Simulator MAVLink API.

Without firmware: the sensor messages' fields and flags, lockstep with a scripted PX4
over TCP, and the HITL serial link on a pty pair with a scripted board: the lockstep-free
exchange in real time and the forwarding of the board's other traffic to `--mavlink` and
back. With firmware (FLYPEND_PX4_SITL): PX4 SITL boots on the physics, says it is ready,
arms in OFFBOARD and takes off with the pendulum.
"""

from __future__ import annotations

import math
import os
import pty
import select
import socket
import threading
import time
import tty

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from vehicle_sim.hil.motor_model import PX4_CURVE, MotorLayout
from vehicle_sim.hil.options import HilMode, HilOptions, parse_hil_mode
from vehicle_sim.hil.physics import HilPhysics
from vehicle_sim.hil.px4_mavlink import Px4HilPhysics
from vehicle_sim.hil.px4_sensors import (
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_GYRO,
    FIELDS_MAG,
    Home,
    Px4SensorEncoder,
    pressure_hpa,
)
from vehicle_sim.params import SimParams

G = SimParams().g_m_s2


def _decode(buf: bytes):
    parser = mavlink.MAVLink(None)
    return parser.parse_buffer(buf)


def test_fields_updated_bits_are_px4s():
    assert FIELDS_ACCEL == 0b111 and FIELDS_GYRO == 0b111000 and FIELDS_MAG == 0b111000000
    assert FIELDS_BARO == 0b1101000000000


def test_sensor_messages_at_rest_on_the_ground():
    physics = HilPhysics(SimParams(), MotorLayout("x"), PX4_CURVE)
    physics.advance(4)
    state = physics.firmware_state()
    enc = Px4SensorEncoder()
    (imu,) = _decode(enc.hil_sensor(4000, state, with_mag=True, with_baro=True))
    assert imu.get_type() == "HIL_SENSOR" and imu.time_usec == 4000 and imu.id == 0
    assert imu.fields_updated == FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO
    np.testing.assert_allclose([imu.xacc, imu.yacc, imu.zacc], [0, 0, -G], atol=1e-5)
    assert imu.abs_pressure == pytest.approx(pressure_hpa(Home().alt_m), rel=1e-6)
    assert imu.pressure_alt == pytest.approx(Home().alt_m)
    # X frame: PX4's body points 45° right of north, so north's field is 45° to its left
    mag_h = math.hypot(*Home().mag_ned_gauss[:2])
    heading_of_field = math.degrees(math.atan2(imu.ymag, imu.xmag))
    decl = math.degrees(math.atan2(Home().mag_ned_gauss[1], Home().mag_ned_gauss[0]))
    assert heading_of_field == pytest.approx(-45.0 + decl, abs=0.01)
    assert math.hypot(imu.xmag, imu.ymag) == pytest.approx(mag_h, rel=1e-5)
    (imu_only,) = _decode(enc.hil_sensor(8000, state, with_mag=False, with_baro=False))
    assert imu_only.fields_updated == FIELDS_ACCEL | FIELDS_GYRO
    (gps,) = _decode(enc.hil_gps(4000, state))
    assert gps.fix_type == 3 and gps.lat == round(Home().lat_deg * 1e7)
    assert gps.alt == round(Home().alt_m * 1000)
    (truth,) = _decode(enc.hil_state_quaternion(4000, state))
    q = truth.attitude_quaternion
    assert math.degrees(2 * math.atan2(q[3], q[0])) == pytest.approx(45.0, abs=1e-4)


def test_hil_modes_parse():
    assert parse_hil_mode("px4-tcp") == HilMode("px4-tcp", host="127.0.0.1", port=4560)
    assert parse_hil_mode("px4-tcp:4567").port == 4567
    m = parse_hil_mode("px4-serial:/dev/ttyACM0")
    assert (m.device, m.baud) == ("/dev/ttyACM0", 921600)
    assert parse_hil_mode("px4-serial:/dev/ttyUSB1:57600").baud == 57600
    with pytest.raises(ValueError, match="needs a device"):
        parse_hil_mode("px4-serial")


# --- a scripted PX4 -----------------------------------------------------------------------


class ScriptedPx4:
    """PX4's half: HIL_ACTUATOR_CONTROLS stamped with each HIL_SENSOR's time."""

    def __init__(self, write, *, lockstep: bool) -> None:
        self.write = write
        self.lockstep = lockstep
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.sensors: list = []
        self.gps = 0
        self.truth = 0
        self.other: list = []
        self.motor = 0.0
        self.armed = True

    def take(self, data: bytes) -> None:
        for msg in self.mav.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "HIL_SENSOR":
                self.sensors.append(msg)
                self.answer(msg.time_usec)
            elif kind == "HIL_GPS":
                self.gps += 1
            elif kind == "HIL_STATE_QUATERNION":
                self.truth += 1
            else:
                self.other.append(msg)

    def answer(self, time_usec: int) -> None:
        controls = [self.motor] * 4 + [0.0] * 12
        mode = 1 | (128 if self.armed else 0)
        msg = self.mav.hil_actuator_controls_encode(
            time_usec, controls, mode, 1 if self.lockstep else 0
        )
        self.write(msg.pack(self.mav))


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(server: Px4HilPhysics):
    stop = threading.Event()
    out = {}
    thread = threading.Thread(
        target=lambda: out.setdefault("outcome", server.run(stop.is_set)), daemon=True
    )
    thread.start()
    return stop, thread, out


def test_px4_tcp_lockstep_one_sensor_per_answer_and_motors_drive_the_physics():
    port = _free_tcp_port()
    options = HilOptions(mode=HilMode("px4-tcp", host="127.0.0.1", port=port), mocap_out=None)
    server = Px4HilPhysics(options, log=lambda _: None)
    stop, thread, _ = _serve(server)
    client = socket.create_connection(("127.0.0.1", port), timeout=2.0)
    px4 = ScriptedPx4(client.sendall, lockstep=True)
    px4.motor = 0.9  # output 0.9: thrust 0.35 x 0.9 + 0.65 x 0.81 = 0.84 of the maximum
    try:
        deadline = time.monotonic() + 20.0
        while len(px4.sensors) < 500 and time.monotonic() < deadline:
            px4.take(client.recv(65536))
    finally:
        stop.set()
        thread.join(5.0)
        client.close()
        server.close()
    stamps = np.array([m.time_usec for m in px4.sensors])
    assert len(stamps) >= 500
    np.testing.assert_array_equal(np.diff(stamps), 4000)  # one 4 ms step per answer
    assert px4.gps == pytest.approx(len(stamps) / 25, abs=2)
    assert px4.truth == pytest.approx(len(stamps) / 5, abs=2)
    mags = [m for m in px4.sensors if m.fields_updated & FIELDS_MAG]
    assert len(mags) == pytest.approx(len(stamps) / 2, abs=2)
    assert server.lockstep and server.counters["lockstep_stalls"] == 0
    assert server.physics.truth().pos_m[2] > 0.3  # it climbed on PX4's outputs
    assert server.physics.stand_released_at_s is not None


def test_px4_tcp_garbage_is_counted_and_a_closed_link_ends_the_run():
    port = _free_tcp_port()
    options = HilOptions(mode=HilMode("px4-tcp", host="127.0.0.1", port=port), mocap_out=None)
    server = Px4HilPhysics(options, log=lambda _: None)
    stop, thread, out = _serve(server)
    client = socket.create_connection(("127.0.0.1", port), timeout=2.0)
    px4 = ScriptedPx4(client.sendall, lockstep=True)
    try:
        for _ in range(50):
            px4.take(client.recv(65536))
        client.sendall(b"\xfd\x09" + os.urandom(3000))
        client.close()
        thread.join(10.0)
    finally:
        stop.set()
        thread.join(5.0)
        server.close()
    assert out.get("outcome") == "firmware_lost"
    assert server.counters["bad_data"] > 0


# --- HITL over a serial port (a pty pair) -------------------------------------------------


def test_px4_serial_hitl_exchange_and_forwarding_both_ways():
    board_fd, sim_fd = pty.openpty()
    tty.setraw(board_fd)
    sim_dev = os.ttyname(sim_fd)
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    gcs_port = gcs.port.getsockname()[1]
    options = HilOptions(
        mode=HilMode("px4-serial", device=sim_dev, baud=921600),
        mocap_out=None,
        mavlink=(f"udpout:127.0.0.1:{gcs_port}",),
    )
    server = Px4HilPhysics(options, log=lambda _: None)
    stop, thread, _ = _serve(server)
    board = ScriptedPx4(lambda b: os.write(board_fd, b), lockstep=False)
    board.motor = 0.0
    got_at_board = []
    try:
        # the board's own telemetry, which a ground station must see
        for k in range(20):
            hb = board.mav.heartbeat_encode(2, 12, 0, 0, 3, 3)
            os.write(board_fd, hb.pack(board.mav))
            att = board.mav.attitude_encode(k, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
            os.write(board_fd, att.pack(board.mav))
        deadline = time.monotonic() + 10.0
        seen = []
        while len(seen) < 30 and time.monotonic() < deadline:
            msg = gcs.recv_match(blocking=True, timeout=0.2)
            if msg is not None:
                seen.append(msg)
            while select.select([board_fd], [], [], 0)[0]:
                board.take(os.read(board_fd, 65536))
        # the ground station's command goes through to the board
        gcs.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not got_at_board:
            if select.select([board_fd], [], [], 0.1)[0]:
                board.take(os.read(board_fd, 65536))
            got_at_board = [m for m in board.other if m.get_type() == "COMMAND_LONG"]
        # a knock is the physics' to answer, in the board's name: it never reaches the board
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_USER_1, 0, 0.02, 1, 1, 0, 0, 0, 0)
        deadline = time.monotonic() + 5.0
        knock_ack = None
        while time.monotonic() < deadline and knock_ack is None:
            msg = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if msg is not None and msg.command == mavlink.MAV_CMD_USER_1:
                knock_ack = msg
            while select.select([board_fd], [], [], 0)[0]:
                board.take(os.read(board_fd, 65536))
        # then one second of the exchange alone, timed
        n0, t0 = len(board.sensors), time.monotonic()
        while time.monotonic() - t0 < 1.0:
            if select.select([board_fd], [], [], 0.05)[0]:
                board.take(os.read(board_fd, 65536))
        rate_hz = (len(board.sensors) - n0) / (time.monotonic() - t0)
    finally:
        stop.set()
        thread.join(5.0)
        server.close()
        gcs.close()
        os.close(board_fd)
    kinds = {m.get_type() for m in seen}
    assert {"HEARTBEAT", "ATTITUDE"} <= kinds  # board -> ground station
    assert got_at_board and got_at_board[0].command == 400  # ground station -> board
    board_hb = next(m for m in seen if m.get_type() == "HEARTBEAT")
    assert knock_ack is not None and knock_ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert (knock_ack.get_srcSystem(), knock_ack.get_srcComponent()) == (
        board_hb.get_srcSystem(),
        1,
    )
    assert not any(
        m.command == mavlink.MAV_CMD_USER_1 for m in board.other if m.get_type() == "COMMAND_LONG"
    )
    assert server.physics.knocks_delivered == 1
    assert not any(m.get_type() == "HIL_ACTUATOR_CONTROLS" for m in seen)  # HIL stays here
    assert not server.lockstep
    # no lockstep on a board: HIL_SENSOR at 250 Hz of wall time
    stamps = np.array([m.time_usec for m in board.sensors])
    np.testing.assert_array_equal(np.diff(stamps), 4000)
    assert 150.0 < rate_hz < 300.0, rate_hz
    assert server.counters["to_gcs"] >= 40 and server.counters["to_board"] >= 1


# --- real firmware ------------------------------------------------------------------------


def _px4_or_skip():
    from vehicle_sim import sitl

    try:
        return sitl.PX4Build.from_env()
    except sitl.FirmwareNotFoundError as exc:
        pytest.skip(f"real PX4 SITL needed: {exc}")


@pytest.mark.firmware
@pytest.mark.timeout(180)
def test_px4_boots_arms_in_offboard_and_takes_off_on_the_pendulum_physics():
    from benchmarks.firmware_attitude import Px4InTheLoop, take_off_px4

    hil = Px4InTheLoop(_px4_or_skip())
    try:
        hil.wait_heartbeat(30.0)
        # EKF2 converged on our sensors: SYS_STATUS's pre-arm bit ("Ready for takeoff")
        hil.wait_prearm_ok(90.0)
        physics = hil.physics
        assert physics.truth().landed
        hover = SimParams().hover_thrust_norm
        take_off_px4(hil, 1.0, hover, 40.0)
        hil.hold((0.0, 0.0, 0.0), hover, 1.0)
        truth = physics.truth()
        att = hil.mav.recv_match(type="ATTITUDE", blocking=True, timeout=2.0)
    finally:
        hil.close()
    assert physics.stand_released_at_s is not None
    assert truth.pos_m[2] > 0.9
    assert hil.physics_server.lockstep
    assert att is not None
    assert abs(att.roll) < math.radians(10) and abs(att.pitch) < math.radians(10)
