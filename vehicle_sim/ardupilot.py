"""ArduPilot Copter semantics for the simulated vehicle (docs/conventions.md, "MAVLink").

- Modes are plain numbers in custom_mode: STABILIZE 0, ALT_HOLD 2, GUIDED 4, LAND 9,
  GUIDED_NOGPS 20 (DO_SET_MODE param1 = 1, param2 = mode). Boots in STABILIZE. With no
  remote control, STABILIZE and ALT_HOLD level the vehicle and hold its altitude.
- SET_ATTITUDE_TARGET is used only in GUIDED / GUIDED_NOGPS (elsewhere it is ignored
  and counted). `thrust` is a climb-rate request (0.5 = hold; above: up to
  WPNAV_SPEED_UP, below: down to WPNAV_SPEED_DN, cm/s) unless GUID_OPTIONS bit 3
  (value 8) is set: then it is thrust, and the vehicle applies its own angle boost
  (1 / cos tilt, as ArduPilot's `get_throttle_boosted`).
- Rejected, with guided re-initialised (level, hold altitude): THROTTLE_IGNORE set,
  a quaternion that is not unit length, only some of the body rates ignored.
- GUID_TIMEOUT (default 3 s) without a set-point: level and hold altitude (stays in the
  guided mode).
- Disarming in the air needs the force magic; landed for DISARM_DELAY after a flight,
  or touching down in LAND, disarms.
"""

from __future__ import annotations

import math

from gcs.core import frames
from vehicle_sim.flight_stack import (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_SEVERITY_INFO,
    MAV_SEVERITY_WARNING,
    FlightStack,
    VehicleCommand,
    VehicleState,
)
from vehicle_sim.setpoint import IGNORE_ALL_RATES, AttitudeSetpoint
from vehicle_sim.sim_params import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    Param,
    ParamTable,
)

MAV_AUTOPILOT_ARDUPILOTMEGA = 3

STABILIZE = 0
ALT_HOLD = 2
GUIDED = 4
LAND = 9
GUIDED_NOGPS = 20
GUID_OPTION_SET_ATTITUDE_TARGET_THRUST = 8

_MODE_NAMES = {
    STABILIZE: "STABILIZE",
    ALT_HOLD: "ALT_HOLD",
    GUIDED: "GUIDED",
    LAND: "LAND",
    GUIDED_NOGPS: "GUIDED_NOGPS",
}
_LAND_SPEED_M_S = 0.5
_INVERTED_FACTOR_GAIN = 10.0
_MIN_BOOST_COS = 0.5


def add_ardupilot_params(table: ParamTable, hover_thrust_norm: float) -> None:
    real, integer = MAV_PARAM_TYPE_REAL32, MAV_PARAM_TYPE_INT32
    table.add(Param("GUID_OPTIONS", 0, integer, 0, 65535, "bit 3 (8): thrust is thrust"))
    table.add(Param("GUID_TIMEOUT", 3.0, real, 0.1, 5.0, "set-point timeout, s"))
    table.add(Param("WPNAV_SPEED_UP", 250.0, real, 10.0, 1000.0, "climb rate at thrust 1, cm/s"))
    table.add(Param("WPNAV_SPEED_DN", 150.0, real, 10.0, 500.0, "descent at thrust 0, cm/s"))
    table.add(Param("DISARM_DELAY", 10, integer, 0, 127, "disarm after landing, s"))
    hover = float(f"{hover_thrust_norm:.6g}")
    table.add(Param("MOT_THST_HOVER", hover, real, hover, hover, "hover thrust (read-only)"))


