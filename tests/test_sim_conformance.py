"""`flypend-sim` against a pymavlink client: what QGroundControl and MAVSDK rely on.

One simulator process (PX4 semantics, hover start, held still) serves the read-only
conformance checks; the tests that change the vehicle's state start their own.
"""

from __future__ import annotations

import itertools
import math
import struct
import time

import numpy as np
import pytest
from test_sim_harness import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    engage_offboard,
    mavlink,
    start_sim,
)

from gcs.core.profiles import START_HOVER
from vehicle_sim.px4 import px4_custom_mode

# Each test here runs flypend-sim in real time over loopback sockets.
pytestmark = pytest.mark.realtime


@pytest.fixture(scope="module")
def sim():
    proc = start_sim("--latency", "ideal")
    yield proc
    summary = proc.stop_and_summary()
    # the garbage test's datagrams were counted, none raised (the process exited 0)
    assert summary["bad_data"] >= 5


@pytest.fixture
def gcs(sim):
    return sim.clients[0]


def test_ready_line_names_endpoints_and_mocap(sim):
    line = sim.ready_line
    assert f"udpout:127.0.0.1:{sim.clients[0].port}" in line
    assert f"mocap=127.0.0.1:{sim.mocap_port}" in line
    assert "autopilot=px4" in line


def test_heartbeat_fields_like_px4(gcs):
    hb = gcs.wait_for("HEARTBEAT", 3.0)
    assert hb is not None
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == px4_custom_mode(4, 3)  # AUTO.LOITER (Hold) at boot
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing


def test_heartbeat_rate_about_1_hz_and_streams_at_50_hz(gcs):
    """Stream rates are in simulated time: counted against the messages' time_boot_ms
    (so a stall of this busy machine does not change them); the heartbeat by wall clock."""
    before = dict(gcs.counts)
    t0 = time.monotonic()
    gcs.pump(2.0)
    dt = time.monotonic() - t0

    def count(kind: str) -> int:
        return gcs.counts[kind] - before.get(kind, 0)

    assert 1 <= count("HEARTBEAT") <= 3
    assert 1 <= count("SYS_STATUS") <= 5
    assert count("EXTENDED_SYS_STATE") >= 2
    for kind in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"):
        stamps = gcs.history[kind]
        new = [m.time_boot_ms for m in list(stamps)[-count(kind) :]]
        span_s = (new[-1] - new[0]) / 1000.0
        assert span_s > 0.5 * dt
        assert (len(new) - 1) / span_s == pytest.approx(50.0, rel=0.03), kind
        assert sorted(set(np.diff(new))) == [20], kind  # every 20 ms slot, none skipped


def test_local_position_is_ned(gcs):
    msg = gcs.wait_for("LOCAL_POSITION_NED", 2.0)
    x_w, y_w, z_w = START_HOVER.pos_m
    assert msg.x == pytest.approx(x_w, abs=1e-3)
    assert msg.y == pytest.approx(-y_w, abs=1e-3)
    assert msg.z == pytest.approx(-z_w, abs=1e-3)  # 0.8 m up is z = -0.8 in NED
    q = gcs.wait_for("ATTITUDE_QUATERNION", 2.0)
    assert math.sqrt(q.q1**2 + q.q2**2 + q.q3**2 + q.q4**2) == pytest.approx(1.0, abs=1e-5)
    ext = gcs.wait_for("EXTENDED_SYS_STATE", 2.0)
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR


@pytest.mark.parametrize(
    ("command", "params"),
    [
        (mavlink.MAV_CMD_NAV_TAKEOFF, ()),
        (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, ()),
        (mavlink.MAV_CMD_DO_REPOSITION, (-1, 0, 0, 0, 47.0, 8.0, 10.0)),
        (mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, ()),
        (12345, ()),  # not a MAVLink command at all
    ],
)
def test_unknown_commands_are_acked_unsupported(gcs, command, params):
    ack = gcs.command(command, *params)
    assert ack is not None, f"no COMMAND_ACK for {command}"
    assert ack.result == MAV_RESULT_UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (255, 190)


def test_command_int_is_acked_too(gcs):
    n = len(gcs.acks)
    gcs.mav.command_int_send(1, 1, 0, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0, 0, 0, 10)
    assert gcs.pump(3.0, until=lambda: len(gcs.acks) > n)
    ack = gcs.acks[n]
    assert ack.command == mavlink.MAV_CMD_DO_REPOSITION
    assert ack.result == MAV_RESULT_UNSUPPORTED


def test_commands_for_other_components_are_not_answered(gcs):
    ack = gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, timeout_s=0.6, target_component=100)
    assert ack is None


