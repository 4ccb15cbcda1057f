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

import numpy as np
import scipy.linalg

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
    """Estimates (y, ẏ, f) of ÿ = a·y + f + w from samples of y and the applied input w = b·u.

    `stiffness_1_s2` (a) is an optional known linear term (model-assisted ESO; the
    pendulum's 3g/4L): the observer then only has to estimate what the model does not
    know, so a lower ω_o (less noise) suffices. With a = 0 this is the paper's observer.
    `total_disturbance` is a·z1 + z3, the paper's f, either way.
    """

    def __init__(
        self,
        omega_o_rad_s: float,
        period_s: float,
        discretisation: Discretisation = "zoh",
        stiffness_1_s2: float = 0.0,
    ) -> None:
        if not (omega_o_rad_s > 0.0 and period_s > 0.0):
            raise ValueError("omega_o_rad_s and period_s must be positive")
        if discretisation not in ("zoh", "euler"):
            raise ValueError(f"unknown discretisation {discretisation!r}")
        if not (math.isfinite(stiffness_1_s2) and stiffness_1_s2 >= 0.0):
            raise ValueError("stiffness_1_s2 must be >= 0")
        self.omega_o_rad_s = float(omega_o_rad_s)
        self.period_s = float(period_s)
        self.discretisation = discretisation
        self.stiffness_1_s2 = float(stiffness_1_s2)
        if discretisation == "zoh":
            if self.stiffness_1_s2 == 0.0:
                self.gains = current_observer_gains(omega_o_rad_s, period_s)
            else:
                self.gains = _current_gains_numeric(omega_o_rad_s, period_s, self.stiffness_1_s2)
        else:
            w = omega_o_rad_s
            self.gains = (3.0 * w, 3.0 * w * w, w**3)
        self.z1 = 0.0
        self.z2 = 0.0
        self.z3 = 0.0

    def reset(self, y: float, y_dot: float = 0.0, f: float = 0.0) -> None:
        """Set the state; `f` is the total disturbance (a·y is taken out of it)."""
        self.z1, self.z2 = float(y), float(y_dot)
        self.z3 = float(f) - self.stiffness_1_s2 * self.z1

    @property
    def state(self) -> tuple[float, float, float]:
        """(z1, z2, total disturbance a·z1 + z3)."""
        return self.z1, self.z2, self.total_disturbance

    @property
    def total_disturbance(self) -> float:
        return self.stiffness_1_s2 * self.z1 + self.z3

    def shift_disturbance(self, delta: float) -> None:
        self.z3 += delta

    def update(self, y: float, w_applied: float, dt_s: float | None = None) -> None:
        """One sample: `y` measured now, `w_applied` the input acceleration held since the
        previous sample, `dt_s` the time since it (defaults to the nominal period; the
        gains stay those of the nominal period)."""
        h = self.period_s if dt_s is None else dt_s
        l1, l2, l3 = self.gains
        a = self.stiffness_1_s2
        if self.discretisation == "zoh":
            p1, p2 = advance(self.z1, self.z2, self.z3 + w_applied, a, h)
            e = y - p1
            self.z1 = p1 + l1 * e
            self.z2 = p2 + l2 * e
            self.z3 = self.z3 + l3 * e
        else:
            e = self.z1 - y
            z1 = self.z1 + h * (self.z2 - l1 * e)
            z2 = self.z2 + h * (a * self.z1 + self.z3 - l2 * e + w_applied)
            self.z3 = self.z3 + h * (-l3 * e)
            self.z1, self.z2 = z1, z2


def advance(y: float, v: float, c: float, a: float, dt_s: float) -> tuple[float, float]:
    """Exact solution of ÿ = a·y + c (a >= 0, c constant) over dt_s from (y, v)."""
    if a == 0.0:
        return y + v * dt_s + 0.5 * c * dt_s * dt_s, v + c * dt_s
    k = math.sqrt(a)
    y_eq = -c / a
    e = y - y_eq
    ch, sh = math.cosh(k * dt_s), math.sinh(k * dt_s)
    return y_eq + e * ch + v * sh / k, e * k * sh + v * ch


def _current_gains_numeric(
    omega_o_rad_s: float, period_s: float, stiffness_1_s2: float
) -> tuple[float, float, float]:
    """Ackermann's formula for the current estimator of ÿ = a y + f: poles of
    (I - L C) Φ = Φ - L (C Φ) all at exp(-ω_o h)."""
    h, a = period_s, stiffness_1_s2
    A = np.array([[0.0, 1.0, 0.0], [a, 0.0, 1.0], [0.0, 0.0, 0.0]])
    Phi = scipy.linalg.expm(A * h)
    H = np.array([[1.0, 0.0, 0.0]]) @ Phi
    obs = np.vstack([H, H @ Phi, H @ Phi @ Phi])
    beta = math.exp(-omega_o_rad_s * h)
    eye = np.eye(3)
    p_phi = (Phi - beta * eye) @ (Phi - beta * eye) @ (Phi - beta * eye)
    L = p_phi @ np.linalg.solve(obs, np.array([0.0, 0.0, 1.0]))
    return float(L[0]), float(L[1]), float(L[2])
