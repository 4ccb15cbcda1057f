"""Conservation laws of the coupled vehicle-pendulum system (rotors off, no drag).

- free fall, 10 s: total energy constant to 1e-6 of the internal kinetic energy (the part
  the integrator can get wrong; relative to the total energy the error is smaller still);
- zero gravity: linear and angular momentum constant; an impulse J changes the linear
  momentum by exactly J and a constant force F by F·t.
"""

import math

import numpy as np
import pytest

from gcs.core.frames import quat_to_matrix
from vehicle_sim.params import SimParams
from vehicle_sim.vehicle import QuadPendulumSim, pendulum_frame_matrix


def bodies(sim: QuadPendulumSim):
    """(m, v, p, J_W ω, m_p, c, ċ, I_p w) of the vehicle and the pendulum."""
    p = sim.params
    x = sim.state_vector()
    R = quat_to_matrix(x[6:10])
    om_b = x[10:13]
    d = np.array([0.0, 0.0, p.vehicle.pivot_offset_m])
    L = p.pendulum.com_length_m
    n, w = x[13:16], x[16:19]
    pos, vel = x[0:3], x[3:6]
    c = pos + R @ d + L * n
    c_dot = vel + R @ np.cross(om_b, d) + L * np.cross(w, n)
    J = np.diag([p.vehicle.Jxx_kg_m2, p.vehicle.Jyy_kg_m2, p.vehicle.Jzz_kg_m2])
    return {
        "m": p.vehicle.mass_kg,
        "pos": pos,
        "vel": vel,
        "spin_W": R @ (J @ om_b),
        "spin_energy": 0.5 * om_b @ J @ om_b,
        "mp": p.pendulum.mass_kg,
        "c": c,
        "c_dot": c_dot,
        "Ip": p.pendulum.inertia_com_kg_m2,
        "w": w,
    }


def energies(sim):
    b = bodies(sim)
    g = sim.params.g_m_s2
    kinetic = (
        0.5 * b["m"] * b["vel"] @ b["vel"]
        + b["spin_energy"]
        + 0.5 * b["mp"] * b["c_dot"] @ b["c_dot"]
        + 0.5 * b["Ip"] * b["w"] @ b["w"]
    )
    potential = g * (b["m"] * b["pos"][2] + b["mp"] * b["c"][2])
    mass = b["m"] + b["mp"]
    v_cm = (b["m"] * b["vel"] + b["mp"] * b["c_dot"]) / mass
    internal = kinetic - 0.5 * mass * v_cm @ v_cm
    return kinetic + potential, internal


def momenta(sim):
    b = bodies(sim)
    linear = b["m"] * b["vel"] + b["mp"] * b["c_dot"]
    angular = (
        b["m"] * np.cross(b["pos"], b["vel"])
        + b["spin_W"]
        + b["mp"] * np.cross(b["c"], b["c_dot"])
        + b["Ip"] * b["w"]
    )
    return linear, angular


def tumbling_sim(params: SimParams) -> QuadPendulumSim:
    """Rotors stopped, vehicle tumbling, pendulum swinging hard at 30° from Z_B."""
    sim = QuadPendulumSim(params)
    sim.reset(pos_m=(0.3, -0.2, 1.0), r_m=0.0, s_m=0.0, vel_m_s=(1.0, -0.5, 2.0))
    sim.set_armed(False)
    x = sim.state_vector()
    x[10:13] = [2.0, -1.0, 3.0]
    tilt = math.radians(30.0)
    n = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
    x[13:16] = n
    w = np.array([0.5, 3.0, -1.0])
    x[16:19] = w - (w @ n) * n
    x[19:23] = 0.0
    sim.set_state_vector(x)
    return sim


def test_energy_is_conserved_in_free_fall_for_10_s():
    sim = tumbling_sim(SimParams(ground_enabled=False))
    e0, internal0 = energies(sim)
    worst = 0.0
    for _ in range(100):
        sim.step(100)
        e, internal = energies(sim)
        worst = max(worst, abs(e - e0))
    assert sim.t_s == 10.0
    assert internal0 > 0.03  # a real test: lots of relative motion
    assert worst <= 1e-6 * internal0, worst / internal0
    assert abs(internal - internal0) <= 1e-6 * internal0


def test_momentum_is_conserved_in_zero_gravity():
    sim = tumbling_sim(SimParams(g_m_s2=0.0, ground_enabled=False))
    p0, h0 = momenta(sim)
    worst_p = worst_h = 0.0
    for _ in range(50):
        sim.step(100)
        p, h = momenta(sim)
        worst_p = max(worst_p, float(np.linalg.norm(p - p0)))
        worst_h = max(worst_h, float(np.linalg.norm(h - h0)))
    assert worst_p <= 1e-9 * np.linalg.norm(p0)
    assert worst_h <= 1e-9 * np.linalg.norm(h0)


def test_impulse_and_wind_change_momentum_by_exactly_their_integral():
    sim = tumbling_sim(SimParams(g_m_s2=0.0, ground_enabled=False))
    p0, _ = momenta(sim)
    J = np.array([0.01, -0.004, 0.002])
    sim.apply_impulse(J, duration_s=0.0125, target="pendulum", point_b=(0.0, 0.02, 0.39))
    sim.step(5)
    assert np.allclose(sim.truth().disturbance_force_N, J / 0.0125)
    sim.step(95)
    assert np.all(sim.truth().disturbance_force_N == 0.0)
    p1, _ = momenta(sim)
    np.testing.assert_allclose(p1 - p0, J, rtol=0, atol=1e-8 * np.linalg.norm(J))

    wind = np.array([0.2, 0.1, -0.3])
    sim.set_wind(wind)
    sim.apply_impulse(-J, duration_s=0.02, target="vehicle", point_b=(0.1, 0.0, 0.0))
    sim.step(1000)
    p2, _ = momenta(sim)
    np.testing.assert_allclose(p2 - p1, wind * 1.0 - J, rtol=0, atol=1e-8 * np.linalg.norm(J))


def application_point(sim, target, point):
    b = bodies(sim)
    x = sim.state_vector()
    if target == "vehicle":
        return b["pos"] + quat_to_matrix(x[6:10]) @ np.asarray(point)
    return b["c"] + pendulum_frame_matrix(x[13:16]) @ np.asarray(point)


@pytest.mark.parametrize(
    ("target", "point"), [("vehicle", (0.12, -0.05, 0.02)), ("pendulum", (0.0, 0.0, 0.39))]
)
def test_off_centre_impulse_changes_angular_momentum_by_its_moment(target, point):
    sim = tumbling_sim(SimParams(g_m_s2=0.0, ground_enabled=False))
    _, h0 = momenta(sim)
    J = np.array([0.004, 0.01, -0.003])
    duration_s = 0.02
    force = J / duration_s
    expected = np.zeros(3)
    for _ in range(round(duration_s / sim.params.dt_s)):
        before = application_point(sim, target, point)
        sim.apply_impulse(force * sim.params.dt_s, sim.params.dt_s, target, point)
        sim.step()
        after = application_point(sim, target, point)
        expected += np.cross(0.5 * (before + after), force) * sim.params.dt_s
    _, h1 = momenta(sim)
    assert np.linalg.norm(expected) > 1e-4
    # (on the rod's axis: an off-axis point would also push about the axis, where the rod
    # has no inertia, and that part of the moment is dropped by the model)
    np.testing.assert_allclose(h1 - h0, expected, rtol=0, atol=1e-5 * np.linalg.norm(expected))
