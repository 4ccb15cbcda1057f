"""Regenerate docs/example_config.toml from the dataclass defaults, with comments.

    python docs/make_example_config.py

Run it after adding or changing a configuration field; `tests/test_gcs_config.py` checks
that the example lists every key. Keys without an entry in `COMMENTS` get no comment.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

# This checkout's code, not whichever flypend is installed.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from gcs.station.config import FlypendConfig

HEADER = """\
# flypend configuration: `flypend-gcs --config FILE` (and `flypend-eval --config FILE`).
#
# Every key is optional; this file lists every key with its default (regenerate it with
# `python docs/make_example_config.py`). Unknown keys and bad values are refused with the
# dotted key named (exit 2). Units are in the key names (_m, _s, _hz, _deg, _rad).
"""

COMMENTS = {
    "control": "The control law (gcs/control/config.py; docs/control.md).",
    "control.controller": '"adrc" (the paper\'s cascade LADRC) or "lqr"; --controller',
    "control.pendulum_length_m": "pivot to the pendulum's centre of mass, L",
    "control.pivot_offset_m": "pivot height above the vehicle's centre of mass along Z_B",
    "control.gravity_m_s2": "g",
    "control.tilt_limit_deg": "largest commanded tilt",
    "control.tilt_rate_limit_rad_s": "slew limit of the tilt command (unset: none)",
    "control.tilt_smoothing_noise_mm": "measured (r, s) noise above which it grows (unset: fixed)",
    "control.tilt_smoothing_max_s": "the longest smoothing the measured noise asks for",
    "control.yaw_setpoint_rad": "hold the yaw measured at arming (the default)",
    "control.switch_on_window_m": "balancing engages once |r|, |s| are below this (3 cm)",
    "control.engage_blend_s": "bumpless blend from the hover command when balancing engages",
    "control.auto_engage": "engage balancing by the switch-on rule without being asked",
    "control.no_pendulum": "position control without the pendulum; --no-pendulum",
    "control.eso_discretisation": '"zoh" (exact) or "euler"',
    "control.pendulum": "Middle loop (Eq. 13-19): (r, s) -> tilt. Bandwidths in rad/s.",
    "control.pendulum.lever_compensation": "cancel the pivot's lever arm in the output",
    "control.pendulum.model_assisted": "observer carries the known 3g/4L r term",
    "control.position": "Outer loop (Eq. 20-23): (x, y) -> pendulum references (r_d, s_d).",
    "control.position.pendulum_ref_limit_m": "largest |(r_d, s_d)|",
    "control.position.output": '"flat" (x + 4r/3) or "vehicle" (the paper\'s x)',
    "control.position.observer_input": '"pendulum" (measured lean) or "pendulum_ref"',
    "control.position.pendulum_ref_derivatives": "r_d derivatives to the middle loop",
    "control.position.pendulum_ref_clip_holds_derivatives": "no r_d derivatives while clipped",
    "control.position.pendulum_ref_rate_limit_m_s": "bound of the law's part of dr_d/dt",
    "control.position.pendulum_ref_acc_limit_m_s2": "bound of the law's part of d2r_d/dt2",
    "control.position.reference_preview": "flat target from the mission's known future",
    "control.no_pendulum_position": "Position loop driving attitude directly (--no-pendulum).",
    "control.altitude": "Altitude LADRC commanding collective thrust.",
    "control.altitude.hover_thrust_norm": "the vehicle's hover thrust (0..1)",
    "control.altitude.thrust_min_norm": "lowest collective thrust commanded",
    "control.altitude.thrust_max_norm": "highest collective thrust commanded",
    "control.delay": "Latency compensation (Section 3.3).",
    "control.delay.method": '"model" (Smith-style), "td" (Eq. 24-26) or "none"',
    "control.delay.latency_s": "tau-hat: camera exposure to the command acting",
    "control.delay.actuator_lag_s": "lag of the onboard attitude loop (model only)",
    "control.delay.attitude_time_constant_s": "attitude loop time constant of the prediction",
    "control.delay.measured_tilt_input": "observers take the measured tilt",
    "control.delay.td_r0_m_s2": "TD acceleration bound r0 (td only)",
    "control.delay.td_h0_s": "TD filter horizon h0 (td only)",
    "control.delay.estimate_horizon": "measure the loop delay in flight (model only)",
    "control.delay.horizon_range_s": "where the measured horizon may go",
    "control.delay.estimate_window_s": "exponential window of the delay fit",
    "control.delay.estimate_slew": "horizon change per second, at most",
    "control.lqr": "The LQR baseline: Q over [r rdot s sdot x xdot y ydot], R over the tilts.",
    "control.lqr.q_diag": "state weights over [r rdot s sdot x xdot y ydot]",
    "control.lqr.r_diag": "input weights over [tan(pitch), -tan(roll)]",
    "control.lqr.process_accel_sigma_m_s2": "Kalman filter: white acceleration noise",
    "control.lqr.meas_sigma_m": "Kalman filter: measurement noise of r, s, x, y",
    "mocap": "Which mocap objects to use and how to read the pendulum.",
    "mocap.vehicle_object": "--vehicle-object",
    "mocap.pendulum_object": "--pendulum-object",
    "mocap.pivot_offset_b_m": "the pivot in the body frame B (X forward, Y left, Z up)",
    "mocap.pendulum_method": '"com": origin at the rod\'s centre of mass; "axis": +Z along it',
    "mocap.com_length_m": 'centre of mass along the rod from the pivot ("axis" only)',
    "mocap.axes": '"z-up" (Vicon) or "y-up" (OptiTrack\'s default)',
    "station": "The ground station (gcs/station/station_config.py): link, failsafes, telemetry.",
    "station.link": "pymavlink connection string; --link",
    "station.vehicle_sysid": "the first autopilot heard is the vehicle; set: only this id",
    "station.mocap_bind": "where the Vicon UDP stream arrives; --mocap",
    "station.mocap_source": 'the mocap sender, IP or IP:PORT ("" = the first); --mocap-source',
    "station.link_rate_hz": "SET_ATTITUDE_TARGET rate",
    "station.odometry_rate_hz": "forward the pose as ODOMETRY (0 = off; 30-50 for EKF2/3)",
    "station.hover_thrust_norm": "when set, replaces control.altitude.hover_thrust_norm",
    "station.mocap_rate_hz": "the tracker's frame rate (preflight, jitter, frame clock)",
    "station.mocap_time_base": "what stamps a frame: frame (its number) or arrival",
    "station.preflight_rate_fraction": "bodies tracked at >= this fraction of the rate",
    "station.preflight_window_s": "window of that rate measurement",
    "station.preflight_max_lean_deg": "the pendulum must lean less than this to arm",
    "station.preflight_timeout_s": "abort if preflight has not passed by then",
    "station.arm_timeout_s": "abort unless armed by then (boot, pre-arm checks, retries)",
    "station.estimate_timeout_s": "a body missing longer than this: fly on the estimate",
    "station.mocap_lost_land_s": "a body missing longer than this: land",
    "station.heartbeat_timeout_s": "no vehicle heartbeat for this long: abort",
    "station.fallen_lean_deg": "the pendulum counts as fallen beyond this lean",
    "station.fall_hover_s": "after a fall: hover this long, then land",
    "station.autopilot_land_timeout_s": "mocap lost: time for the autopilot to land",
    "station.takeoff_height_m": "climb straight up to this height (z = 0: the floor)",
    "station.takeoff_speed_m_s": "take-off climb speed",
    "station.landed_height_m": "below this height the vehicle counts as on the ground",
    "station.land_descent_rate_m_s": "landing descent rate",
    "station.disarm_delay_s": "zero thrust this long after touchdown, then disarm",
    "station.tilt_trim_s": "learn the autopilot's tilt-estimate error from mocap (s; 0 = off)",
    "station.disarm_retry_s": "ask again this often while the disarm is refused",
    "station.disarm_timeout_s": "then fail loudly: the vehicle is still armed",
    "station.balance_wait_s": "land if balancing has not engaged by then",
    "station.post_mission_hover_s": "hold the last reference this long, then land",
    "station.realtime_priority": "SCHED_FIFO priority of the control thread (0 = off)",
    "station.busy_poll_ms": "poll awake this long before each expected frame (0 = sleep)",
    "station.rerun": '"auto", "spawn", "connect[=URL]", "serve", "save[=PATH]" or "off"',
    "station.runs_dir": "run folders go here: runs_dir/<timestamp>/",
    "station.geofence": "Leaving this box (W, metres) while airborne lands the vehicle.",
    "station.geofence.x_m": "allowed x range [low, high]",
    "station.geofence.y_m": "allowed y range [low, high]",
    "station.geofence.z_max_m": "ceiling",
}

COMMENT_COLUMN = 40


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value + '"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _table(obj: Any, path: str, out: list[str]) -> None:
    scalars, tables = [], []
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        value = getattr(obj, f.name)
        (tables if dataclasses.is_dataclass(value) else scalars).append((f.name, value))
    out.append("")
    if COMMENTS.get(path):
        out.append(f"# {COMMENTS[path]}")
    out.append(f"[{path}]")
    for name, value in scalars:
        comment = COMMENTS.get(f"{path}.{name}", "")
        if value is None:
            out.append(f"# {name} =" + (f"   # unset: {comment}" if comment else "   # unset"))
            continue
        line = f"{name} = {_toml(value)}"
        if comment and len(line) < COMMENT_COLUMN:
            line = f"{line:<{COMMENT_COLUMN}} # {comment}"
        elif comment:
            line = f"# {comment}\n{line}"
        out.append(line)
    for name, value in tables:
        _table(value, f"{path}.{name}", out)


def render() -> str:
    out = [HEADER]
    config = FlypendConfig()
    for section in ("control", "mocap", "station"):
        _table(getattr(config, section), section, out)
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    Path(__file__).with_name("example_config.toml").write_text(render(), encoding="utf-8")
