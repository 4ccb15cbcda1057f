"""What the simulated autopilot does between MAVLink and the onboard attitude loop.

A `FlightStack` holds the armed state, the flight mode and the last accepted
set-point, runs the failsafes, and each pass turns all that into a `VehicleCommand` for
the simulator's 1 kHz attitude loop. It is clock-free: every method takes the
simulated time `t_s` and the vehicle's own state (the simulator's ground truth stands in
for the onboard estimator). `px4.py` and `ardupilot.py` give it each autopilot's modes
and rules; what they share (levelling, holding or changing altitude, landing,
auto-disarm) is here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from gcs.core import frames
from gcs.mavlink.status_text import StatusText
from vehicle_sim.setpoint import AttitudeSetpoint
from vehicle_sim.sim_params import ParamTable

# MAVLink enum values used by the stacks (common.xml).
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
MAV_LANDED_STATE_LANDING = 4
MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6
FORCE_MAGIC = 21196

# A set-point stream counts as "streaming" while set-points arrive faster than 2 Hz.
STREAM_GAP_S = 0.5
REJECTION_TEXT_PERIOD_S = 1.0
MAX_REJECTION_REASONS = 64

# Onboard vertical-speed loop used for hold, land and ArduPilot's climb-rate thrust.
_VZ_GAIN_1_S = 3.0
_ALT_GAIN_1_S = 1.0
_MAX_HOLD_VZ_M_S = 0.5
_MIN_COS_TILT = 0.5


class VehicleState(Protocol):
    """The part of `GroundTruth` the autopilot's estimator provides."""

    pos_m: np.ndarray
    vel_m_s: np.ndarray
    quat_wxyz: np.ndarray
    landed: bool


@dataclass(frozen=True)
class VehicleCommand:
    """Input of the onboard attitude loop (W/B frame, normalised thrust 0..1).

    `quat_wxyz` None: track `body_rates_rad_s` alone (rate mode).
    """

    quat_wxyz: np.ndarray | None
    thrust_norm: float
    body_rates_rad_s: np.ndarray | None = None