def test_autopilot_version_on_request_message(gcs):
    n = gcs.counts["AUTOPILOT_VERSION"]
    ack = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == MAV_RESULT_ACCEPTED
    ver = gcs.wait_for("AUTOPILOT_VERSION", 3.0, since=n)
    assert ver is not None
    assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert ver.flight_sw_version >> 24 == 1  # PX4 v1.x


def test_request_message_for_a_message_it_cannot_send_is_denied(gcs):
    ack = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT)
    assert ack is not None and ack.result == MAV_RESULT_DENIED


def _attitude_spacing_ms(gcs, seconds: float) -> set[int]:
    """Spacing of the ATTITUDE messages received over `seconds`, in simulated ms."""
    before = gcs.counts["ATTITUDE"]
    gcs.pump(seconds)
    new = list(gcs.history["ATTITUDE"])[-(gcs.counts["ATTITUDE"] - before) :]
    assert len(new) >= 2
    return {b.time_boot_ms - a.time_boot_ms for a, b in itertools.pairwise(new)}


def test_set_message_interval_is_honoured(gcs):
    msg_id = mavlink.MAVLINK_MSG_ID_ATTITUDE
    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 100_000)  # 10 Hz
    assert ack.result == MAV_RESULT_ACCEPTED
    gcs.pump(0.3)
    assert _attitude_spacing_ms(gcs, 1.5) == {100}
    n = gcs.counts["MESSAGE_INTERVAL"]
    ack = gcs.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id)
    assert ack.result == MAV_RESULT_ACCEPTED
    interval = gcs.wait_for("MESSAGE_INTERVAL", 2.0, pred=lambda m: m.message_id == msg_id, since=n)
    assert interval.interval_us == 100_000
    # -1 disables, 0 restores the default
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1).result == 0
    gcs.pump(0.3)
    before = gcs.counts["ATTITUDE"]
    gcs.pump(1.0)
    assert gcs.counts["ATTITUDE"] == before
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 0).result == 0
    gcs.pump(0.3)
    assert _attitude_spacing_ms(gcs, 1.0) == {20}
    # other messages were not affected
    assert gcs.wait_for("ATTITUDE_QUATERNION", 1.0) is not None


def _param_list(gcs) -> dict[int, object]:
    seen: dict[int, object] = {}
    since = gcs.counts["PARAM_VALUE"]
    gcs.mav.param_request_list_send(1, 1)
    deadline = time.monotonic() + 5.0
    count = None
    while time.monotonic() < deadline and (count is None or len(seen) < count):
        msg = gcs.wait_for("PARAM_VALUE", 1.0, since=since)
        if msg is None:
            break
        since += 1
        count = msg.param_count
        seen[msg.param_index] = msg
    return seen


def test_parameter_list_is_consistent(gcs):
    params = _param_list(gcs)
    assert params, "no PARAM_VALUE"
    counts = {m.param_count for m in params.values()}
    assert len(counts) == 1
    (count,) = counts
    assert sorted(params) == list(range(count))
    names = {m.param_id for m in params.values()}
    assert len(names) == count
    for name in ("COM_OF_LOSS_T", "SIM_LINK_LAT_MS", "SIM_NOISE_MM", "SIM_KNOCK_J", "SIM_WIND_X"):
        assert name in names
    # read by name and by index agree with the list
    gcs.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    by_name = gcs.wait_for("PARAM_VALUE", 2.0, pred=lambda m: m.param_id == "COM_OF_LOSS_T")
    assert by_name.param_value == pytest.approx(1.0)
    gcs.mav.param_request_read_send(1, 1, b"", by_name.param_index)
    by_index = gcs.wait_for("PARAM_VALUE", 2.0, pred=lambda m: m.param_index == by_name.param_index)
    assert by_index.param_id == "COM_OF_LOSS_T"


def test_parameter_set_echoes_and_refuses_out_of_range(gcs):
    gcs.mav.param_set_send(1, 1, b"SIM_NOISE_MM", 0.8, mavlink.MAV_PARAM_TYPE_REAL32)
    msg = gcs.wait_for("PARAM_VALUE", 2.0, pred=lambda m: m.param_id == "SIM_NOISE_MM")
    assert msg.param_value == pytest.approx(0.8)
    gcs.mav.param_set_send(1, 1, b"SIM_NOISE_MM", -3.0, mavlink.MAV_PARAM_TYPE_REAL32)
    msg = gcs.wait_for("PARAM_VALUE", 2.0, pred=lambda m: m.param_id == "SIM_NOISE_MM")
    assert msg.param_value == pytest.approx(0.8)  # unchanged
    gcs.mav.param_set_send(1, 1, b"SIM_NOISE_MM", 0.5, mavlink.MAV_PARAM_TYPE_REAL32)
    assert gcs.wait_for("PARAM_VALUE", 2.0, pred=lambda m: m.param_value == pytest.approx(0.5))


