"""The supervisor's vocabulary: flight phases, what is streamed in each, one-shot actions,
events, set-points, what the station knows of the vehicle, and the supervisor's output.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum


class Phase(StrEnum):
    PREFLIGHT = "preflight"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    WAIT_BALANCE = "wait_balance"
    MISSION = "mission"
    HOVER = "hover"
    LAND = "land"
    AUTOPILOT_LAND = "autopilot_land"
    DISARM = "disarm"
    DONE = "done"
    ABORTED = "aborted"


TERMINAL = frozenset({Phase.DONE, Phase.ABORTED})
# The supervisor's arming deadline trails the engage sequence's, which names the reasons.
ENGAGE_REPORT_MARGIN_S = 2.0
# Phases in which the vehicle is (or may be) in the air under our control.
AIRBORNE = frozenset({Phase.TAKEOFF, Phase.WAIT_BALANCE, Phase.MISSION, Phase.HOVER, Phase.LAND})


class Output(StrEnum):
    """What the station streams in this phase."""

    NONE = "none"  # no set-points (before the link is up, autopilot landing, after the end)
    IDLE = "idle"  # level attitude, zero thrust (on the ground)
    CONTROL = "control"  # the controller's command for `setpoint`


class Action(StrEnum):
    """One-shot requests to the link or the controller."""

    ENGAGE = "engage"  # start the autopilot's engage sequence (mode + arm)
    RESET_CONTROLLER = "reset_controller"
    DISARM = "disarm"
    FORCE_DISARM = "force_disarm"  # the autopilot's land detector overruled (on the floor)
    AUTOPILOT_LAND = "autopilot_land"


@dataclass(frozen=True)
class Event:
    t_s: float
    text: str
    level: str = "info"  # "info" | "warn" | "error"
    phase: Phase | None = None


@dataclass(frozen=True)
class Setpoint:
    """A reference for the controller: position and velocity in W."""

    pos_m: tuple[float, float, float]
    vel_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LinkState:
    """What the station knows of the vehicle over MAVLink at this instant."""

    heartbeat_age_s: float | None = None  # None: no heartbeat seen yet
    armed: bool = False
    landed: bool | None = None  # from EXTENDED_SYS_STATE; None when unknown
    engaged: bool = False  # the engage sequence finished (mode set and armed)
    engage_error: str | None = None
    # The vehicle is in the mode the station flies it in (PX4 OFFBOARD, ArduPilot
    # GUIDED_NOGPS); None when not known yet (no heartbeat since engaging).
    in_control: bool | None = None
    mode: str = ""


@dataclass(frozen=True)
class SupervisorOutput:
    phase: Phase
    output: Output
    setpoint: Setpoint | None = None
    mission_time_s: float | None = None  # set in MISSION: the app samples the mission there
    balancing_allowed: bool = False
    on_estimate: bool = False
    actions: tuple[Action, ...] = ()
    events: tuple[Event, ...] = ()


@dataclass
class BodyTrack:
    """Arrival times of one mocap body (for its rate) and when it was last seen."""

    window_s: float
    times: deque = field(default_factory=deque)
    last_s: float | None = None

    def seen(self, t_s: float) -> None:
        self.last_s = t_s
        self.times.append(t_s)
        self._trim(t_s)

    def _trim(self, now_s: float) -> None:
        while self.times and self.times[0] <= now_s - self.window_s:
            self.times.popleft()

    def rate_hz(self, now_s: float) -> float:
        self._trim(now_s)
        return len(self.times) / self.window_s

    def age_s(self, now_s: float) -> float:
        return math.inf if self.last_s is None else now_s - self.last_s


@dataclass
class Stillness:
    """Since when a body has stayed within `radius_m` of where it was then (mocap)."""

    radius_m: float = 0.02
    since_s: float | None = None
    at_m: tuple[float, float, float] | None = None

    def update(self, t_s: float, pos_m: tuple[float, float, float]) -> None:
        if self.at_m is None or math.dist(pos_m, self.at_m) > self.radius_m:
            self.at_m, self.since_s = pos_m, t_s

    def still_for_s(self, t_s: float) -> float:
        return 0.0 if self.since_s is None else t_s - self.since_s
