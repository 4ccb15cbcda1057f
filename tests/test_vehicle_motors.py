"""Eq. 11 mixer, its inverse and saturation; hover from the inverse mixer."""

import math

import numpy as np
import pytest

from vehicle_sim.dynamics import E_CMD, NE, NX, derivative, pack_params
from vehicle_sim.motors import inverse_mix, mix, mixer_matrix
from vehicle_sim.params import SimParams
from vehicle_sim.vehicle import initial_state

P = SimParams()
V = P.vehicle
ARGS = (V.arm_m, V.kf_N_per_rpm2, V.km_Nm_per_rpm2)


def test_mixer_is_eq11_motor_layout():
    # motor 1 on +X_B, 2 on +Y_B, 3 on -X_B, 4 on -Y_B
    base = np.full(4, 4000.0)
    for motor, sign_roll, sign_pitch in ((0, 0, -1), (1, +1, 0), (2, 0, +1), (3, -1, 0)):
        faster = base.copy()
        faster[motor] += 100.0
        torque, _ = mix(faster, *ARGS)
        assert np.sign(torque[0]) == sign_roll and np.sign(torque[1]) == sign_pitch
    torque, thrust = mix(base, *ARGS)
    assert thrust == pytest.approx(4 * V.kf_N_per_rpm2 * 4000.0**2)
    np.testing.assert_allclose(torque, 0.0, atol=1e-15)
    u = np.random.default_rng(0).uniform(1e6, 3e7, 4)
    torque, thrust = mix(np.sqrt(u), *ARGS)
    np.testing.assert_allclose(np.r_[torque, thrust], mixer_matrix(*ARGS) @ u, rtol=1e-12)


def test_inverse_mixer_round_trips():
    rng = np.random.default_rng(1)
    M = mixer_matrix(*ARGS)
    for _ in range(500):
        rpm = rng.uniform(1500.0, 6000.0, 4)
        torque, thrust = mix(rpm, *ARGS)
        back = inverse_mix(torque, thrust, *ARGS, 0.0, P.max_rpm)
        np.testing.assert_allclose(back, rpm, rtol=1e-9)
        np.testing.assert_allclose(back**2, np.linalg.solve(M, np.r_[torque, thrust]), rtol=1e-9)


def test_saturation_keeps_roll_pitch_authority_over_thrust_and_yaw():
    n_max = P.max_rpm
    # full thrust plus a roll demand: the collective gives way, the roll torque does not
    want_roll = 0.1
    rpm = inverse_mix([want_roll, 0.0, 0.02], P.max_thrust_N, *ARGS, 0.0, n_max)
    torque, thrust = mix(rpm, *ARGS)
    assert np.all(rpm <= n_max + 1e-9)
    assert torque[0] == pytest.approx(want_roll, rel=1e-9)
    assert thrust < P.max_thrust_N
    assert abs(torque[2]) < 0.02  # yaw yields first
    # an impossible pitch demand is scaled down but keeps its sign; speeds stay in range
    rpm = inverse_mix([0.0, -5.0, 0.0], 0.5 * P.max_thrust_N, *ARGS, 0.0, n_max)
    torque, _ = mix(rpm, *ARGS)
    assert torque[1] < 0.0 and np.all((rpm >= 0.0) & (rpm <= n_max + 1e-9))


def test_hover_speeds_from_the_inverse_mixer_give_zero_acceleration():
    weight_N = P.total_mass_kg * P.g_m_s2
    rpm = inverse_mix([0.0, 0.0, 0.0], weight_N, *ARGS, 0.0, P.max_rpm)
    assert np.allclose(rpm, rpm[0]) and rpm[0] == pytest.approx(
        math.sqrt(weight_N / (4 * V.kf_N_per_rpm2))
    )
    x = initial_state(P, r_m=0.0, s_m=0.0)
    x[19:23] = rpm
    E = np.zeros(NE)
    E[E_CMD : E_CMD + 4] = rpm
    xd = np.zeros(NX)
    f = np.zeros(3)
    derivative(x, pack_params(P), E, False, False, xd, f)
    np.testing.assert_allclose(xd[3:6], 0.0, atol=1e-12)  # vehicle
    np.testing.assert_allclose(xd[10:13], 0.0, atol=1e-12)  # attitude
    np.testing.assert_allclose(xd[16:19], 0.0, atol=1e-12)  # pendulum
    np.testing.assert_allclose(xd[19:23], 0.0, atol=1e-12)  # rotors
    np.testing.assert_allclose(f, [0.0, 0.0, P.pendulum.mass_kg * P.g_m_s2], rtol=1e-12)


def test_motor_lag_is_first_order_with_the_stated_time_constant():
    x = initial_state(P, r_m=0.0, s_m=0.0)
    E = np.zeros(NE)
    E[E_CMD : E_CMD + 4] = x[19:23] + 1000.0
    xd = np.zeros(NX)
    derivative(x, pack_params(P), E, False, False, xd, np.zeros(3))
    np.testing.assert_allclose(xd[19:23], 1000.0 / V.motor_tau_s)


def test_speed_limit_matches_the_papers_13_1_m_s2():
    tilt = math.acos(P.total_mass_kg * P.g_m_s2 / P.max_thrust_N)
    assert P.g_m_s2 * math.tan(tilt) == pytest.approx(13.1, rel=1e-9)
    assert P.max_rpm == pytest.approx(6251.2, abs=0.1)
