"""`flypend-sim --hil ardupilot-json`: ArduPilot SITL's JSON physics backend.

Without firmware: the servo-packet and state-line codec, the motor order of both quad
frames checked against the body rates they produce, lockstep over loopback with a
scripted SITL (repeats, garbage, silence) and the CLI. With firmware
(FLYPEND_ARDUPILOT_SITL, FLYPEND_ARDUPILOT_DEFAULTS): boot, pre-arm checks, arming and a
take-off in GUIDED_NOGPS on the pendulum physics.
"""

from __future__ import annotations

import json
import math
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from vehicle_sim.hil.ardupilot_json import (
    MAGIC_16,
    MAGIC_32,
    ArduPilotJsonPhysics,
    BadPacketError,
    ServoPacket,
    encode_servo_packet,
    encode_state,
    parse_servo_packet,
)
from vehicle_sim.hil.motor_model import ARDUPILOT_CURVE, MotorLayout
from vehicle_sim.hil.physics import HilPhysics
from vehicle_sim.params import SimParams

G = SimParams().g_m_s2


def packet(count: int, pwm=(1000,) * 16, rate: int = 1000) -> bytes:
    return encode_servo_packet(ServoPacket(rate, count, tuple(pwm)))


def test_servo_packets_of_16_and_32_channels_are_parsed():
    p16 = parse_servo_packet(packet(7, range(1000, 1016), rate=1200))
    assert (p16.frame_rate_hz, p16.frame_count, p16.pwm_us[:3]) == (1200, 7, (1000, 1001, 1002))
    raw32 = encode_servo_packet(ServoPacket(400, 9, tuple(range(1100, 1132))))
    assert len(raw32) == 72 and int.from_bytes(raw32[:2], "little") == MAGIC_32
    assert parse_servo_packet(raw32).pwm_us[-1] == 1131
    assert int.from_bytes(packet(0)[:2], "little") == MAGIC_16 and len(packet(0)) == 40


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\x1a\x48",
        packet(1)[:-2],  # short
        packet(1) + b"\0\0",  # long
        b"\x00\x00" + packet(1)[2:],  # wrong magic
        MAGIC_32.to_bytes(2, "little") + packet(1)[2:],  # 32-channel magic, 16 channels
        packet(1, rate=10),  # frame rate out of range
    ],
)
def test_malformed_servo_packets_are_rejected(data):
    with pytest.raises(BadPacketError):
        parse_servo_packet(data)


