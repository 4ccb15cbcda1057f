"""Reference trajectories with bounded derivatives (Section 3.2 asks for smooth ones).

Each has `sample(t_s) -> RefSample` (position, velocity, acceleration in W).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from gcs.core.types import RefSample


def _blend(tau):
    t2 = tau * tau
    one = 1.0 - tau
    return (
        t2 * t2 * tau * (126.0 - 420.0 * tau + 540.0 * t2 - 315.0 * t2 * tau + 70.0 * t2 * t2),
        630.0 * (tau * one) ** 4,
        2520.0 * t2 * tau * one**3 * (1.0 - 2.0 * tau),
    )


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
    return _blend(tau)


def smooth_blends(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`smooth_blend` element-wise."""
    return _blend(np.clip(tau, 0.0, 1.0))


def _spin_up_phase(tau):
    # ω ∫ s dt over the spin-up, divided by ω T: 21τ⁶ - 60τ⁷ + 67.5τ⁸ - 35τ⁹ + 7τ¹⁰
    return tau**6 * (21.0 - 60.0 * tau + 67.5 * tau**2 - 35.0 * tau**3 + 7.0 * tau**4)


# positions, velocities and accelerations at N instants, each (N, 3)
Samples = tuple[np.ndarray, np.ndarray, np.ndarray]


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

    def still(self, t0_s: float, t1_s: float) -> bool:
        return True

    def samples(self, t_s: np.ndarray) -> Samples:
        n = len(t_s)
        return np.tile(self.pos_m, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))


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

    def still(self, t0_s: float, t1_s: float) -> bool:
        """Whether the reference holds one position over [t0_s, t1_s]."""
        return t1_s <= self.t0_s or t0_s >= self.t0_s + self.duration_s

    def samples(self, t_s: np.ndarray) -> Samples:
        s, ds, dds = smooth_blends((np.asarray(t_s) - self.t0_s) / self.duration_s)
        delta = self.end_m - self.start_m
        T = self.duration_s
        return (
            self.start_m + s[:, None] * delta,
            (ds / T)[:, None] * delta,
            (dds / (T * T))[:, None] * delta,
        )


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
        spin_up = tau < 1.0
        phase = omega * T * _spin_up_phase(tau) if spin_up else omega * (0.5 * T + (elapsed - T))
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

    def still(self, t0_s: float, t1_s: float) -> bool:
        return t1_s <= self.t0_s

    def samples(self, t_s: np.ndarray) -> Samples:
        omega = 2.0 * math.pi / self.period_s
        T = self.spin_up_s
        elapsed = np.maximum(np.asarray(t_s, dtype=float) - self.t0_s, 0.0)
        tau = elapsed / T
        if tau.min() >= 1.0:  # all on the plain circle
            s, ds, dds = 1.0, 0.0, 0.0
            phase = omega * (elapsed - 0.5 * T)
        else:
            s, ds, dds = smooth_blends(tau)
            spin = np.minimum(tau, 1.0)
            phase = np.where(
                tau < 1.0, omega * T * _spin_up_phase(spin), omega * (elapsed - 0.5 * T)
            )
        rho, d_rho, dd_rho = self.radius_m * s, self.radius_m * ds / T, self.radius_m * dds / T**2
        d_phase, dd_phase = omega * s, omega * ds / T
        c, sn = np.cos(phase), np.sin(phase)
        along = rho * d_phase  # tangential speed
        acc_radial = dd_rho - rho * d_phase**2
        acc_tangent = 2.0 * d_rho * d_phase + rho * dd_phase
        pos, vel, acc = np.zeros((len(c), 3)), np.zeros((len(c), 3)), np.zeros((len(c), 3))
        pos[:] = self.center_m
        pos[:, 0] += rho * c
        pos[:, 1] += rho * sn
        vel[:, 0] = d_rho * c - along * sn
        vel[:, 1] = d_rho * sn + along * c
        acc[:, 0] = acc_radial * c - acc_tangent * sn
        acc[:, 1] = acc_radial * sn + acc_tangent * c
        return pos, vel, acc


