"""`FrameClock`: frame numbers and arrival times in, the times the frames were taken out."""

import random

import numpy as np
import pytest

from motion_capture.frame_clock import FrameClock

PERIOD_S = 0.01
FLOOR_S = 0.002  # the smallest transport delay


def stream(n_frames, *, seed=0, rate_error=0.0, first_number=0, jitter_s=0.0007):
    """True capture times and arrival times of a 100 Hz stream with a delay >= FLOOR_S."""
    rng = np.random.default_rng(seed)
    taken = 3.0 + np.arange(n_frames) * PERIOD_S * (1.0 + rate_error)
    arrival = taken + FLOOR_S + rng.exponential(jitter_s, n_frames)
    numbers = (first_number + np.arange(n_frames)) & 0xFFFFFFFF
    return numbers, taken, np.maximum.accumulate(arrival)


def stamp_all(clock, numbers, arrival):
    return np.array([clock.stamp(int(n), float(t)) for n, t in zip(numbers, arrival, strict=False)])


def test_jittery_stream_is_stamped_on_the_camera_clock_not_the_arrivals():
    numbers, taken, arrival = stream(3000, jitter_s=0.002)
    stamps = stamp_all(FrameClock(PERIOD_S), numbers, arrival)
    error = stamps[100:] - (taken[100:] + FLOOR_S)
    assert np.all(stamps <= arrival)
    assert np.all(np.diff(stamps) > 0.0)
    assert np.max(np.abs(error)) < 1e-3
    # Arrival stamps would be off by the jitter itself.
    assert np.max(arrival - taken - FLOOR_S) > 5e-3


def test_a_burst_after_a_stall_keeps_the_frames_one_period_apart():
    numbers, taken, arrival = stream(2000)
    # The sender stalls for 300 ms, then sends its backlog 2 ms apart.
    stalled = (taken > 10.0) & (taken < 10.3)
    arrival[stalled] = np.maximum(arrival[stalled], 10.3 + 0.002 * np.arange(stalled.sum()))
    arrival = np.maximum.accumulate(arrival)
    stamps = stamp_all(FrameClock(PERIOD_S), numbers, arrival)
    burst = np.flatnonzero(stalled)
    assert np.min(np.diff(arrival[burst])) < 0.0025  # arrivals: bunched
    assert np.allclose(np.diff(stamps[burst]), PERIOD_S, atol=0.5e-3)  # stamps: not
    error = stamps[100:] - (taken[100:] + FLOOR_S)
    assert np.max(np.abs(error)) < 1e-3


def test_a_sender_that_slips_keeps_its_own_time_and_the_lag_shows_it():
    numbers, taken, arrival = stream(2000)
    # The sender's clock stops for 80 ms at 8 s and 120 ms at 14 s (a simulator slipping
    # the time its host paused it): every later frame arrives that much later.
    slip = 0.08 * (taken > 8.0) + 0.12 * (taken > 14.0)
    clock = FrameClock(PERIOD_S)
    stamps, lags = [], []
    for n, t in zip(numbers, arrival + slip, strict=True):
        stamps.append(clock.stamp(int(n), float(t)))
        lags.append(clock.lag_s)
    stamps, lags = np.array(stamps), np.array(lags)
    assert np.allclose(np.diff(stamps[100:]), PERIOD_S, atol=1e-3)  # no jump at the slips
    assert np.max(np.abs(stamps[100:] - taken[100:] - FLOOR_S)) < 1e-3
    after = taken > 14.5
    assert np.median(lags[after]) == pytest.approx(0.2, abs=3e-3)


@pytest.mark.parametrize("actual_hz", [200.0, 120.0, 100.0, 50.0])
def test_the_arrival_period_is_measured_through_stalls(actual_hz):
    rate_error = 100.0 / actual_hz - 1.0
    numbers, taken, arrival = stream(int(3 * actual_hz), rate_error=rate_error)
    stalled = (taken > 4.0) & (taken < 4.15)  # a 150 ms stall, then a burst
    arrival[stalled] = np.maximum(arrival[stalled], 4.15 + 0.001 * np.arange(stalled.sum()))
    arrival = np.maximum.accumulate(arrival)
    clock = FrameClock(PERIOD_S)
    stamp_all(clock, numbers[:30], arrival[:30])
    assert clock.measured_period_s is None  # too early to tell
    for k in range(30, len(numbers)):
        clock.stamp(int(numbers[k]), float(arrival[k]))
        assert clock.measured_period_s is None or clock.measured_period_s == pytest.approx(
            1.0 / actual_hz, rel=0.15
        )
    assert clock.measured_period_s == pytest.approx(1.0 / actual_hz, rel=0.05)


def test_lost_frames_advance_the_stamp_by_whole_periods():
    numbers, _taken, arrival = stream(600)
    keep = np.ones(600, bool)
    keep[300:305] = False  # five frames never arrive
    stamps = stamp_all(FrameClock(PERIOD_S), numbers[keep], arrival[keep])
    assert stamps[300] - stamps[299] == pytest.approx(6 * PERIOD_S, abs=0.5e-3)


def test_the_frame_counter_wraps_without_a_restart():
    numbers, _taken, arrival = stream(400, first_number=0xFFFFFFFF - 150)
    clock = FrameClock(PERIOD_S)
    stamps = stamp_all(clock, numbers, arrival)
    assert clock.restarts == 0
    assert np.allclose(np.diff(stamps[100:200]), PERIOD_S, atol=0.5e-3)


@pytest.mark.parametrize("jump", ["backwards", "repeat", "long gap"])
def test_a_tracker_restart_starts_the_clock_over_at_the_arrival(jump):
    numbers, _, arrival = stream(400, first_number=5000)
    clock = FrameClock(PERIOD_S)
    stamp_all(clock, numbers[:300], arrival[:300])
    next_number = {"backwards": 12, "repeat": int(numbers[299]), "long gap": 5000 + 300 + 600}
    t = float(arrival[300]) + (6.0 if jump == "long gap" else 0.0)
    assert clock.stamp(next_number[jump], t) == t
    assert clock.restarts == 1
    assert clock.stamp(next_number[jump] + 1, t + PERIOD_S) <= t + PERIOD_S
    assert clock.lag_s >= 0.0


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="nominal_period_s"):
        FrameClock(0.0)


def test_peek_is_the_stamp_without_moving_the_clock():
    rnd = random.Random(5)
    clock, twin = FrameClock(0.01), FrameClock(0.01)
    t = 0.0
    number = 100
    for _ in range(2000):
        t += 0.01 + rnd.uniform(0.0, 0.004)
        number = rnd.choice([number + 1, number + 3, number - 7, rnd.getrandbits(32)])
        number &= 0xFFFFFFFF
        peeked = clock.peek(number, t)
        clock.peek(rnd.getrandbits(32), t)  # a refused frame: peeked and dropped
        assert peeked == clock.stamp(number, t) == twin.stamp(number, t)
