"""`flypend-sim --autopilot ardupilot`: ArduPilot Copter semantics, flown in lockstep
(the simulator's own loop without sockets or a clock), plus one real-process check."""

from __future__ import annotations

import math

import pytest
from test_sim_harness import MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, Lockstep, mavlink, start_sim

from gcs.core import frames

# Each test here runs flypend-sim in real time over loopback sockets.
pytestmark = pytest.mark.realtime


def _ned_quat(roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0):
    """SET_ATTITUDE_TARGET's q for a W/B attitude (through frames.py, as a GCS would)."""
    return tuple(frames.quat_w_to_ned(frames.euler_to_quat(roll_rad, pitch_rad, yaw_rad)))


def _ack(rig, command):
    acks = [a for a in rig.gcs.of_type("COMMAND_ACK") if a.command == command]
    return acks[-1].result if acks else None


def _guided(rig, *, thrust=0.5, q=(1.0, 0.0, 0.0, 0.0), mask=7, options=None):
    """GUIDED_NOGPS, armed, set-points streaming (releases the hover start)."""
    if options is not None:
        rig.gcs.mav.param_set_send(
            1, 1, b"GUID_OPTIONS", float(options), mavlink.MAV_PARAM_TYPE_INT32
        )
        rig.run(0.02)
    rig.gcs.command(176, 1, 20)
    rig.run(0.02)
    assert _ack(rig, 176) == MAV_RESULT_ACCEPTED
    rig.gcs.command(400, 1)
    rig.run(0.02)
    assert _ack(rig, 400) == MAV_RESULT_ACCEPTED
    state = {"thrust": thrust, "q": q, "mask": mask}

    def stream(_t):
        rig.gcs.send_setpoint(q_ned=state["q"], thrust=state["thrust"], mask=state["mask"])

    rig.run(0.1, stream)
    assert "sim: physics released" in rig.gcs.texts()
    stream.state = state  # type: ignore[attr-defined]
    return stream


def test_heartbeat_and_modes_are_ardupilot():
    rig = Lockstep("--autopilot", "ardupilot")
    rig.run(1.1)
    hb = rig.gcs.last("HEARTBEAT")
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == 0  # STABILIZE
    rig.gcs.command(176, 1, 20)
    rig.run(1.1)
    assert _ack(rig, 176) == MAV_RESULT_ACCEPTED
    assert rig.gcs.last("HEARTBEAT").custom_mode == 20  # GUIDED_NOGPS, no streaming needed
    rig.gcs.command(176, 1, 99)
    rig.run(0.05)
    assert _ack(rig, 176) == MAV_RESULT_DENIED
    rig.gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    rig.run(0.05)
    ver = rig.gcs.last("AUTOPILOT_VERSION")
    assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET


def test_integer_parameters_are_c_cast():
    rig = Lockstep("--autopilot", "ardupilot")
    rig.gcs.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8.0, mavlink.MAV_PARAM_TYPE_INT32)
    rig.run(0.05)
    pv = [m for m in rig.gcs.of_type("PARAM_VALUE") if m.param_id == "GUID_OPTIONS"][-1]
    assert pv.param_value == 8.0
    assert rig.sim.stack.thrust_is_thrust


def test_setpoints_outside_guided_are_ignored():
    rig = Lockstep("--autopilot", "ardupilot")
    rig.run(0.5, lambda _t: rig.gcs.send_setpoint(thrust=0.5))
    counters = rig.sim.stack.counters
    assert counters["setpoints_accepted"] == 0
    assert counters["setpoints_ignored"] >= 20


@pytest.mark.parametrize(
    ("thrust", "climb_m_s"),
    [(0.5, 0.0), (0.7, 0.4 * 2.5), (1.0, 2.5), (0.3, -0.4 * 1.5)],
)
def test_thrust_is_a_climb_rate_by_default(thrust, climb_m_s):
    rig = Lockstep("--autopilot", "ardupilot", "--latency", "ideal")
    stream = _guided(rig, thrust=thrust)
    rig.run(1.5, stream)
    vz = rig.sim.truth().vel_m_s[2]
    assert vz == pytest.approx(climb_m_s, abs=0.1 + 0.05 * abs(climb_m_s))


