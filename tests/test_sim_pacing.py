"""Real-time pacing of `flypend-sim`.

The pacer is tested with an injected clock (no waiting): no drift, overruns and slips
counted, `--speed`. One real 60 s run (marked `realtime`) checks from the outside that
simulated time (the telemetry's time_boot_ms) stays within 5 ms of wall time.
"""

from __future__ import annotations

import random
import time

import pytest
from test_sim_harness import start_sim

from vehicle_sim.pacing import Pacer


class FakeClock:
    def __init__(self) -> None:
        self.ns = 1_000_000_000

    def __call__(self) -> int:
        return self.ns

    def advance_s(self, s: float) -> None:
        self.ns += round(s * 1e9)

    def sleep(self, s: float) -> None:
        self.advance_s(s)


def _loop(pacer: Pacer, clock: FakeClock, seconds: float, work_s, rng) -> list[float]:
    """A simulated loop: each pass costs work_s(rng) of wall time. Returns errors per pass."""
    errors = []
    pacer.start()
    end_ns = clock.ns + round(seconds * 1e9)
    while clock.ns < end_ns:
        n = pacer.due_steps()
        clock.advance_s(work_s(rng))
        pacer.advance(n)
        errors.append(pacer.stats().error_s)
        pacer.sleep_until_next_step()
    return errors


def test_no_drift_over_a_long_irregular_run():
    clock = FakeClock()
    pacer = Pacer(0.001, 1.0, clock_ns=clock, sleep=clock.sleep)
    rng = random.Random(1)
    _loop(pacer, clock, 600.0, lambda r: r.uniform(0.00005, 0.0015), rng)
    stats = pacer.stats()
    # after catching up the simulated time is within one step of wall time, after 10 min
    assert abs(stats.sim_s - stats.target_s) <= 0.001 + 0.0015
    assert stats.slipped_s == 0.0
    assert stats.max_lag_s < 0.002
    assert stats.overruns == 0


def test_speed_scales_simulated_time():
    for speed in (0.5, 2.0, 5.0):
        clock = FakeClock()
        pacer = Pacer(0.001, speed, clock_ns=clock, sleep=clock.sleep)
        _loop(pacer, clock, 10.0, lambda r: 0.0002, random.Random(0))
        stats = pacer.stats()
        assert stats.sim_s == pytest.approx(10.0 * speed, abs=0.002 * speed + 0.001)


def test_overrun_is_counted_and_caught_up_in_one_chunk():
    clock = FakeClock()
    pacer = Pacer(0.001, 1.0, clock_ns=clock, sleep=clock.sleep)
    pacer.start()
    clock.advance_s(0.0015)
    n = pacer.due_steps()
    pacer.advance(n)
    assert n == 1 and pacer.stats().overruns == 0
    clock.advance_s(0.020)  # a 20 ms stall
    n = pacer.due_steps()
    assert n == 20
    pacer.advance(n)
    stats = pacer.stats()
    assert stats.overruns == 1
    assert stats.max_lag_s == pytest.approx(0.019, abs=1e-9)
    assert stats.sim_s == pytest.approx(0.021)
    assert stats.slipped_s == 0.0


def test_a_stall_beyond_max_catchup_is_slipped_and_reported():
    clock = FakeClock()
    pacer = Pacer(0.001, 1.0, max_catchup_s=0.25, clock_ns=clock, sleep=clock.sleep)
    pacer.start()
    clock.advance_s(1.0)  # the process was stopped for a second
    n = pacer.due_steps()
    pacer.advance(n)
    stats = pacer.stats()
    assert stats.slips == 1
    assert stats.slipped_s == pytest.approx(0.75)
    # the kept 0.25 s are caught up over the next passes; then it keeps pace, 0.75 s behind
    for _ in range(20):
        clock.advance_s(0.0005)
        pacer.advance(pacer.due_steps())
    assert pacer.stats().error_s == pytest.approx(-0.75, abs=1e-3)
    assert pacer.stats().slips == 1


