"""MavLink against a fake ArduCopter: GUID_OPTIONS bit 3, GUIDED_NOGPS, arming, thrust field."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from test_link_fake_vehicle import FakeVehicle, attitude_command, fly

from gcs.station.engage import EngageSequence, EngageState
from gcs.station.link import MavLink

ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
INT32 = mavlink2.MAV_PARAM_TYPE_INT32


@pytest.fixture
def copter():
    vehicle = FakeVehicle("udpin:127.0.0.1:0", autopilot="ardupilot")
    link = MavLink(f"udpout:127.0.0.1:{vehicle.port}")
    yield link, vehicle
    link.close()
    vehicle.close()


def engage(link, vehicle, seq, duration_s=5.0):
    cmd = attitude_command(thrust=0.71, level=0.52)

    def each(t):
        link.send_attitude_target(cmd)
        seq.step(t)

    return fly(link, vehicle, 0.0, duration_s, each=each, until=lambda t: seq.done)


def test_ardupilot_engage_sets_guid_options_bit_3_then_guided_nogps_then_arms(copter):
    link, vehicle = copter
    vehicle.params["GUID_OPTIONS"] = (5.0, INT32)  # bits 0 and 2 set, bit 3 clear
    seq = EngageSequence(link)
    t = engage(link, vehicle, seq)
    assert seq.engaged, seq.reason
    assert seq.autopilot == "ardupilot"
    # The other bits are kept.
    assert vehicle.params["GUID_OPTIONS"][0] == 13.0
    (param_set,) = vehicle.of_type("PARAM_SET")
    assert param_set.msg.param_id == "GUID_OPTIONS" and param_set.msg.param_value == 13.0
    assert param_set.msg.param_type == INT32  # the type the vehicle reported
    (mode,) = vehicle.commands(SET_MODE)
    (arm,) = vehicle.commands(ARM)
    assert (mode.msg.param1, mode.msg.param2) == (1.0, 20.0)
    assert param_set.t_s < mode.t_s < arm.t_s
    assert vehicle.armed and vehicle.custom_mode == 20
    assert link.status.mode == "GUIDED_NOGPS"
    assert link.ardupilot_thrust_confirmed
    states = [s for _, s, _ in seq.history]
    assert states == [
        EngageState.WAIT_VEHICLE,
        EngageState.READ_GUID_OPTIONS,
        EngageState.SET_GUID_OPTIONS,
        EngageState.WAIT_READY,
        EngageState.SET_MODE,
        EngageState.ARMING,
        EngageState.ENGAGED,
    ]
    # From now on the set-points carry thrust_norm_level (ArduPilot adds its own angle boost).
    n_before = len(vehicle.of_type("SET_ATTITUDE_TARGET"))
    link.send_attitude_target(attitude_command(thrust=0.71, level=0.52))
    fly(link, vehicle, t, 0.05)
    after = vehicle.of_type("SET_ATTITUDE_TARGET")[n_before:]
    assert len(after) == 1
    assert after[0].msg.thrust == pytest.approx(0.52, abs=1e-6)
    assert after[0].msg.type_mask == 7
    assert link.thrust_field == "thrust_norm_level"


def test_ardupilot_guid_options_already_set_is_not_written(copter):
    link, vehicle = copter
    vehicle.params["GUID_OPTIONS"] = (8.0, INT32)
    seq = EngageSequence(link)
    engage(link, vehicle, seq)
    assert seq.engaged, seq.reason
    assert not vehicle.of_type("PARAM_SET")
    assert len(vehicle.of_type("PARAM_REQUEST_READ")) == 1


def test_ardupilot_engage_fails_when_guid_options_is_not_changed(copter):
    link, vehicle = copter
    vehicle.read_only_params = frozenset({"GUID_OPTIONS"})
    seq = EngageSequence(link)
    engage(link, vehicle, seq)
    assert seq.failed and "kept GUID_OPTIONS=0" in seq.reason
    assert not vehicle.commands(SET_MODE) and not vehicle.armed


def test_ardupilot_engage_fails_when_guid_options_cannot_be_read(copter):
    link, vehicle = copter
    del vehicle.params["GUID_OPTIONS"]
    seq = EngageSequence(link)
    engage(link, vehicle, seq, duration_s=6.0)
    assert seq.failed and "GUID_OPTIONS: no PARAM_VALUE" in seq.reason
    assert not vehicle.commands(SET_MODE)


def test_ardupilot_mode_denied_fails_with_reason(copter):
    link, vehicle = copter
    vehicle.answer = lambda cmd, params, conf: mavlink2.MAV_RESULT_DENIED if cmd == SET_MODE else 0
    seq = EngageSequence(link)
    engage(link, vehicle, seq)
    assert seq.failed and seq.reason.startswith("GUIDED_NOGPS refused: DENIED")
    assert not vehicle.commands(ARM)


def test_ardupilot_land_and_force_disarm(copter):
    link, vehicle = copter
    t = fly(link, vehicle, 0.0, 0.2, until=lambda t: link.vehicle is not None)
    link.land()
    link.disarm(force=True)
    fly(link, vehicle, t, 0.1)
    (land,) = vehicle.commands(SET_MODE)
    assert land.msg.param2 == 9.0  # LAND mode
    (disarm,) = vehicle.commands(ARM)
    # ArduPilot forces a disarm with 21196; 2989 is its force-arm value, not a forced disarm
    assert disarm.msg.param1 == 0.0 and disarm.msg.param2 == 21196.0