class FlightStack:
    """Common state and behaviour; subclasses define modes and rules."""

    autopilot_id: int = 0
    name: str = "generic"

    def __init__(self, params: ParamTable, hover_thrust_norm: float) -> None:
        self.params = params
        self.hover_thrust_norm = hover_thrust_norm
        self.armed = False
        self.setpoint: AttitudeSetpoint | None = None
        self.last_setpoint_s: float | None = None
        self.stream_start_s: float | None = None
        self._texts: list[StatusText] = []
        self._rejection_texts_s: dict[str, float] = {}
        self._hold_z_m: float | None = None
        self._hold_yaw_rad = 0.0
        self._airborne_since_arm = False
        self._armed_at_s: float | None = None
        self._landed_since_s: float | None = None
        self.failsafe_active = False
        self.counters: dict[str, int] = {
            "setpoints_accepted": 0,
            "setpoints_rejected": 0,
            "setpoints_ignored": 0,
            "failsafes": 0,
            "arms": 0,
            "disarms": 0,
        }

    # --- for the MAVLink layer ------------------------------------------------------

    def take_texts(self) -> list[StatusText]:
        texts, self._texts = self._texts, []
        return texts

    def say(self, severity: int, text: str) -> None:
        self._texts.append(StatusText.said(severity, text))

    @property
    def custom_mode(self) -> int:
        raise NotImplementedError

    @property
    def mode_name(self) -> str:
        raise NotImplementedError

    @property
    def base_mode(self) -> int:
        flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.in_external_control_mode:
            flags |= MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            flags |= MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    @property
    def system_status(self) -> int:
        if self.failsafe_active:
            return MAV_STATE_CRITICAL
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    def landed_state(self, truth: VehicleState) -> int:
        if self.failsafe_active or self.is_landing:
            return MAV_LANDED_STATE_LANDING if not truth.landed else MAV_LANDED_STATE_ON_GROUND
        return MAV_LANDED_STATE_ON_GROUND if truth.landed else MAV_LANDED_STATE_IN_AIR

    @property
    def in_external_control_mode(self) -> bool:
        """OFFBOARD (PX4) or GUIDED(_NOGPS) (ArduPilot)."""
        raise NotImplementedError

    @property
    def is_landing(self) -> bool:
        raise NotImplementedError

    def streaming(self, t_s: float) -> bool:
        return self.last_setpoint_s is not None and t_s - self.last_setpoint_s <= STREAM_GAP_S

    def stream_duration_s(self, t_s: float) -> float:
        if not self.streaming(t_s) or self.stream_start_s is None:
            return 0.0
        return t_s - self.stream_start_s

    def under_external_control(self, t_s: float) -> bool:
        """Armed, in OFFBOARD / GUIDED_NOGPS, set-points streaming: what releases a
        hover start held still."""
        return self.armed and self.in_external_control_mode and self.streaming(t_s)

    # --- inputs ---------------------------------------------------------------------

    def on_setpoint(self, sp: AttitudeSetpoint, t_s: float) -> bool:
        """A valid set-point arrived; False if this autopilot ignores or rejects it."""
        if self.last_setpoint_s is None or t_s - self.last_setpoint_s > STREAM_GAP_S:
            self.stream_start_s = t_s
        self.last_setpoint_s = t_s
        self.setpoint = sp
        self.counters["setpoints_accepted"] += 1
        return True

    def on_rejected_setpoint(self, reason: str, t_s: float) -> None:
        """Count every rejection; report each distinct reason at most once a second
        (a client streaming bad set-points at 50 Hz must not flood the link)."""
        self.counters["setpoints_rejected"] += 1
        last = self._rejection_texts_s.get(reason)
        if last is None or t_s - last >= REJECTION_TEXT_PERIOD_S:
            if len(self._rejection_texts_s) >= MAX_REJECTION_REASONS:  # reasons carry values
                self._rejection_texts_s.clear()
            self._rejection_texts_s[reason] = t_s
            self.say(MAV_SEVERITY_WARNING, f"setpoint rejected: {reason}")

    def set_mode(
        self,
        base_mode: int,
        custom_mode: float,
        custom_sub_mode: float,
        t_s: float,
        truth: VehicleState,
    ) -> int:
        raise NotImplementedError

    def set_mode_from_custom(self, custom_mode: int, t_s: float, truth: VehicleState) -> int:
        """SET_MODE (id 11): the heartbeat's custom_mode encoding."""
        raise NotImplementedError

    def land(self, t_s: float, truth: VehicleState) -> int:
        """MAV_CMD_NAV_LAND: switch to the landing mode."""
        raise NotImplementedError

    def arm(self, t_s: float, truth: VehicleState, force: bool) -> int:
        if self.armed:
            return MAV_RESULT_ACCEPTED
        refusal = self.arming_refusal(t_s, truth)
        if refusal is not None and not force:
            self.say(MAV_SEVERITY_CRITICAL, f"Arming denied: {refusal}")
            return MAV_RESULT_DENIED
        self.armed = True
        self._armed_at_s = t_s
        self._airborne_since_arm = not truth.landed
        self._landed_since_s = None
        self.counters["arms"] += 1
        self._begin_hold(truth)
        self.say(MAV_SEVERITY_INFO, "Armed")
        return MAV_RESULT_ACCEPTED

    def arming_refusal(self, t_s: float, truth: VehicleState) -> str | None:
        return None

    def disarm(self, t_s: float, truth: VehicleState, force: bool, why: str = "") -> int:
        if not self.armed:
            return MAV_RESULT_ACCEPTED
        if not truth.landed and not force:
            self.say(MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return MAV_RESULT_DENIED
        self.armed = False
        self.counters["disarms"] += 1
        self.say(MAV_SEVERITY_INFO, f"Disarmed{': ' + why if why else ''}")
        self.on_disarmed(t_s)
        return MAV_RESULT_ACCEPTED

    def on_disarmed(self, t_s: float) -> None:
        self.failsafe_active = False

    # --- the onboard side -----------------------------------------------------------

    def update(self, t_s: float, truth: VehicleState) -> VehicleCommand:
        raise NotImplementedError

    def _track_landing(
        self,
        t_s: float,
        truth: VehicleState,
        disarm_after_s: float,
        preflight_disarm_s: float | None,
    ) -> bool:
        """Auto-disarm bookkeeping; True when the vehicle has just been disarmed."""
        if not self.armed:
            return False
        if not truth.landed:
            self._airborne_since_arm = True
            self._landed_since_s = None
            return False
        if self._landed_since_s is None:
            self._landed_since_s = t_s
        if self._airborne_since_arm:
            if t_s - self._landed_since_s >= disarm_after_s:
                self.disarm(t_s, truth, force=True, why="landed")
                return True
        elif (
            preflight_disarm_s is not None
            and self._armed_at_s is not None
            and t_s - self._armed_at_s >= preflight_disarm_s
        ):
            self.disarm(t_s, truth, force=True, why="no takeoff")
            return True
        return False

    def _yaw_rad(self, truth: VehicleState) -> float:
        return frames.quat_to_euler(np.asarray(truth.quat_wxyz))[2]

    def level_quat(self, yaw_rad: float) -> np.ndarray:
        return frames.euler_to_quat(0.0, 0.0, yaw_rad)

    def _begin_hold(self, truth: VehicleState) -> None:
        self._hold_z_m = float(truth.pos_m[2])
        self._hold_yaw_rad = self._yaw_rad(truth)

    def idle(self, truth: VehicleState) -> VehicleCommand:
        return VehicleCommand(self.level_quat(self._yaw_rad(truth)), 0.0)

    def vertical_speed_command(
        self, truth: VehicleState, vz_target_m_s: float, yaw_rad: float
    ) -> VehicleCommand:
        """Level attitude, thrust that tracks a vertical speed (tilt-compensated)."""
        accel_m_s2 = _VZ_GAIN_1_S * (vz_target_m_s - float(truth.vel_m_s[2]))
        thrust = self.hover_thrust_norm * (1.0 + accel_m_s2 / 9.81) / self._cos_tilt(truth)
        return VehicleCommand(self.level_quat(yaw_rad), min(1.0, max(0.0, thrust)))

    def hold_command(self, truth: VehicleState) -> VehicleCommand:
        """Level and hold the altitude the hold began at; idle when resting on the ground."""
        if self._hold_z_m is None:
            self._begin_hold(truth)
        assert self._hold_z_m is not None
        error_m = self._hold_z_m - float(truth.pos_m[2])
        if truth.landed and error_m < 0.05:
            return VehicleCommand(self.level_quat(self._hold_yaw_rad), 0.0)
        vz = max(-_MAX_HOLD_VZ_M_S, min(_MAX_HOLD_VZ_M_S, _ALT_GAIN_1_S * error_m))
        return self.vertical_speed_command(truth, vz, self._hold_yaw_rad)

    def land_command(self, truth: VehicleState, descent_m_s: float) -> VehicleCommand:
        if truth.landed:
            return VehicleCommand(self.level_quat(self._hold_yaw_rad), 0.0)
        return self.vertical_speed_command(truth, -abs(descent_m_s), self._hold_yaw_rad)

    def setpoint_command(self, sp: AttitudeSetpoint, thrust_norm: float) -> VehicleCommand:
        return VehicleCommand(sp.quat_wxyz, thrust_norm, sp.body_rates_rad_s)

    @staticmethod
    def _cos_tilt(truth: VehicleState) -> float:
        return max(_MIN_COS_TILT, math.cos(frames.tilt_rad(np.asarray(truth.quat_wxyz))))
