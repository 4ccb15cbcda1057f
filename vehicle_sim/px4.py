"""PX4 semantics for the simulated vehicle (docs/conventions.md, "MAVLink").

- Modes: custom_mode = main << 16 | sub << 24. Boots in AUTO.LOITER ("Hold").
  OFFBOARD (main 6) is entered only while set-points have streamed above 2 Hz for at
  least `OFFBOARD_MIN_STREAM_S` (about 1 s); otherwise TEMPORARILY_REJECTED.
  POSCTL, ALTCTL and AUTO.LOITER level the vehicle and hold its altitude (there are no
  sticks); AUTO.LAND descends at MPC_LAND_SPEED. MANUAL, STABILIZED, ACRO and the
  mission modes are refused (DENIED): without a remote control or a mission they
  would not fly.
- Set-points are applied only in OFFBOARD; they are counted for the stream in any mode.
- Set-point loss: in OFFBOARD with no valid set-point for COM_OF_LOSS_T, the vehicle
  leaves OFFBOARD; armed, it runs the failsafe: AUTO.LAND (level, descend, land) and
  disarms COM_DISARM_LAND after touching down. Disarmed, it falls back to AUTO.LOITER.
- Disarming in the air needs the force magic (param2 = 21196). A vehicle armed on the
  ground that does not take off within COM_DISARM_PRFLT disarms.
"""

from __future__ import annotations

import math

from vehicle_sim.flight_stack import (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_SEVERITY_CRITICAL,
    MAV_SEVERITY_INFO,
    MAV_SEVERITY_WARNING,
    FlightStack,
    VehicleCommand,
    VehicleState,
)
from vehicle_sim.sim_params import MAV_PARAM_TYPE_REAL32, Param, ParamTable

MAV_AUTOPILOT_PX4 = 12

MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7
SUB_AUTO_LOITER = 3
SUB_AUTO_LAND = 6

OFFBOARD_MIN_STREAM_S = 0.95

_MODE_NAMES = {
    (MAIN_MANUAL, 0): "MANUAL",
    (MAIN_ALTCTL, 0): "ALTCTL",
    (MAIN_POSCTL, 0): "POSCTL",
    (MAIN_AUTO, SUB_AUTO_LOITER): "AUTO.LOITER",
    (MAIN_AUTO, SUB_AUTO_LAND): "AUTO.LAND",
    (MAIN_ACRO, 0): "ACRO",
    (MAIN_OFFBOARD, 0): "OFFBOARD",
    (MAIN_STABILIZED, 0): "STABILIZED",
}
_HOLD_MODES = {(MAIN_ALTCTL, 0), (MAIN_POSCTL, 0), (MAIN_AUTO, SUB_AUTO_LOITER)}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def add_px4_params(table: ParamTable, hover_thrust_norm: float) -> None:
    real = MAV_PARAM_TYPE_REAL32
    table.add(Param("COM_OF_LOSS_T", 1.0, real, 0.0, 60.0, "offboard set-point loss timeout, s"))
    table.add(Param("COM_DISARM_LAND", 2.0, real, 0.0, 20.0, "disarm after landing, s"))
    table.add(Param("COM_DISARM_PRFLT", 10.0, real, 0.0, 60.0, "disarm without takeoff, s"))
    table.add(Param("MPC_LAND_SPEED", 0.7, real, 0.1, 3.0, "failsafe descent speed, m/s"))
    # The vehicle's hover thrust; read-only (bounds admit only its value).
    hover = float(f"{hover_thrust_norm:.6g}")
    table.add(Param("MPC_THR_HOVER", hover, real, hover, hover, "hover thrust (read-only)"))