def test_state_line_has_no_spaces_and_reads_level_at_rest():
    physics = HilPhysics(SimParams(), MotorLayout(), ARDUPILOT_CURVE)
    physics.advance(3)
    line = encode_state(physics.firmware_state())
    assert line.startswith(b"\n") and line.endswith(b"\n") and b" " not in line
    assert b'"gyro":[' in line and b'"accel_body":[' in line
    body = json.loads(line)
    assert body["timestamp"] == pytest.approx(0.003)
    np.testing.assert_allclose(body["imu"]["accel_body"], [0.0, 0.0, -G], atol=1e-6)
    np.testing.assert_allclose(body["quaternion"], [1.0, 0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(body["position"], [0.0, 0.0, 0.0], atol=1e-9)


def _rates_after_boost(frame: str, motors: tuple[int, ...]) -> np.ndarray:
    """FRD body rates 20 ms after raising the given firmware motors (1-based) above the
    hover PWM, starting at hover in the air with the pendulum on its stand."""
    layout = MotorLayout(frame)
    physics = HilPhysics(SimParams(), layout, ARDUPILOT_CURVE, stand_release_height_m=None)
    physics.sim.reset((0.0, 0.0, 1.0), 0.0, 0.0, landed=False)
    physics.sim.hold_pendulum(True)
    c = ARDUPILOT_CURVE
    # PWM of hover thrust per rotor, inverted from the curve
    f = SimParams().hover_thrust_norm
    e = c.expo
    x = ((e - 1.0) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * f)) / (2.0 * e)
    hover_pwm = c.out_min + (c.spin_min + x * (c.spin_max - c.spin_min)) * (c.out_max - c.out_min)
    pwm = [hover_pwm] * 4
    physics.command(pwm)
    physics.advance(50)
    assert abs(physics.firmware_state().vel_ned_m_s[2]) < 0.01  # hover PWM is hover
    for m in motors:
        pwm[m - 1] += 60.0
    physics.command(pwm)
    physics.advance(20)
    return physics.firmware_state().gyro_frd_rad_s


@pytest.mark.parametrize(
    ("frame", "motors", "signs"),
    [
        # ArduPilot quad +: 1 right, 2 left, 3 front, 4 back; 1 and 2 spin CCW
        ("plus", (1,), (-1, 0, None)),  # right side up: roll left
        ("plus", (2,), (+1, 0, None)),
        ("plus", (3,), (0, +1, None)),  # front up: nose up
        ("plus", (4,), (0, -1, None)),
        ("plus", (1, 2), (0, 0, +1)),  # CCW rotors faster: body turns clockwise (yaw +)
        ("plus", (3, 4), (0, 0, -1)),
        # quad X: 1 front-right, 2 rear-left (CCW), 3 front-left, 4 rear-right (CW)
        ("x", (1,), (-1, +1, None)),
        ("x", (2,), (+1, -1, None)),
        ("x", (3,), (+1, +1, None)),
        ("x", (4,), (-1, -1, None)),
        ("x", (1, 2), (0, 0, +1)),
        ("x", (3, 4), (0, 0, -1)),
    ],
)
def test_each_firmware_motor_turns_the_vehicle_as_its_frame_table_says(frame, motors, signs):
    rates = _rates_after_boost(frame, motors)
    big = 0.3 * float(np.max(np.abs(rates)))
    for axis, sign in enumerate(signs):
        if sign is None:
            continue
        if sign == 0:
            assert abs(rates[axis]) < big, (axis, rates)
        else:
            assert np.sign(rates[axis]) == sign and abs(rates[axis]) >= big, (axis, rates)


def test_x_frame_attitude_is_the_firmware_body_turned_45_degrees():
    physics = HilPhysics(SimParams(), MotorLayout("x"), ARDUPILOT_CURVE)
    q = physics.firmware_state().quat_ned_frd_wxyz
    # FRD body's heading in NED: 45° (to the right of the physics' + frame)
    yaw = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
    assert yaw == pytest.approx(math.radians(45.0))


# --- lockstep over loopback --------------------------------------------------------------


class ScriptedSitl:
    """SITL's half of the exchange: servo packets from an ephemeral port, state lines back."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.dest = ("127.0.0.1", port)

    def exchange(self, data: bytes) -> dict:
        self.sock.sendto(data, self.dest)
        reply, _ = self.sock.recvfrom(4096)
        return json.loads(reply)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def server():
    srv = ArduPilotJsonPhysics(
        "127.0.0.1", 0, mocap=None, silence_timeout_s=1.0, log=lambda _: None
    )
    stop = threading.Event()
    outcome = {}
    thread = threading.Thread(
        target=lambda: outcome.setdefault("run", srv.run(stop.is_set, poll_s=0.05)), daemon=True
    )
    thread.start()
    yield srv, outcome, thread
    stop.set()
    thread.join(5.0)
    srv.close()


def test_lockstep_one_step_per_frame_repeats_answered_garbage_dropped(server):
    srv, _, _ = server
    sitl = ScriptedSitl(srv.address[1])
    try:
        stamps = [sitl.exchange(packet(k))["timestamp"] for k in range(1, 11)]
        np.testing.assert_allclose(np.diff(stamps), 0.001, atol=1e-9)
        time.sleep(0.6)  # SITL resends a frame after 1 s without an answer
        again = sitl.exchange(packet(10))  # the answer was lost: the same one again
        assert again["timestamp"] == stamps[-1]
        for junk in (b"", b"\xff" * 40, packet(11)[:-1], b"x" * 5000):
            sitl.sock.sendto(junk, sitl.dest)
        after = sitl.exchange(packet(11))
        assert after["timestamp"] == pytest.approx(stamps[-1] + 0.001)
        # a 1200 Hz firmware frame is a 1/1200 s physics step
        faster = sitl.exchange(packet(12, rate=1200))
        assert faster["timestamp"] - after["timestamp"] == pytest.approx(1 / 1200, abs=1e-9)
    finally:
        sitl.close()
    assert srv.counters["bad_packets"] == 4
    assert srv.counters["repeats"] == 1
    assert srv.counters["frames"] == 12


def test_resends_queued_while_the_physics_was_busy_get_one_answer(server):
    """SITL resends its frame every second while no answer comes, for example while the
    physics starts. Answering each queued copy would leave the extra answers in SITL's
    socket, and SITL would apply every state late by one frame per copy from then on."""
    srv, _, _ = server
    sitl = ScriptedSitl(srv.address[1])
    try:
        for _ in range(11):
            sitl.sock.sendto(packet(1), sitl.dest)
        first = json.loads(sitl.sock.recvfrom(4096)[0])
        second = sitl.exchange(packet(2))
        assert second["timestamp"] == pytest.approx(first["timestamp"] + 0.001, abs=1e-9)
        sitl.sock.settimeout(0.3)
        with pytest.raises(TimeoutError):
            sitl.sock.recvfrom(4096)
    finally:
        sitl.close()
    assert srv.counters["crossed_resends"] == 10
    assert srv.counters["repeats"] == 0
    assert srv.counters["frames"] == 2


def test_full_throttle_lifts_the_vehicle_and_releases_the_stand(server):
    srv, _, _ = server
    sitl = ScriptedSitl(srv.address[1])
    try:
        state = {}
        for k in range(1, 1500):
            state = sitl.exchange(packet(k, (1900,) * 4 + (1000,) * 12))
    finally:
        sitl.close()
    assert state["position"][2] < -0.3  # NED: up is negative D
    assert state["velocity"][2] < 0.0
    assert srv.physics.stand_released_at_s is not None


def test_a_silent_firmware_is_reported_and_the_loop_ends(server):
    srv, outcome, thread = server
    sitl = ScriptedSitl(srv.address[1])
    try:
        sitl.exchange(packet(1))
    finally:
        sitl.close()
    thread.join(5.0)
    assert outcome.get("run") == "firmware_lost"


# --- the command line --------------------------------------------------------------------


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_cli(*flags: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "vehicle_sim.cli", *flags],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()
    return proc, line


def test_cli_serves_sitl_and_stops_cleanly_on_sigterm():
    port = _free_udp_port()
    mocap_port = _free_udp_port()
    proc, ready = _start_cli(
        "--hil", f"ardupilot-json:127.0.0.1:{port}", "--mocap-out", f"127.0.0.1:{mocap_port}"
    )
    try:
        assert ready.startswith("flypend-sim ready: hil=ardupilot-json"), ready
        assert f"listen=127.0.0.1:{port}" in ready
        mocap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mocap.bind(("127.0.0.1", mocap_port))
        mocap.settimeout(2.0)
        sitl = ScriptedSitl(port)
        for k in range(1, 301):
            sitl.exchange(packet(k))
        sitl.close()
        assert len(mocap.recv(4096)) > 0  # Vicon poses on the firmware's time
        mocap.close()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    stopped = out.strip().splitlines()[-1]
    assert stopped.startswith("flypend-sim stopped: outcome=stopped")
    assert re.search(r"\bframes=300\b", stopped) and re.search(r"\bmocap_frames=[1-9]", stopped)


def test_cli_exits_3_when_the_firmware_falls_silent():
    port = _free_udp_port()
    proc, ready = _start_cli(
        "--hil", f"ardupilot-json:127.0.0.1:{port}", "--mocap-out", "off", "--hil-timeout-s", "1"
    )
    try:
        assert "ready" in ready
        sitl = ScriptedSitl(port)
        sitl.exchange(packet(1))
        sitl.close()
        out, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 3
    assert "firmware stopped answering" in err and "Traceback" not in err
    assert "outcome=firmware_lost" in out


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--hil", "ardupilot-json:nohost"], "wants HOST:PORT"),
        (["--hil", "ardupilot-json:h:x"], "port 'x' is not a number"),
        (["--hil", "ardupilot-json:127.0.0.1:70000"], "out of range"),
        (["--hil", "ardupilot-json", "--autopilot", "px4"], "--autopilot is for the bundled"),
        (["--hil", "ardupilot-json", "--start", "hover"], "starts on the ground"),
        (["--hil", "ardupilot-json", "--mavlink", "udpout:127.0.0.1:x"], "is not a number"),
        (["--hil", "ardupilot-json", "--frame", "h"], "invalid choice"),
        (["--frame", "x"], "--frame needs --hil"),
    ],
)
def test_bad_hil_flags_are_one_line_and_exit_2(flags, message):
    proc = subprocess.run(
        [sys.executable, "-m", "vehicle_sim.cli", *flags], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_a_port_in_use_is_one_line_and_exit_2():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        proc = subprocess.run(
            [sys.executable, "-m", "vehicle_sim.cli", "--hil", f"ardupilot-json:127.0.0.1:{port}"],
            capture_output=True,
            text=True,
        )
    assert proc.returncode == 2 and "cannot open --hil" in proc.stderr
    assert "Traceback" not in proc.stderr


# --- real firmware -----------------------------------------------------------------------


def _ardupilot_or_skip():
    from vehicle_sim import sitl

    try:
        return sitl.ArduPilotBuild.from_env()
    except sitl.FirmwareNotFoundError as exc:
        pytest.skip(f"real ArduPilot SITL needed: {exc}")


@pytest.mark.firmware
@pytest.mark.timeout(180)
def test_arducopter_boots_arms_and_takes_off_on_the_pendulum_physics():
    from benchmarks.firmware_attitude import ArduPilotInTheLoop, take_off

    hil = ArduPilotInTheLoop(_ardupilot_or_skip())
    try:
        hil.wait_heartbeat(30.0)
        # its EKF converged on our IMU, GPS synthesised from our positions: pre-arm passes
        hil.wait_prearm_ok(90.0)
        physics = hil.physics
        assert physics is not None and physics.truth().landed
        hover = SimParams().hover_thrust_norm
        tilts = []
        physics.observers.append(
            lambda p: tilts.append(math.degrees(math.acos(min(1.0, _up_z(p)))))
        )
        take_off(hil, 1.0, hover, 30.0)
        hil.hold((0.0, 0.0, 0.0), hover, 1.0)
        truth = physics.truth()
        # the firmware's own attitude estimate agrees with the physics
        att = hil.mav.recv_match(type="ATTITUDE", blocking=True, timeout=2.0)
    finally:
        hil.close()
    assert physics.stand_released_at_s is not None  # the pendulum swung free in the climb
    assert truth.pos_m[2] > 0.9
    assert max(tilts) < 15.0, max(tilts)
    assert (
        att is not None and abs(att.roll) < math.radians(10) and abs(att.pitch) < math.radians(10)
    )
    assert hil.physics_server.counters["bad_packets"] == 0


def _up_z(physics) -> float:
    q = physics.truth().quat_wxyz
    return 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)


@pytest.mark.firmware
@pytest.mark.timeout(180)
def test_arducopter_quad_x_flies_the_physics_through_the_x_motor_order():
    """FRAME_TYPE 1 with `--frame x`: a wrong motor order would flip it at lift-off."""
    from benchmarks.firmware_attitude import ArduPilotInTheLoop, take_off

    hil = ArduPilotInTheLoop(_ardupilot_or_skip(), frame="x")
    try:
        hil.wait_heartbeat(30.0)
        hil.wait_prearm_ok(90.0)
        physics = hil.physics
        tilts = []
        physics.observers.append(
            lambda p: tilts.append(math.degrees(math.acos(min(1.0, _up_z(p)))))
        )
        take_off(hil, 1.0, SimParams().hover_thrust_norm, 30.0)
        truth = physics.truth()
        att = hil.mav.recv_match(type="ATTITUDE", blocking=True, timeout=2.0)
    finally:
        hil.close()
    assert truth.pos_m[2] > 0.9 and max(tilts) < 10.0, max(tilts)
    # the firmware's heading is its turned body's: 45° east of north (its compass agrees)
    assert att is not None and abs(math.degrees(att.yaw) - 45.0) < 10.0, att
