"""MavLink against a fake PX4 on loopback: detection, heartbeats, commands, set-points, engage."""

from __future__ import annotations

import dataclasses
import math
import struct
import time
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.quaternion import Quaternion, QuaternionBase
from test_link_fake_vehicle import PX4_OFFBOARD_CUSTOM_MODE, FakeVehicle, attitude_command, fly

from gcs.core import frames
from gcs.station.engage import EngageSequence, EngageState
from gcs.station.link import MavLink, VehicleInfo

RNG = np.random.default_rng(7)
ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE


@pytest.fixture
def px4():
    """A fake PX4 listening on a free port and a link sending to it."""
    vehicle = FakeVehicle("udpin:127.0.0.1:0")
    link = MavLink(f"udpout:127.0.0.1:{vehicle.port}")
    yield link, vehicle
    link.close()
    vehicle.close()


def connect(link, vehicle, t0_s=0.0) -> float:
    t = fly(link, vehicle, t0_s, 1.0, until=lambda t: link.vehicle is not None)
    assert link.vehicle is not None
    return t + 0.02


# --- detection and status ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("autopilot", "name"), [("px4", "px4"), ("ardupilot", "ardupilot"), ("generic", "generic")]
)
def test_vehicle_detected_from_its_heartbeat(autopilot, name):
    vehicle = FakeVehicle("udpin:127.0.0.1:0", autopilot=autopilot, system_id=7, component_id=1)
    link = MavLink(f"udpout:127.0.0.1:{vehicle.port}")
    try:
        assert link.vehicle is None
        connect(link, vehicle)
        assert link.vehicle.autopilot == name
        assert (link.vehicle.system_id, link.vehicle.component_id) == (7, 1)
        assert link.vehicle.mav_type == mavlink2.MAV_TYPE_QUADROTOR
    finally:
        link.close()
        vehicle.close()


def test_heartbeats_of_gcs_and_other_components_are_not_the_vehicle():
    link = MavLink("udpin:127.0.0.1:0")
    port = link.local_address[1]
    other_gcs = FakeVehicle(f"udpout:127.0.0.1:{port}", system_id=254, component_id=190)
    other_gcs.mav_type = mavlink2.MAV_TYPE_GCS
    camera = FakeVehicle(f"udpout:127.0.0.1:{port}", system_id=1, component_id=100)
    camera.mav_type = mavlink2.MAV_TYPE_CAMERA
    try:
        other_gcs.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4)
        camera.heartbeat()
        link.poll(0.0)
        assert link.counters.received == 2
        assert link.vehicle is None
        assert link.status.last_heartbeat_s is None
        px4 = FakeVehicle(f"udpout:127.0.0.1:{port}", system_id=3)
        try:
            px4.heartbeat()
            link.poll(0.1)
            assert link.vehicle is not None and link.vehicle.system_id == 3
            # Before and after detection, every other system is ignored and counted.
            other_gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
            link.poll(0.2)
            assert link.counters.foreign == 3
            assert link.counters.other_systems == 2  # 254/190 and 1/100, each reported once
            kinds = [n.text.split(":")[0] for n in link.notices]
            assert kinds == ["another system on the link"] * 2
            assert link.status.last_heartbeat_s == pytest.approx(0.1)
        finally:
            px4.close()
    finally:
        link.close()
        other_gcs.close()
        camera.close()


def test_gcs_heartbeat_seen_by_vehicle_at_1_hz_as_255_190_gcs(px4):
    link, vehicle = px4
    fly(link, vehicle, 0.0, 5.1)  # steps at 0, 0.02, ... 5.08
    beats = [r for r in vehicle.of_type("HEARTBEAT")]
    assert len(beats) == 6  # t = 0, 1, 2, 3, 4, 5
    for r in beats:
        assert (r.msg.get_srcSystem(), r.msg.get_srcComponent()) == (255, 190)
        assert r.msg.type == mavlink2.MAV_TYPE_GCS
        assert r.msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
        assert r.msg.get_header().incompat_flags == 0  # unsigned link
        assert r.msg.get_msgbuf()[0] == 0xFD  # MAVLink 2 frame
    gaps = np.diff([r.t_s for r in beats])
    assert np.allclose(gaps, 1.0, atol=0.021)


