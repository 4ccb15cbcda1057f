"""Every transition of the flight supervisor, driven by simulated inputs (no clocks)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from gcs.station.station_config import StationConfig
from gcs.station.supervisor import (
    ENGAGE_REPORT_MARGIN_S,
    Action,
    LinkState,
    Output,
    Phase,
    Supervisor,
)

DT_S = 0.01  # 100 Hz mocap
START = (0.0, 0.0, 0.8)
UP = LinkState(heartbeat_age_s=0.1, armed=False)


class Flight:
    """A supervisor with a scripted world around it."""

    def __init__(self, config: StationConfig | None = None, **kwargs):
        self.config = config or StationConfig()
        kwargs.setdefault("start_pos_m", START)
        kwargs.setdefault("mission_duration_s", 2.0)
        self.sup = Supervisor(self.config, **kwargs)
        self.t_s = 0.0
        self.pos_m = START
        self.r_m, self.s_m = 0.02, -0.015
        self.vehicle_visible = True
        self.pendulum_visible = True
        self.link = UP
        self.balancing = False
        self.outputs = []

    def run(self, seconds: float, until: Phase | None = None):
        for _ in range(round(seconds / DT_S)):
            self.t_s += DT_S
            self.sup.on_mocap(
                self.t_s,
                vehicle_pos_m=self.pos_m if self.vehicle_visible else None,
                r_m=self.r_m if self.pendulum_visible else None,
                s_m=self.s_m if self.pendulum_visible else None,
            )
            out = self.sup.step(self.t_s, self.link, balancing=self.balancing)
            self.outputs.append(out)
            self.react(out)
            if until is not None and self.sup.phase is until:
                return out
        return self.outputs[-1]

    def react(self, out):
        """The vehicle: arms when engaged, disarms when told."""
        if Action.ENGAGE in out.actions:
            self.link = replace(self.link, armed=True, engaged=True)
        if Action.DISARM in out.actions:
            self.link = replace(self.link, armed=False)

    def actions(self):
        return [a for out in self.outputs for a in out.actions]

    def texts(self):
        return [e.text for e in self.sup.events]

    def to_mission(self):
        self.run(3.0, until=Phase.WAIT_BALANCE)
        assert self.sup.phase is Phase.WAIT_BALANCE
        self.balancing = True
        self.run(0.1, until=Phase.MISSION)
        assert self.sup.phase is Phase.MISSION


def test_nominal_flight_from_hover_to_disarm():
    f = Flight(end_pos_m=(0.5, 0.0, 0.8))
    out = f.run(0.5)
    assert out.phase is Phase.PREFLIGHT and out.output is Output.NONE
    f.to_mission()
    assert Action.ENGAGE in f.actions()
    out = f.run(1.0)
    assert out.mission_time_s == pytest.approx(1.0, abs=0.02)
    assert out.balancing_allowed and out.output is Output.CONTROL
    f.run(2.5, until=Phase.LAND)
    assert f.sup.phase is Phase.LAND
    # Mission 2 s + 1 s post-mission hover.
    land_t = f.sup.events[-1].t_s
    mission_t = next(e.t_s for e in f.sup.events if "-> mission" in e.text)
    assert land_t - mission_t == pytest.approx(3.0, abs=0.02)
    # The landing reference descends at the configured rate from where the mission ended.
    a = f.run(0.5)
    assert a.setpoint.pos_m[:2] == (0.5, 0.0)
    b = f.run(0.5)
    assert a.setpoint.pos_m[2] - b.setpoint.pos_m[2] == pytest.approx(0.15, abs=0.01)
    assert b.setpoint.vel_m_s[2] == pytest.approx(-0.3)
    f.pos_m = (0.0, 0.0, 0.05)
    f.run(5.0, until=Phase.DISARM)
    assert f.sup.phase is Phase.DISARM
    assert f.outputs[-1].output is Output.IDLE
    f.run(2.0, until=Phase.DONE)
    assert f.sup.phase is Phase.DONE
    assert Action.DISARM in f.actions()
    assert f.sup.exit_code == 0 and f.sup.failsafes == []
    assert f.sup.mission_completed
    phases = [t.split(":")[0] for t in f.texts() if "->" in t]
    assert phases == [
        "preflight -> arming",
        "arming -> wait_balance",
        "wait_balance -> mission",
        "mission -> land",
        "land -> disarm",
        "disarm -> done",
    ]


def test_preflight_waits_for_heartbeat_rate_and_upright_pendulum():
    f = Flight()
    f.link = LinkState()  # no heartbeat yet
    f.run(2.0)
    assert f.sup.phase is Phase.PREFLIGHT
    f.link = UP
    f.r_m = 0.2  # ~31 deg lean
    f.run(1.0)
    assert f.sup.phase is Phase.PREFLIGHT
    f.r_m = 0.02
    f.run(0.05)
    assert "preflight -> arming: preflight checks passed" in f.texts()


def test_preflight_needs_ninety_percent_of_the_mocap_rate():
    # Every tenth pendulum sample missing: exactly 90 Hz passes; every fifth (80 Hz) does not.
    for skip_every, passes in ((5, False), (10, True)):
        f = Flight()
        f.react = lambda out: None
        for i in range(200):
            f.pendulum_visible = i % skip_every != 0
            f.run(DT_S)
        assert (f.sup.phase is Phase.ARMING) is passes, skip_every
        assert f.sup.pendulum_rate_hz(f.t_s) == pytest.approx(100 - 100 / skip_every, abs=1.5)


def test_preflight_times_out_and_aborts_with_the_reason():
    f = Flight(StationConfig(preflight_timeout_s=1.0))
    f.pendulum_visible = False
    f.run(2.0)
    assert f.sup.phase is Phase.ABORTED
    assert f.sup.exit_code == 1
    assert "pendulum tracked at 0 Hz" in f.texts()[-1]


def test_no_pendulum_needs_only_the_vehicle_and_goes_straight_to_the_mission():
    f = Flight(require_pendulum=False)
    f.pendulum_visible = False
    f.run(1.5, until=Phase.MISSION)
    assert f.sup.phase is Phase.MISSION
    assert not f.outputs[-1].balancing_allowed


def test_takeoff_climbs_straight_up_then_moves_to_the_start():
    f = Flight(StationConfig(takeoff_height_m=0.6))
    f.pos_m = (0.4, 0.0, 0.03)
    f.run(1.5, until=Phase.ARMING)
    assert f.outputs[-1].output is Output.IDLE  # no thrust on the ground before arming
    f.run(0.1, until=Phase.TAKEOFF)
    assert f.sup.phase is Phase.TAKEOFF
    assert Action.RESET_CONTROLLER in f.outputs[-1].actions
    out = f.run(1.0)  # still on the floor: the climb waits for the vehicle
    assert out.setpoint.pos_m == pytest.approx((0.4, 0.0, 0.03), abs=0.01)
    assert out.setpoint.vel_m_s == pytest.approx((0.0, 0.0, 0.3))
    f.pos_m = (0.4, 0.0, 0.2)  # off the floor: climbing from its last height on the floor
    out = f.run(1.0)
    assert out.setpoint.pos_m == pytest.approx((0.4, 0.0, 0.33), abs=0.01)
    out = f.run(1.0)  # at 0.6 m after 0.9 s, then across and up to (0, 0, 0.8)
    leg = (-0.4, 0.0, 0.2)
    unit = tuple(v / math.hypot(*leg) for v in leg)
    assert out.setpoint.vel_m_s == pytest.approx(tuple(0.3 * u for u in unit), abs=1e-9)
    f.run(5.0)
    assert f.sup.phase is Phase.TAKEOFF  # the vehicle has not climbed
    assert f.outputs[-1].setpoint.pos_m == pytest.approx(START)
    f.pos_m = START
    f.run(0.1)
    assert f.sup.phase is Phase.WAIT_BALANCE


def test_fall_during_takeoff_hovers_and_lands():
    f = Flight()
    f.pos_m = (0.0, 0.0, 0.03)
    f.run(2.0, until=Phase.TAKEOFF)
    f.pos_m = (0.0, 0.0, 0.4)
    f.r_m = 0.3
    f.run(0.05)
    assert f.sup.phase is Phase.HOVER and f.sup.fell


def test_landed_state_from_the_link_wins_over_height():
    f = Flight()
    f.link = replace(UP, landed=True)
    f.run(2.0, until=Phase.TAKEOFF)
    assert f.sup.phase is Phase.TAKEOFF


def test_engage_error_and_arm_timeout_abort():
    f = Flight()
    f.react = lambda out: None
    f.run(1.5, until=Phase.ARMING)
    f.link = replace(UP, engage_error="OFFBOARD rejected")
    f.run(0.1)
    assert f.sup.phase is Phase.ABORTED and "OFFBOARD rejected" in f.texts()[-1]

    # The engage sequence normally reports its own timeout; the supervisor's backstop
    # follows it by ENGAGE_REPORT_MARGIN_S.
    g = Flight(StationConfig(arm_timeout_s=1.0))
    g.react = lambda out: None
    g.run(3.0 + ENGAGE_REPORT_MARGIN_S)
    assert g.sup.phase is Phase.ABORTED and "not armed within 1 s" in g.texts()[-1]


def test_no_balancing_in_time_lands():
    f = Flight(StationConfig(balance_wait_s=1.0))
    f.run(3.0, until=Phase.WAIT_BALANCE)
    f.run(1.5)
    assert f.sup.phase is Phase.LAND
    assert f.sup.exit_code == 1


def test_body_missing_briefly_flies_on_the_estimate():
    f = Flight()
    f.to_mission()
    f.vehicle_visible = False
    f.run(0.05)
    assert not f.outputs[-1].on_estimate
    f.run(0.1)
    assert f.outputs[-1].on_estimate and f.sup.phase is Phase.MISSION
    assert "vehicle missing from mocap" in f.texts()[-1]
    f.vehicle_visible = True
    f.run(0.02)
    assert not f.outputs[-1].on_estimate and f.texts()[-1] == "mocap back"
    assert f.sup.phase is Phase.MISSION and f.sup.failsafes == []


def test_vehicle_missing_half_a_second_hands_landing_to_the_autopilot():
    f = Flight()
    f.to_mission()
    f.vehicle_visible = False
    f.run(0.45)
    assert f.sup.phase is Phase.MISSION
    out = f.run(0.1, until=Phase.AUTOPILOT_LAND)
    assert out.phase is Phase.AUTOPILOT_LAND
    assert Action.AUTOPILOT_LAND in out.actions and out.output is Output.NONE
    f.run(1.0)
    assert f.sup.phase is Phase.AUTOPILOT_LAND
    f.link = replace(f.link, armed=False)
    f.run(0.02)
    assert f.sup.phase is Phase.DONE and f.sup.exit_code == 1


def test_pendulum_missing_half_a_second_stops_balancing_and_lands():
    f = Flight()
    f.to_mission()
    f.pendulum_visible = False
    f.run(0.6, until=Phase.LAND)
    assert f.sup.phase is Phase.LAND
    assert not f.outputs[-1].balancing_allowed
    assert "pendulum missing" in f.sup.failsafes[0]


def test_pendulum_fallen_hovers_without_balancing_then_lands():
    f = Flight()
    f.to_mission()
    f.r_m = 0.25  # 40 deg
    out = f.run(0.02, until=Phase.HOVER)
    assert out.phase is Phase.HOVER and not out.balancing_allowed
    assert f.sup.fell
    f.run(0.9)
    assert f.sup.phase is Phase.HOVER
    f.run(0.2)
    assert f.sup.phase is Phase.LAND and f.sup.exit_code == 1
    assert not f.sup.mission_completed


def test_geofence_breach_lands_inside_the_fence():
    f = Flight()
    f.to_mission()
    f.pos_m = (3.2, 0.0, 0.8)
    out = f.run(0.02, until=Phase.LAND)
    assert out.phase is Phase.LAND
    assert out.setpoint.pos_m[0] == pytest.approx(2.9)
    assert "geofence breach" in f.sup.failsafes[0]


def test_heartbeat_lost_aborts_immediately():
    f = Flight()
    f.to_mission()
    timeout_s = f.sup.config.heartbeat_timeout_s
    assert 2.0 < timeout_s <= 3.0  # one lost 1 Hz heartbeat is ridden out; noticed within 3 s
    f.link = replace(f.link, heartbeat_age_s=timeout_s - 0.1)
    assert f.run(0.02).phase is Phase.MISSION
    f.link = replace(f.link, heartbeat_age_s=timeout_s + 0.1)
    out = f.run(0.02)
    assert out.phase is Phase.ABORTED and out.output is Output.NONE
    assert f.sup.exit_code == 1 and "heartbeat lost" in f.texts()[-1]


def test_interrupt_in_flight_lands_then_finishes():
    f = Flight()
    f.to_mission()
    f.sup.interrupt()
    f.run(0.02)
    assert f.sup.phase is Phase.LAND
    f.pos_m = (0.0, 0.0, 0.04)
    f.run(5.0, until=Phase.DONE)
    assert f.sup.phase is Phase.DONE and f.sup.exit_code == 130


def test_interrupt_before_arming_finishes_at_once():
    f = Flight()
    f.run(0.3)
    f.sup.interrupt()
    f.run(0.02)
    assert f.sup.phase is Phase.DONE and f.sup.exit_code == 130


def test_every_transition_is_an_event_with_its_phase():
    f = Flight()
    f.to_mission()
    f.r_m = 0.3
    f.run(2.0)
    transitions = [e for e in f.sup.events if "->" in e.text]
    assert [e.phase for e in transitions] == [
        Phase.ARMING,
        Phase.WAIT_BALANCE,
        Phase.MISSION,
        Phase.HOVER,
        Phase.LAND,
    ]
    assert transitions[3].level == "warn"
    # Each event is reported exactly once, in the output of the step that made it.
    reported = [e for out in f.outputs for e in out.events]
    assert reported == f.sup.events


def test_mission_clock_is_clamped_and_only_runs_in_the_mission():
    f = Flight()
    assert f.sup.mission_time_s(f.t_s) is None
    f.to_mission()
    t0 = f.t_s
    assert f.sup.mission_time_s(t0 + 1.5) == pytest.approx(1.5, abs=0.011)
    assert f.sup.mission_time_s(t0 - 1.0) == 0.0
    assert f.sup.mission_time_s(t0 + 99.0) == 2.0


def test_vehicle_disarmed_in_flight_ends_the_flight():
    f = Flight()
    f.to_mission()
    f.link = replace(f.link, armed=False)
    out = f.run(0.02)
    assert out.phase is Phase.DONE and out.output is Output.NONE
    assert f.sup.exit_code == 1 and "disarmed during the flight" in f.sup.failsafes[0]


def test_pilot_taking_over_ends_the_flight_without_commanding():
    f = Flight()
    f.to_mission()
    f.link = replace(f.link, in_control=None)  # unknown: keep flying
    f.run(0.1)
    assert f.sup.phase is Phase.MISSION
    f.link = replace(f.link, in_control=False, mode="POSCTL")
    out = f.run(0.02)
    assert out.phase is Phase.DONE and out.output is Output.NONE
    assert "left the station's control mode (POSCTL)" in f.sup.failsafes[0]


def _landing(config: StationConfig | None = None) -> Flight:
    f = Flight(config, end_pos_m=(0.0, 0.0, 0.8))
    f.to_mission()
    f.run(3.5, until=Phase.LAND)
    assert f.sup.phase is Phase.LAND
    return f


def test_a_landed_report_in_the_air_is_not_believed():
    f = _landing()
    f.link = replace(f.link, landed=True)  # a wrong land detector, vehicle still at 0.8 m
    f.run(2.0)
    assert f.sup.phase is Phase.LAND
    assert all(out.output is Output.CONTROL for out in f.outputs[-200:])  # thrust not cut
    warnings = [t for t in f.texts() if "not believed" in t]
    assert len(warnings) == 1 and "0.80 m" in warnings[0]
    f.pos_m = (0.0, 0.0, 0.05)  # now it is down: both sources agree
    f.run(0.1, until=Phase.DISARM)
    assert f.sup.phase is Phase.DISARM
    assert "the autopilot agrees" in f.texts()[-1]


def test_touchdown_without_a_land_state_waits_for_the_descent_to_end():
    f = _landing()
    f.pos_m = (0.0, 0.0, 0.1)  # near the floor, but the ramp is still coming down
    f.run(1.0)
    assert f.sup.phase is Phase.LAND
    f.run(6.0, until=Phase.DISARM)
    assert f.sup.phase is Phase.DISARM and "end of the descent" in f.texts()[-1]


def test_a_refused_disarm_is_asked_again_and_done_only_when_disarmed():
    f = _landing(StationConfig(disarm_retry_s=0.5, disarm_timeout_s=5.0))
    refusals = {"left": 3}

    def react(out):
        if Action.DISARM in out.actions:
            refusals["left"] -= 1
            if refusals["left"] < 0:
                f.link = replace(f.link, armed=False)

    f.react = react
    f.pos_m = (0.0, 0.0, 0.05)
    f.run(8.0, until=Phase.DONE)
    assert f.sup.phase is Phase.DONE and f.sup.exit_code == 0
    assert f.actions().count(Action.DISARM) == 4
    assert sum("disarming again" in t for t in f.texts()) == 3


def test_a_vehicle_that_never_disarms_fails_loudly():
    f = _landing(StationConfig(disarm_retry_s=1.0, disarm_timeout_s=3.0))
    f.react = lambda out: None  # refuses every disarm
    f.pos_m = (0.0, 0.0, 0.05)
    f.run(10.0, until=Phase.ABORTED)
    assert f.sup.phase is Phase.ABORTED and f.sup.exit_code == 1
    assert "VEHICLE STILL ARMED" in f.texts()[-1]
    assert 3 <= f.actions().count(Action.DISARM) <= 5


def _refusing_plain_disarms(f: Flight) -> None:
    """A land detector that never confirms: plain disarms refused, a forced one obeyed."""

    def react(out):
        if Action.FORCE_DISARM in out.actions:
            f.link = replace(f.link, armed=False)

    f.react = react


def test_a_disarm_refused_at_rest_on_the_floor_is_forced_once():
    f = _landing(StationConfig(disarm_retry_s=1.0, disarm_timeout_s=15.0))
    _refusing_plain_disarms(f)
    f.pos_m = (0.0, 0.0, 0.02)
    f.run(20.0, until=Phase.DONE)
    assert f.sup.phase is Phase.DONE
    assert f.actions().count(Action.FORCE_DISARM) == 1
    forced = [e for e in f.sup.events if "forcing it" in e.text]
    assert len(forced) == 1 and forced[0].level == "warn"
    touchdown = next(e.t_s for e in f.sup.events if "-> disarm" in e.text)
    # disarm_delay_s 0.5 + force_disarm_after_s 3 after the touch-down
    assert forced[0].t_s - touchdown == pytest.approx(3.5, abs=0.02)
    assert f.actions().count(Action.DISARM) >= 3  # asked plainly first


@pytest.mark.parametrize(
    ("pos_of_t", "why"),
    [
        (lambda t: (0.03 * math.sin(3.0 * t), 0.0, 0.02), "moving on the floor"),
        (lambda t: (0.0, 0.0, 0.5), "not on the floor"),
    ],
)
def test_a_disarm_is_not_forced_unless_the_vehicle_is_at_rest_on_the_floor(pos_of_t, why):
    f = _landing(StationConfig(disarm_retry_s=1.0, disarm_timeout_s=6.0))
    f.pos_m = (0.0, 0.0, 0.05)
    f.run(10.0, until=Phase.DISARM)
    assert f.sup.phase is Phase.DISARM
    _refusing_plain_disarms(f)
    for _ in range(900):
        if f.sup.phase is not Phase.DISARM:
            break
        f.pos_m = pos_of_t(f.t_s)
        f.run(DT_S)
    assert f.sup.phase is Phase.ABORTED, why
    assert Action.FORCE_DISARM not in f.actions(), why
    assert "VEHICLE STILL ARMED" in f.texts()[-1]


def test_a_disarm_is_not_forced_with_the_mocap_gone():
    f = _landing(StationConfig(disarm_retry_s=1.0, disarm_timeout_s=6.0))
    f.pos_m = (0.0, 0.0, 0.05)
    f.run(10.0, until=Phase.DISARM)
    assert f.sup.phase is Phase.DISARM
    _refusing_plain_disarms(f)
    f.vehicle_visible = False
    f.run(10.0, until=Phase.ABORTED)
    assert Action.FORCE_DISARM not in f.actions()


def test_the_station_sends_a_forced_disarm_as_the_autopilot_s_force_command():
    from gcs.station.vehicle_actions import VehicleActions

    calls = []

    class Link:
        def disarm(self, force: bool = False):
            calls.append(force)
            return f"pending force={force}"

    actions = object.__new__(VehicleActions)
    actions.link, actions._disarm_command = Link(), None
    actions._act(Action.FORCE_DISARM, 0.0)
    assert calls == [True] and actions._disarm_command == "pending force=True"