def _exponential_rule(panels: int = 12, points: int = 4, u_max: float = 14.0):
    """Nodes u and weights for ∫₀^∞ e^(-u) f(u) du: Gauss–Legendre on equal panels of
    [0, u_max] (e^-14 of the kernel is left out). Panels, unlike one Gauss–Laguerre rule
    over the half-line, keep the error local where a move's blend has a kink in its fifth
    derivative: with 97 samples F - λ·F̈ = x holds to 1 µm, on a circle and at the ends
    of a 1.5 s move alike."""
    x, w = np.polynomial.legendre.leggauss(points)
    half = 0.5 * u_max / panels
    centres = half * (2.0 * np.arange(panels) + 1.0)
    u = (centres[:, None] + half * x[None, :]).ravel()
    return u, np.tile(half * w, panels) * np.exp(-u)


_KERNEL_U, _KERNEL_W = _exponential_rule()


@dataclass(frozen=True)
class FlatTarget:
    """The flat output's reference F at one instant and its first four derivatives,
    each a (3,) array in W (m, m/s, m/s², m/s³, m/s⁴)."""

    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    jerk_m_s3: np.ndarray
    snap_m_s4: np.ndarray

    def axis(self, k: int) -> tuple[float, float, float, float, float]:
        """F and its four derivatives along axis k (0 = X, 1 = Y, 2 = Z) as floats."""
        return (
            float(self.pos_m[k]),
            float(self.vel_m_s[k]),
            float(self.acc_m_s2[k]),
            float(self.jerk_m_s3[k]),
            float(self.snap_m_s4[k]),
        )


def flat_target(reference: Previewable, t_s: float, lean_gain_s2: float) -> FlatTarget:
    """The reference F(t) of a flat output with F - λ·F̈ = x: the stable inversion of
    the reference x(t) over its known past and future.

    The outer loop's flat output obeys F̈ = b·(lean) and the vehicle sits at F - λ·F̈
    (λ = `lean_gain_s2`, (4/3)·L/g). 1/(1 - λs²) has the poles ±1/σ, σ = √λ: its only
    bounded solution is the two-sided convolution F = x * exp(-|τ|/σ)/(2σ), which needs
    the reference about 4σ (1 s) ahead. The same kernel gives Ḟ and F̈ from the
    reference's velocity and acceleration, and F - λ·F̈ = x gives the rest exactly:
    F⁽³⁾ = (Ḟ - ẋ)/λ, F⁽⁴⁾ = (F̈ - ẍ)/λ. With F tracked, the vehicle follows x without
    the lag and shrinkage of a truncated series x + λẍ + …: on a circle at rate Ω that
    series is 1 - λΩ² against the exact 1/(1 + λΩ²).
    """
    lam = float(lean_gain_s2)
    if not lam > 0.0:
        raise ValueError(f"lean_gain_s2 must be positive, got {lean_gain_s2!r}")
    sigma = math.sqrt(lam)
    reach = sigma * float(_KERNEL_U[-1])
    if reference.still(t_s - reach, t_s + reach):  # a hover: F is the reference
        pos = reference.samples(np.array([t_s]))[0][0]
        zero = np.zeros(3)
        return FlatTarget(pos, zero, zero.copy(), zero.copy(), zero.copy())
    offsets = sigma * _KERNEL_U
    times = np.concatenate(([t_s], t_s + offsets, t_s - offsets))
    pos, vel, acc = reference.samples(times)
    w = 0.5 * _KERNEL_W
    n = len(w)

    def smooth(values: np.ndarray) -> np.ndarray:
        return w @ values[1 : n + 1] + w @ values[n + 1 :]

    f, f_dot, f_ddot = smooth(pos), smooth(vel), smooth(acc)
    return FlatTarget(f, f_dot, f_ddot, (f_dot - vel[0]) / lam, (f_ddot - acc[0]) / lam)


class Previewable(Protocol):
    """A reference known over time, as a mission is: `samples` at any instants, and
    whether it holds still over an interval (then its flat reference is itself)."""

    def samples(self, t_s: np.ndarray) -> Samples: ...

    def still(self, t0_s: float, t1_s: float) -> bool: ...


@dataclass(frozen=True)
class Preview:
    """A reference sample's view of its reference's past and future (`RefSample.preview`).

    The station attaches one to every sample of a mission (known in advance); set-points
    and hand-made samples carry none, and the controllers then use the sample alone.
    """

    reference: Previewable
    t_s: float

    def flat_target(self, lean_gain_s2: float) -> FlatTarget:
        return flat_target(self.reference, self.t_s, lean_gain_s2)
