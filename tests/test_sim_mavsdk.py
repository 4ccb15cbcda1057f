"""A third-party client flies `flypend-sim`: MAVSDK (the `mavsdk` 4.x in-process binding).

Connect, read telemetry, arm, start offboard (refused before set-points have streamed
for about 1 s, accepted after) and hold a commanded attitude. Skipped only when the
`mavsdk` package (>= 4, `pip install mavsdk`) is not installed.
"""

from __future__ import annotations

import math
import time

import pytest
from test_sim_harness import free_udp_port, start_sim

# Each test here runs flypend-sim in real time over loopback sockets.
pytestmark = pytest.mark.realtime

mavsdk = pytest.importorskip(
    "mavsdk", minversion="4.0", reason="needs `pip install mavsdk` (4.x, in-process binding)"
)
from mavsdk.plugins.action import Action, ActionResult  # noqa: E402
from mavsdk.plugins.offboard import Attitude, Offboard, OffboardError, OffboardResult  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402


def _until(pred, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return bool(pred())


def test_mavsdk_connects_reads_telemetry_arms_and_holds_an_attitude():
    port = free_udp_port()
    sim = start_sim("--latency", "ideal", n_clients=0, extra_mavlink=[f"udpout:127.0.0.1:{port}"])
    instance = mavsdk.Mavsdk(
        mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    )
    try:
        assert instance.add_any_connection(f"udpin://127.0.0.1:{port}") == (
            mavsdk.ConnectionResult.SUCCESS
        )
        system = instance.first_autopilot(15.0)
        assert system is not None, "MAVSDK did not discover the simulated autopilot"
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)

        # telemetry: the hover start, 0.8 m up (NED down = -0.8), level, in the air, Hold
        assert _until(lambda: telemetry.position_velocity_ned().position.down_m < -0.7, 5.0)
        pos = telemetry.position_velocity_ned().position
        assert pos.down_m == pytest.approx(-0.8, abs=1e-3)
        q = telemetry.attitude_quaternion()
        assert math.hypot(q.w, q.x, q.y, q.z) == pytest.approx(1.0, abs=1e-5)
        assert FlightMode(telemetry.flight_mode()) == FlightMode.HOLD
        assert LandedState(telemetry.landed_state()) == LandedState.IN_AIR
        assert not telemetry.armed()

        assert ActionResult(action.arm()) == ActionResult.SUCCESS
        assert _until(telemetry.armed, 3.0)

        # MAVSDK streams the set-point at 20 Hz from set_attitude() on; OFFBOARD needs ~1 s
        hover = 0.62
        offboard.set_attitude(Attitude(0.0, 0.0, 0.0, hover))
        with pytest.raises(OffboardError):
            offboard.start()
        time.sleep(1.2)
        assert OffboardResult(offboard.start()) == OffboardResult.SUCCESS
        assert _until(lambda: FlightMode(telemetry.flight_mode()) == FlightMode.OFFBOARD, 3.0)

        roll_deg = 4.0
        offboard.set_attitude(Attitude(roll_deg, 0.0, 0.0, hover))
        time.sleep(1.5)
        euler = telemetry.attitude_euler()
        assert euler.roll_deg == pytest.approx(roll_deg, abs=0.5)
        assert euler.pitch_deg == pytest.approx(0.0, abs=0.5)
        # positive roll (NED/FRD) accelerates to the east
        assert telemetry.position_velocity_ned().velocity.east_m_s > 0.2

        assert OffboardResult(offboard.stop()) == OffboardResult.SUCCESS
        assert _until(lambda: FlightMode(telemetry.flight_mode()) == FlightMode.HOLD, 3.0)
    finally:
        instance.destroy()
        summary = sim.stop_and_summary()
    assert summary["setpoints_rejected"] == 0
    assert summary["setpoints_accepted"] >= 40