def test_status_mode_armed_landed_state_and_link_loss(px4):
    link, vehicle = px4
    vehicle.landed_state = 2
    t = connect(link, vehicle)
    fly(link, vehicle, t, 0.1)
    assert link.status.mode == "POSCTL"
    assert not link.status.armed
    assert link.status.landed_state == 2 and link.status.landed_state_name == "in_air"
    vehicle.armed = True
    vehicle.custom_mode = PX4_OFFBOARD_CUSTOM_MODE
    t = fly(link, vehicle, t, 1.1)
    assert link.status.armed and link.status.mode == "OFFBOARD" and link.in_offboard
    assert link.status.custom_mode == 393216
    last = link.status.last_heartbeat_s
    vehicle.silent = True
    t = fly(link, vehicle, t, 2.8)
    assert link.status.heartbeat_age_s(t) < 3.0
    assert not link.status.link_lost
    t = fly(link, vehicle, t, 1.5)
    assert link.status.heartbeat_age_s(t) == pytest.approx(t - last)
    assert link.status.link_lost


def test_latest_attitude_position_and_statustext_kept(px4):
    link, vehicle = px4
    vehicle.telemetry = True
    t = connect(link, vehicle)
    vehicle.mav.statustext_send(mavlink2.MAV_SEVERITY_WARNING, b"Preflight Fail: baro")
    fly(link, vehicle, t, 0.1)
    assert link.attitude.yaw == pytest.approx(0.3)
    assert link.local_position.z == pytest.approx(-0.8)
    assert link.statustexts[-1].text == "Preflight Fail: baro"
    assert link.statustexts[-1].severity == mavlink2.MAV_SEVERITY_WARNING


def test_udpin_cannot_transmit_until_the_vehicle_speaks():
    link = MavLink("udpin:127.0.0.1:0")
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{link.local_address[1]}")
    try:
        link.poll(0.0)
        assert not link.can_transmit
        vehicle.pump(0.0)  # its first heartbeat
        link.poll(0.02)
        assert link.can_transmit and link.vehicle is not None
        link.arm()
        vehicle.pump(0.04)
        assert len(vehicle.commands(ARM)) == 1
    finally:
        link.close()
        vehicle.close()


# --- commands -------------------------------------------------------------------------------


def test_command_acked(px4):
    link, vehicle = px4
    t = connect(link, vehicle)
    cmd = link.arm()
    assert not cmd.done
    fly(link, vehicle, t, 0.5, until=lambda t: cmd.done)
    assert cmd.accepted and cmd.result_name == "ACCEPTED" and cmd.attempts == 1
    assert vehicle.armed
    (sent,) = vehicle.commands(ARM)
    assert (sent.msg.target_system, sent.msg.target_component) == (1, 1)
    assert sent.msg.param1 == 1.0 and sent.msg.confirmation == 0


def test_command_retried_with_increasing_confirmation_until_acked(px4):
    link, vehicle = px4
    t = connect(link, vehicle)
    vehicle.answer = lambda cmd, params, confirmation: None if confirmation < 2 else 0
    cmd = link.command_long(ARM, (1,), timeout_s=0.2, retries=3)
    fly(link, vehicle, t, 2.0, until=lambda t: cmd.done)
    assert cmd.accepted and cmd.attempts == 3
    assert [r.msg.confirmation for r in vehicle.commands(ARM)] == [0, 1, 2]
    assert link.counters.command_retries == 2 and link.counters.command_timeouts == 0


