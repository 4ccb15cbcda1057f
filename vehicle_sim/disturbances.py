"""Knocks on the pendulum: `--knock T:J[:AXIS]` and their schedule.

A knock is an impulse of J N·s on the pendulum's centre of mass along a world axis,
delivered as a constant force J / 10 ms (so 0.01 N·s is 1 N for 10 ms, the default knock
of docs/conventions.md, "Scenarios"). A negative J knocks the other way. T counts from the moment
balancing can start: for `--start hover` when the physics is released (armed in
OFFBOARD / GUIDED_NOGPS with set-points streaming), for `--start ground` when the
stand lets go of the pendulum (vehicle 0.3 m up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

AXES = ("x", "y", "z")
KNOCK_DURATION_S = 0.01
MAX_IMPULSE_NS = 10.0


@dataclass(frozen=True)
class Knock:
    t_s: float
    impulse_Ns: float  # noqa: N815
    axis: str = "x"

    @property
    def impulse_vector_Ns(self) -> np.ndarray:
        return axis_vector(self.axis) * self.impulse_Ns


def axis_vector(axis: str) -> np.ndarray:
    v = np.zeros(3)
    v[AXES.index(axis)] = 1.0
    return v


def check_impulse(impulse_Ns: float) -> None:
    if not (math.isfinite(impulse_Ns) and abs(impulse_Ns) <= MAX_IMPULSE_NS):
        raise ValueError(f"impulse {impulse_Ns!r} N·s must be finite and within ±{MAX_IMPULSE_NS}")


def parse_knock(text: str) -> Knock:
    """`T:J[:AXIS]`, e.g. `20:0.01` or `5:-0.02:y`; ValueError with a one-line reason."""
    parts = text.strip().split(":")
    if len(parts) not in (2, 3):
        raise ValueError(f"bad knock {text!r}: expected T:J[:AXIS], e.g. 20:0.01:x")
    try:
        t_s = float(parts[0])
        impulse = float(parts[1])
    except ValueError:
        raise ValueError(f"bad knock {text!r}: T and J must be numbers") from None
    if not (math.isfinite(t_s) and t_s >= 0.0):
        raise ValueError(f"bad knock {text!r}: T must be a time >= 0 s")
    try:
        check_impulse(impulse)
    except ValueError as exc:
        raise ValueError(f"bad knock {text!r}: {exc}") from None
    axis = parts[2].strip().lower() if len(parts) == 3 else "x"
    if axis not in AXES:
        raise ValueError(f"bad knock {text!r}: axis must be x, y or z")
    return Knock(t_s, impulse, axis)


class KnockSchedule:
    """Knocks waiting for their time, counted from `start(t0_s)`."""

    def __init__(self, knocks: list[Knock]) -> None:
        self._pending = sorted(knocks, key=lambda k: k.t_s)
        self.t0_s: float | None = None
        self.delivered = 0

    def start(self, t0_s: float) -> None:
        if self.t0_s is None:
            self.t0_s = t0_s

    def next_s(self) -> float | None:
        if self.t0_s is None or not self._pending:
            return None
        return self.t0_s + self._pending[0].t_s

    def pop_due(self, t_s: float) -> list[Knock]:
        due = []
        while self._pending and (nxt := self.next_s()) is not None and nxt <= t_s + 1e-9:
            due.append(self._pending.pop(0))
        self.delivered += len(due)
        return due