def test_integer_parameters_are_px4_bytewise(gcs):
    wire = struct.unpack("<f", struct.pack("<i", 2))[0]
    gcs.mav.param_set_send(1, 1, b"SIM_KNOCK_AX", wire, mavlink.MAV_PARAM_TYPE_INT32)
    msg = gcs.wait_for("PARAM_VALUE", 2.0, pred=lambda m: m.param_id == "SIM_KNOCK_AX")
    assert msg.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", msg.param_value))[0] == 2
    zero = struct.unpack("<f", struct.pack("<i", 0))[0]
    gcs.mav.param_set_send(1, 1, b"SIM_KNOCK_AX", zero, mavlink.MAV_PARAM_TYPE_INT32)
    gcs.wait_for("PARAM_VALUE", 2.0, pred=lambda m: m.param_id == "SIM_KNOCK_AX")


def test_unknown_parameter_set_changes_nothing(gcs):
    before = len(_param_list(gcs))
    gcs.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    gcs.pump(0.5)
    assert "unknown parameter NO_SUCH_PARAM" in gcs.texts
    assert len(_param_list(gcs)) == before


def test_mission_count_is_zero(gcs):
    gcs.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    msg = gcs.wait_for("MISSION_COUNT", 2.0)
    assert msg.count == 0
    assert (msg.target_system, msg.target_component) == (255, 190)


def test_timesync_is_answered(gcs):
    ts1 = 123_456_789
    gcs.mav.timesync_send(0, ts1)
    msg = gcs.wait_for("TIMESYNC", 2.0, pred=lambda m: m.ts1 == ts1)
    assert msg is not None
    assert msg.tc1 > 0
    # tc1 is the vehicle's boot time in ns, consistent with time_boot_ms
    att = gcs.wait_for("ATTITUDE", 1.0)
    assert abs(msg.tc1 * 1e-6 - att.time_boot_ms) < 500.0


def test_offboard_refused_before_streaming_in_every_mode_change(gcs):
    ack = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6)
    assert ack.result == MAV_RESULT_TEMPORARILY_REJECTED
    assert "Switching to Offboard rejected: no setpoints" in gcs.texts
    hb = gcs.wait_for("HEARTBEAT", 2.0)
    assert hb.custom_mode == px4_custom_mode(4, 3)


def test_modes_without_rc_are_denied(gcs):
    ack = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 1)  # MANUAL
    assert ack.result == MAV_RESULT_DENIED
    ack = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 0, 6)  # no custom-mode flag
    assert ack.result == MAV_RESULT_DENIED


def test_position_does_not_move_while_held(gcs):
    a = gcs.wait_for("LOCAL_POSITION_NED", 1.0)
    gcs.pump(0.5)
    b = gcs.wait_for("LOCAL_POSITION_NED", 1.0)
    assert b.time_boot_ms > a.time_boot_ms
    assert (a.x, a.y, a.z) == (b.x, b.y, b.z)


# --- tests that change the vehicle: their own processes -----------------------------------


def test_offboard_accepted_after_streaming_then_arm_releases_physics():
    sim = start_sim("--latency", "ideal")
    gcs = sim.clients[0]
    try:
        stream = gcs.streamer(50.0, thrust=0.6)
        gcs.pump(0.3, every=stream)
        # 0.3 s of streaming is not enough
        assert gcs.command(176, 1, 6, every=stream).result == MAV_RESULT_TEMPORARILY_REJECTED
        engage_offboard(gcs, stream, stream_s=1.1)
        hb = gcs.wait_for("HEARTBEAT", 2.0, every=stream)
        assert hb.custom_mode == px4_custom_mode(6)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.system_status == mavlink.MAV_STATE_ACTIVE
        assert gcs.pump(1.0, until=lambda: "sim: physics released" in gcs.texts, every=stream)
        # released: the vehicle moves now (level hover-ish thrust, the pendulum tips it)
        start = gcs.wait_for("LOCAL_POSITION_NED", 1.0, every=stream)
        gcs.pump(0.5, every=stream)
        later = gcs.wait_for("LOCAL_POSITION_NED", 1.0, every=stream)
        assert (start.x, start.y, start.z) != (later.x, later.y, later.z)
        # disarming in the air needs the force magic
        assert gcs.command(400, 0, every=stream).result == MAV_RESULT_DENIED
        assert gcs.command(400, 0, 21196, every=stream).result == MAV_RESULT_ACCEPTED
    finally:
        summary = sim.stop_and_summary()
    assert summary["setpoints_rejected"] == 0
    assert summary["setpoints_accepted"] >= 50