class ArduCopterFlightStack(FlightStack):
    autopilot_id = MAV_AUTOPILOT_ARDUPILOTMEGA
    name = "ardupilot"

    def __init__(self, params: ParamTable, hover_thrust_norm: float) -> None:
        super().__init__(params, hover_thrust_norm)
        self.mode = STABILIZE
        # Guided re-initialised (after a rejection or a timeout): level and hold.
        self._guided_holding = True

    @property
    def custom_mode(self) -> int:
        return self.mode

    @property
    def mode_name(self) -> str:
        return _MODE_NAMES.get(self.mode, str(self.mode))

    @property
    def in_external_control_mode(self) -> bool:
        return self.mode in (GUIDED, GUIDED_NOGPS)

    @property
    def is_landing(self) -> bool:
        return self.mode == LAND

    @property
    def thrust_is_thrust(self) -> bool:
        return bool(int(self.params.value("GUID_OPTIONS")) & GUID_OPTION_SET_ATTITUDE_TARGET_THRUST)

    def set_mode(
        self,
        base_mode: int,
        custom_mode: float,
        custom_sub_mode: float,
        t_s: float,
        truth: VehicleState,
    ) -> int:
        if not int(base_mode) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or not math.isfinite(custom_mode):
            return MAV_RESULT_DENIED
        return self.set_mode_from_custom(int(custom_mode), t_s, truth)

    def set_mode_from_custom(self, custom_mode: int, t_s: float, truth: VehicleState) -> int:
        if custom_mode not in _MODE_NAMES:
            self.say(MAV_SEVERITY_WARNING, f"Mode change to {custom_mode} failed")
            return MAV_RESULT_DENIED
        if custom_mode != self.mode:
            self.mode = custom_mode
            self._guided_holding = True
            self._begin_hold(truth)
            self.say(MAV_SEVERITY_INFO, f"Mode {self.mode_name}")
        return MAV_RESULT_ACCEPTED

    def land(self, t_s: float, truth: VehicleState) -> int:
        return self.set_mode_from_custom(LAND, t_s, truth)

    def on_setpoint(self, sp: AttitudeSetpoint, t_s: float) -> bool:
        if not self.in_external_control_mode:
            self.counters["setpoints_ignored"] += 1
            return False
        ignored = sp.ignored_rates
        if ignored not in (0, IGNORE_ALL_RATES):
            self.on_rejected_setpoint("only some body rates ignored", t_s)
            return False
        self._guided_holding = False
        return super().on_setpoint(sp, t_s)

    def on_rejected_setpoint(self, reason: str, t_s: float) -> None:
        super().on_rejected_setpoint(reason, t_s)
        # ArduPilot re-initialises guided mode: the vehicle levels and holds.
        if self.in_external_control_mode:
            self._guided_holding = True
            self._hold_z_m = None

    def update(self, t_s: float, truth: VehicleState) -> VehicleCommand:
        timeout_s = self.params.value("GUID_TIMEOUT")
        if (
            self.in_external_control_mode
            and not self._guided_holding
            and (self.last_setpoint_s is None or t_s - self.last_setpoint_s > timeout_s)
        ):
            self._guided_holding = True
            self._begin_hold(truth)
            self.say(MAV_SEVERITY_WARNING, "Guided: setpoint timeout, holding")
        if self.armed and self.mode == LAND and truth.landed and self._landed_long_enough(t_s):
            self.disarm(t_s, truth, force=True, why="landed")
        self._track_landing(t_s, truth, float(self.params.value("DISARM_DELAY")), None)
        if not self.armed:
            return self.idle(truth)
        if self.mode == LAND:
            return self.land_command(truth, _LAND_SPEED_M_S)
        if not self.in_external_control_mode or self._guided_holding or self.setpoint is None:
            return self.hold_command(truth)
        return self._guided_command(self.setpoint, truth)

    def _landed_long_enough(self, t_s: float) -> bool:
        return self._landed_since_s is not None and t_s - self._landed_since_s >= 1.0

    def _guided_command(self, sp: AttitudeSetpoint, truth: VehicleState) -> VehicleCommand:
        if self.thrust_is_thrust:
            cos_tilt = math.cos(self._tilt(truth))
            inverted_factor = min(1.0, max(0.0, _INVERTED_FACTOR_GAIN * cos_tilt))
            boost = 1.0 / min(1.0, max(_MIN_BOOST_COS, cos_tilt))
            thrust = min(1.0, sp.thrust * inverted_factor * boost)
            return self.setpoint_command(sp, thrust)
        if sp.thrust >= 0.5:
            climb_m_s = (sp.thrust - 0.5) * 2.0 * self.params.value("WPNAV_SPEED_UP") / 100.0
        else:
            climb_m_s = -(0.5 - sp.thrust) * 2.0 * self.params.value("WPNAV_SPEED_DN") / 100.0
        vertical = self.vertical_speed_command(truth, climb_m_s, 0.0)
        return VehicleCommand(sp.quat_wxyz, vertical.thrust_norm, sp.body_rates_rad_s)

    @staticmethod
    def _tilt(truth: VehicleState) -> float:
        return frames.tilt_rad(truth.quat_wxyz)

    def disarm(self, t_s: float, truth: VehicleState, force: bool, why: str = "") -> int:
        result = super().disarm(t_s, truth, force, why)
        if result == MAV_RESULT_ACCEPTED:
            self._guided_holding = True
        return result