def test_guid_options_bit_3_makes_thrust_thrust_with_angle_boost():
    """Hover thrust at 15° of roll: ArduPilot (bit 3) boosts it by 1/cos and holds its
    vertical speed; PX4 semantics (no tilt compensation) sink at g (1 - cos 15°).

    The roll-in itself costs some vertical speed (the mixer trades collective for the
    roll torque), so the vertical acceleration is measured after it, over 1 s.
    """
    roll = math.radians(15.0)
    px4 = Lockstep("--latency", "ideal")
    hover = px4.sim.sim.params.hover_thrust_norm
    rig = Lockstep("--autopilot", "ardupilot", "--latency", "ideal")
    stream = _guided(rig, thrust=hover, q=_ned_quat(roll), options=8)
    rig.run(0.5, stream)
    vz0 = rig.sim.truth().vel_m_s[2]
    rig.run(1.0, stream)
    ap_accel = rig.sim.truth().vel_m_s[2] - vz0

    px4_stream = px4.engage_px4(thrust=hover)
    px4.run(0.2, px4_stream)

    def tilted(_t):
        px4.gcs.send_setpoint(q_ned=_ned_quat(roll), thrust=hover)

    px4.run(0.5, tilted)
    vz0 = px4.sim.truth().vel_m_s[2]
    px4.run(1.0, tilted)
    px4_accel = px4.sim.truth().vel_m_s[2] - vz0
    sink = 9.81 * (1.0 - math.cos(roll))  # 0.33 m/s²
    assert abs(ap_accel) < 0.3 * sink
    assert px4_accel == pytest.approx(-sink, rel=0.3)


@pytest.mark.parametrize(
    ("mask", "q", "why"),
    [
        (7 | 64, (1.0, 0.0, 0.0, 0.0), "thrust ignored"),
        (1, (1.0, 0.0, 0.0, 0.0), "only some body rates ignored"),
        (2 | 4, (1.0, 0.0, 0.0, 0.0), "only some body rates ignored"),
        (7, (1.2, 0.0, 0.0, 0.0), "not 1"),
    ],
)
def test_rejected_setpoints_reinitialise_guided_level_hold(mask, q, why):
    rig = Lockstep("--autopilot", "ardupilot", "--latency", "ideal")
    stream = _guided(rig, thrust=0.5, q=_ned_quat(math.radians(10.0)))
    rig.run(1.0, stream)
    assert frames.quat_to_euler(rig.sim.truth().quat_wxyz)[0] == pytest.approx(
        math.radians(10.0), abs=math.radians(1.0)
    )
    rejected_before = rig.sim.stack.counters["setpoints_rejected"]
    rig.gcs.send_setpoint(q_ned=q, thrust=0.5, mask=mask)
    rig.run(1.0)
    assert rig.sim.stack.counters["setpoints_rejected"] == rejected_before + 1
    assert any(why in t for t in rig.gcs.texts())
    truth = rig.sim.truth()
    assert frames.tilt_rad(truth.quat_wxyz) < math.radians(2.0)  # levelled, not the 10°
    assert abs(truth.vel_m_s[2]) < 0.15  # holding altitude


def test_guid_timeout_levels_and_holds_altitude_after_3_s():
    rig = Lockstep("--autopilot", "ardupilot", "--latency", "ideal")
    stream = _guided(rig, thrust=0.5, q=_ned_quat(0.0, math.radians(8.0)))
    rig.run(0.5, stream)
    z0 = rig.sim.truth().pos_m[2]
    rig.run(2.8)  # set-points stopped: the last one is still flown
    assert abs(frames.quat_to_euler(rig.sim.truth().quat_wxyz)[1]) > math.radians(6.0)
    assert "Guided: setpoint timeout, holding" not in rig.gcs.texts()
    rig.run(0.4)
    assert "Guided: setpoint timeout, holding" in rig.gcs.texts()
    rig.run(2.0)
    truth = rig.sim.truth()
    assert frames.tilt_rad(truth.quat_wxyz) < math.radians(2.0)
    assert abs(truth.vel_m_s[2]) < 0.1
    assert abs(truth.pos_m[2] - z0) < 0.3
    assert rig.gcs.last("HEARTBEAT").custom_mode == 20  # still GUIDED_NOGPS


def test_ardupilot_process_answers_like_ardupilot():
    sim = start_sim("--autopilot", "ardupilot", "--latency", "ideal")
    gcs = sim.clients[0]
    try:
        assert "autopilot=ardupilot" in sim.ready_line
        hb = gcs.wait_for("HEARTBEAT", 3.0)
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert gcs.command(176, 1, 20).result == MAV_RESULT_ACCEPTED
        assert gcs.command(400, 1).result == MAV_RESULT_ACCEPTED
        assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1).result == 3
        hb = gcs.wait_for("HEARTBEAT", 2.0, pred=lambda m: m.custom_mode == 20)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    finally:
        summary = sim.stop_and_summary()
    assert summary["commands"] == 3
    assert summary["commands_unsupported"] == 1
