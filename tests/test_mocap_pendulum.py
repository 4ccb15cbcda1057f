"""From two tracked bodies to the vehicle pose, the pivot and the pendulum's (r, s)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.core import frames
from motion_capture.pendulum import MocapConfig, observe
from motion_capture.vicon_udp import ViconFrame, decode, encode, object_from_pose

RNG = np.random.default_rng(2024)
TOL_M = 1e-4  # the 0.1 mm


def quat_z_to(u: np.ndarray, spin_rad: float = 0.0) -> np.ndarray:
    """A rotation whose Z axis is the unit vector u (then spun by spin_rad about u)."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, u)
    n = np.linalg.norm(axis)
    base = (
        np.array([1.0, 0.0, 0.0, 0.0])
        if n < 1e-12
        else frames.quat_from_axis_angle(axis / n, math.atan2(n, float(z @ u)))
    )
    return frames.quat_normalize(frames.quat_mul(base, frames.quat_from_axis_angle(z, spin_rad)))


def random_scene(cfg: MocapConfig):
    """Vehicle at a random attitude (up to 60 degrees of tilt, any yaw), pendulum anywhere
    in the upper hemisphere; returns the true geometry and the datagram Tracker would send."""
    roll, pitch = RNG.uniform(-1.0, 1.0, size=2)
    q_b = frames.euler_to_quat(roll, pitch, RNG.uniform(-math.pi, math.pi))
    pos = RNG.uniform([-2, -2, 0.2], [2, 2, 2.5])
    pivot = pos + frames.rotate(q_b, np.asarray(cfg.pivot_offset_b_m))
    polar, azimuth = RNG.uniform(0, 1.2), RNG.uniform(-math.pi, math.pi)
    u = np.array(
        [math.sin(polar) * math.cos(azimuth), math.sin(polar) * math.sin(azimuth), math.cos(polar)]
    )
    com = pivot + cfg.com_length_m * u
    q_p = quat_z_to(u, RNG.uniform(-math.pi, math.pi))
    return pos, q_b, pivot, com, q_p


def to_y_up(pos_w: np.ndarray, q_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    M = frames.mocap_axes_matrix("y-up")
    return M.T @ pos_w, frames.matrix_to_quat(M.T @ frames.quat_to_matrix(q_w) @ M)


@pytest.mark.parametrize("method", ["com", "axis"])
@pytest.mark.parametrize("axes", ["z-up", "y-up"])
def test_r_s_from_a_datagram_matches_the_geometry(method, axes):
    cfg = MocapConfig(pendulum_method=method, axes=axes)
    worst = 0.0
    for k in range(300):
        pos, q_b, pivot, com, q_p = random_scene(cfg)
        poses = {"quad": (pos, q_b), "pendulum": (com, q_p)}
        if axes == "y-up":
            poses = {n: to_y_up(*pq) for n, pq in poses.items()}
        objects = {n: object_from_pose(n, *pq) for n, pq in poses.items()}
        obs = observe(decode(encode(ViconFrame(k, objects))).objects, cfg)
        assert obs is not None and obs.pendulum_seen and obs.vehicle_seen
        assert obs.pos_m == pytest.approx(pos, abs=1e-9)
        assert abs(float(obs.quat_wxyz @ q_b)) == pytest.approx(1.0, abs=1e-9)
        assert obs.pivot_m == pytest.approx(pivot, abs=1e-9)
        worst = max(worst, abs(obs.r_m - (com - pivot)[0]), abs(obs.s_m - (com - pivot)[1]))
    assert worst < TOL_M


@pytest.mark.parametrize("axes", ["z-up", "y-up"])
def test_any_pivot_offset_is_rotated_with_the_body_and_the_quaternion_is_unit(axes):
    for _ in range(200):
        offset = tuple(RNG.uniform(-0.2, 0.2, size=3))
        cfg = MocapConfig(pivot_offset_b_m=offset, axes=axes)
        pos, q_b, pivot, com, q_p = random_scene(cfg)
        poses = {"quad": (pos, q_b), "pendulum": (com, q_p)}
        if axes == "y-up":
            poses = {n: to_y_up(*pq) for n, pq in poses.items()}
        objects = {n: object_from_pose(n, *pq) for n, pq in poses.items()}
        obs = observe(objects, cfg)
        assert obs.pivot_m == pytest.approx(pos + frames.rotate(q_b, np.asarray(offset)), abs=1e-9)
        assert float(obs.quat_wxyz @ obs.quat_wxyz) == pytest.approx(1.0, abs=1e-15)
        assert obs.quat_wxyz[0] >= 0.0
        assert (obs.r_m, obs.s_m) == pytest.approx(tuple((com - pivot)[:2]), abs=1e-9)


def test_pivot_offset_follows_the_body_attitude():
    q_b = frames.euler_to_quat(0.0, math.pi / 2, 0.0)  # pitched 90 degrees: Z_B along +X_W
    objects = {"quad": object_from_pose("quad", (1.0, 2.0, 1.0), q_b)}
    obs = observe(objects, MocapConfig())
    assert obs.pivot_m == pytest.approx([1.07, 2.0, 1.0], abs=1e-12)


def test_missing_pendulum_gives_nan_r_s_and_missing_vehicle_gives_none():
    quad = object_from_pose("quad", (0.0, 0.0, 0.8), (1, 0, 0, 0))
    pend = object_from_pose("pendulum", (0.02, -0.015, 1.26), (1, 0, 0, 0))
    obs = observe({"quad": quad}, MocapConfig())
    assert obs is not None and not obs.pendulum_seen
    assert math.isnan(obs.r_m) and math.isnan(obs.s_m)
    assert observe({"pendulum": pend}, MocapConfig()) is None
    assert observe({}, MocapConfig()) is None


def test_object_names_are_configuration():
    cfg = MocapConfig(vehicle_object="cf1", pendulum_object="rod")
    objs = {
        "cf1": object_from_pose("cf1", (0.0, 0.0, 0.8), (1, 0, 0, 0)),
        "rod": object_from_pose("rod", (0.02, -0.015, 1.26), (1, 0, 0, 0)),
    }
    obs = observe(objs, cfg)
    assert (obs.r_m, obs.s_m) == pytest.approx((0.02, -0.015), abs=1e-12)


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("pendulum_method", {"pendulum_method": "tip"}),
        ("com_length_m", {"com_length_m": 0.0}),
        ("axes", {"axes": "x-up"}),
        ("pivot_offset_b_m", {"pivot_offset_b_m": (0.0, math.nan, 0.07)}),
        ("vehicle_object", {"vehicle_object": ""}),
        ("pendulum_object", {"vehicle_object": "a", "pendulum_object": "a"}),
    ],
)
def test_bad_config_names_the_field(field, kwargs):
    with pytest.raises(ValueError, match=field):
        MocapConfig(**kwargs)
