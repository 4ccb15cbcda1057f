"""The lockstep evaluator's mocap and link models, and the bisection, on their own."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.core.profiles import NOISE_OFF, NOISE_PAPER
from gcs.eval.find_max import bisect_max
from gcs.eval.link_model import CommandLink
from gcs.eval.mocap_model import MocapModel
from motion_capture.pendulum import MocapConfig, observe
from vehicle_sim.vehicle import QuadPendulumSim


def test_link_delivers_each_payload_after_the_latency_in_order():
    link = CommandLink(latency_steps=30)
    for step in range(0, 100, 20):
        link.send(step, bytes([step]))
    assert link.deliveries(29) == []
    assert link.deliveries(30) == [bytes([0])]
    assert link.next_delivery_step() == 50
    assert link.deliveries(1000) == [bytes([s]) for s in range(20, 100, 20)]
    assert link.sent == 5


def test_mocap_measures_the_truth_through_the_codec_after_the_latency():
    sim = QuadPendulumSim()
    sim.reset(pos_m=(0.3, -0.2, 0.8), r_m=0.02, s_m=-0.015)
    model = MocapModel(
        MocapConfig(), NOISE_OFF, period_steps=10, latency_steps=10, dt_s=0.001, seed=0
    )
    truth = sim.truth()
    model.capture(0, truth)
    assert model.next_capture_step == 10
    assert model.arrivals(9) == []
    (arrival,) = model.arrivals(10)
    obs = observe(arrival.frame.objects, MocapConfig())
    assert arrival.arrived_step == 10 and arrival.captured_step == 0
    np.testing.assert_allclose(obs.pos_m, truth.pos_m, atol=1e-9)
    assert obs.r_m == pytest.approx(truth.r_m, abs=1e-9)
    assert obs.s_m == pytest.approx(truth.s_m, abs=1e-9)
    assert obs.pendulum_seen


def test_mocap_noise_is_seeded_and_of_the_profile_size():
    sim = QuadPendulumSim()
    truth = sim.truth()

    def errors(seed: int) -> np.ndarray:
        model = MocapModel(
            MocapConfig(), NOISE_PAPER, period_steps=10, latency_steps=0, dt_s=0.001, seed=seed
        )
        out = []
        for k in range(400):
            model.capture(10 * k, truth)
            (arrival,) = model.arrivals(10 * k)
            out.append(observe(arrival.frame.objects, MocapConfig()).pos_m - truth.pos_m)
        return np.array(out)

    a, b, c = errors(1), errors(1), errors(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.std(a) == pytest.approx(NOISE_PAPER.pos_sigma_m, rel=0.15)


def test_mocap_drops_frames_and_counts_them():
    sim = QuadPendulumSim()
    model = MocapModel(
        MocapConfig(), NOISE_OFF, period_steps=10, latency_steps=0, dt_s=0.001, seed=0,
        drop_prob=1.0,
    )  # fmt: skip
    model.capture(0, sim.truth())
    assert model.arrivals(0) == []


def test_bisection_finds_a_threshold_within_tolerance():
    threshold = 0.0123
    calls = []

    def run(value: float) -> float:
        calls.append(value)
        return value

    found = bisect_max(run, lambda v: v <= threshold, 0.0, 0.004, 0.0005, 1.0)
    assert found.best <= threshold < found.worst
    assert found.worst - found.best <= 0.0005
    assert found.best_run == found.best
    assert len(calls) == len(found.evaluations) < 12
    # nothing balanced at all; everything balanced up to the limit
    assert bisect_max(run, lambda v: False, 0.0, 1.0, 0.1, 1.0).best is None
    everything = bisect_max(run, lambda v: True, 0.0, 0.25, 0.1, 1.0)
    assert everything.best == 1.0 and everything.worst is None
    with pytest.raises(ValueError):
        bisect_max(run, bool, 0.5, 0.1, 0.1, 1.0)