def test_setpoint_loss_failsafe_lands_and_disarms_after_about_1_s():
    sim = start_sim("--latency", "ideal")
    gcs = sim.clients[0]
    try:
        hover = 0.6  # a little above hover thrust: no drop before the failsafe
        stream = gcs.streamer(50.0, thrust=hover)
        engage_offboard(gcs, stream)
        gcs.pump(0.5, every=stream)
        gcs.send_setpoint(thrust=hover)  # the last one
        sent_at_ms = gcs.latest["ATTITUDE"].time_boot_ms  # the vehicle's time, <= 20 ms old
        gcs.keep_log = True
        assert gcs.pump(
            3.0, until=lambda: "Failsafe: offboard setpoints lost, landing" in gcs.texts
        )
        gcs.pump(0.1)
        # Measured in the vehicle's simulated time: the telemetry is sent in time order, so
        # the failsafe happened between the ATTITUDE before its STATUSTEXT and the one after.
        i = next(
            k
            for k, (_, m) in enumerate(gcs.log)
            if m.get_type() == "STATUSTEXT" and m.text.startswith("Failsafe")
        )
        before_ms = next(
            m.time_boot_ms for _, m in reversed(gcs.log[:i]) if m.get_type() == "ATTITUDE"
        )
        after_ms = next(m.time_boot_ms for _, m in gcs.log[i:] if m.get_type() == "ATTITUDE")
        # COM_OF_LOSS_T = 1 s after the last set-point arrived (within ~20 ms of sent_at_ms)
        assert after_ms - sent_at_ms >= 1000
        assert before_ms - sent_at_ms <= 1000 + 40
        hb = gcs.wait_for("HEARTBEAT", 2.0)
        assert hb.custom_mode == px4_custom_mode(4, 6)  # AUTO.LAND
        ext = gcs.wait_for("EXTENDED_SYS_STATE", 2.0)
        assert ext.landed_state == mavlink.MAV_LANDED_STATE_LANDING
        # descends level (tilt stays small), lands and disarms (COM_DISARM_LAND 2 s)
        tilts = []

        def watch() -> None:
            att = gcs.latest.get("ATTITUDE")
            if att is not None:
                tilts.append(max(abs(att.roll), abs(att.pitch)))

        assert gcs.pump(8.0, until=lambda: "Disarmed: landed" in gcs.texts, every=watch)
        pos = gcs.wait_for("LOCAL_POSITION_NED", 1.0)
        assert abs(pos.z) < 0.02
        hb = gcs.wait_for("HEARTBEAT", 2.0)
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert max(tilts) < np.radians(10.0)
    finally:
        summary = sim.stop_and_summary()
    assert summary["failsafes"] == 1


def test_malformed_setpoints_rejected_counted_reported_never_applied():
    sim = start_sim("--latency", "ideal")
    gcs = sim.clients[0]
    bad = [
        {"q_ned": (2.0, 0.0, 0.0, 0.0)},  # not unit
        {"q_ned": (math.nan, 0.0, 0.0, 0.0)},
        {"thrust": 1.5},
        {"thrust": -0.1},
        {"thrust": math.nan},
        {"mask": 7 | 64},  # thrust ignored
        {"mask": 7 | 128},  # nothing to track
        {"mask": 0, "rates": (math.inf, 0.0, 0.0)},
    ]
    try:
        stream = gcs.streamer(50.0, thrust=0.6)
        engage_offboard(gcs, stream)
        gcs.pump(0.3, every=stream)
        before = gcs.wait_for("ATTITUDE", 1.0, every=stream)
        for kwargs in bad:
            gcs.send_setpoint(**{"thrust": 0.6, **kwargs})
            gcs.pump(0.02, every=stream)
        # a tilted but otherwise bad set-point: would roll the vehicle 30° if applied
        q_tilt = (math.cos(0.26), math.sin(0.26), 0.0, 0.0)
        gcs.send_setpoint(q_ned=q_tilt, thrust=1.2)
        assert gcs.pump(
            1.0, until=lambda: sum("setpoint rejected" in t for t in gcs.texts) >= 9, every=stream
        )
        gcs.pump(0.3, every=stream)
        after = gcs.wait_for("ATTITUDE", 1.0, every=stream)
        assert abs(after.roll - before.roll) < np.radians(10.0)
    finally:
        summary = sim.stop_and_summary()
    assert summary["setpoints_rejected"] == len(bad) + 1
    assert sum("setpoint rejected" in t for t in gcs.texts) == len(bad) + 1


def test_garbage_datagrams_are_counted_and_dropped(gcs):
    rng = np.random.default_rng(5)
    addr = next(iter(gcs.conn.clients))
    for n in (1, 7, 40, 280):
        gcs.conn.port.sendto(bytes(rng.integers(0, 256, n, dtype=np.uint8)), addr)
    gcs.conn.port.sendto(
        b"\xfd\x09\x00\x00\x00\xff\xbe\x00\x00\x00" + b"\x00" * 11, addr
    )  # bad CRC
    gcs.pump(0.3)
    # still alive and answering
    ack = gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    assert ack is not None and ack.result == MAV_RESULT_UNSUPPORTED
