"""Pure parts of the simulated autopilot: set-point decoding, PX4 rules and timers,
the parameter table. No simulator, no sockets."""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import frames
from vehicle_sim.flight_stack import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
)
from vehicle_sim.px4 import (
    MAIN_OFFBOARD,
    Px4FlightStack,
    add_px4_params,
    px4_custom_mode,
)
from vehicle_sim.setpoint import Rejection, decode_set_attitude_target
from vehicle_sim.sim_params import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    Param,
    ParamTable,
)


def _msg(q=(1.0, 0.0, 0.0, 0.0), thrust=0.5, mask=7, rates=(0.0, 0.0, 0.0)):
    return mavlink.MAVLink_set_attitude_target_message(0, 1, 1, mask, list(q), *rates, thrust)


@dataclass
class Truth:
    pos_m: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.8]))
    vel_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quat_wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    landed: bool = False


# --- set-point decoding ----------------------------------------------------------------------


@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1))
def test_decoded_attitude_is_the_frames_conversion(raw):
    q_ned = np.array(raw) / np.linalg.norm(raw)
    sp = decode_set_attitude_target(_msg(q=q_ned))
    assert not isinstance(sp, Rejection)
    expected = frames.quat_normalize(frames.quat_ned_to_w(q_ned))
    assert np.allclose(sp.quat_wxyz, expected, atol=1e-6)


def test_ned_euler_signs():
    # NED roll right, pitch up, yaw right -> W roll +, pitch -, yaw -
    q_ned = frames.euler_to_quat(0.1, 0.2, 0.3)
    sp = decode_set_attitude_target(_msg(q=q_ned))
    roll, pitch, yaw = frames.quat_to_euler(sp.quat_wxyz)
    assert (roll, pitch, yaw) == pytest.approx((0.1, -0.2, -0.3), abs=1e-6)
    sp = decode_set_attitude_target(_msg(mask=128, rates=(0.1, 0.2, 0.3)))
    assert sp.quat_wxyz is None
    assert sp.body_rates_rad_s == pytest.approx([0.1, -0.2, -0.3])


@pytest.mark.parametrize(
    ("kwargs", "ok"),
    [
        ({"q": (1.0009, 0.0, 0.0, 0.0)}, True),
        ({"q": (1.002, 0.0, 0.0, 0.0)}, False),
        ({"q": (0.0, 0.0, 0.0, 0.0)}, False),
        ({"q": (math.inf, 0.0, 0.0, 0.0)}, False),
        ({"q": (2.0, 0.0, 0.0, 0.0), "mask": 128, "rates": (0.0, 0.0, 0.1)}, True),  # q ignored
        ({"thrust": 0.0}, True),
        ({"thrust": 1.0}, True),
        ({"thrust": 1.0001}, False),
        ({"thrust": -0.0001}, False),
        ({"mask": 64}, False),
        ({"mask": 135}, False),
        ({"mask": 1, "rates": (0.0, math.nan, 0.0)}, False),  # a used rate is NaN
        ({"mask": 1, "rates": (math.nan, 0.2, 0.0)}, True),  # the NaN one is ignored
    ],
)
def test_validation(kwargs, ok):
    assert (not isinstance(decode_set_attitude_target(_msg(**kwargs)), Rejection)) == ok


# --- PX4 rules -------------------------------------------------------------------------------


def _px4():
    table = ParamTable(bytewise_ints=True)
    add_px4_params(table, 0.6)
    return Px4FlightStack(table, 0.6)


def _stream(stack, t0, t1, rate_hz=50.0):
    sp = decode_set_attitude_target(_msg(thrust=0.6))
    t = t0
    while t <= t1 + 1e-9:
        stack.on_setpoint(sp, t)
        t += 1.0 / rate_hz


def test_offboard_needs_about_a_second_of_setpoints_above_2_hz():
    stack, truth = _px4(), Truth()
    _stream(stack, 0.0, 0.8)
    assert stack.set_mode(1, 6, 0, 0.8, truth) == MAV_RESULT_TEMPORARILY_REJECTED
    _stream(stack, 0.82, 1.0)
    assert stack.set_mode(1, 6, 0, 1.0, truth) == MAV_RESULT_ACCEPTED
    assert stack.custom_mode == px4_custom_mode(MAIN_OFFBOARD)