def test_one_pass_runs_at_most_20_ms_of_steps():
    for speed in (1.0, 10.0):
        clock = FakeClock()
        pacer = Pacer(0.001, speed, clock_ns=clock, sleep=clock.sleep)
        pacer.start()
        clock.advance_s(0.2)
        n = pacer.due_steps()
        assert n == round(20 * speed)
        pacer.advance(n)
        assert pacer.due_steps() == round(20 * speed)  # the rest is still due, not slipped
        assert pacer.stats().slipped_s == 0.0


def test_sleeps_until_the_next_step_and_never_negative():
    clock = FakeClock()
    slept = []
    pacer = Pacer(0.001, 1.0, clock_ns=clock, sleep=lambda s: slept.append(s))
    pacer.start()
    clock.advance_s(0.0004)
    pacer.sleep_until_next_step()
    assert slept == [pytest.approx(0.0006)]
    clock.advance_s(0.002)
    pacer.sleep_until_next_step()  # already late: no sleep
    assert len(slept) == 1


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), 1e6])
def test_bad_speed_rejected(bad):
    with pytest.raises(ValueError):
        Pacer(0.001, bad)


@pytest.mark.realtime
def test_sixty_seconds_of_simulated_time_stay_within_5_ms_of_wall_time():
    """External check: time_boot_ms of the telemetry against the client's monotonic clock.

    The smallest (receive time - time_boot_ms) offset of each second removes the
    socket and scheduling delays of single messages; it may move by at most 5 ms
    over the run. The physics runs for real (ground start: not frozen).
    """
    run_s = 60.0
    sim = start_sim("--start", "ground", "--latency", "paper")
    gcs = sim.clients[0]
    windows: dict[int, float] = {}
    t0 = time.monotonic()
    first_boot_ms = None
    try:
        while time.monotonic() - t0 < run_s:
            msg = gcs.conn.recv_msg()
            if msg is None:
                time.sleep(0.0005)
                continue
            if msg.get_type() != "ATTITUDE":
                continue
            now = time.monotonic()
            if first_boot_ms is None:
                first_boot_ms = msg.time_boot_ms
            offset_s = (now - t0) - (msg.time_boot_ms - first_boot_ms) / 1000.0
            w = int(now - t0)
            windows[w] = min(windows.get(w, offset_s), offset_s)
    finally:
        summary = sim.stop_and_summary()
    base = windows[0]
    drift_ms = [(offset - base) * 1000.0 for _, offset in sorted(windows.items())]
    print(
        f"\npacing over {summary['sim_s']:.1f} s: worst per-second drift "
        f"{max(abs(d) for d in drift_ms):.2f} ms; sim {summary['sim_s']:.3f} s vs wall "
        f"{summary['wall_s']:.3f} s; overruns {summary['overruns']:.0f}, max lag "
        f"{summary['max_lag_ms']:.1f} ms, slipped {summary['slipped_ms']:.1f} ms"
    )
    assert len(windows) >= run_s - 1
    assert max(abs(d) for d in drift_ms) <= 5.0, drift_ms
    assert abs(summary["sim_s"] - summary["wall_s"]) <= 0.005
    assert summary["slipped_ms"] == 0.0


@pytest.mark.realtime
def test_speed_flag_runs_simulated_time_faster():
    sim = start_sim("--start", "ground", "--speed", "2", "--latency", "ideal")
    gcs = sim.clients[0]
    samples = []
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 3.0:
            msg = gcs.conn.recv_msg()
            if msg is None:
                time.sleep(0.0005)
            elif msg.get_type() == "ATTITUDE":
                samples.append((time.monotonic(), msg.time_boot_ms / 1000.0))
    finally:
        summary = sim.stop_and_summary()
    (w0, s0), (w1, s1) = samples[0], samples[-1]
    assert (s1 - s0) / (w1 - w0) == pytest.approx(2.0, abs=0.05)
    assert summary["sim_s"] == pytest.approx(2.0 * summary["wall_s"], abs=0.01)
    # telemetry rates are in simulated time: 50 Hz of it is 100 Hz of wall time
    assert len(samples) / (w1 - w0) == pytest.approx(100.0, rel=0.15)
