"""What the station flies once the pendulum balances: a named scenario or a TOML mission file.

`--mission NAME` takes any scenario name of docs/conventions.md, "Scenarios" (`hover`,
`step`, `knock`, `paper`, `circle`, `circle-fast`); `--mission FILE.toml` reads way-points
and timed knocks:

    name = "square"          # optional, default: the file's stem
    duration_s = 30.0        # optional, default: the last move's end + 10 s

    [[waypoints]]            # the first way-point is the start (take-off target, hover)
    pos_m = [0.0, 0.0, 0.8]

    [[waypoints]]
    t_s = 5.0                # when the move towards this way-point starts (mission time)
    pos_m = [1.0, 0.0, 0.8]
    move_s = 4.0             # optional: how long the smooth move takes (default 4 s)

    [[knocks]]               # delivered by the simulator (ignored by real vehicles)
    t_s = 20.0
    impulse_Ns = 0.01
    axis = [1.0, 0.0, 0.0]   # optional, default +X

A mission is a `gcs.core.scenarios.Scenario`, so the metrics of `--sim` apply to files too.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.core.config_loader import ConfigError, build, read_toml
from gcs.core.geofence import Geofence
from gcs.core.knock import Knock
from gcs.core.reference import Circle, Hover, Samples, SmoothStep
from gcs.core.scenarios import SCENARIO_NAMES, Scenario, full_laps, get_scenario
from gcs.core.types import RefSample

DEFAULT_MOVE_S = 4.0
DEFAULT_TAIL_S = 10.0
# MAVLink command the bundled simulator takes a knock with (MAV_CMD_USER_1).
MAV_CMD_USER_1 = 31010


@dataclass(frozen=True)
class WaypointSpec:
    pos_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    t_s: float = 0.0
    move_s: float = DEFAULT_MOVE_S

    def check(self) -> None:
        if not all(math.isfinite(v) for v in self.pos_m):
            raise ValueError("pos_m (3 numbers, metres) is required")
        if self.t_s < 0.0:
            raise ValueError(f"t_s must be >= 0, got {self.t_s!r}")
        if not self.move_s > 0.0:
            raise ValueError(f"move_s must be positive, got {self.move_s!r}")


@dataclass(frozen=True)
class KnockSpec:
    t_s: float = math.nan
    impulse_Ns: float = math.nan  # noqa: N815
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)

    def check(self) -> None:
        if not math.isfinite(self.t_s):
            raise ValueError("t_s (seconds of mission time) is required")
        if not math.isfinite(self.impulse_Ns):
            raise ValueError("impulse_Ns is required")


class Waypoints:
    """Hold the first way-point, then move to each next one with the controller's smooth
    step (`gcs.core.reference.SmoothStep`: zero velocity and acceleration at both ends)."""

    def __init__(self, points: Sequence[WaypointSpec]) -> None:
        if not points:
            raise ValueError("a mission needs at least one way-point")
        self.points = tuple(points)
        for before, after in zip(self.points[1:], self.points[2:], strict=False):
            if after.t_s < before.t_s + before.move_s:
                raise ValueError(
                    f"way-point at t_s={after.t_s:g} starts before the move that began at "
                    f"t_s={before.t_s:g} ends ({before.t_s + before.move_s:g} s)"
                )
        self._hold = Hover(self.points[0].pos_m)
        self._moves = [
            SmoothStep(a.pos_m, b.pos_m, b.t_s, b.move_s)
            for a, b in zip(self.points, self.points[1:], strict=False)
        ]

    @property
    def end_s(self) -> float:
        last = self.points[-1]
        return last.t_s + last.move_s if len(self.points) > 1 else 0.0

    def sample(self, t_s: float) -> RefSample:
        current = self._hold
        for move in self._moves:
            if t_s >= move.t0_s:
                current = move
        return current.sample(t_s)

    def still(self, t0_s: float, t1_s: float) -> bool:
        return all(move.still(t0_s, t1_s) for move in self._moves)

    def samples(self, t_s: np.ndarray) -> Samples:
        t_s = np.asarray(t_s, dtype=float)
        pos, vel, acc = self._hold.samples(t_s)
        for move in self._moves:
            now = t_s >= move.t0_s
            if now.any():
                p, v, a = move.samples(t_s[now])
                pos[now], vel[now], acc[now] = p, v, a
        return pos, vel, acc


def _checked(cls, table: Any, where: str):
    spec = build(cls, table, where)
    try:
        spec.check()
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return spec


def mission_from_table(table: dict[str, Any], default_name: str) -> Scenario:
    known = {"name", "duration_s", "waypoints", "knocks"}
    for key in table:
        if key not in known:
            raise ConfigError(f"unknown mission key {key!r} (known: {', '.join(sorted(known))})")
    name = table.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise ConfigError("mission name must be a non-empty string")
    raw_points = table.get("waypoints")
    if not isinstance(raw_points, list) or not raw_points:
        raise ConfigError("a mission file needs at least one [[waypoints]] entry with pos_m")
    points = [_checked(WaypointSpec, p, f"waypoints[{i}]") for i, p in enumerate(raw_points)]
    raw_knocks = table.get("knocks", [])
    if not isinstance(raw_knocks, list):
        raise ConfigError("knocks must be an array of tables ([[knocks]])")
    specs = [_checked(KnockSpec, k, f"knocks[{i}]") for i, k in enumerate(raw_knocks)]
    try:
        reference = Waypoints(points)
        knocks = tuple(Knock(k.t_s, k.impulse_Ns, k.axis) for k in specs)
    except ValueError as exc:
        raise ConfigError(f"mission: {exc}") from None
    last_event_s = max([reference.end_s, *(k.t_s for k in knocks)])
    duration = table.get("duration_s", last_event_s + DEFAULT_TAIL_S)
    if isinstance(duration, bool) or not isinstance(duration, int | float) or duration <= 0:
        raise ConfigError(f"mission duration_s must be a positive number, got {duration!r}")
    step_time = points[1].t_s if len(points) > 1 else None
    try:
        return Scenario(
            name,
            float(duration),
            reference,
            knocks=knocks,
            step_time_s=step_time,
            description=f"mission file: {len(points)} way-points, {len(knocks)} knocks",
        )
    except ValueError as exc:
        raise ConfigError(f"mission: {exc}") from None


def load_mission(name_or_path: str, duration_s: float | None = None) -> Scenario:
    """The scenario called `name_or_path`, or the mission in that TOML file.

    `duration_s` shortens (or lengthens) the mission. Raises ConfigError (one line).
    """
    if name_or_path in SCENARIO_NAMES:
        mission = get_scenario(name_or_path)
    elif name_or_path.endswith(".toml") or Path(name_or_path).exists():
        path = Path(name_or_path)
        mission = mission_from_table(read_toml(path), path.stem)
    else:
        raise ConfigError(
            f"unknown mission {name_or_path!r}: expected one of {', '.join(SCENARIO_NAMES)} "
            "or a .toml mission file"
        )
    if duration_s is not None:
        mission = with_duration(mission, duration_s)
    return mission


def with_duration(mission: Scenario, duration_s: float) -> Scenario:
    """The mission cut (or extended) to `duration_s`; knocks and laps after the end drop out."""
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ConfigError(f"--duration must be a positive number of seconds, got {duration_s!r}")
    knocks = tuple(k for k in mission.knocks if k.t_s < duration_s)
    window = mission.track_window_s
    if window is not None and isinstance(mission.reference, Circle):
        window = full_laps(mission.reference, duration_s)
        if window[1] <= window[0]:
            window = None
    step = mission.step_time_s
    if step is not None and step >= duration_s:
        step = None
    return dataclasses.replace(
        mission,
        duration_s=float(duration_s),
        knocks=knocks,
        track_window_s=window,
        step_time_s=step,
    )


# The reference is checked this often, and this far inside the geofence's walls and
# ceiling (the supervisor's landing clamp keeps the same margin).
CHECK_STEP_S = 0.01
FENCE_MARGIN_M = 0.1


def mission_problem(
    mission: Scenario, geofence: Geofence, *, floor_z_m: float = 0.0, landed_height_m: float = 0.15
) -> str | None:
    """Why `mission` cannot be flown inside `geofence` above the floor, or None.

    The whole reference is sampled: it must stay `FENCE_MARGIN_M` inside the fence's walls
    and ceiling, and above the height that counts as landed (`landed_height_m` over the
    floor), so a way-point under the floor or across the room is refused before take-off.
    """
    x_lo, x_hi = geofence.x_m[0] + FENCE_MARGIN_M, geofence.x_m[1] - FENCE_MARGIN_M
    y_lo, y_hi = geofence.y_m[0] + FENCE_MARGIN_M, geofence.y_m[1] - FENCE_MARGIN_M
    z_lo, z_hi = floor_z_m + landed_height_m, geofence.z_max_m - FENCE_MARGIN_M
    n = math.ceil(mission.duration_s / CHECK_STEP_S)
    for i in range(n + 1):
        t_s = min(i * CHECK_STEP_S, mission.duration_s)
        x, y, z = (float(v) for v in mission.reference.sample(t_s).pos_m)
        where = f"mission {mission.name!r} passes ({x:.3g}, {y:.3g}, {z:.3g}) m at t = {t_s:.2f} s"
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return f"{where}: not a position"
        if z < z_lo:
            return (
                f"{where}: below {z_lo:g} m, the height that counts as landed"
                f" ({landed_height_m:g} m over the floor at {floor_z_m:g} m)"
            )
        if not (x_lo <= x <= x_hi and y_lo <= y <= y_hi and z <= z_hi):
            return (
                f"{where}: outside the geofence less {FENCE_MARGIN_M:g} m"
                f" (x {x_lo:g}..{x_hi:g}, y {y_lo:g}..{y_hi:g}, z up to {z_hi:g} m)"
            )
    return None


def start_position(mission: Scenario) -> tuple[float, float, float]:
    """Where the mission begins: its reference at time 0."""
    pos = mission.reference.sample(0.0).pos_m
    return (float(pos[0]), float(pos[1]), float(pos[2]))


def knock_command_params(knock: Knock) -> list[tuple[float, ...]]:
    """COMMAND_LONG params 1-7 of MAV_CMD_USER_1, one command per axis the knock acts on.

    The bundled simulator's protocol (`vehicle_sim/mavlink_vehicle.py`): param1 the signed
    impulse in N·s, param2 the W axis (0 x, 1 y, 2 z), param3 the target (0 pendulum).
    A knock along another direction is sent as its components along x, y and z.
    """
    out = []
    for index, component in enumerate(knock.axis):
        impulse_Ns = knock.impulse_Ns * component
        if abs(impulse_Ns) > 1e-12:
            out.append((impulse_Ns, float(index), 0.0, 0.0, 0.0, 0.0, 0.0))
    return out
