"""The pendulum against the paper's own equations and textbook physics.

- Eq. 4 and 5 (solved together for r̈, s̈) with the reaction off and the height held;
- the steady-state sign behind Eq. 20/21 (ẍ = +g r / ζ holds the pendulum still);
- the hanging small-oscillation period 2π·sqrt(4L/3g) of a uniform rod.
"""

import math

import numpy as np
import pytest

from gcs.core.frames import quat_normalize
from vehicle_sim.dynamics import E_CMD, E_FV, NE, NX, derivative, pack_params
from vehicle_sim.params import SimParams
from vehicle_sim.vehicle import QuadPendulumSim

P_NO_REACTION = SimParams(reaction_enabled=False)


def eq4(r, s, rd, sd, xdd, zdd, sdd, L, g):
    """Eq. 4, transcribed as printed."""
    zeta = math.sqrt(L**2 - r**2 - s**2)
    return (
        -0.75 * (zeta**2 / (L**2 - s**2)) * xdd
        + 3 * r * zeta * (g + zdd) / (4 * (L**2 - s**2))
        + (
            r**3 * (sd**2 + s * sdd)
            - 2 * r**2 * s * rd * sd
            + r * (-(L**2) * s * sdd + s**3 * sdd + s**2 * rd**2 - L**2 * rd**2 - L**2 * sd**2)
        )
        / ((L**2 - s**2) * zeta**2)
    )


def eq5(r, s, rd, sd, ydd, zdd, rdd, L, g):
    """Eq. 5, transcribed as printed."""
    zeta = math.sqrt(L**2 - r**2 - s**2)
    return (
        -0.75 * (zeta**2 / (L**2 - r**2)) * ydd
        + 3 * s * zeta * (g + zdd) / (4 * (L**2 - r**2))
        + (
            s**3 * (rd**2 + r * rdd)
            - 2 * s**2 * r * sd * rd
            + s * (-(L**2) * r * rdd + r**3 * rdd + r**2 * sd**2 - L**2 * sd**2 - L**2 * rd**2)
        )
        / ((L**2 - r**2) * zeta**2)
    )


def eq45_solved(r, s, rd, sd, xdd, ydd, zdd, L, g):
    """Eq. 4 is affine in s̈ and Eq. 5 in r̈: solve the 2x2 system."""
    a0 = eq4(r, s, rd, sd, xdd, zdd, 0.0, L, g)
    a1 = eq4(r, s, rd, sd, xdd, zdd, 1.0, L, g) - a0
    b0 = eq5(r, s, rd, sd, ydd, zdd, 0.0, L, g)
    b1 = eq5(r, s, rd, sd, ydd, zdd, 1.0, L, g) - b0
    rdd = (a0 + a1 * b0) / (1.0 - a1 * b1)
    return rdd, b0 + b1 * rdd


MAX_TILT_RAD = math.radians(40.0)


def random_pendulum_state(rng, max_tilt_rad=MAX_TILT_RAD, max_rate_rad_s=3.0):
    tilt = max_tilt_rad * math.sqrt(rng.uniform())
    az = rng.uniform(-math.pi, math.pi)
    n = np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)])
    w = rng.uniform(-max_rate_rad_s, max_rate_rad_s, 3)
    return n, w - (w @ n) * n


def sim_pendulum_accel(params, n, w, q, pivot_acc):
    """r̈, s̈ from the kernel: vehicle not rotating, rotors stopped, forced to pivot_acc."""
    P = pack_params(params)
    x = np.zeros(NX)
    x[6:10] = q
    x[13:16] = n
    x[16:19] = w
    E = np.zeros(NE)
    m = params.vehicle.mass_kg
    E[E_FV : E_FV + 3] = m * (np.asarray(pivot_acc) + np.array([0.0, 0.0, params.g_m_s2]))
    E[E_CMD : E_CMD + 4] = 0.0
    xd = np.zeros(NX)
    f = np.zeros(3)
    derivative(x, P, E, False, False, xd, f)
    np.testing.assert_allclose(xd[3:6], pivot_acc, rtol=0, atol=1e-12)
    n_ddot = np.cross(xd[16:19], n) + np.cross(w, xd[13:16])
    L = params.pendulum.com_length_m
    return L * n_ddot[0], L * n_ddot[1]


