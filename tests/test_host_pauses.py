"""Host pauses in the lockstep loop: the schedule's statistics and what the station sees."""

import subprocess
import sys

import numpy as np
import pytest

from gcs.eval.host_pauses import HostPauses, PauseSchedule
from gcs.eval.runner import Lockstep, RunSpec, run_many, run_scenario

DT_S = 0.001


def pause_windows(schedule: PauseSchedule, steps: int) -> list[tuple[int, int]]:
    paused = np.array([schedule.paused(k) for k in range(steps)])
    edges = np.flatnonzero(np.diff(paused.astype(int)))
    starts, ends = edges[::2] + 1, edges[1::2] + 1
    return list(zip(starts.tolist(), ends.tolist(), strict=False))


def test_pauses_come_at_the_rate_and_last_as_long_as_asked():
    pauses = HostPauses(rate_hz=2.0, min_s=0.015, mean_extra_s=0.025)
    windows = pause_windows(PauseSchedule(pauses, seed=1, dt_s=DT_S), 600_000)
    lengths_s = np.array([b - a for a, b in windows]) * DT_S
    assert len(windows) / 600.0 == pytest.approx(2.0, rel=0.08)
    assert lengths_s.min() >= 0.015
    assert lengths_s.mean() == pytest.approx(0.040, rel=0.08)


def test_the_schedule_is_seeded():
    pauses = HostPauses(rate_hz=3.0)
    a = pause_windows(PauseSchedule(pauses, seed=4, dt_s=DT_S), 20_000)
    b = pause_windows(PauseSchedule(pauses, seed=4, dt_s=DT_S), 20_000)
    c = pause_windows(PauseSchedule(pauses, seed=5, dt_s=DT_S), 20_000)
    assert a == b and a != c


def test_no_rate_means_no_pause():
    schedule = PauseSchedule(HostPauses(rate_hz=0.0), seed=0, dt_s=DT_S)
    assert not any(schedule.paused(k) for k in range(10_000))
    assert schedule.resume_step is None


def test_bad_pauses_are_refused():
    with pytest.raises(ValueError, match="rate_hz"):
        HostPauses(rate_hz=-1.0)


def test_a_paused_station_reads_nothing_and_wakes_to_the_newest_frame():
    run = Lockstep("hover", host_pauses=HostPauses(rate_hz=4.0), seed=2)
    run.end_step = 8_000
    calls: list[tuple[int, float]] = []
    update = run.ctrl.update

    def spy(meas, ref):
        calls.append((run.step, meas.t_s))
        return update(meas, ref)

    run.ctrl.update = spy
    run.advance()
    check = PauseSchedule(HostPauses(rate_hz=4.0), seed=2, dt_s=DT_S)
    windows = pause_windows(check, 8_000)
    assert len(windows) > 15
    steps = np.array([s for s, _ in calls])
    for start, end in windows:
        assert not np.any((steps >= start) & (steps < end))
    late = [(s, t) for s, t in calls if abs(s * DT_S - t) > 1e-9]
    assert late, "some frame arrived during a pause"
    ends = {end for _, end in windows}
    for step, t_s in late:
        assert step in ends  # served when the pause ends...
        assert (step - 10) * DT_S <= t_s < step * DT_S  # ...the frame of the last 10 ms


def test_a_zero_rate_changes_nothing():
    base = run_scenario("hover", seed=1)
    zero = run_scenario("hover", seed=1, host_pauses=HostPauses(rate_hz=0.0))

    def same(m):
        return {k: v for k, v in m.items() if k != "wall_seconds"}

    assert same(zero.metrics) == same(base.metrics)
    assert zero.settings["host_pauses"] == 0


def test_pauses_like_the_ci_machine_s_topple_some_knock_recoveries():
    def specs(pauses):
        return [
            RunSpec("knock", "adrc", "paper", seed, {"host_pauses": pauses}) for seed in range(8)
        ]

    calm = run_many(specs(None))
    paused = run_many(specs(HostPauses(rate_hz=2.7)))
    assert all(r.metrics["balanced"] for r in calm)
    assert all(r.settings["host_pauses"] > 30 for r in paused)
    assert sum(r.metrics["balanced"] for r in paused) < len(paused)


def test_the_cli_flag_is_checked_and_reported():
    bad = subprocess.run(
        [sys.executable, "-m", "gcs.eval.cli", "hover", "--host-pauses", "-1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "--host-pauses" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
