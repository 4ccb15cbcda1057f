"""What the station commands in each phase: the reference and the attitude command.

`CommandChoice` picks, for one frame and the supervisor's output of that frame,

- nothing before the link is up or after the end (`Output.NONE`);
- a level attitude at zero thrust on the ground (`Output.IDLE`);
- while arming, a level hover command at the hover thrust, yaw held where the vehicle
  points (the controller starts at arming);
- on a frame without a usable measurement or reference, the last command again (flying
  on the estimate);
- during a take-off still on the floor, a level command on the altitude loop's thrust:
  tilt commands move nothing there, so the position loops would wind up and tilt further
  (a firmware that keeps roll authority first then never lifts off); the controller
  starts afresh once the vehicle is off the floor;
- otherwise the controller's command (through the tilt trim when it is on).

Pure: no clock, no socket.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gcs.control.protocol import Controller
from gcs.control.tilt_trim import TiltTrim
from gcs.core import frames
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
        return mission.reference.sample(mission_time_s)
    if out.setpoint is not None:
        return RefSample(np.asarray(out.setpoint.pos_m), np.asarray(out.setpoint.vel_m_s))
    return None


class CommandChoice:
    """The command logic of one flight (hold-last, level hover, take-off on the floor)."""

    def __init__(self, hover_thrust_norm: float, tilt_trim: TiltTrim | None) -> None:
        self.hover_thrust_norm = hover_thrust_norm
        self.tilt_trim = tilt_trim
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
        cmd = controller.update(meas, ref)
        if out.phase is Phase.TAKEOFF and near_floor:
            self._on_ground_takeoff = True
            return self.level(t_s, cmd.thrust_norm_level)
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
        if self.tilt_trim is not None:
            self.tilt_trim.reset()


# Phases in which the vehicle is free to tilt: the tilt trim learns only then.
_TRIM_PHASES = frozenset({Phase.WAIT_BALANCE, Phase.MISSION, Phase.HOVER})
