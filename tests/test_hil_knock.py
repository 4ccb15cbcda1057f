"""Knocks reach the `--hil` physics over MAVLink while a firmware is the vehicle.

The station's `KnockLink` and the physics' `KnockPort` over loopback: a knock is applied
at the physics' current time and acknowledged, a refused one is answered DENIED with the
reason logged, garbage is counted and dropped, and a udpin end that has heard no peer
reports the knock undelivered instead of sending it nowhere.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.core.scenarios import Knock as MissionKnock
from gcs.station.knock_link import KnockLink
from gcs.station.mission import knock_command_params
from vehicle_sim.hil.knock_port import KnockPort, decode_knock
from vehicle_sim.hil.motor_model import ARDUPILOT_CURVE, MotorLayout
from vehicle_sim.hil.physics import HilPhysics
from vehicle_sim.params import SimParams


def _exchange(link: KnockLink, port: KnockPort, pending, timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pending.done and time.monotonic() < deadline:
        port.poll()
        link.poll()
        time.sleep(0.005)


def _pair(physics: HilPhysics, log: list[str]) -> tuple[KnockLink, KnockPort]:
    link = KnockLink("udpin:127.0.0.1:0")
    port = KnockPort(f"udpout:127.0.0.1:{link.local_address[1]}", physics.knock_now, log.append)
    deadline = time.monotonic() + 3.0
    while not link.peer_heard and time.monotonic() < deadline:
        port.poll()
        link.poll()
        time.sleep(0.01)
    assert link.peer_heard, "the physics' heartbeat never reached the station's knock link"
    return link, port


def test_a_knock_on_the_vehicle_changes_its_momentum_by_the_impulse():
    log: list[str] = []
    params = SimParams()
    physics = HilPhysics(params, MotorLayout(), ARDUPILOT_CURVE, log=log.append)
    physics.command([1900.0] * 4)
    while physics.truth().pos_m[2] < 0.5:
        physics.advance(1)
    link, port = _pair(physics, log)
    try:
        v0 = np.array(physics.truth().vel_m_s)
        impulse_Ns = 0.05
        pending = link.command_long(mavlink.MAV_CMD_USER_1, (impulse_Ns, 1.0, 1.0))
        _exchange(link, port, pending)
        assert pending.accepted, pending.result_name
        t_knock = physics.t_s
        while physics.t_s < t_knock + 0.012:
            physics.advance(1)
        dv_y = physics.truth().vel_m_s[1] - v0[1]
    finally:
        link.close()
        port.close()
    assert physics.knocks_delivered == 1
    # the vehicle carries the pendulum's pivot: the impulse moves both, the pendulum's
    # rotation taking a share, so the vehicle's change lies between J/m_total and J/m_vehicle
    lo, hi = impulse_Ns / params.total_mass_kg, impulse_Ns / params.vehicle.mass_kg
    assert 0.9 * lo < dv_y < 1.05 * hi, (dv_y, lo, hi)
    assert any("knock 0.05 Ns along y (vehicle)" in line for line in log)


def test_a_knock_the_physics_cannot_take_is_denied_with_its_reason():
    log: list[str] = []
    physics = HilPhysics(SimParams(), MotorLayout(), ARDUPILOT_CURVE, log=log.append)
    link, port = _pair(physics, log)
    try:
        # the pendulum is still on its stand: nothing to knock
        params = knock_command_params(MissionKnock(0.0, 0.01, (1.0, 0.0, 0.0)))[0]
        pending = link.command_long(mavlink.MAV_CMD_USER_1, params)
        _exchange(link, port, pending)
    finally:
        link.close()
        port.close()
    assert pending.done and pending.result_name == "DENIED"
    assert physics.knocks_delivered == 0
    assert port.counters["knocks_refused"] == 1
    assert any("on its stand" in line for line in log)


def test_garbage_on_the_knock_port_is_counted_and_the_next_knock_still_lands():
    log: list[str] = []
    physics = HilPhysics(SimParams(), MotorLayout(), ARDUPILOT_CURVE, log=log.append)
    physics.command([1900.0] * 4)
    while physics.truth().pos_m[2] < 0.5:
        physics.advance(1)
    link, port = _pair(physics, log)
    try:
        rng = np.random.default_rng(3)
        # from the station's own socket, as a corrupted link would deliver it
        for _ in range(200):
            link.endpoint.sock.sendto(
                b"\xfd" + rng.bytes(int(rng.integers(1, 60))), port_addr(port)
            )
        pending = link.command_long(mavlink.MAV_CMD_USER_1, (0.05, 0.0, 1.0))
        _exchange(link, port, pending, timeout_s=5.0)
    finally:
        link.close()
        port.close()
    assert pending.accepted, pending.result_name
    assert port.counters["bad_data"] > 0
    assert physics.knocks_delivered == 1


def port_addr(port: KnockPort) -> tuple[str, int]:
    return port.endpoint.local_address


def test_a_udpin_knock_link_that_heard_nobody_reports_the_knock_undelivered():
    link = KnockLink("udpin:127.0.0.1:0")
    try:
        pending = link.command_long(mavlink.MAV_CMD_USER_1, (0.01, 0.0, 0.0))
    finally:
        link.close()
    assert pending.done and pending.result_name == "TIMEOUT"


@pytest.mark.parametrize(
    ("params", "reason"),
    [
        ((0.0, 0.0, 0.0), "non-zero"),
        ((float("nan"), 0.0, 0.0), "non-zero"),
        ((0.01, 3.0, 0.0), "axis"),
        ((0.01, 0.0, 2.0), "target"),
    ],
)
def test_bad_knock_params_are_refused(params, reason):
    out = decode_knock((*params, 0.0, 0.0, 0.0, 0.0))
    assert isinstance(out, str) and reason in out


def test_knock_params_decode_as_the_station_encodes_them():
    knock = MissionKnock(12.0, 0.02, (0.0, 1.0, 0.0))
    (params,) = knock_command_params(knock)
    assert decode_knock(params) == (0.02, "y", "pendulum")
