"""The pure simulated Tracker: seeded sampler, camera rate and latency queue."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.core import frames
from gcs.core.profiles import NOISE_PAPER, NoiseProfile
from motion_capture.emitter import LatencyQueue, MocapSampler, MocapStream, poses_from_truth

POSES = {
    "quad": (np.array([0.1, -0.2, 0.8]), frames.euler_to_quat(0.1, -0.05, 0.3)),
    "pendulum": (np.array([0.12, -0.215, 1.26]), frames.euler_to_quat(0.02, 0.03, 0.0)),
}


def test_noise_off_reproduces_the_poses_and_counts_frames():
    sampler = MocapSampler()
    for k in range(5):
        frame = sampler.sample(POSES)
        assert frame.frame_number == k
        for name, (pos, q) in POSES.items():
            assert frame.objects[name].pos_m == pytest.approx(pos, abs=1e-12)
            assert abs(float(frame.objects[name].quat_wxyz @ q)) == pytest.approx(1.0, abs=1e-12)


def test_same_seed_same_frames_and_drops_do_not_shift_the_noise():
    a = [MocapSampler(NOISE_PAPER, seed=3).sample(POSES) for _ in range(1)]
    b = [MocapSampler(NOISE_PAPER, seed=3).sample(POSES) for _ in range(1)]
    assert a == b
    plain = MocapSampler(NOISE_PAPER, seed=9)
    lossy = MocapSampler(NOISE_PAPER, drop_prob=0.5, occlusion_prob=0.3, seed=9)
    for _ in range(200):
        p, q = plain.sample(POSES), lossy.sample(POSES)
        if q is not None:
            for name, obj in q.objects.items():
                assert obj == p.objects[name]
    assert MocapSampler(NOISE_PAPER, seed=4).sample(POSES) != a[0]


def test_noise_has_the_configured_sigma():
    noise = NoiseProfile(pos_sigma_m=0.0005, rot_sigma_rad=math.radians(0.2))
    sampler = MocapSampler(noise, seed=1)
    pos_err, rot_err = [], []
    pos0, q0 = POSES["quad"]
    for _ in range(3000):
        obj = sampler.sample({"quad": POSES["quad"]}).objects["quad"]
        pos_err.append(obj.pos_m - pos0)
        dq = frames.quat_mul(frames.quat_conj(q0), obj.quat_wxyz)
        dq = dq if dq[0] >= 0 else -dq
        rot_err.append(2.0 * dq[1:])  # small-angle body-frame rotation vector
    pos_err, rot_err = np.array(pos_err), np.array(rot_err)
    assert np.abs(pos_err.mean(axis=0)).max() < 0.1 * noise.pos_sigma_m
    assert pos_err.std(axis=0) == pytest.approx([noise.pos_sigma_m] * 3, rel=0.06)
    assert rot_err.std(axis=0) == pytest.approx([noise.rot_sigma_rad] * 3, rel=0.06)


def test_drop_and_occlusion_rates():
    sampler = MocapSampler(drop_prob=0.1, occlusion_prob=0.25, seed=2)
    frames_out = [sampler.sample(POSES) for _ in range(4000)]
    kept = [f for f in frames_out if f is not None]
    assert sampler.frames_dropped == 4000 - len(kept)
    assert sampler.frames_dropped / 4000 == pytest.approx(0.1, abs=0.015)
    missing = sum(2 - len(f.objects) for f in kept)
    assert missing == sampler.objects_occluded
    assert missing / (2 * len(kept)) == pytest.approx(0.25, abs=0.02)


@pytest.mark.parametrize(
    "kwargs",
    [{"drop_prob": 1.5}, {"occlusion_prob": -0.1}, {"noise": NoiseProfile(-1.0, 0.0)}],
)
def test_bad_sampler_settings_are_value_errors(kwargs):
    with pytest.raises(ValueError):
        MocapSampler(**kwargs)


def test_frame_numbers_wrap_at_32_bits():
    sampler = MocapSampler(first_frame_number=2**32 - 1)
    assert [sampler.sample({}).frame_number for _ in range(2)] == [2**32 - 1, 0]


def test_latency_queue_releases_in_order_after_the_delay():
    q = LatencyQueue(0.04)
    q.push(0.0, "a")
    q.push(0.01, "b")
    assert q.pop_ready(0.039) == [] and q.next_release_s() == pytest.approx(0.04)
    assert q.pop_ready(0.04) == ["a"]
    assert q.pop_ready(1.0) == ["b"] and len(q) == 0
    with pytest.raises(ValueError):
        LatencyQueue(-0.001)


def test_stream_captures_at_the_rate_whatever_the_tick():
    rng = np.random.default_rng(0)
    stream = MocapStream(rate_hz=100.0, latency_s=0.01)
    t, captured, released = 0.0, [], []
    while t < 2.0:
        if stream.due(t):
            stream.capture(t, POSES)
            captured.append(t)
        released += [(t, f.frame_number) for f in stream.release(t)]
        t += rng.uniform(0.0002, 0.002)  # jittery caller
    assert len(captured) == pytest.approx(200, abs=1)
    assert np.diff(captured).mean() == pytest.approx(0.01, rel=0.01)
    for t_rel, number in released:
        assert t_rel >= captured[number] + 0.01 - 1e-9
        assert t_rel < captured[number] + 0.01 + 0.002


def test_stream_re_anchors_after_a_stall_instead_of_bursting():
    stream = MocapStream(rate_hz=100.0)
    stream.capture(0.0, POSES)
    assert stream.due(0.5)
    stream.capture(0.5, POSES)
    assert not stream.due(0.505) and stream.due(0.51)


def test_poses_from_truth_uses_the_pendulum_centre_of_mass_pose():
    class Truth:
        pos_m = np.array([0.0, 0.0, 0.8])
        quat_wxyz = np.array([1.0, 0.0, 0.0, 0.0])
        pendulum_com_m = np.array([0.02, -0.015, 1.26])
        pendulum_quat_wxyz = np.array([1.0, 0.0, 0.0, 0.0])

    poses = poses_from_truth(Truth(), "cf", "rod")
    assert set(poses) == {"cf", "rod"}
    assert poses["rod"][0] is Truth.pendulum_com_m
