"""Ground contact (rest, take-off, landing), the pendulum stand, the fall flag, robustness."""

import math

import numpy as np

from gcs.core.frames import euler_to_quat, quat_to_euler, tilt_rad
from vehicle_sim.params import SimParams
from vehicle_sim.vehicle import QuadPendulumSim


def test_rests_on_the_ground_then_takes_off_with_the_pendulum_held_and_lands():
    p = SimParams()
    sim = QuadPendulumSim(p)
    sim.reset(pos_m=(1.0, -2.0, 0.5), landed=True)
    sim.hold_pendulum(True)
    truth = sim.truth()
    assert truth.landed and truth.pos_m[2] == 0.0 and truth.r_m == 0.0
    # idle on the ground with low thrust: nothing moves
    sim.set_attitude_target(euler_to_quat(0.0, 0.0, 0.0), 0.3)
    sim.step(2000)
    truth = sim.truth()
    assert truth.landed
    np.testing.assert_array_equal(truth.pos_m, [1.0, -2.0, 0.0])
    # climb on the stand: the pendulum stays upright in W
    sim.set_attitude_target(euler_to_quat(0.0, 0.0, 0.0), 0.7)
    for _ in range(5000):
        sim.step(10)
        truth = sim.truth()
        assert truth.r_m == 0.0 and truth.s_m == 0.0
        if truth.pos_m[2] >= 0.3:
            break
    assert not truth.landed and truth.pos_m[2] >= 0.3 and truth.vel_m_s[2] > 0.0
    # the caller releases the stand at 0.3 m: the pendulum starts upright and at rest
    sim.hold_pendulum(False)
    assert sim.truth().r_dot_m_s == 0.0
    # descend and touch down: at rest, level, heading kept, nothing non-finite
    sim.set_attitude_target(euler_to_quat(0.0, 0.0, 0.0), 0.5)
    for _ in range(5000):
        sim.step(10)
        if sim.truth().landed:
            break
    truth = sim.truth()
    assert truth.landed and truth.pos_m[2] == 0.0
    np.testing.assert_array_equal(truth.vel_m_s, 0.0)
    np.testing.assert_array_equal(truth.omega_b_rad_s, 0.0)
    assert tilt_rad(truth.quat_wxyz) < 1e-12
    sim.step(3000)
    assert np.all(np.isfinite(sim.state_vector()))


def test_hard_tilted_impact_comes_to_rest_level_at_its_heading():
    sim = QuadPendulumSim()
    sim.reset(pos_m=(0.0, 0.0, 2.0), yaw_rad=0.7)
    sim.set_armed(False)
    x = sim.state_vector()
    x[6:10] = euler_to_quat(0.4, -0.3, 0.7)
    x[3:6] = [3.0, -1.0, -2.0]
    sim.set_state_vector(x)
    sim.step(3000)
    truth = sim.truth()
    assert truth.landed and truth.pos_m[2] == 0.0
    assert tilt_rad(truth.quat_wxyz) < 1e-12
    assert abs(quat_to_euler(truth.quat_wxyz)[2] - 0.7) < 0.3
    assert np.all(np.isfinite(sim.state_vector()))


def test_fallen_flag_is_sticky_and_the_run_stays_finite():
    sim = QuadPendulumSim()
    sim.reset(r_m=0.15, s_m=0.05)
    assert not sim.truth().fallen
    tilt = []
    for _ in range(3000):
        sim.step(10)
        truth = sim.truth()
        tilt.append(math.degrees(math.acos(truth.zeta_m / sim.params.pendulum.com_length_m)))
        assert np.all(np.isfinite(sim.state_vector()))
    assert sim.truth().fallen
    first_fall = next(i for i, a in enumerate(tilt) if a > 45.0)
    assert any(a < 45.0 for a in tilt[first_fall:])  # it swings back up through 45° ...
    assert sim.truth().fallen  # ... and stays counted as fallen
    assert np.isfinite(sim.truth().pos_m).all()


def test_knock_from_the_scenarios_is_reported_while_it_acts():
    sim = QuadPendulumSim()
    sim.step(100)
    sim.apply_impulse([0.01, 0.0, 0.0])  # 1 N for 10 ms at the centre of mass
    for k in range(12):
        force = sim.truth().disturbance_force_N
        if k < 10:
            np.testing.assert_allclose(force, [1.0, 0.0, 0.0])
        else:
            np.testing.assert_array_equal(force, 0.0)
        sim.step()
    np.testing.assert_array_equal(sim.truth().disturbance_vehicle_force_N, 0.0)
