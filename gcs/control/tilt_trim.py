"""Tilt trim: the autopilot's attitude-estimate error, measured by the mocap and taken out.

An autopilot flies its own estimate of the attitude. When that estimate is off by a
slowly varying tilt e (PX4's EKF2 on SIH: 1-3 degrees), the vehicle flies the command c
as c - e, and the position loops see a disturbance they were not built for. The mocap
measures the true tilt θ, so e is observed directly: after the attitude loop has settled,
c - θ = e. The trim low-passes c - θ with time constant `tau_s` (much longer than the
attitude loop's lag, so its transients average out) and adds the result to the command.

Its loop gain is at most (attitude loop lag) / tau_s, so it cannot destabilise the loops
it serves; it is bounded by `max_rad`, and learns only while `airborne` says the vehicle
is free to tilt (on the ground c - θ is the floor's doing, not the estimator's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gcs.core import frames
from gcs.core.types import AttitudeCommand


@dataclass
class TiltTrim:
    tau_s: float
    max_rad: float = math.radians(5.0)
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    _t_s: float | None = None
    _sent: AttitudeCommand | None = None

    def reset(self) -> None:
        self.roll_rad = self.pitch_rad = 0.0
        self._t_s = None
        self._sent = None

    def observe(self, t_s: float, quat_wxyz, airborne: bool) -> None:
        """A mocap attitude at `t_s`: update the trim from the last command sent."""
        sent = self._sent
        if not airborne or sent is None:
            self._t_s = t_s
            return
        dt = 0.0 if self._t_s is None else min(max(t_s - self._t_s, 0.0), 0.1)
        self._t_s = t_s
        roll, pitch, _ = frames.quat_to_euler(quat_wxyz)
        k = dt / (self.tau_s + dt)
        limit = self.max_rad
        self.roll_rad = _clamp(self.roll_rad + k * ((sent.roll_rad - roll) - self.roll_rad), limit)
        self.pitch_rad = _clamp(
            self.pitch_rad + k * ((sent.pitch_rad - pitch) - self.pitch_rad), limit
        )

    def apply(self, cmd: AttitudeCommand) -> AttitudeCommand:
        """The command with the trim added (the one to send); remembered for `observe`."""
        if self.roll_rad == 0.0 and self.pitch_rad == 0.0:
            self._sent = cmd
            return cmd
        roll = cmd.roll_rad + self.roll_rad
        pitch = cmd.pitch_rad + self.pitch_rad
        trimmed = AttitudeCommand(
            cmd.t_s,
            frames.euler_to_quat(roll, pitch, cmd.yaw_rad),
            roll,
            pitch,
            cmd.yaw_rad,
            cmd.thrust_norm,
            cmd.thrust_norm_level,
        )
        self._sent = trimmed
        return trimmed


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))
