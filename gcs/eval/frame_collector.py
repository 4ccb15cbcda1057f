"""The frames of one lockstep run kept in memory: what the report plots and the studies read."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gcs.station.telemetry import TelemetryFrame


class FrameCollector:
    """A stand-in for `Telemetry` that keeps the frames of one run in memory, for plots and
    studies: `run_scenario(..., telemetry=collector)`, then `columns()` or `series()`."""

    enabled = True

    def __init__(self) -> None:
        self.frames: list[TelemetryFrame] = []
        self.events: list[tuple[float, str, str]] = []

    def log_frame(self, frame: TelemetryFrame) -> None:
        self.frames.append(frame)

    def log_event(self, t_s: float, text: str, level: str = "INFO") -> None:
        self.events.append((t_s, text, level))

    def close(self) -> None:
        pass

    def columns(self) -> dict[str, np.ndarray]:
        """One array per quantity: the scalar fields, `pos_m` etc. as (n, 3), and
        `est/<key>`, `true/<key>` for the controller's estimates and their truth."""
        frames = self.frames
        out: dict[str, np.ndarray] = {}
        if not frames:
            return out
        for name in (
            "t_s", "r_m", "s_m", "cmd_roll_rad", "cmd_pitch_rad", "cmd_yaw_rad",
            "cmd_thrust_norm", "roll_rad", "pitch_rad", "true_r_m", "true_s_m", "frame_age_s",
        ):  # fmt: skip
            out[name] = np.array([_nan(getattr(f, name)) for f in frames])
        for name in ("pos_m", "ref_pos_m", "true_pos_m", "true_disturbance_force_N"):
            out[name] = np.array(
                [np.full(3, math.nan) if getattr(f, name) is None else getattr(f, name)
                 for f in frames], dtype=float
            )  # fmt: skip
        for prefix, attr in (("est", "estimates"), ("true", "true_estimates")):
            keys = sorted({k for f in frames for k in getattr(f, attr)})
            for key in keys:
                out[f"{prefix}/{key}"] = np.array([_nan(getattr(f, attr).get(key)) for f in frames])
        return out

    def series(self) -> dict[str, np.ndarray]:
        """Arrays over frames (SI units; NaN where a frame lacks a value)."""
        f = self.frames

        def col(get: Any) -> np.ndarray:
            out = []
            for frame in f:
                try:
                    value = get(frame)
                except (KeyError, TypeError):
                    value = None
                out.append(math.nan if value is None else float(value))
            return np.array(out, dtype=float)

        series = {
            "t_s": col(lambda x: x.t_s),
            "r_m": col(lambda x: x.true_r_m),
            "s_m": col(lambda x: x.true_s_m),
            "cmd_roll_rad": col(lambda x: x.cmd_roll_rad),
            "cmd_pitch_rad": col(lambda x: x.cmd_pitch_rad),
            "roll_rad": col(lambda x: x.roll_rad),
            "pitch_rad": col(lambda x: x.pitch_rad),
        }
        for i, axis in enumerate("xyz"):
            series[f"{axis}_m"] = col(lambda x, i=i: x.true_pos_m[i])
            series[f"{axis}_ref_m"] = col(lambda x, i=i: x.ref_pos_m[i])
        for name in ("r_z3", "s_z3", "x_z3", "y_z3"):
            series[f"est_{name}"] = col(lambda x, n=name: x.estimates[n])
            series[f"true_{name}"] = col(lambda x, n=name: x.true_estimates[n])
        series["knock_force_x_N"] = col(lambda x: x.true_disturbance_force_N[0])
        return series


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)
