"""The lockstep evaluator's telemetry: the shared Rerun layout with the truth beside the
controller's estimates (`Recorder`), and `FrameCollector`, a stand-in for `Telemetry`
that keeps the frames in memory for plots and studies.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gcs.core import frames
from gcs.core.types import AttitudeCommand, Measurement
from gcs.eval.frame_collector import FrameCollector
from gcs.station.telemetry import Telemetry, TelemetryFrame
from vehicle_sim.params import SimParams


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


class Recorder:
    """Builds `TelemetryFrame`s with the truth beside the controller's estimates.

    The truth counterpart of the pendulum observers' total disturbance (`r_z3`, `s_z3`)
    is the paper's Fig. 9 "calculated unmodelled dynamics": f_r = r̈ - b_r ẍ/g with r̈ and
    ẍ the simulator's pendulum and vehicle accelerations averaged over the frame interval
    (differences of the true ṙ and ẋ) and b_r = -¾g ζ²/(L² - s²) at the true (r, s);
    likewise for s.
    """

    def __init__(self, telemetry: Telemetry | FrameCollector, params: SimParams) -> None:
        self.telemetry = telemetry
        self.L = params.pendulum.com_length_m
        self.g = params.g_m_s2
        self._prev: tuple[float, float, float, float, float] | None = None

    def event(self, t_s: float, text: str) -> None:
        self.telemetry.log_event(t_s, text, "WARN")

    def frame(
        self,
        meas: Measurement,
        ref_pos_m: np.ndarray,
        cmd: AttitudeCommand,
        ctrl: Any,
        truth: Any,
        frame_age_s: float,
    ) -> None:
        roll, pitch, _ = frames.quat_to_euler(meas.quat_wxyz)
        estimates = ctrl.estimates()
        true_estimates = {
            "r_z1": truth.r_m,
            "s_z1": truth.s_m,
            "r_z2": truth.r_dot_m_s,
            "s_z2": truth.s_dot_m_s,
            "x_z1": float(truth.pos_m[0]),
            "y_z1": float(truth.pos_m[1]),
            "x_z2": float(truth.vel_m_s[0]),
            "y_z2": float(truth.vel_m_s[1]),
        }
        t = truth.t_s
        vx, vy = float(truth.vel_m_s[0]), float(truth.vel_m_s[1])
        if self._prev is not None and t > self._prev[0]:
            t0, rd0, sd0, vx0, vy0 = self._prev
            h = t - t0
            L2, g = self.L**2, self.g
            zeta2 = max(L2 - truth.r_m**2 - truth.s_m**2, 0.25 * L2)
            b_r = -0.75 * g * zeta2 / max(L2 - truth.s_m**2, 0.25 * L2)
            b_s = -0.75 * g * zeta2 / max(L2 - truth.r_m**2, 0.25 * L2)
            # r̈ and ẍ both averaged over the same frame interval
            true_estimates["r_z3"] = (truth.r_dot_m_s - rd0) / h - b_r * (vx - vx0) / (h * g)
            true_estimates["s_z3"] = (truth.s_dot_m_s - sd0) / h - b_s * (vy - vy0) / (h * g)
        self._prev = (t, truth.r_dot_m_s, truth.s_dot_m_s, vx, vy)
        self.telemetry.log_frame(
            TelemetryFrame(
                t_s=meas.t_s,
                pos_m=meas.pos_m,
                quat_wxyz=meas.quat_wxyz,
                r_m=meas.r_m,
                s_m=meas.s_m,
                ref_pos_m=ref_pos_m,
                cmd_roll_rad=cmd.roll_rad,
                cmd_pitch_rad=cmd.pitch_rad,
                cmd_yaw_rad=cmd.yaw_rad,
                cmd_thrust_norm=cmd.thrust_norm,
                cmd_thrust_level_norm=cmd.thrust_norm_level,
                roll_rad=roll,
                pitch_rad=pitch,
                estimates=estimates,
                true_estimates=true_estimates,
                true_r_m=truth.r_m,
                true_s_m=truth.s_m,
                true_pos_m=truth.pos_m,
                true_disturbance_force_N=truth.disturbance_force_N,
                supervisor_state="balancing" if getattr(ctrl, "balancing", False) else "hover",
                frame_age_s=frame_age_s,
            )
        )
