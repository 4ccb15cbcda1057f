"""Third-order linear extended state observer (the paper's Eq. 15), bandwidth-parameterised.

Plant: ÿ = f + w, with w = b·u the known part of the acceleration (the input gain times
the command actually applied, after saturation) and f the "total disturbance", modelled
as a constant. States z = (y, ẏ, f).

Discretisation. Two forms are offered:

- "zoh" (default): the plant is discretised exactly (zero-order-hold input, the input of
  a sampled controller is piecewise constant), and the observer is the *current*
  estimator x̂_k = x̄_k + L (y_k - C x̄_k), x̄_k = Φ x̂_{k-1} + Γ w_{k-1}. Its error
  dynamics (I - L C) Φ have all three eigenvalues at exactly β = exp(-ω_o h), the
  discrete image of the continuous triple pole at -ω_o, for *every* ω_o·h:
  l1 = 1 - β³, l2 = 3(1-β)²(1+β)/(2h), l3 = (1-β)³/h² (Miklosovic, Radke and Gao, 2006).
  It also uses y_k within the same sample (no one-step estimation delay), which matters
  when the loop already fights 40+ ms of transport delay.
- "euler": the paper's printed Eq. 15, forward Euler of the continuous observer with
  β = (3ω_o, 3ω_o², ω_o³). Its own error poles sit at 1 - ω_o h, and in closed loop with
  an LADRC law it loses stability near ω_o h ≈ 0.9 (`tests/test_control_eso.py`); kept
  for comparison only.

The "zoh" form is chosen because it has the same pole placement as the continuous design
at any rate, which lets ω_o be raised to what noise allows rather than to what the
sampling rate allows.
"""

from __future__ import annotations

import math

from gcs.control.config import Discretisation


def current_observer_gains(omega_o_rad_s: float, period_s: float) -> tuple[float, float, float]:
    """L = (l1, l2, l3) placing all poles of (I - L C) Φ at exp(-ω_o h)."""
    beta = math.exp(-omega_o_rad_s * period_s)
    one_minus = 1.0 - beta
    return (
        1.0 - beta**3,
        1.5 * one_minus**2 * (1.0 + beta) / period_s,
        one_minus**3 / period_s**2,
    )


class ExtendedStateObserver:
    """Estimates (y, ẏ, f) of ÿ = f + w from samples of y and the applied input w = b·u."""

    def __init__(
        self, omega_o_rad_s: float, period_s: float, discretisation: Discretisation = "zoh"
    ) -> None:
        if not (omega_o_rad_s > 0.0 and period_s > 0.0):
            raise ValueError("omega_o_rad_s and period_s must be positive")
        if discretisation not in ("zoh", "euler"):
            raise ValueError(f"unknown discretisation {discretisation!r}")
        self.omega_o_rad_s = float(omega_o_rad_s)
        self.period_s = float(period_s)
        self.discretisation = discretisation
        if discretisation == "zoh":
            self.gains = current_observer_gains(omega_o_rad_s, period_s)
        else:
            w = omega_o_rad_s
            self.gains = (3.0 * w, 3.0 * w * w, w**3)
        self.z1 = 0.0
        self.z2 = 0.0
        self.z3 = 0.0

    def reset(self, y: float, y_dot: float = 0.0, f: float = 0.0) -> None:
        self.z1, self.z2, self.z3 = float(y), float(y_dot), float(f)

    @property
    def state(self) -> tuple[float, float, float]:
        return self.z1, self.z2, self.z3

    def update(self, y: float, w_applied: float, dt_s: float | None = None) -> None:
        """One sample: `y` measured now, `w_applied` the input acceleration held since the
        previous sample, `dt_s` the time since it (defaults to the nominal period; the
        gains stay those of the nominal period)."""
        h = self.period_s if dt_s is None else dt_s
        l1, l2, l3 = self.gains
        if self.discretisation == "zoh":
            acc = self.z3 + w_applied
            p1 = self.z1 + h * self.z2 + 0.5 * h * h * acc
            p2 = self.z2 + h * acc
            e = y - p1
            self.z1 = p1 + l1 * e
            self.z2 = p2 + l2 * e
            self.z3 = self.z3 + l3 * e
        else:
            e = self.z1 - y
            z1 = self.z1 + h * (self.z2 - l1 * e)
            z2 = self.z2 + h * (self.z3 - l2 * e + w_applied)
            self.z3 = self.z3 + h * (-l3 * e)
            self.z1, self.z2 = z1, z2
