"""The pendulum's reaction force and torque act on the vehicle (Assumption 3 not made)."""

import math

import numpy as np
import pytest

from gcs.core.frames import quat_to_euler
from vehicle_sim.params import SimParams
from vehicle_sim.vehicle import QuadPendulumSim


def fall_forward(reaction: bool, n_steps: int = 300):
    """Hover with a level attitude set-point while the pendulum falls from r = +5 cm."""
    p = SimParams(reaction_enabled=reaction)
    sim = QuadPendulumSim(p)
    sim.reset(r_m=0.05, s_m=0.0)
    com_x0 = sim.truth().pendulum_com_m[0]
    pitch = np.empty(n_steps)
    for k in range(n_steps):
        sim.step()
        pitch[k] = quat_to_euler(sim.truth().quat_wxyz)[1]
    return p, sim.truth(), com_x0, pitch


def test_falling_pendulum_pushes_the_vehicle_back_as_momentum_predicts():
    p, truth, com_x0, pitch = fall_forward(reaction=True)
    assert truth.r_m > 0.09  # it fell forward (+X)
    # the joint pulls the pendulum forward, so it pushes the vehicle backwards (-X) ...
    m, mp = p.vehicle.mass_kg, p.pendulum.mass_kg
    predicted_x = -mp * (truth.pendulum_com_m[0] - com_x0) / (m + mp)
    assert truth.pos_m[0] < 0.0
    assert truth.pos_m[0] == pytest.approx(predicted_x, rel=0.2)
    # ... at the pivot, 7 cm above the centre of mass: the torque pitches it nose-up
    assert pitch.min() < -math.radians(0.005)
    assert pitch.max() < math.radians(0.001)


def test_without_the_reaction_the_vehicle_does_not_notice():
    _, truth, _, pitch = fall_forward(reaction=False)
    assert truth.r_m > 0.09
    np.testing.assert_allclose(truth.pos_m[:2], 0.0, atol=1e-12)  # (nor its weight: z drifts up)
    assert np.all(np.abs(pitch) < 1e-12)


def test_pendulum_weight_loads_the_vehicle():
    """Hover thrust of the vehicle alone lets the vehicle + pendulum sink."""
    p = SimParams()
    sim = QuadPendulumSim(p)
    sim.reset(r_m=0.0, s_m=0.0)
    sim.hold_pendulum(True)
    sim.set_attitude_target(np.array([1.0, 0, 0, 0]), p.vehicle.mass_kg * p.g_m_s2 / p.max_thrust_N)
    sim.step(1000)
    truth = sim.truth()
    expected_acc = -p.pendulum.mass_kg * p.g_m_s2 / p.total_mass_kg
    assert truth.acc_m_s2[2] == pytest.approx(expected_acc, rel=1e-3)
