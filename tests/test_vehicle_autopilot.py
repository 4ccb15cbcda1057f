"""Onboard attitude loop: step specifications, frame signs, yaw hold, PX4 thrust semantics."""

import math

import numpy as np
import pytest

from gcs.core.frames import euler_to_quat, quat_to_euler
from vehicle_sim.params import SimParams
from vehicle_sim.vehicle import QuadPendulumSim

STEP_RAD = math.radians(10.0)


def attitude_step(axis: int, n_steps: int = 300):
    """Euler angles (roll, pitch, yaw) after a 10° step on one axis, from hover, full model."""
    sim = QuadPendulumSim()
    sim.reset(r_m=0.0, s_m=0.0)
    target = [0.0, 0.0, 0.0]
    target[axis] = STEP_RAD
    sim.set_attitude_target(euler_to_quat(*target), sim.params.hover_thrust_norm)
    angles = np.empty((n_steps, 3))
    for k in range(n_steps):
        sim.step()
        angles[k] = quat_to_euler(sim.truth().quat_wxyz)
    return sim, angles


@pytest.mark.parametrize(("axis", "name"), [(0, "roll"), (1, "pitch")])
def test_10_degree_step_rises_to_90_percent_within_80_ms_with_under_10_percent_overshoot(
    axis, name
):
    sim, angles = attitude_step(axis)
    y = angles[:, axis] / STEP_RAD
    t_90_s = (np.argmax(y >= 0.9) + 1) * sim.params.dt_s
    assert y.max() >= 0.9, name
    assert t_90_s < 0.080, (name, t_90_s)
    assert y.max() - 1.0 < 0.10, (name, y.max())
    assert abs(y[-1] - 1.0) < 0.02  # settled after 0.3 s
    other = 1 - axis
    assert np.max(np.abs(angles[:, other])) < math.radians(0.5)  # no cross-coupling
    assert np.max(np.abs(angles[:, 2])) < math.radians(1.0)  # yaw held


def test_positive_pitch_accelerates_towards_plus_x_and_positive_roll_towards_minus_y():
    sim, _ = attitude_step(1)
    v = sim.truth().vel_m_s
    assert v[0] > 0.3 and abs(v[1]) < 0.01 * v[0]
    sim, _ = attitude_step(0)
    v = sim.truth().vel_m_s
    assert v[1] < -0.3 and abs(v[0]) < 0.01 * abs(v[1])


def test_yaw_set_point_is_tracked_and_world_tilt_follows_the_yawed_body():
    sim = QuadPendulumSim()
    sim.reset(r_m=0.0, s_m=0.0)
    sim.hold_pendulum(True)
    sim.set_attitude_target(euler_to_quat(0.0, 0.0, math.radians(30.0)), 0.6)
    sim.step(3000)
    roll, pitch, yaw = quat_to_euler(sim.truth().quat_wxyz)
    assert abs(roll) < 1e-6 and abs(pitch) < 1e-6
    assert yaw == pytest.approx(math.radians(30.0), abs=math.radians(0.2))
    # at yaw 90°, a positive pitch set-point tilts the thrust towards +Y of the world
    sim.reset(r_m=0.0, s_m=0.0, yaw_rad=math.pi / 2)
    sim.hold_pendulum(True)
    sim.set_attitude_target(euler_to_quat(0.0, math.radians(10.0), math.pi / 2), 0.6)
    sim.step(300)
    v = sim.truth().vel_m_s
    assert v[1] > 0.2 and abs(v[0]) < 0.05 * v[1]


def test_thrust_is_normalised_collective_without_tilt_compensation():
    p = SimParams()
    sim = QuadPendulumSim(p)
    sim.reset(r_m=0.0, s_m=0.0)
    sim.hold_pendulum(True)
    tilt = math.radians(20.0)
    sim.set_attitude_target(euler_to_quat(tilt, 0.0, 0.0), 0.5)
    sim.step(500)
    truth = sim.truth()
    assert truth.thrust_N == pytest.approx(0.5 * p.max_thrust_N, rel=1e-3)
    # vertical acceleration: T cos(tilt)/m_total - g, the same thrust as level
    expected = 0.5 * p.max_thrust_N * math.cos(tilt) / p.total_mass_kg - p.g_m_s2
    assert truth.acc_m_s2[2] == pytest.approx(expected, abs=0.05)
    # hover thrust holds a level vehicle still
    sim.reset(r_m=0.0, s_m=0.0)
    sim.hold_pendulum(True)
    sim.set_attitude_target(np.array([1.0, 0.0, 0.0, 0.0]), p.hover_thrust_norm)
    sim.step(2000)
    assert np.allclose(sim.truth().pos_m, [0.0, 0.0, 0.8], atol=1e-9)


@pytest.mark.parametrize("feed_forward", [True, False])
def test_body_rate_feed_forward_turns_the_vehicle(feed_forward):
    sim = QuadPendulumSim()
    sim.reset(r_m=0.0, s_m=0.0)
    sim.hold_pendulum(True)
    rates = (0.0, 0.0, 1.0) if feed_forward else None
    sim.set_attitude_target(sim.truth().quat_wxyz, 0.6, body_rates_rad_s=rates)
    sim.step(100)
    yaw_rate = sim.truth().omega_b_rad_s[2]
    if feed_forward:
        assert yaw_rate > 0.3
    else:
        assert abs(yaw_rate) < 1e-9
