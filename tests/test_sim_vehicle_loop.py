"""The simulator loop in lockstep: start states, knocks, knobs, latency, the mocap stream,
set-point type masks. Fast and deterministic (no sockets for MAVLink, no clock)."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest
from test_sim_harness import MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, Lockstep, mavlink

from gcs.core import frames
from gcs.core.profiles import START_HOVER
from motion_capture.vicon_udp import decode


def _ack(rig, command):
    acks = [a for a in rig.gcs.of_type("COMMAND_ACK") if a.command == command]
    return acks[-1].result if acks else None


def _release_time(rig) -> float:
    return rig.sim._released_at_s


# --- start states --------------------------------------------------------------------------


def test_hover_start_is_held_until_armed_in_offboard_with_setpoints():
    rig = Lockstep("--latency", "ideal")
    truth0 = rig.sim.truth()
    assert np.allclose(truth0.pos_m, START_HOVER.pos_m)
    assert truth0.r_m == pytest.approx(START_HOVER.r_m, abs=1e-9)
    assert truth0.s_m == pytest.approx(START_HOVER.s_m, abs=1e-9)

    def stream(_t):
        rig.gcs.send_setpoint(thrust=0.6)

    rig.gcs.command(400, 1)  # armed in Hold: still held
    rig.run(2.0, stream)
    assert rig.sim.sim.frozen
    assert np.allclose(rig.sim.truth().pos_m, truth0.pos_m)
    assert rig.sim.truth().r_m == truth0.r_m
    rig.gcs.command(176, 1, 6)
    rig.run(0.01, stream)
    assert not rig.sim.sim.frozen
    assert "sim: physics released" in rig.gcs.texts()


def test_hover_start_in_offboard_but_disarmed_stays_held():
    rig = Lockstep("--latency", "ideal")

    def stream(_t):
        rig.gcs.send_setpoint(thrust=0.6)

    rig.run(1.1, stream)
    rig.gcs.command(176, 1, 6)
    rig.run(1.0, stream)
    assert _ack(rig, 176) == MAV_RESULT_ACCEPTED
    assert rig.sim.sim.frozen


def test_ground_start_stand_holds_pendulum_until_0_3_m():
    rig = Lockstep("--start", "ground", "--latency", "ideal")
    rig.run(0.5)
    truth = rig.sim.truth()
    assert truth.landed and truth.pos_m[2] == 0.0
    assert rig.gcs.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    state = {"thrust": 0.1}

    def stream(_t):
        rig.gcs.send_setpoint(thrust=state["thrust"])

    rig.run(1.1, stream)
    rig.gcs.command(176, 1, 6)
    rig.run(0.02, stream)
    rig.gcs.command(400, 1)
    rig.run(0.5, stream)
    assert rig.sim.truth().landed  # idle thrust: stays on the ground
    state["thrust"] = 0.7  # climb
    heights = []
    for _ in range(300):
        rig.run(0.01, stream)
        t = rig.sim.truth()
        heights.append(t.pos_m[2])
        if rig.sim._stand_released_at_s is None:
            assert t.r_m == pytest.approx(0.0, abs=1e-9) and t.s_m == pytest.approx(0.0, abs=1e-9)
        else:
            break
    assert rig.sim._stand_released_at_s is not None
    assert 0.3 <= heights[-1] < 0.35
    assert "sim: stand released the pendulum" in rig.gcs.texts()


# --- knocks ---------------------------------------------------------------------------------


def test_cli_knock_counts_from_release_and_hits_the_pendulum_com():
    rig = Lockstep("--latency", "ideal", "--knock", "0.5:0.01:y")
    stream = rig.engage_px4()
    t_release = _release_time(rig)
    assert t_release is not None
    s_dot_before = None
    while rig.t_s < t_release + 0.5 - 0.002:
        rig.run(0.002, stream)
        s_dot_before = rig.sim.truth().s_dot_m_s
    assert rig.sim.counters["knocks"] == 0
    rig.run(0.004, stream)
    truth = rig.sim.truth()
    assert rig.sim.counters["knocks"] == 1
    assert truth.disturbance_force_N == pytest.approx([0.0, 1.0, 0.0])  # 0.01 N s over 10 ms
    rig.run(0.012, stream)
    # angular impulse J L about the pivot of a rod (I = 4/3 m L²): CoM speed 3J / (4 m)
    expected = 3 * 0.01 / (4 * rig.sim.sim.params.pendulum.mass_kg)
    gain = rig.sim.truth().s_dot_m_s - s_dot_before
    assert gain == pytest.approx(expected, rel=0.25)
    assert any("knock 0.01 Ns along y" in t for t in rig.gcs.texts())


def test_knock_command_user_1_refused_while_held_accepted_after():
    rig = Lockstep("--latency", "ideal")
    rig.gcs.command(31010, 0.02, 0)
    rig.run(0.05)
    assert _ack(rig, 31010) == MAV_RESULT_DENIED
    assert any("physics held" in t for t in rig.gcs.texts())
    stream = rig.engage_px4()
    r_dot = rig.sim.truth().r_dot_m_s
    rig.gcs.command(31010, 0.02, 0)
    rig.run(0.03, stream)
    assert _ack(rig, 31010) == MAV_RESULT_ACCEPTED
    assert rig.sim.counters["knocks"] == 1
    assert rig.sim.truth().r_dot_m_s - r_dot > 0.5


def test_knock_through_parameter():
    rig = Lockstep("--latency", "ideal")
    stream = rig.engage_px4()
    rig.gcs.mav.param_set_send(1, 1, b"SIM_KNOCK_AX", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    rig.run(0.02, stream)
    assert rig.sim.param_table.value("SIM_KNOCK_AX") == 1
    s_dot = rig.sim.truth().s_dot_m_s
    rig.gcs.mav.param_set_send(1, 1, b"SIM_KNOCK_J", -0.02, mavlink.MAV_PARAM_TYPE_REAL32)
    rig.run(0.03, stream)
    assert rig.sim.counters["knocks"] == 1
    assert rig.sim.truth().s_dot_m_s - s_dot < -0.5
    echoed = [m for m in rig.gcs.of_type("PARAM_VALUE") if m.param_id == "SIM_KNOCK_J"]
    assert echoed[-1].param_value == pytest.approx(-0.02)


# --- knobs ----------------------------------------------------------------------------------


def test_wind_parameter_pushes_the_vehicle():
    rig = Lockstep("--latency", "ideal")
    stream = rig.engage_px4(thrust=rig.sim.sim.params.hover_thrust_norm)
    rig.gcs.mav.param_set_send(1, 1, b"SIM_WIND_Y", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    rig.run(0.02, stream)
    vy0 = rig.sim.truth().vel_m_s[1]
    rig.run(0.5, stream)
    accel = (rig.sim.truth().vel_m_s[1] - vy0) / 0.5
    assert accel == pytest.approx(1.0 / rig.sim.sim.params.total_mass_kg, rel=0.2)


def test_link_latency_delays_what_the_vehicle_receives():
    rig = Lockstep("--latency", "100")  # 25 ms mocap + 75 ms link
    assert rig.sim.vehicle.link_latency_s == pytest.approx(0.075)
    rig.run(0.1)
    rig.gcs.send_setpoint(thrust=0.55)
    rig.run(0.07)
    assert rig.sim.stack.setpoint is None
    rig.run(0.008)
    assert rig.sim.stack.setpoint is not None and rig.sim.stack.setpoint.thrust == pytest.approx(
        0.55
    )
    rig.gcs.mav.param_set_send(1, 1, b"SIM_LINK_LAT_MS", 0.0, mavlink.MAV_PARAM_TYPE_REAL32)
    rig.run(0.08)
    assert rig.sim.vehicle.link_latency_s == 0.0
    rig.gcs.send_setpoint(thrust=0.45)
    rig.run(0.004)
    assert rig.sim.stack.setpoint.thrust == pytest.approx(0.45)


# --- the mocap stream -----------------------------------------------------------------------


@pytest.fixture
def mocap_rx():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    yield sock
    sock.close()


def _frames(sock, n):
    out = []
    for _ in range(n):
        out.append(decode(sock.recv(4096)))
    return out


def test_mocap_stream_has_both_bodies_at_100_hz_with_latency(mocap_rx):
    port = mocap_rx.getsockname()[1]
    rig = Lockstep("--latency", "40", "--noise-mm", "0", "--mocap-out", f"127.0.0.1:{port}")
    rig.run(0.105)
    # 100 Hz camera from t = 0, each frame sent 10 ms after exposure: frames 0..9 by 0.105 s
    assert rig.sim.mocap.frames_sent == 10
    assert rig.sim.mocap.latency_s == pytest.approx(0.010)
    got = _frames(mocap_rx, 10)
    assert [f.frame_number for f in got] == list(range(10))
    truth = rig.sim.truth()
    quad, pend = got[-1].objects["quad"], got[-1].objects["pendulum"]
    assert quad.pos_m == pytest.approx(truth.pos_m, abs=1e-9)
    assert pend.pos_m == pytest.approx(truth.pendulum_com_m, abs=1e-9)
    # the pendulum body's Z axis is the rod: its tilt gives back (r, s)
    rod = frames.quat_to_matrix(pend.quat_wxyz)[:, 2] * rig.sim.sim.params.pendulum.com_length_m
    assert rod[0] == pytest.approx(START_HOVER.r_m, abs=1e-6)
    assert rod[1] == pytest.approx(START_HOVER.s_m, abs=1e-6)
    rig.gcs.mav.param_set_send(1, 1, b"SIM_MOCAP_LAT_MS", 50.0, mavlink.MAV_PARAM_TYPE_REAL32)
    rig.run(0.04)  # arrives after the 30 ms link latency
    assert rig.sim.mocap.latency_s == pytest.approx(0.050)


def test_mocap_noise_is_seeded_and_sized(mocap_rx):
    port = mocap_rx.getsockname()[1]
    runs = []
    for seed in ("1", "1", "2"):
        rig = Lockstep("--noise-mm", "0.5", "--seed", seed, "--mocap-out", f"127.0.0.1:{port}")
        got = []
        for _ in range(20):  # read as it goes: a 2 s burst would overflow the socket buffer
            sent = rig.sim.mocap.frames_sent
            rig.run(0.1)
            got += _frames(mocap_rx, rig.sim.mocap.frames_sent - sent)
        runs.append(np.array([f.objects["quad"].pos_m for f in got]))
        rig.sim.close()
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    sigma_mm = np.std(runs[0] - np.array(START_HOVER.pos_m), axis=0) * 1000.0
    assert sigma_mm == pytest.approx([0.5, 0.5, 0.5], rel=0.2)


# --- set-point forms ------------------------------------------------------------------------


def test_body_rate_setpoints_turn_the_vehicle():
    rig = Lockstep("--latency", "ideal")
    stream = rig.engage_px4()
    rig.run(0.2, stream)
    yaw0_ned = frames.euler_w_to_ned(*frames.quat_to_euler(rig.sim.truth().quat_wxyz))[2]

    def rates(_t):
        rig.gcs.send_setpoint(thrust=0.6, mask=128, rates=(0.0, 0.0, 0.5))  # FRD yaw right

    rig.run(1.0, rates)
    yaw1_ned = frames.euler_w_to_ned(*frames.quat_to_euler(rig.sim.truth().quat_wxyz))[2]
    assert yaw1_ned - yaw0_ned == pytest.approx(0.5, abs=0.08)
    assert rig.sim.stack.counters["setpoints_rejected"] == 0


def test_attitude_with_feed_forward_rates_and_broadcast_target_accepted():
    rig = Lockstep("--latency", "ideal")
    stream = rig.engage_px4()
    before = rig.sim.stack.counters["setpoints_accepted"]
    rig.gcs.send_setpoint(thrust=0.6, mask=0, rates=(0.1, 0.0, 0.0))
    rig.gcs.mav.set_attitude_target_send(0, 0, 0, 7, [1, 0, 0, 0], 0, 0, 0, 0.6)
    rig.gcs.mav.set_attitude_target_send(0, 2, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.6)  # other vehicle
    rig.run(0.004)
    assert rig.sim.stack.counters["setpoints_accepted"] == before + 2
    assert rig.sim.vehicle.counters["setpoints_not_for_us"] == 1
    assert stream is not None


def test_pitch_sign_through_the_link():
    """A nose-up set-point in NED/FRD is a negative pitch in W (frames.md), which
    accelerates the vehicle backwards (-X)."""
    rig = Lockstep("--latency", "ideal")
    stream = rig.engage_px4(thrust=0.62)
    rig.run(0.1, stream)
    q_ned = frames.euler_to_quat(0.0, math.radians(5.0), 0.0)  # NED pitch +5°: nose up

    def nose_up(_t):
        rig.gcs.send_setpoint(q_ned=tuple(q_ned), thrust=0.62)

    rig.run(1.0, nose_up)
    truth = rig.sim.truth()
    assert frames.quat_to_euler(truth.quat_wxyz)[1] == pytest.approx(math.radians(-5.0), abs=0.01)
    assert truth.vel_m_s[0] < -0.3


def test_knock_on_the_vehicle_through_user_1():
    rig = Lockstep("--latency", "ideal")
    stream = rig.engage_px4()
    vx = rig.sim.truth().vel_m_s[0]
    rig.gcs.command(31010, 0.05, 0, 1)  # 0.05 N s along x on the vehicle
    rig.run(0.012, stream)
    assert _ack(rig, 31010) == MAV_RESULT_ACCEPTED
    gain = rig.sim.truth().vel_m_s[0] - vx
    assert gain == pytest.approx(0.05 / rig.sim.sim.params.total_mass_kg, rel=0.15)


def test_attitude_target_stream_reports_the_setpoint_in_ned():
    rig = Lockstep("--latency", "ideal")
    q_ned = tuple(frames.euler_to_quat(0.1, -0.05, 0.2))

    def stream(_t):
        rig.gcs.send_setpoint(q_ned=q_ned, thrust=0.61)

    rig.run(0.2, stream)
    rig.gcs.command(
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET, 1e5
    )
    rig.run(0.5, stream)
    targets = rig.gcs.of_type("ATTITUDE_TARGET")
    assert 4 <= len(targets) <= 6  # 10 Hz
    assert targets[-1].thrust == pytest.approx(0.61)
    assert np.allclose(targets[-1].q, q_ned, atol=1e-6)


def test_a_diagonal_knock_sent_per_axis_delivers_both_components():
    """Two USER_1 commands in the same instant (x and y): both impulses act."""
    rig = Lockstep("--latency", "ideal")
    stream = rig.engage_px4()
    before = rig.sim.truth()
    rig.gcs.command(31010, 0.01, 0)
    rig.gcs.command(31010, 0.01, 1)
    rig.run(0.004, stream)
    assert rig.sim.counters["knocks"] == 2
    assert rig.sim.truth().disturbance_force_N == pytest.approx([1.0, 1.0, 0.0])
    rig.run(0.012, stream)
    after = rig.sim.truth()
    gain_r = after.r_dot_m_s - before.r_dot_m_s
    gain_s = after.s_dot_m_s - before.s_dot_m_s
    assert gain_r == pytest.approx(gain_s, rel=0.2)
    assert gain_r > 0.3