@pytest.mark.parametrize("vertical", ["height held (z'' = 0)", "random z''"])
def test_pendulum_matches_eq4_eq5_at_1000_random_states(vertical):
    rng = np.random.default_rng(4 if vertical.startswith("height") else 5)
    p = P_NO_REACTION
    L, g = p.pendulum.com_length_m, p.g_m_s2
    worst = 0.0
    for _ in range(1000):
        n, w = random_pendulum_state(rng)
        q = quat_normalize(rng.normal(size=4))
        xdd, ydd = rng.uniform(-15.0, 15.0, 2)
        zdd = 0.0 if vertical.startswith("height") else rng.uniform(-5.0, 5.0)
        r, s = L * n[0], L * n[1]
        rd, sd = (L * np.cross(w, n))[:2]
        want = np.array(eq45_solved(r, s, rd, sd, xdd, ydd, zdd, L, g))
        got = np.array(sim_pendulum_accel(p, n, w, q, [xdd, ydd, zdd]))
        worst = max(worst, float(np.linalg.norm(got - want) / np.linalg.norm(want)))
    assert worst < 1e-9, worst


def test_steady_state_sign_of_the_outer_loop_gain():
    """With s = 0 and the pendulum at rest, ẍ = +g r / ζ keeps r̈ = 0 (so b_x = +g/ζ in
    this frame, not the -g/ζ printed in Eq. 21); the opposite acceleration tips it over."""
    p = P_NO_REACTION
    L, g = p.pendulum.com_length_m, p.g_m_s2
    for r in (0.03, -0.05, 0.1):
        zeta = math.sqrt(L * L - r * r)
        n = np.array([r, 0.0, zeta]) / L
        hold = sim_pendulum_accel(p, n, np.zeros(3), np.array([1.0, 0, 0, 0]), [g * r / zeta, 0, 0])
        assert abs(hold[0]) < 1e-12 and abs(hold[1]) < 1e-12
        tip = sim_pendulum_accel(p, n, np.zeros(3), np.array([1.0, 0, 0, 0]), [-g * r / zeta, 0, 0])
        assert np.sign(tip[0]) == np.sign(r) and abs(tip[0]) > 1.0 * abs(r)


def test_hanging_small_oscillation_period_of_a_uniform_rod():
    p = SimParams()
    L, g = p.pendulum.com_length_m, p.g_m_s2
    sim = QuadPendulumSim(p)
    sim.reset(pos_m=(0.0, 0.0, 0.0), r_m=0.0, s_m=0.0, landed=True)  # pivot fixed
    sim.set_armed(False)
    eps = 0.01
    x = sim.state_vector()
    x[13:16] = [math.sin(eps), 0.0, -math.cos(eps)]  # hanging below the pivot
    sim.set_state_vector(x)
    n_steps = 20_000
    nx = np.empty(n_steps)
    for k in range(n_steps):
        sim.step()
        nx[k] = sim.state_vector()[13]
    assert sim.truth().landed
    t = (np.arange(n_steps) + 1) * p.dt_s
    down = np.nonzero((nx[:-1] > 0) & (nx[1:] <= 0))[0]
    crossings = t[down] + (t[down + 1] - t[down]) * nx[down] / (nx[down] - nx[down + 1])
    periods = np.diff(crossings)
    assert len(periods) >= 10
    expected = 2 * math.pi * math.sqrt(4 * L / (3 * g))
    assert np.mean(periods) == pytest.approx(expected, rel=0.005)
    assert np.max(np.abs(periods / expected - 1.0)) < 0.005