def test_command_times_out_after_its_retries(px4):
    link, vehicle = px4
    t0 = connect(link, vehicle)
    vehicle.answer = lambda *_: None
    cmd = link.command_long(ARM, (1,), timeout_s=0.25, retries=2)
    t_end = fly(link, vehicle, t0, 3.0, until=lambda t: cmd.done)
    assert cmd.done and cmd.timed_out and not cmd.accepted and cmd.result is None
    assert cmd.result_name == "TIMEOUT"
    assert len(vehicle.commands(ARM)) == 3  # the first send and two retries
    assert t_end - t0 == pytest.approx(3 * 0.25, abs=0.05)
    assert link.counters.command_timeouts == 1 and link.counters.command_retries == 2


def test_ack_addressed_to_another_gcs_does_not_complete_our_command(px4):
    link, vehicle = px4
    t = connect(link, vehicle)
    vehicle.answer = lambda *_: None
    cmd = link.arm()
    vehicle.mav.command_ack_send(ARM, mavlink2.MAV_RESULT_ACCEPTED, 0, 0, 254, 190)
    t = fly(link, vehicle, t, 0.1)
    assert not cmd.done
    vehicle.mav.command_ack_send(ARM, mavlink2.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
    fly(link, vehicle, t, 0.1)
    assert cmd.accepted


def test_command_in_progress_extends_the_wait(px4):
    link, vehicle = px4
    t = connect(link, vehicle)
    vehicle.answer = lambda *_: None
    cmd = link.command_long(ARM, (1,), timeout_s=0.3, retries=0)
    for _ in range(4):  # 0.8 s of IN_PROGRESS, longer than the timeout
        vehicle.mav.command_ack_send(ARM, mavlink2.MAV_RESULT_IN_PROGRESS, 40, 0, 255, 190)
        t = fly(link, vehicle, t, 0.2)
    assert not cmd.done and cmd.progress == 40
    vehicle.mav.command_ack_send(ARM, mavlink2.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
    fly(link, vehicle, t, 0.1)
    assert cmd.accepted and len(vehicle.commands(ARM)) == 1


def test_acks_answer_same_id_commands_oldest_first(px4):
    link, vehicle = px4
    t = connect(link, vehicle)
    user_1 = mavlink2.MAV_CMD_USER_1
    first = link.command_long(user_1, (1.0,), retries=0)
    second = link.command_long(user_1, (2.0,), retries=0)
    vehicle.answer = lambda cmd, params, conf: 0 if params[0] == 1.0 else mavlink2.MAV_RESULT_FAILED
    fly(link, vehicle, t, 0.1)
    assert first.accepted
    assert second.done and second.result_name == "FAILED"


def test_command_denied_is_done_not_accepted(px4):
    link, vehicle = px4
    t = connect(link, vehicle)
    vehicle.answer = lambda *_: mavlink2.MAV_RESULT_DENIED
    cmd = link.disarm(force=True)
    fly(link, vehicle, t, 0.5, until=lambda t: cmd.done)
    assert cmd.done and not cmd.accepted and cmd.result_name == "DENIED"
    (sent,) = vehicle.commands(ARM)
    assert sent.msg.param1 == 0.0 and sent.msg.param2 == 21196.0


def test_set_modes_use_do_set_mode_with_custom_mode(px4):
    link, vehicle = px4
    t = connect(link, vehicle)
    link.set_mode_offboard()
    link.land()
    fly(link, vehicle, t, 0.1)
    (mode,) = vehicle.commands(SET_MODE)
    assert (mode.msg.param1, mode.msg.param2) == (1.0, 6.0)
    assert len(vehicle.commands(mavlink2.MAV_CMD_NAV_LAND)) == 1


def test_message_interval_request(px4):
    link, vehicle = px4
    t = connect(link, vehicle)
    link.set_message_interval(mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0)
    link.set_message_interval(mavlink2.MAVLINK_MSG_ID_ATTITUDE, 0.0)
    fly(link, vehicle, t, 0.05)
    on, off = vehicle.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)
    assert (on.msg.param1, on.msg.param2) == (245.0, 200_000.0)
    assert (off.msg.param1, off.msg.param2) == (30.0, -1.0)


# --- set-points ------------------------------------------------------------------------------


def test_set_attitude_target_decoded_by_pymavlink_matches_the_command():
    vehicle = FakeVehicle("udpin:127.0.0.1:0")
    clock = SimpleNamespace(t=100.0)
    link = MavLink(f"udpout:127.0.0.1:{vehicle.port}", clock=lambda: clock.t)
    try:
        t = connect(link, vehicle)
        sent = []
        for i in range(50):
            roll, pitch = RNG.uniform(-0.4, 0.4, size=2)
            yaw = RNG.uniform(-math.pi, math.pi)
            cmd = attitude_command(roll, pitch, yaw, thrust=RNG.uniform(0.2, 0.9))
            clock.t = 100.0 + (i + 1) / 64  # exact in binary: 15.625 ms steps
            assert link.send_attitude_target(cmd)
            sent.append((cmd, clock.t))
        fly(link, vehicle, t, 0.1)
        got = vehicle.of_type("SET_ATTITUDE_TARGET")
        assert len(got) == 50
        for (cmd, t_link), r in zip(sent, got, strict=True):
            m = r.msg
            assert m.type_mask == 7
            assert (m.target_system, m.target_component) == (1, 1)
            assert m.time_boot_ms == math.floor((t_link - 100.0) * 1000)
            assert m.thrust == pytest.approx(cmd.thrust_norm, abs=1e-6)  # PX4: tilt-compensated
            assert np.allclose(m.q, frames.quat_w_to_ned(cmd.quat_wxyz), atol=1e-6)
            # pymavlink's own quaternion maths: NED/FRD Euler = (roll, -pitch, -yaw).
            roll_ned, pitch_ned, yaw_ned = Quaternion(list(m.q)).euler
            assert roll_ned == pytest.approx(cmd.roll_rad, abs=1e-5)
            assert pitch_ned == pytest.approx(-cmd.pitch_rad, abs=1e-5)
            assert math.remainder(yaw_ned + cmd.yaw_rad, 2 * math.pi) == pytest.approx(0, abs=1e-5)
    finally:
        link.close()
        vehicle.close()


def test_positive_pitch_in_w_is_nose_down_in_ned(px4):
    """frames.md: θ > 0 accelerates towards +X (nose down); NED pitch is then negative."""
    link, vehicle = px4
    t = connect(link, vehicle)
    link.send_attitude_target(attitude_command(pitch=0.2))
    fly(link, vehicle, t, 0.05)
    (r,) = vehicle.of_type("SET_ATTITUDE_TARGET")
    assert Quaternion(list(r.msg.q)).euler[1] == pytest.approx(-0.2, abs=1e-6)


def test_a_non_unit_quaternion_is_sent_normalised_with_w_positive(px4):
    link, vehicle = px4
    t = connect(link, vehicle)
    q = frames.euler_to_quat(0.1, -0.2, 0.7)
    cmd = dataclasses.replace(attitude_command(), quat_wxyz=-2.5 * q)  # the same rotation
    assert link.send_attitude_target(cmd)
    fly(link, vehicle, t, 0.05)
    (r,) = vehicle.of_type("SET_ATTITUDE_TARGET")
    assert np.allclose(r.msg.q, frames.quat_w_to_ned(q), atol=1e-7)


def test_invalid_setpoints_dropped_and_thrust_clamped(px4):
    link, vehicle = px4
    t = connect(link, vehicle)
    assert not link.send_attitude_target(attitude_command(thrust=math.nan))
    bad_q = dataclasses.replace(attitude_command(), quat_wxyz=np.array([math.inf, 0, 0, 0]))
    assert not link.send_attitude_target(bad_q)
    for bad in ([math.nan, 0, 0, 1], [0.0, 0.0, 0.0, 0.0]):
        assert not link.send_attitude_target(
            dataclasses.replace(attitude_command(), quat_wxyz=np.array(bad))
        )
    assert link.send_attitude_target(attitude_command(thrust=1.7))
    fly(link, vehicle, t, 0.05)
    (r,) = vehicle.of_type("SET_ATTITUDE_TARGET")
    assert r.msg.thrust == 1.0
    assert link.counters.invalid_setpoints == 4 and link.counters.setpoints_sent == 1


def test_odometry_forwarded_pose_in_local_frd_velocity_in_body_frd(px4):
    link, vehicle = px4
    t = connect(link, vehicle)
    q = frames.euler_to_quat(0.1, -0.2, 0.7)
    vel_w = np.array([0.3, -0.4, 0.5])
    assert link.send_odometry([1.0, 2.0, 0.8], q, vel_m_s=vel_w)
    assert link.send_odometry([1.0, 2.0, 0.8], q)
    assert not link.send_odometry([math.nan, 2.0, 0.8], q)
    assert not link.send_odometry([1.0, 2.0, 0.8], [0.0, 0.0, 0.0, 0.0])
    assert link.counters.invalid_odometry == 2
    fly(link, vehicle, t, 0.05)
    with_vel, without_vel = (r.msg for r in vehicle.of_type("ODOMETRY"))
    assert (with_vel.x, with_vel.y, with_vel.z) == pytest.approx((1.0, -2.0, -0.8))
    assert np.allclose(with_vel.q, frames.quat_w_to_ned(q), atol=1e-6)
    assert with_vel.frame_id == mavlink2.MAV_FRAME_LOCAL_FRD
    assert with_vel.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD
    # What PX4 and ArduPilot do with it: rotate the body velocity by the message's own
    # quaternion (pymavlink's maths here) back into the local frame.
    body_to_local = QuaternionBase(list(with_vel.q)).dcm
    v_local = body_to_local @ np.array([with_vel.vx, with_vel.vy, with_vel.vz])
    assert np.allclose(v_local, [0.3, 0.4, -0.5], atol=1e-5)  # W velocity, NED-flipped
    assert with_vel.estimator_type == mavlink2.MAV_ESTIMATOR_TYPE_VISION
    assert math.isnan(with_vel.pose_covariance[0])
    assert all(math.isnan(v) for v in (without_vel.vx, without_vel.vy, without_vel.vz))


# --- the PX4 engage sequence -----------------------------------------------------------------


def engage(link, vehicle, t0_s, seq, duration_s=6.0, stream=True):
    cmd = attitude_command()
    states = []

    def each(t):
        if stream:
            link.send_attitude_target(cmd)
        states.append(seq.step(t))

    t = fly(link, vehicle, t0_s, duration_s, each=each, until=lambda t: seq.done)
    return t, states


def test_px4_engage_streams_first_then_offboard_then_arm(px4):
    link, vehicle = px4
    seq = EngageSequence(link)
    _t, states = engage(link, vehicle, 0.0, seq)
    assert seq.engaged, seq.reason
    assert vehicle.armed and vehicle.custom_mode == PX4_OFFBOARD_CUSTOM_MODE
    first_setpoint = vehicle.of_type("SET_ATTITUDE_TARGET")[0].t_s
    (mode,) = vehicle.commands(SET_MODE)
    (arm,) = vehicle.commands(ARM)
    assert mode.t_s - first_setpoint >= 1.0
    assert vehicle.streamed_s(mode.t_s) >= 1.0
    assert arm.t_s > mode.t_s and arm.msg.param1 == 1.0
    order = [s for i, s in enumerate(states) if i == 0 or states[i - 1] != s]
    assert order == [
        EngageState.WAIT_VEHICLE,
        EngageState.WAIT_READY,
        EngageState.STREAMING,
        EngageState.SET_MODE,
        EngageState.ARMING,
        EngageState.ENGAGED,
    ]
    assert seq.history[-1][1] is EngageState.ENGAGED


def test_px4_offboard_retried_after_temporarily_rejected(px4):
    link, vehicle = px4
    vehicle.offboard_needs_stream_s = 1.4  # stricter than the 1 s the sequence waits
    seq = EngageSequence(link, retry_delay_s=0.5)
    engage(link, vehicle, 0.0, seq)
    assert seq.engaged, seq.reason
    modes = vehicle.commands(SET_MODE)
    assert len(modes) == 2
    assert modes[1].t_s - modes[0].t_s >= 0.5
    assert vehicle.commands(ARM)[0].t_s > modes[1].t_s
    assert any("TEMPORARILY_REJECTED" in note for _, _, note in seq.history)


def test_px4_engage_fails_when_offboard_stays_rejected(px4):
    link, vehicle = px4
    vehicle.offboard_needs_stream_s = 1e9
    seq = EngageSequence(link, retry_delay_s=0.2, max_attempts=3)
    engage(link, vehicle, 0.0, seq)
    assert seq.failed
    assert "OFFBOARD" in seq.reason and "TEMPORARILY_REJECTED" in seq.reason
    assert len(vehicle.commands(SET_MODE)) == 3
    assert not vehicle.commands(ARM)


def test_px4_engage_fails_when_arming_denied(px4):
    link, vehicle = px4
    vehicle.answer = lambda cmd, params, conf: 0 if cmd == SET_MODE else mavlink2.MAV_RESULT_DENIED
    seq = EngageSequence(link, arm_timeout_s=3.0, arm_retry_s=0.5)
    engage(link, vehicle, 0.0, seq)
    assert seq.failed
    assert seq.reason.startswith("not armed within 3 s: arming refused: DENIED"), seq.reason
    assert 4 <= len(vehicle.commands(ARM)) <= 6  # retried every 0.5 s until the timeout
    assert not vehicle.armed


def test_px4_engage_fails_without_ack(px4):
    link, vehicle = px4
    vehicle.answer = lambda *_: None
    seq = EngageSequence(link)
    engage(link, vehicle, 0.0, seq, duration_s=8.0)
    assert seq.failed and "no COMMAND_ACK after 4 attempts" in seq.reason


def test_px4_never_asks_for_offboard_without_a_setpoint_stream(px4):
    link, vehicle = px4
    seq = EngageSequence(link, stream_timeout_s=2.0)
    engage(link, vehicle, 0.0, seq, stream=False)
    assert seq.failed and "did not stream" in seq.reason
    assert not vehicle.commands(SET_MODE) and not vehicle.commands(ARM)


def test_px4_waits_and_fails_when_the_stream_stops_between_rejections(px4):
    link, vehicle = px4
    vehicle.offboard_needs_stream_s = 1e9
    seq = EngageSequence(link, retry_delay_s=0.6, stream_timeout_s=1.0)  # retry > 0.5 s gap
    cmd = attitude_command()
    streaming = {"on": True}

    def each(t):
        if streaming["on"]:
            link.send_attitude_target(cmd)
        seq.step(t)
        if vehicle.commands(SET_MODE):
            streaming["on"] = False  # the loop stops streaming after the first request

    fly(link, vehicle, 0.0, 5.0, each=each, until=lambda t: seq.done)
    assert seq.failed and "stopped streaming" in seq.reason
    assert len(vehicle.commands(SET_MODE)) == 1  # no request without a stream


def test_engage_fails_without_a_vehicle():
    link = MavLink("udpin:127.0.0.1:0")
    try:
        seq = EngageSequence(link, vehicle_timeout_s=1.0)
        for i in range(60):
            link.poll(i * 0.02)
            seq.step(i * 0.02)
        assert seq.failed and "no vehicle heartbeat" in seq.reason
    finally:
        link.close()


def test_engage_refuses_a_generic_autopilot():
    vehicle = FakeVehicle("udpin:127.0.0.1:0", autopilot="generic")
    link = MavLink(f"udpout:127.0.0.1:{vehicle.port}")
    try:
        seq = EngageSequence(link)
        engage(link, vehicle, 0.0, seq, duration_s=1.0)
        assert seq.failed and "neither PX4 nor ArduPilot" in seq.reason
        assert not vehicle.commands()
    finally:
        link.close()
        vehicle.close()


# --- parameters ------------------------------------------------------------------------------


def test_px4_integer_parameter_set_and_read_bytewise(px4):
    link, vehicle = px4
    vehicle.params["COM_RCL_EXCEPT"] = (0.0, mavlink2.MAV_PARAM_TYPE_INT32)
    t = connect(link, vehicle)
    read = link.request_param("COM_RCL_EXCEPT")
    t = fly(link, vehicle, t, 0.5, until=lambda t: read.done)
    assert read.accepted and read.value == 0.0
    write = link.set_param("COM_RCL_EXCEPT", 4)
    fly(link, vehicle, t, 0.5, until=lambda t: write.done)
    assert write.accepted and write.value == 4.0
    assert vehicle.params["COM_RCL_EXCEPT"][0] == 4.0
    assert link.params["COM_RCL_EXCEPT"] == 4.0


@pytest.mark.parametrize(
    ("ptype", "value"),
    [
        (mavlink2.MAV_PARAM_TYPE_INT32, -7),
        (mavlink2.MAV_PARAM_TYPE_UINT32, 3_000_000_000),
        (mavlink2.MAV_PARAM_TYPE_INT8, -3),
        (mavlink2.MAV_PARAM_TYPE_UINT16, 65535),
        (mavlink2.MAV_PARAM_TYPE_REAL32, 0.25),
    ],
)
def test_px4_bytewise_parameter_encoding_round_trips(px4, ptype, value):
    link, _ = px4
    link.vehicle = VehicleInfo("px4", 1, 1, 2, 12)
    wire = link._encode_param(value, ptype)
    fmt = {mavlink2.MAV_PARAM_TYPE_REAL32: "<f"}.get(ptype)
    raw = struct.pack("<f", wire)
    if fmt is None:  # integer: the value's own bytes, little-endian, zero-padded
        size = {mavlink2.MAV_PARAM_TYPE_INT8: 1, mavlink2.MAV_PARAM_TYPE_UINT16: 2}.get(ptype, 4)
        signed = ptype in (mavlink2.MAV_PARAM_TYPE_INT32, mavlink2.MAV_PARAM_TYPE_INT8)
        assert int.from_bytes(raw[:size], "little", signed=signed) == value
        assert raw[size:] == b"\0" * (4 - size)
    else:
        assert wire == value
    assert link._decode_param(wire, ptype) == value


def test_parameter_request_times_out(px4):
    link, vehicle = px4
    t = connect(link, vehicle)
    read = link.request_param("NO_SUCH_PARAM", timeout_s=0.2, retries=1)
    fly(link, vehicle, t, 1.0, until=lambda t: read.done)
    assert read.done and read.timed_out and not read.accepted
    assert len(vehicle.of_type("PARAM_REQUEST_READ")) == 2
    assert link.counters.param_timeouts == 1


# --- cost --------------------------------------------------------------------------------------


def test_poll_never_blocks():
    """poll reads everything pending and returns at once when nothing is pending.

    Per-call cost is a benchmark figure (benchmarks/gcs_latency), not a test: tests check
    behaviour. Here "does not block" means far below any socket timeout.
    """
    vehicle = FakeVehicle("udpin:127.0.0.1:0", telemetry=True)
    link = MavLink(f"udpout:127.0.0.1:{vehicle.port}")
    try:
        t = connect(link, vehicle)
        idle = []
        cmd = attitude_command(0.1, -0.2, 0.3)
        for _i in range(200):
            vehicle.pump(t)
            assert link.poll(t) >= 2
            t0 = time.perf_counter()
            assert link.poll(t) == 0  # nothing pending
            idle.append(time.perf_counter() - t0)
            link.send_attitude_target(cmd)
            t += 0.01
        assert max(idle) < 0.05
    finally:
        link.close()
        vehicle.close()
