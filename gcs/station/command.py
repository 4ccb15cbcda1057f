"""What the station commands in each phase: the reference and the attitude command.

`CommandChoice` picks, for one frame and the supervisor's output of that frame,

- nothing before the link is up or after the end (`Output.NONE`);
- a level attitude at zero thrust on the ground (`Output.IDLE`);
- while arming, a level hover command at the hover thrust, yaw held where the vehicle
  points (the controller starts at arming);
- on a frame without a usable measurement or reference, the last command again (flying
  on the estimate);
- during a take-off still on the floor, a level command on a thrust ramp
  (`TakeoffThrust`): the floor holds the vehicle, so every loop would wind up there (the
  position loops' tilt, and the altitude loop's thrust, which a firmware that spins up
  late then applies all at once); the controller starts afresh once the vehicle is off
  the floor;
- otherwise the controller's command (through the tilt trim when it is on).

Pure: no clock, no socket.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.control.protocol import Controller
from gcs.control.tilt_trim import TiltTrim
from gcs.core import frames
from gcs.core.reference import Preview
from gcs.core.scenarios import Scenario
from gcs.core.types import AttitudeCommand, Measurement, RefSample
from gcs.station.supervisor import Output, Phase, SupervisorOutput


def reference(
    out: SupervisorOutput | None, mission: Scenario, mission_time_s: float
) -> RefSample | None:
    """The reference of this frame: the mission's in MISSION, else the supervisor's."""
    if out is None:
        return None
    if out.mission_time_s is not None:
        sample = mission.reference.sample(mission_time_s)
        preview = Preview(mission.reference, mission_time_s)
        return RefSample(sample.pos_m, sample.vel_m_s, sample.acc_m_s2, preview)
    if out.setpoint is not None:
        return RefSample(np.asarray(out.setpoint.pos_m), np.asarray(out.setpoint.vel_m_s))
    return None


# Higher than this over the floor the vehicle has lifted off: the ramp stops rising.
LIFTOFF_HEIGHT_M = 0.01


@dataclass
class TakeoffThrust:
    """The thrust on the floor at take-off, as a multiple of the hover thrust.

    It rises from the hover thrust by `rise_per_s` per second spent on the floor, to at
    most `max_ratio`. Once the vehicle is LIFTOFF_HEIGHT_M up it drops to a quarter of
    the way from the hover thrust to the thrust that lifted it, so the vehicle reaches the
    loops' hand-over height at little more than the speed it lifted off with, and still
    climbs if the hover thrust is an underestimate. Back on the floor it rises on from
    where it was, so a vehicle that sinks back lifts off with more the next time.
    """

    rise_per_s: float = 0.05
    max_ratio: float = 1.3
    _ratio: float = 1.0
    _t_last_s: float | None = None

    def ratio(self, t_s: float, height_m: float) -> float:
        dt_s = 0.0 if self._t_last_s is None else max(t_s - self._t_last_s, 0.0)
        self._t_last_s = t_s
        if height_m > LIFTOFF_HEIGHT_M:
            return 1.0 + 0.25 * (self._ratio - 1.0)
        self._ratio = min(self._ratio + self.rise_per_s * dt_s, self.max_ratio)
        return self._ratio

    def reset(self) -> None:
        self._ratio = 1.0
        self._t_last_s = None


class CommandChoice:
    """The command logic of one flight (hold-last, level hover, take-off on the floor)."""

    def __init__(
        self,
        hover_thrust_norm: float,
        tilt_trim: TiltTrim | None,
        takeoff_thrust: TakeoffThrust | None = None,
    ) -> None:
        self.hover_thrust_norm = hover_thrust_norm
        self.tilt_trim = tilt_trim
        self.takeoff_thrust = takeoff_thrust if takeoff_thrust is not None else TakeoffThrust()
        self.last: AttitudeCommand | None = None
        self._yaw_hold_rad = 0.0
        self._on_ground_takeoff = False

    def level(self, t_s: float, thrust_norm: float) -> AttitudeCommand:
        yaw = self._yaw_hold_rad
        return AttitudeCommand(
            t_s, frames.euler_to_quat(0.0, 0.0, yaw), 0.0, 0.0, yaw, thrust_norm, thrust_norm
        )

    def choose(
        self,
        out: SupervisorOutput | None,
        meas: Measurement | None,
        ref: RefSample | None,
        t_s: float,
        controller: Controller,
        near_floor: bool,
        floor_z_m: float = 0.0,
    ) -> AttitudeCommand | None:
        """This frame's command (None: no set-point in this phase)."""
        if out is None or out.output is Output.NONE:
            return None
        if out.output is Output.IDLE:
            return self.level(t_s, 0.0)
        if out.phase is Phase.ARMING:
            if meas is not None:
                self._yaw_hold_rad = frames.quat_to_euler(meas.quat_wxyz)[2]
            return self.level(t_s, self.hover_thrust_norm)
        if meas is None or ref is None:
            return self.last
        if out.phase is Phase.TAKEOFF and near_floor:
            # The loops would wind up against the floor: they start once it is left.
            self._on_ground_takeoff = True
            height_m = float(meas.pos_m[2]) - floor_z_m
            ratio = self.takeoff_thrust.ratio(t_s, height_m)
            return self.level(t_s, min(ratio * self.hover_thrust_norm, 1.0))
        cmd = controller.update(meas, ref)
        if self._on_ground_takeoff:
            self._on_ground_takeoff = False
            controller.reset()
            cmd = controller.update(meas, ref)
        return cmd if self.tilt_trim is None else self.tilt_trim.apply(cmd)

    def observe(self, t_s: float, quat_wxyz: Any, phase: Phase | None) -> None:
        """The tilt trim learns while the vehicle is free to tilt."""
        if self.tilt_trim is not None:
            self.tilt_trim.observe(t_s, quat_wxyz, phase in _TRIM_PHASES)

    def reset(self) -> None:
        self.takeoff_thrust.reset()
        if self.tilt_trim is not None:
            self.tilt_trim.reset()


# Phases in which the vehicle is free to tilt: the tilt trim learns only then.
_TRIM_PHASES = frozenset({Phase.WAIT_BALANCE, Phase.MISSION, Phase.HOVER})
