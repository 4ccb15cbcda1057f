"""Reference trajectories with bounded derivatives (Section 3.2 asks for smooth ones).

Each has `sample(t_s) -> RefSample` (position, velocity, acceleration in W).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from gcs.core.types import RefSample


def smooth_blend(tau: float) -> tuple[float, float, float]:
    """Nonic blend s(τ) = 126τ⁵ - 420τ⁶ + 540τ⁷ - 315τ⁸ + 70τ⁹ on [0, 1] and its first two
    derivatives.

    Velocity, acceleration, jerk and snap are zero at both ends, so the snap is continuous
    too: the outer loop's flat-output reference carries (4/3)(L/g)·snap in its
    acceleration, which is the lean it asks for, and a snap that jumps would make that
    lean jump at both ends of a move.
    """
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    one = 1.0 - tau
    return (
        t2 * t2 * tau * (126.0 - 420.0 * tau + 540.0 * t2 - 315.0 * t2 * tau + 70.0 * t2 * t2),
        630.0 * (tau * one) ** 4,
        2520.0 * t2 * tau * one**3 * (1.0 - 2.0 * tau),
    )


def _vec3(v: Sequence[float] | np.ndarray) -> np.ndarray:
    arr = np.asarray(v, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"expected 3 finite coordinates, got {v!r}")
    return arr


class Hover:
    """Hold one position."""

    def __init__(self, pos_m: Sequence[float] | np.ndarray) -> None:
        self.pos_m = _vec3(pos_m)

    def sample(self, t_s: float) -> RefSample:
        return RefSample(self.pos_m.copy(), np.zeros(3), np.zeros(3))


class SmoothStep:
    """Smooth move from `start` to `end` beginning at `t0_s`, lasting `duration_s`.

    Nonic blend (`smooth_blend`): peak speed 2.4609·|Δ|/T, peak acceleration
    9.372·|Δ|/T², snap continuous.
    """

    def __init__(
        self,
        start_m: Sequence[float] | np.ndarray,
        end_m: Sequence[float] | np.ndarray,
        t0_s: float,
        duration_s: float,
    ) -> None:
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"duration_s must be positive, got {duration_s!r}")
        self.start_m = _vec3(start_m)
        self.end_m = _vec3(end_m)
        self.t0_s = float(t0_s)
        self.duration_s = float(duration_s)

    def sample(self, t_s: float) -> RefSample:
        s, ds, dds = smooth_blend((t_s - self.t0_s) / self.duration_s)
        delta = self.end_m - self.start_m
        T = self.duration_s
        return RefSample(self.start_m + s * delta, ds / T * delta, dds / (T * T) * delta)


class Circle:
    """Horizontal circle about `center_m`, counter-clockwise seen from above, from `t0_s`.

    Before t0 it holds the centre. During the spin-up (`spin_up_s`, default one period)
    the radius and the angular rate both grow from zero with `smooth_blend`, so position
    and its first four derivatives are continuous; afterwards it is the plain circle at
    angular rate 2π/period.
    """

    def __init__(
        self,
        center_m: Sequence[float] | np.ndarray,
        radius_m: float,
        period_s: float,
        t0_s: float,
        spin_up_s: float | None = None,
    ) -> None:
        if not (math.isfinite(radius_m) and radius_m > 0.0):
            raise ValueError(f"radius_m must be positive, got {radius_m!r}")
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be positive, got {period_s!r}")
        self.center_m = _vec3(center_m)
        self.radius_m = float(radius_m)
        self.period_s = float(period_s)
        self.t0_s = float(t0_s)
        self.spin_up_s = float(period_s if spin_up_s is None else spin_up_s)
        if not self.spin_up_s > 0.0:
            raise ValueError(f"spin_up_s must be positive, got {spin_up_s!r}")

    def sample(self, t_s: float) -> RefSample:
        omega = 2.0 * math.pi / self.period_s
        T = self.spin_up_s
        elapsed = t_s - self.t0_s
        if elapsed <= 0.0:
            return RefSample(self.center_m.copy(), np.zeros(3), np.zeros(3))
        tau = elapsed / T
        s, ds, dds = smooth_blend(tau)
        rho, d_rho, dd_rho = self.radius_m * s, self.radius_m * ds / T, self.radius_m * dds / T**2
        if tau < 1.0:
            # phase = ω ∫ s dt = ω T (21τ⁶ - 60τ⁷ + 67.5τ⁸ - 35τ⁹ + 7τ¹⁰)
            phase = (
                omega
                * T
                * tau**6
                * (21.0 - 60.0 * tau + 67.5 * tau**2 - 35.0 * tau**3 + 7.0 * tau**4)
            )
        else:
            phase = omega * (0.5 * T + (elapsed - T))
        d_phase, dd_phase = omega * s, omega * ds / T
        c, sn = math.cos(phase), math.sin(phase)
        radial = np.array([c, sn, 0.0])
        tangent = np.array([-sn, c, 0.0])
        pos = self.center_m + rho * radial
        vel = d_rho * radial + rho * d_phase * tangent
        acc_radial = dd_rho - rho * d_phase**2
        acc_tangent = 2.0 * d_rho * d_phase + rho * dd_phase
        acc = acc_radial * radial + acc_tangent * tangent
        return RefSample(pos, vel, acc)
