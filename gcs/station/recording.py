"""What the realtime station records per frame: frames.npz, the flight log, telemetry.

`record_frame` writes one step of the station core (`gcs.station.core.Outbound`) to the
frame recorder (every frame), to the flight log the metrics come from (mission frames that
measured the pendulum, or any with `--no-pendulum`) and to the telemetry worker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from gcs.core import frames
from gcs.core.metrics import FlightLog, pendulum_tilt_from_rs
from gcs.station.core import Outbound
from gcs.station.flight_log import FrameRecorder
from gcs.station.telemetry import TelemetryFrame


@dataclass(frozen=True)
class FrameTiming:
    """The host's side of one frame: its arrival (station seconds) and what it cost."""

    t_recv_s: float
    compute_s: float
    age_s: float  # datagram -> set-point written (NaN when none was written)
    jitter_s: float
    sent: bool


def record_frame(
    out: Outbound,
    timing: FrameTiming,
    *,
    recorder: FrameRecorder,
    log: FlightLog,
    telemetry: Any | None,
    controller: Any,
    mission_duration_s: float,
    require_pendulum: bool,
    pendulum_length_m: float,
    mission_time_s: float,
) -> None:
    nan = math.nan
    meas, ref, cmd, sup = out.measurement, out.reference, out.command, out.supervisor
    if meas is not None:
        x, y, z = meas.pos_m
        r, s = meas.r_m, meas.s_m
    else:
        x = y = z = r = s = nan
    roll = cmd.roll_rad if cmd is not None else nan
    pitch = cmd.pitch_rad if cmd is not None else nan
    thrust = cmd.thrust_norm if cmd is not None else nan
    recorder.add(
        out.t_s,
        timing.t_recv_s,
        timing.compute_s,
        timing.age_s,
        timing.jitter_s,
        1.0 if timing.sent else 0.0,
        x,
        y,
        z,
        r,
        s,
        roll,
        pitch,
        thrust,
    )
    if (
        sup is not None
        and sup.mission_time_s is not None
        and meas is not None
        and ref is not None
        and mission_time_s < mission_duration_s
        # A frame without the pendulum (occluded, or refused by the gate) measured
        # nothing of it: the metrics are of the frames that did.
        and (meas.pendulum_valid or not require_pendulum)
    ):
        tilt = pendulum_tilt_from_rs(r, s, pendulum_length_m) if meas.pendulum_valid else nan
        log.append(mission_time_s, meas.pos_m, ref.pos_m, r, s, tilt, roll, pitch)
    if telemetry is None or meas is None:
        return
    obs = out.observation
    m_roll, m_pitch, _ = frames.quat_to_euler(meas.quat_wxyz)
    age_s, jitter = timing.age_s, timing.jitter_s
    telemetry.log_frame(
        TelemetryFrame(
            t_s=out.t_s,
            pos_m=meas.pos_m,
            quat_wxyz=meas.quat_wxyz,
            r_m=r,
            s_m=s,
            ref_pos_m=ref.pos_m if ref is not None else meas.pos_m,
            cmd_roll_rad=roll,
            cmd_pitch_rad=pitch,
            cmd_yaw_rad=cmd.yaw_rad if cmd is not None else nan,
            cmd_thrust_norm=thrust,
            roll_rad=m_roll,
            pitch_rad=m_pitch,
            cmd_thrust_level_norm=cmd.thrust_norm_level if cmd is not None else None,
            pivot_m=obs.pivot_m if obs is not None else None,
            estimates=controller.estimates() if sup is not None else {},
            supervisor_state=str(sup.phase) if sup is not None else None,
            compute_s=timing.compute_s,
            frame_age_s=None if math.isnan(age_s) else age_s,
            jitter_s=None if math.isnan(jitter) else jitter,
        )
    )
