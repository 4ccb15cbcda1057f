"""Knocks on the pendulum: one impulse, `--knock T:J[:AXIS]`, and the schedule that hands
them out.

A knock is an impulse of J N·s on the pendulum's centre of mass along a unit world axis,
delivered as a constant force J / 10 ms (so 0.01 N·s is 1 N for 10 ms, the default knock
of docs/conventions.md, "Scenarios"). A negative J knocks the other way. The scenarios,
mission files, the lockstep evaluator and both simulators share this one type.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

AXES = ("x", "y", "z")
KNOCK_DURATION_S = 0.01
# What the simulator takes from a flag or a MAVLink command: far above any knock a
# balanced pendulum survives, low enough to keep the physics in range.
MAX_IMPULSE_NS = 10.0


def axis_tuple(axis: str | Sequence[float]) -> tuple[float, float, float]:
    """The unit vector of `axis`: "x", "y", "z" or any non-zero 3-vector."""
    if isinstance(axis, str):
        name = axis.strip().lower()
        if name not in AXES:
            raise ValueError(f"knock axis must be x, y or z, got {axis!r}")
        return tuple(1.0 if a == name else 0.0 for a in AXES)  # type: ignore[return-value]
    values = tuple(float(v) for v in axis)
    norm = math.sqrt(sum(v * v for v in values))
    if len(values) != 3 or not (math.isfinite(norm) and norm > 0.0):
        raise ValueError(f"knock axis must be a non-zero 3-vector, got {axis!r}")
    return tuple(v / norm for v in values)  # type: ignore[return-value]


@dataclass(frozen=True)
class Knock:
    """An impulse of `impulse_Ns` along the unit `axis` (W; "x", "y", "z" accepted), as a
    constant force over `duration_s` starting at `t_s`."""

    t_s: float
    impulse_Ns: float  # noqa: N815
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    duration_s: float = KNOCK_DURATION_S

    def __post_init__(self) -> None:
        if not math.isfinite(self.impulse_Ns):
            raise ValueError(f"knock impulse_Ns must be finite, got {self.impulse_Ns!r}")
        if not (math.isfinite(self.t_s) and self.t_s >= 0.0):
            raise ValueError(f"knock t_s must be >= 0, got {self.t_s!r}")
        object.__setattr__(self, "axis", axis_tuple(self.axis))
        if not self.duration_s > 0.0:
            raise ValueError(f"knock duration_s must be positive, got {self.duration_s!r}")

    @property
    def impulse_vec_Ns(self) -> tuple[float, float, float]:
        return tuple(self.impulse_Ns * a for a in self.axis)  # type: ignore[return-value]

    @property
    def axis_name(self) -> str:
        return axis_name(self.axis)


def axis_name(axis: str | Sequence[float]) -> str:
    """ "x", "y" or "z" for a world axis, else the unit vector (for logs)."""
    unit = axis_tuple(axis)
    for name in AXES:
        if unit == axis_tuple(name):
            return name
    return "({:.3g}, {:.3g}, {:.3g})".format(*unit)


def check_impulse(impulse_Ns: float) -> None:
    """ValueError unless the simulator can take `impulse_Ns` (finite, within ±10 N·s)."""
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
    return Knock(t_s, impulse, axis)  # type: ignore[arg-type]


class KnockSchedule:
    """Hands out each knock once, when the clock passes its time.

    Knock times count from `t0_s`: 0 for mission time, or None to wait for `start(t0_s)`
    (the simulators count from the moment balancing can start).
    """

    def __init__(self, knocks: Sequence[Knock], t0_s: float | None = 0.0) -> None:
        self._pending = sorted(knocks, key=lambda k: k.t_s)
        self.t0_s = t0_s
        self.delivered = 0

    @property
    def remaining(self) -> int:
        return len(self._pending)

    def start(self, t0_s: float) -> None:
        """Count from `t0_s`; only the first call counts."""
        if self.t0_s is None:
            self.t0_s = t0_s

    def next_s(self) -> float | None:
        """When the next knock is due on the caller's clock (None: none, or not started)."""
        if self.t0_s is None or not self._pending:
            return None
        return self.t0_s + self._pending[0].t_s

    def due(self, t_s: float) -> list[Knock]:
        """The knocks whose time has come by `t_s`, each once."""
        out = []
        while (nxt := self.next_s()) is not None and nxt <= t_s + 1e-9:
            out.append(self._pending.pop(0))
        self.delivered += len(out)
        return out
