"""The named runs (docs/conventions.md, "Scenarios") of `flypend-eval` and `flypend-gcs --sim`.

A `Scenario` is a reference trajectory (`reference.sample(t_s) -> RefSample`), the knocks
to deliver to the pendulum, and the instants the metrics measure from. Times are seconds
since the start of the run (the common hovering start state, `gcs.core.profiles`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Protocol

from gcs.core.knock import Knock
from gcs.core.profiles import START_HOVER
from gcs.core.reference import Circle, Hover, Previewable, SmoothStep
from gcs.core.types import RefSample

DEFAULT_KNOCK_IMPULSE_NS = 0.01
KNOCK_TIME_S = 20.0
MOTION_START_S = 5.0
# The set point's minimum-jerk move to (1, 0, 0.8): peak 0.63 m/s and 0.64 m/s².
STEP_MOVE_S = 3.0


class Reference(Previewable, Protocol):
    def sample(self, t_s: float) -> RefSample: ...


@dataclass(frozen=True)
class Scenario:
    """One named run.

    `step_time_s`: when the set point changes (settling is measured from there; None means
    from the start). `track_window_s`: the full laps of a circle, for the tracking metrics.
    """

    name: str
    duration_s: float
    reference: Reference
    knocks: tuple[Knock, ...] = ()
    step_time_s: float | None = None
    track_window_s: tuple[float, float] | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"scenario duration_s must be positive, got {self.duration_s!r}")
        object.__setattr__(self, "knocks", tuple(sorted(self.knocks, key=lambda k: k.t_s)))

    def with_knock_impulse(self, impulse_Ns: float) -> Scenario:
        """The same run with every knock's impulse replaced (no effect without knocks).

        The impulse is a magnitude here: each knock keeps its axis, which sets the direction.
        """
        if not (math.isfinite(impulse_Ns) and impulse_Ns >= 0.0):
            raise ValueError(f"knock impulse_Ns must be finite and >= 0, got {impulse_Ns!r}")
        knocks = tuple(dataclasses.replace(k, impulse_Ns=impulse_Ns) for k in self.knocks)
        return dataclasses.replace(self, knocks=knocks)


HOVER_POS_M = START_HOVER.pos_m
STEP_TARGET_M = (1.0, 0.0, HOVER_POS_M[2])


def full_laps(circle: Circle, duration_s: float) -> tuple[float, float]:
    """The whole laps at full radius: after the spin-up, up to the end of the run."""
    t0_s = circle.t0_s + circle.spin_up_s
    laps = math.floor((duration_s - t0_s) / circle.period_s + 1e-9)
    return (t0_s, t0_s + laps * circle.period_s)


def _circle(name: str, radius_m: float, period_s: float, duration_s: float) -> Scenario:
    circle = Circle(HOVER_POS_M, radius_m, period_s, MOTION_START_S)
    return Scenario(
        name,
        duration_s,
        circle,
        track_window_s=full_laps(circle, duration_s),
        description=(
            f"hover; from t = {MOTION_START_S:g} s a circle of radius {radius_m:g} m, "
            f"period {period_s:g} s, about {HOVER_POS_M} (one period of spin-up)"
        ),
    )


def _step() -> SmoothStep:
    return SmoothStep(HOVER_POS_M, STEP_TARGET_M, MOTION_START_S, STEP_MOVE_S)


_KNOCK = Knock(KNOCK_TIME_S, DEFAULT_KNOCK_IMPULSE_NS, (1.0, 0.0, 0.0))

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("hover", 30.0, Hover(HOVER_POS_M), description="balance and hold (0, 0, 0.8)"),
        Scenario(
            "step",
            30.0,
            _step(),
            step_time_s=MOTION_START_S,
            description="hover; at t = 5 s the set point moves to (1, 0, 0.8)",
        ),
        Scenario(
            "knock",
            35.0,
            Hover(HOVER_POS_M),
            knocks=(_KNOCK,),
            description="hover; at t = 20 s an impulse on the pendulum along +X",
        ),
        Scenario(
            "paper",
            35.0,
            _step(),
            knocks=(_KNOCK,),
            step_time_s=MOTION_START_S,
            description="the paper's Fig. 4-7 run: the step at 5 s and the knock at 20 s",
        ),
        _circle("circle", 1.0, 10.0, 40.0),
        _circle("circle-fast", 0.5, 3.0, 40.0),
    )
}

SCENARIO_NAMES: tuple[str, ...] = tuple(SCENARIOS)


def get_scenario(name: str, knock_impulse_Ns: float | None = None) -> Scenario:
    """The scenario called `name`; ValueError (listing the known names) for anything else."""
    try:
        scenario = SCENARIOS[name]
    except KeyError:
        raise ValueError(
            f"unknown scenario {name!r} (known: {', '.join(SCENARIO_NAMES)})"
        ) from None
    if knock_impulse_Ns is not None:
        scenario = scenario.with_knock_impulse(knock_impulse_Ns)
    return scenario
