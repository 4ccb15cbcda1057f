"""The soak's pure helpers: event-log window, per-window timing, balance check, stats."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks import soak


def _frames(t: np.ndarray, r_m: np.ndarray) -> dict[str, np.ndarray]:
    n = len(t)
    return {
        "t_s": t,
        "compute_s": np.linspace(0.0002, 0.0004, n),
        "frame_age_s": np.full(n, 0.0005),
        "sent": (np.arange(n) % 2 == 0).astype(float),
        "r_m": r_m,
        "s_m": np.zeros(n),
        "x_m": np.zeros(n),
        "y_m": np.zeros(n),
        "z_m": np.full(n, 0.8),
    }


def test_mission_window_from_the_event_log(tmp_path) -> None:
    log = tmp_path / "events.log"
    log.write_text(
        "    0.000 info  [preflight] mission 'hover', 20 s\n"
        "    2.110 info  [mission] wait_balance -> mission: pendulum inside the window\n"
        "    6.070 warn  [mission] vehicle missing from mocap: flying on the estimate\n"
        "   23.111 info  [land] mission -> land: mission complete\n"
    )
    assert soak.mission_window(log) == (2.110, 23.111)
    assert soak.mission_window(tmp_path / "missing.log") == (None, None)


def test_timing_windows_split_the_mission() -> None:
    t = np.arange(0.0, 30.0, 0.01)
    frames = _frames(t, np.full(len(t), 0.002))
    windows = soak.timing_windows(frames, 0.0, 30.0, 10.0)
    assert [(w["t0_s"], w["t1_s"]) for w in windows] == [(0, 10), (10, 20), (20, 30)]
    assert sum(w["frames"] for w in windows) == len(t)
    assert all(w["setpoints"] == w["frames"] // 2 for w in windows)
    assert windows[0]["compute_p50_ms"] < windows[-1]["compute_p50_ms"]
    assert windows[1]["frame_age_p99_ms"] == pytest.approx(0.5)
    assert windows[0]["pendulum_max_mm"] == pytest.approx(2.0)


def test_balanced_check_catches_a_fall_and_a_gap() -> None:
    t = np.arange(0.0, 10.0, 0.01)
    ok = soak.balanced_check(_frames(t, np.full(len(t), 0.01)), 0.0, 10.0)
    assert ok["tilt_ok"] and ok["gaps_ok"] and ok["geofence_ok"]
    assert ok["max_pendulum_tilt_deg"] == pytest.approx(math.degrees(math.asin(0.01 / 0.39)))
    r = np.full(len(t), 0.01)
    r[500] = 0.30  # asin(0.30/0.39) = 50°
    assert not soak.balanced_check(_frames(t, r), 0.0, 10.0)["tilt_ok"]
    low = _frames(t, np.zeros(len(t)))
    low["z_m"][700] = 0.05  # on the floor
    check = soak.balanced_check(low, 0.0, 10.0)
    assert not check["geofence_ok"] and check["min_z_m"] == 0.05
    assert check["outside_geofence_s"] == [pytest.approx(7.0)]
    gap = np.concatenate([t[:300], t[300:] + 1.5])
    assert not soak.balanced_check(_frames(gap, np.zeros(len(gap))), 0.0, 20.0)["gaps_ok"]


def test_simulator_stats_and_memory_slope() -> None:
    stats = soak._sim_stats(
        "flypend-sim ready: x\nflypend-sim stopped: sim_s=27.350 steps=27350 overruns=1076 "
        "max_lag_ms=303.00 mode=px4\n"
    )
    assert stats == {"sim_s": 27.35, "steps": 27350.0, "overruns": 1076.0, "max_lag_ms": 303.0}
    t = np.arange(0.0, 600.0, 5.0)
    assert soak.slope_per_min(t, 100.0 + 0.5 * t / 60.0) == pytest.approx(0.5)
    assert soak.slope_per_min(t[:2], t[:2]) is None
    trace = soak.MemoryTrace(list(t), list(np.full(len(t), 170.0)), list(80.0 + t / 60.0))
    summary = trace.summary(from_s=60.0)
    assert summary["sim"]["slope_mb_per_min"] == pytest.approx(0.0, abs=1e-9)
    assert summary["gcs"]["start_mb"] == pytest.approx(81.0)
    assert summary["gcs"]["slope_mb_per_min"] == pytest.approx(1.0)
