"""The mocap plausibility gate: absurd frames never get through nor become the reference,
and a vehicle that is really there is accepted again after any gap."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.core.geofence import Geofence
from gcs.station.mocap_gate import GateLimits, MocapGate, RejectionLog, RoomBox

DT_S = 0.01
LEVEL = (1.0, 0.0, 0.0, 0.0)
HOVER = (0.0, 0.0, 0.8)


def _gate(**limits) -> MocapGate:
    room = RoomBox.around(Geofence(), floor_z_m=0.0, margin_m=1.0)
    return MocapGate(room, pendulum_length_m=0.39, limits=GateLimits(**limits))


def _hover(gate: MocapGate, n: int, t0_s: float = 0.0, pos=HOVER, rs=(0.0, 0.0)) -> float:
    """n frames of a still vehicle from t0_s; the time of the next frame."""
    t = t0_s
    for _ in range(n):
        gate.check(t, pos, LEVEL, rs)
        t += DT_S
    return t


def test_the_first_frames_are_confirmed_then_accepted():
    gate = _gate()
    verdicts = [gate.check(i * DT_S, HOVER, LEVEL, (0.0, 0.0)) for i in range(8)]
    assert [v.accepted for v in verdicts] == [False] * 5 + [True] * 3
    assert {v.reason for v in verdicts[:5]} == {"acquiring"}
    assert gate.counters.acquiring == 5 and gate.counters.accepted == 3
    assert gate.counters.implausible == 0
    assert verdicts[-1].pendulum_ok


def test_a_single_absurd_frame_is_rejected_and_does_not_poison_the_next():
    gate = _gate()
    t = _hover(gate, 20)
    bad = gate.check(t, (1e305, 1e305, 1e305), LEVEL, (0.0, 0.0))
    assert not bad.accepted and bad.reason == "out_of_bounds"
    assert "1e+305" in bad.detail and len(bad.detail) < 120  # never 300 digits
    good = gate.check(t + DT_S, HOVER, LEVEL, (0.0, 0.0))
    assert good.accepted and good.pendulum_ok


@pytest.mark.parametrize(
    ("pos", "quat", "reason"),
    [
        ((0.0, 0.0, 0.85), LEVEL, "position_jumps"),  # 5 cm in 10 ms (with no velocity)
        ((0.3, 0.0, 0.8), LEVEL, "position_jumps"),  # 30 m/s
        ((0.0, 0.0, 0.8), (0.0, 1.0, 0.0, 0.0), "attitude_jumps"),  # upside down in 10 ms
        ((0.0, 0.0, 0.8), (0.9, 0.0, 0.0, 0.0), "bad_quaternions"),
        ((0.0, 0.0, -1.5), LEVEL, "out_of_bounds"),  # under the floor
        ((4.5, 0.0, 0.8), LEVEL, "out_of_bounds"),  # beyond the fence and its margin
        ((math.nan, 0.0, 0.8), LEVEL, "out_of_bounds"),
    ],
)
def test_implausible_frames_are_counted_by_reason(pos, quat, reason):
    gate = _gate()
    t = _hover(gate, 10)
    verdict = gate.check(t, pos, quat, None)
    assert not verdict.accepted and verdict.reason == reason
    assert getattr(gate.counters, reason) == 1 and gate.counters.implausible == 1


def test_a_vehicle_moving_fast_but_physically_is_accepted():
    """3 m/s with 20 m/s² of acceleration and 0.5 mm of noise: nothing rejected."""
    gate = _gate()
    import random

    rnd = random.Random(1)
    rejected = 0
    for i in range(600):
        t = i * DT_S
        x = 0.5 * 20.0 * min(t, 0.15) ** 2 + 3.0 * max(t - 0.15, 0.0)
        x = min(x, 3.0)
        pos = (x + rnd.gauss(0, 5e-4), rnd.gauss(0, 5e-4), 0.8 + rnd.gauss(0, 5e-4))
        yaw = 2.0 * t  # 2 rad/s
        quat = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        if not gate.check(t, pos, quat, (0.01, 0.0)).accepted:
            rejected += 1
    assert rejected == gate.counters.acquiring == 5
    assert gate.counters.implausible == 0


def test_a_burst_of_random_frames_never_becomes_the_track():
    """300 random frames inside the room (3 s of them, so the genuine track goes stale):
    not one accepted; the genuine vehicle afterwards is, within the confirmation frames."""
    import random

    rnd = random.Random(7)
    gate = _gate()
    t = _hover(gate, 20)
    for _ in range(300):
        pos = (rnd.uniform(-3.5, 3.5), rnd.uniform(-3.5, 3.5), rnd.uniform(0.0, 3.5))
        assert not gate.check(t, pos, LEVEL, None).accepted
        t += DT_S
    verdicts = [gate.check(t + i * DT_S, HOVER, LEVEL, None).accepted for i in range(8)]
    assert verdicts == [False] * 5 + [True] * 3
    assert gate.counters.reacquired == 1


def test_a_real_jump_is_reacquired_after_the_stale_time_not_locked_out():
    """The tracker re-fits the body 30 cm away and stays there: refused for ~0.15 s, then
    confirmed and accepted (well inside the 0.5 s mocap-loss failsafe)."""
    gate = _gate()
    t = _hover(gate, 20)
    moved = (0.3, 0.0, 0.8)
    first_accepted = None
    for i in range(60):
        if gate.check(t + i * DT_S, moved, LEVEL, None).accepted:
            first_accepted = i
            break
    assert first_accepted is not None
    assert first_accepted * DT_S < 0.25
    assert gate.counters.position_jumps >= 10


def test_a_gap_in_the_stream_is_ridden_through():
    """No frames for 80 ms (less than the stale time): the next one is checked against
    the prediction with the grown bound, and accepted."""
    gate = _gate()
    t = _hover(gate, 20)
    assert gate.check(t + 0.08, (0.02, 0.0, 0.8), LEVEL, None).accepted


def test_a_second_sender_5_cm_off_interleaved_is_rejected():
    gate = _gate()
    t = _hover(gate, 20)
    off = (0.05, 0.0, 0.8)
    results = []
    for i in range(100):
        pos = HOVER if i % 2 == 0 else off
        results.append(gate.check(t + i * DT_S / 2, pos, LEVEL, None).accepted)
    assert all(results[0::2]) and not any(results[1::2])


def test_pendulum_out_of_reach_is_dropped_but_the_vehicle_kept():
    gate = _gate()
    t = _hover(gate, 20)
    verdict = gate.check(t, HOVER, LEVEL, (5.0, 0.0))
    assert verdict.accepted and not verdict.pendulum_ok
    assert gate.counters.pendulum_implausible == 1
    assert gate.check(t + DT_S, HOVER, LEVEL, (0.0, 0.0)).pendulum_ok


def test_bad_limits_are_refused():
    with pytest.raises(ValueError, match="max_speed_m_s"):
        GateLimits(max_speed_m_s=0.0)


finite = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, deadline=None)
@given(
    junk=st.lists(
        st.tuples(st.tuples(finite, finite, finite), st.tuples(finite, finite, finite, finite)),
        min_size=1,
        max_size=20,
    ),
)
def test_any_junk_between_genuine_frames_leaves_the_track_intact(junk):
    """Whatever comes in between (NaN, inf, 1e308, anything), the genuine frames go on
    being accepted: junk is never the reference, and junk far from the track is refused."""
    gate = _gate()
    t = _hover(gate, 20)
    for pos, quat in junk:
        verdict = gate.check(t, pos, quat, None)
        if verdict.accepted:
            # Only a pose the real vehicle could have had 10 ms later gets through.
            assert math.dist(pos, HOVER) <= 10.0 * DT_S + 0.02 + 1e-9
        t += DT_S / 20
        assert gate.check(t, HOVER, LEVEL, None).accepted
        t += DT_S


@settings(max_examples=200, deadline=None)
@given(
    burst=st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=60),
    gap_s=st.floats(0.0, 2.0),
)
def test_after_any_burst_and_gap_the_vehicle_is_reacquired(burst, gap_s):
    """No lock-out: whatever came before, the genuine vehicle is accepted again within the
    stale time and the confirmation frames. (A burst that is itself a consistent, plausible
    track, say a still object on the floor, is taken for the vehicle while it lasts: the
    gate cannot tell it from one; the sender lock and the frame-number guard are for that.)"""
    gate = _gate()
    t = _hover(gate, 20)
    for pos in burst:
        gate.check(t, pos, LEVEL, None)
        t += DT_S
    t += gap_s
    accepted = [gate.check(t + i * DT_S, HOVER, LEVEL, None).accepted for i in range(30)]
    limit = round(gate.limits.stale_after_s / DT_S) + gate.limits.acquire_frames + 1
    assert all(accepted[limit:])


def test_after_a_burst_that_is_not_a_track_the_vehicle_is_back_at_once():
    gate = _gate()
    t = _hover(gate, 20)
    for k in range(20):  # 50 ms alternating between two places: never a consistent track
        gate.check(t, (1.0, 0.0, 0.8) if k % 2 else (-1.0, 0.0, 0.8), LEVEL, None)
        t += DT_S / 4
    accepted = [gate.check(t + i * DT_S, HOVER, LEVEL, None).accepted for i in range(12)]
    assert all(accepted)


def test_rejection_log_is_rate_limited_per_reason():
    log = RejectionLog(interval_s=10.0)
    gate = _gate()
    t = _hover(gate, 10)
    far = gate.check(t, (1e308, 0.0, 0.0), LEVEL, None)
    jump = gate.check(t, (0.5, 0.0, 0.8), LEVEL, None)
    lines = [log.note(t + i * 0.01, far if i % 2 else jump) for i in range(2000)]
    said = [line for line in lines if line is not None]
    # 20 s of rejections of two kinds: one line per kind every 10 s
    assert len(said) == 4
    assert said[0].startswith("mocap frame rejected (position jumps): vehicle moved 0.5 m")
    assert said[1].startswith("mocap frame rejected (out of bounds): vehicle at (1e+308")
    assert "(499 more since the last such line)" in said[2]


def test_a_forged_frame_number_cannot_restart_the_frame_clock_but_a_real_restart_can():
    from gcs.station.mocap_gate import FrameNumberGuard, GateCounters
    from motion_capture.frame_clock import FrameClock

    clock, counters = FrameClock(DT_S), GateCounters()
    guard = FrameNumberGuard(counters)

    def feed(number, t):
        if guard.check(t, number, clock.would_restart(number)):
            clock.stamp(number, t)
            return True
        return False

    t = 0.0
    for n in range(100, 150):
        assert feed(n, t)
        t += DT_S
    # Random numbers between genuine frames: all refused, the clock keeps its numbering.
    import random

    rnd = random.Random(2)
    for n in range(150, 250):
        assert not feed(rnd.getrandbits(32), t)
        assert feed(n, t + 0.001)
        t += DT_S
    assert counters.frame_number_jumps == 100 and clock.restarts == 0
    # The tracker restarts at 7: five frames refused, the sixth restarts the clock.
    got = [feed(7 + k, t + k * DT_S) for k in range(8)]
    assert got == [False] * 5 + [True] * 3
    assert clock.restarts == 1 and counters.frame_clock_restarts == 1


def test_reacquisition_is_not_held_off_by_junk_between_the_genuine_frames():
    """After a gap, in-room junk between every genuine frame: the genuine track is
    confirmed within its six frames all the same (junk starts chains of its own)."""
    import random

    rnd = random.Random(11)
    gate = _gate()
    t = _hover(gate, 20) + 0.5  # a gap: the track is stale
    accepted_at = None
    for i in range(40):
        junk = (rnd.uniform(-3.5, 3.5), rnd.uniform(-3.5, 3.5), rnd.uniform(0.0, 3.5))
        assert not gate.check(t + 0.003, junk, LEVEL, None).accepted or accepted_at is not None
        if gate.check(t + 0.006, HOVER, LEVEL, None).accepted and accepted_at is None:
            accepted_at = i
        t += DT_S
    assert accepted_at == 5
