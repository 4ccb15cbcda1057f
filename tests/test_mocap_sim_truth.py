"""The (r, s) seen through the Vicon stream agrees with the simulator's ground truth.

The real `QuadPendulumSim` is put at random vehicle attitudes (up to 60 degrees of tilt,
any yaw), random pendulum directions and random rates, stepped while it tumbles, and its
`GroundTruth` poses are streamed (noise off) through the emitter's sampler, the
datagram codec and `observe`, with both pendulum methods.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.core import frames
from motion_capture.emitter import MocapSampler, poses_from_truth
from motion_capture.pendulum import MocapConfig, observe
from motion_capture.vicon_udp import decode, encode
from vehicle_sim.dynamics import X_N, X_OMEGA, X_QUAT, X_W
from vehicle_sim.vehicle import QuadPendulumSim

TOL_M = 1e-4  # the 0.1 mm


def random_unit_upper(rng: np.random.Generator, max_polar_rad: float) -> np.ndarray:
    polar, azimuth = rng.uniform(0.0, max_polar_rad), rng.uniform(-math.pi, math.pi)
    return np.array(
        [math.sin(polar) * math.cos(azimuth), math.sin(polar) * math.sin(azimuth), math.cos(polar)]
    )


def tumbling_truths(n_starts: int, steps_each: int, seed: int):
    rng = np.random.default_rng(seed)
    sim = QuadPendulumSim()
    for _ in range(n_starts):
        sim.reset(pos_m=rng.uniform([-2, -2, 0.5], [2, 2, 2.5]))
        x = sim.state_vector()
        roll, pitch = rng.uniform(-1.0, 1.0, size=2)
        x[X_QUAT : X_QUAT + 4] = frames.euler_to_quat(roll, pitch, rng.uniform(-math.pi, math.pi))
        x[X_OMEGA : X_OMEGA + 3] = rng.normal(0.0, 2.0, size=3)
        n = random_unit_upper(rng, 0.7)
        x[X_N : X_N + 3] = n
        w = rng.normal(0.0, 1.5, size=3)
        x[X_W : X_W + 3] = w - (w @ n) * n  # the pendulum turns perpendicular to its rod
        sim.set_state_vector(x)
        for _ in range(steps_each):
            sim.step(7)
            yield sim.truth()


@pytest.mark.parametrize("method", ["com", "axis"])
def test_r_s_through_the_stream_matches_simulator_truth(method):
    sim_params = QuadPendulumSim().params
    cfg = MocapConfig(
        pivot_offset_b_m=(0.0, 0.0, sim_params.vehicle.pivot_offset_m),
        pendulum_method=method,
        com_length_m=sim_params.pendulum.com_length_m,
    )
    sampler = MocapSampler(seed=1)
    worst_rs = worst_pivot = 0.0
    tilts = []
    count = 0
    for truth in tumbling_truths(n_starts=40, steps_each=10, seed=17):
        frame = decode(encode(sampler.sample(poses_from_truth(truth)), 256))
        obs = observe(frame.objects, cfg)
        assert obs is not None and obs.pendulum_seen
        worst_rs = max(worst_rs, abs(obs.r_m - truth.r_m), abs(obs.s_m - truth.s_m))
        worst_pivot = max(worst_pivot, float(np.abs(obs.pivot_m - truth.pivot_m).max()))
        assert obs.pos_m == pytest.approx(truth.pos_m, abs=1e-9)
        assert abs(float(obs.quat_wxyz @ truth.quat_wxyz)) == pytest.approx(1.0, abs=1e-9)
        tilts.append(frames.tilt_rad(truth.quat_wxyz))
        count += 1
    assert count == 400
    assert max(tilts) > math.radians(40)  # not just level
    assert worst_rs < TOL_M
    assert worst_pivot < 1e-9