def test_a_gap_restarts_the_stream_and_slow_streams_never_count():
    stack, truth = _px4(), Truth()
    _stream(stack, 0.0, 2.0, rate_hz=1.9)  # below 2 Hz: each set-point starts a new stream
    assert stack.set_mode(1, 6, 0, 2.0, truth) == MAV_RESULT_TEMPORARILY_REJECTED
    _stream(stack, 3.0, 3.5)
    assert stack.set_mode(1, 6, 0, 3.5, truth) == MAV_RESULT_TEMPORARILY_REJECTED


def test_loss_timeout_follows_com_of_loss_t():
    for loss_s in (1.0, 2.5):
        stack, truth = _px4(), Truth()
        assert stack.params.set("COM_OF_LOSS_T", loss_s)
        _stream(stack, 0.0, 1.2)
        assert stack.set_mode(1, 6, 0, 1.2, truth) == MAV_RESULT_ACCEPTED
        assert stack.arm(1.2, truth, False) == MAV_RESULT_ACCEPTED
        last = stack.last_setpoint_s
        stack.update(last + loss_s - 0.001, truth)
        assert stack.main_mode == MAIN_OFFBOARD and not stack.failsafe_active
        stack.update(last + loss_s + 0.001, truth)
        assert stack.is_landing and stack.failsafe_active
        cmd = stack.update(last + loss_s + 0.01, truth)
        assert frames.tilt_rad(cmd.quat_wxyz) == pytest.approx(0.0, abs=1e-9)  # level
        assert cmd.thrust_norm < 0.6  # descending


def test_disarms_after_landing_and_without_takeoff():
    stack = _px4()
    ground = Truth(pos_m=np.zeros(3), landed=True)
    assert stack.arm(0.0, ground, False) == MAV_RESULT_ACCEPTED
    stack.update(9.9, ground)
    assert stack.armed
    stack.update(10.0, ground)  # COM_DISARM_PRFLT
    assert not stack.armed
    stack.arm(20.0, ground, False)
    stack.update(21.0, Truth())  # took off
    stack.update(22.0, ground)
    stack.update(23.9, ground)
    assert stack.armed
    stack.update(24.0, ground)  # COM_DISARM_LAND = 2 s after touching down
    assert not stack.armed


def test_disarm_in_the_air_needs_force():
    stack, air = _px4(), Truth()
    stack.arm(0.0, air, False)
    assert stack.disarm(0.1, air, False) == MAV_RESULT_DENIED
    assert stack.armed
    assert stack.disarm(0.1, air, True) == MAV_RESULT_ACCEPTED


# --- parameters ------------------------------------------------------------------------------


def test_param_table_bytewise_and_cast_encodings():
    for bytewise in (True, False):
        t = ParamTable(bytewise_ints=bytewise)
        p = t.add(Param("N", 5, MAV_PARAM_TYPE_INT32, 0, 10))
        wire = t.encode_value(p)
        if bytewise:
            assert struct.unpack("<i", struct.pack("<f", wire))[0] == 5
        else:
            assert wire == 5.0
        assert t.decode_value(p, wire, MAV_PARAM_TYPE_INT32) == 5.0


def test_param_table_refuses_out_of_bounds_non_integer_and_unknown():
    seen = []
    t = ParamTable(bytewise_ints=True)
    t.add(Param("X", 1.0, MAV_PARAM_TYPE_REAL32, 0.0, 2.0, on_set=seen.append))
    t.add(Param("N", 1, MAV_PARAM_TYPE_INT32, 0, 3))
    assert not t.set("X", 2.5) and not t.set("X", math.nan) and not t.set("Y", 1.0)
    assert not t.set("N", 1.5)
    assert t.set("X", 1.5) and seen == [1.5]
    assert t.value("X") == 1.5 and t.index_of("N") == 1 and len(t) == 2
    with pytest.raises(ValueError):
        t.add(Param("X", 0.0))
    with pytest.raises(ValueError):
        t.add(Param("A_NAME_LONGER_THAN_16", 0.0))


def test_rejections_all_counted_but_reported_once_a_second_per_reason():
    stack = _px4()
    for k in range(100):  # 2 s of a bad stream at 50 Hz
        stack.on_rejected_setpoint("thrust 2 outside 0..1", k * 0.02)
    stack.on_rejected_setpoint("quaternion is not finite", 1.99)
    texts = [t.text for t in stack.take_texts()]
    assert stack.counters["setpoints_rejected"] == 101
    assert texts.count("setpoint rejected: thrust 2 outside 0..1") == 2
    assert texts.count("setpoint rejected: quaternion is not finite") == 1