class Px4FlightStack(FlightStack):
    autopilot_id = MAV_AUTOPILOT_PX4
    name = "px4"

    def __init__(self, params: ParamTable, hover_thrust_norm: float) -> None:
        super().__init__(params, hover_thrust_norm)
        self.main_mode = MAIN_AUTO
        self.sub_mode = SUB_AUTO_LOITER

    @property
    def custom_mode(self) -> int:
        return px4_custom_mode(self.main_mode, self.sub_mode)

    @property
    def mode_name(self) -> str:
        return _MODE_NAMES.get((self.main_mode, self.sub_mode), "UNKNOWN")

    @property
    def in_external_control_mode(self) -> bool:
        return self.main_mode == MAIN_OFFBOARD

    @property
    def is_landing(self) -> bool:
        return (self.main_mode, self.sub_mode) == (MAIN_AUTO, SUB_AUTO_LAND)

    def set_mode(
        self,
        base_mode: int,
        custom_mode: float,
        custom_sub_mode: float,
        t_s: float,
        truth: VehicleState,
    ) -> int:
        if not int(base_mode) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.say(MAV_SEVERITY_WARNING, "mode change needs a PX4 custom mode")
            return MAV_RESULT_DENIED
        if not (math.isfinite(custom_mode) and math.isfinite(custom_sub_mode)):
            return MAV_RESULT_DENIED
        main, sub = int(custom_mode), int(custom_sub_mode)
        if main != MAIN_AUTO:
            sub = 0
        return self._switch(main, sub, t_s, truth)

    def set_mode_from_custom(self, custom_mode: int, t_s: float, truth: VehicleState) -> int:
        """SET_MODE (id 11): the heartbeat's custom_mode encoding."""
        return self._switch((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF, t_s, truth)

    def land(self, t_s: float, truth: VehicleState) -> int:
        return self._switch(MAIN_AUTO, SUB_AUTO_LAND, t_s, truth)

    def _switch(self, main: int, sub: int, t_s: float, truth: VehicleState) -> int:
        key = (main, sub)
        if key == (self.main_mode, self.sub_mode):
            return MAV_RESULT_ACCEPTED
        if main == MAIN_OFFBOARD:
            if self.stream_duration_s(t_s) < OFFBOARD_MIN_STREAM_S:
                self.say(MAV_SEVERITY_CRITICAL, "Switching to Offboard rejected: no setpoints")
                return MAV_RESULT_TEMPORARILY_REJECTED
        elif key not in _HOLD_MODES and key != (MAIN_AUTO, SUB_AUTO_LAND):
            name = _MODE_NAMES.get(key, f"main {main} sub {sub}")
            self.say(MAV_SEVERITY_CRITICAL, f"Switching to {name} denied (no RC/mission)")
            return MAV_RESULT_DENIED
        self.main_mode, self.sub_mode = main, sub
        self.failsafe_active = False
        self._begin_hold(truth)
        self.say(MAV_SEVERITY_INFO, f"Mode {self.mode_name}")
        return MAV_RESULT_ACCEPTED

    def arming_refusal(self, t_s: float, truth: VehicleState) -> str | None:
        if self.main_mode == MAIN_OFFBOARD and not self.streaming(t_s):
            return "offboard signal lost"
        return None

    def update(self, t_s: float, truth: VehicleState) -> VehicleCommand:
        loss_s = self.params.value("COM_OF_LOSS_T")
        if self.main_mode == MAIN_OFFBOARD and (
            self.last_setpoint_s is None or t_s - self.last_setpoint_s > loss_s
        ):
            self._offboard_lost(t_s, truth)
        self._track_landing(
            t_s,
            truth,
            self.params.value("COM_DISARM_LAND"),
            self.params.value("COM_DISARM_PRFLT"),
        )
        if not self.armed:
            return self.idle(truth)
        if self.main_mode == MAIN_OFFBOARD and self.setpoint is not None:
            return self.setpoint_command(self.setpoint, self.setpoint.thrust)
        if self.is_landing:
            return self.land_command(truth, self.params.value("MPC_LAND_SPEED"))
        return self.hold_command(truth)

    def _offboard_lost(self, t_s: float, truth: VehicleState) -> None:
        self._begin_hold(truth)
        if self.armed:
            self.main_mode, self.sub_mode = MAIN_AUTO, SUB_AUTO_LAND
            self.failsafe_active = True
            self.counters["failsafes"] += 1
            self.say(MAV_SEVERITY_CRITICAL, "Failsafe: offboard setpoints lost, landing")
        else:
            self.main_mode, self.sub_mode = MAIN_AUTO, SUB_AUTO_LOITER
            self.say(MAV_SEVERITY_WARNING, "Offboard setpoints lost: Hold")
