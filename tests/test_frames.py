"""Frame conventions of docs/conventions.md, "Frames", checked numerically with random rotations."""

import math

import numpy as np
import pytest

from gcs.core import frames as f

RNG = np.random.default_rng(1234)
FLIP = np.diag([1.0, -1.0, -1.0])


def random_quats(n):
    q = RNG.normal(size=(n, 4))
    return [f.quat_normalize(x) for x in q]


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_quaternion_matrix_round_trip_and_orthonormal():
    for q in random_quats(500):
        R = f.quat_to_matrix(q)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)
        assert np.allclose(f.matrix_to_quat(R), q, atol=1e-12)


def test_quat_mul_composes_rotations():
    for a, b in zip(random_quats(200), random_quats(200), strict=True):
        assert np.allclose(
            f.quat_to_matrix(f.quat_mul(a, b)), f.quat_to_matrix(a) @ f.quat_to_matrix(b)
        )


def test_euler_is_rz_ry_rx_and_round_trips():
    for _ in range(500):
        roll, yaw = RNG.uniform(-math.pi, math.pi, 2)
        pitch = RNG.uniform(-1.5, 1.5)
        q = f.euler_to_quat(roll, pitch, yaw)
        assert np.allclose(f.quat_to_matrix(q), rz(yaw) @ ry(pitch) @ rx(roll), atol=1e-12)
        assert np.allclose(f.quat_to_euler(q), (roll, pitch, yaw), atol=1e-9)


def test_positive_pitch_tilts_thrust_to_plus_x_positive_roll_to_minus_y():
    thrust_b = np.array([0.0, 0.0, 1.0])
    assert f.rotate(f.euler_to_quat(0.0, 0.2, 0.0), thrust_b)[0] > 0.1
    assert f.rotate(f.euler_to_quat(0.2, 0.0, 0.0), thrust_b)[1] < -0.1


def test_vicon_xyz_is_rx_ry_rz_and_round_trips():
    for _ in range(500):
        a, c = RNG.uniform(-math.pi, math.pi, 2)
        b = RNG.uniform(-1.5, 1.5)
        R = f.vicon_xyz_to_matrix(a, b, c)
        assert np.allclose(R, rx(a) @ ry(b) @ rz(c), atol=1e-12)
        assert np.allclose(f.vicon_xyz_to_matrix(*f.matrix_to_vicon_xyz(R)), R, atol=1e-12)


def test_ned_frd_conversions_are_conjugation_by_flip():
    for q in random_quats(500):
        R_wb = f.quat_to_matrix(q)
        q_ned = f.quat_w_to_ned(q)
        assert np.allclose(f.quat_to_matrix(q_ned), FLIP @ R_wb @ FLIP, atol=1e-12)
        assert np.allclose(f.quat_ned_to_w(q_ned), q)
        roll, pitch, yaw = f.quat_to_euler(q)
        assert (
            np.allclose(f.quat_to_euler(q_ned), f.euler_w_to_ned(roll, pitch, yaw), atol=1e-9)
            or abs(abs(pitch) - math.pi / 2) < 1e-3
        )
        v_b = RNG.normal(size=3)
        # A vector rotated in W then converted equals the converted vector rotated in NED.
        assert np.allclose(f.w_to_ned(R_wb @ v_b), f.quat_to_matrix(q_ned) @ f.w_to_ned(v_b))


def test_body_rates_convert_like_vectors():
    # omega_frd = FLIP omega_b: the rate of change of the NED attitude matches.
    for q in random_quats(50):
        w_b = RNG.normal(size=3)
        dt = 1e-6
        q2 = f.quat_mul(q, f.quat_from_axis_angle(w_b, np.linalg.norm(w_b) * dt))
        R1, R2 = (FLIP @ f.quat_to_matrix(x) @ FLIP for x in (q, q2))
        W = R1.T @ (R2 - R1) / dt
        omega_frd = np.array([W[2, 1], W[0, 2], W[1, 0]])
        assert np.allclose(omega_frd, f.w_to_ned(w_b), atol=1e-4)


def test_y_up_mapping():
    M = f.mocap_axes_matrix("y-up")
    assert np.allclose(M @ np.array([1.0, 2.0, 3.0]), [1.0, -3.0, 2.0])
    assert np.isclose(np.linalg.det(M), 1.0)
    with pytest.raises(ValueError, match="unknown mocap axes"):
        f.mocap_axes_matrix("x-up")


def test_normalize_rejects_zero_and_nan():
    with pytest.raises(ValueError):
        f.quat_normalize(np.zeros(4))
    with pytest.raises(ValueError):
        f.quat_normalize(np.array([np.nan, 0, 0, 1.0]))
