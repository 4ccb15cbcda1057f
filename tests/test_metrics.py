"""compute_metrics on synthetic flight logs whose answers are known by construction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.core.metrics import METRIC_KEYS, FlightLog, compute_metrics, pendulum_tilt_from_rs
from gcs.core.scenarios import Knock, Scenario
from gcs.core.types import RefSample

DT_S = 0.01
HOVER = (0.0, 0.0, 0.8)


class _Fixed:
    def sample(self, t_s: float) -> RefSample:
        return RefSample(np.array(HOVER))


def _scenario(**kw) -> Scenario:
    kw.setdefault("duration_s", 30.0)
    return Scenario("synthetic", reference=_Fixed(), **kw)


def _log(duration_s: float, fn, finished: bool = True) -> FlightLog:
    """fn(t) -> dict(pos, ref, r, s, tilt, roll, pitch) with defaults for a perfect hover."""
    log = FlightLog()
    for k in range(round(duration_s / DT_S) + 1):
        t = k * DT_S
        v = {"pos": HOVER, "ref": HOVER, "r": 0.0, "s": 0.0, "tilt": 0.0, "roll": 0.0, "pitch": 0.0}
        v.update(fn(t))
        log.append(t, v["pos"], v["ref"], v["r"], v["s"], v["tilt"], v["roll"], v["pitch"])
    log.finished = finished
    log.sim_seconds = duration_s
    log.wall_seconds = 0.5
    return log


def test_keys_are_exactly_the_spec_keys_in_order():
    m = compute_metrics(_log(30.0, lambda t: {}), _scenario())
    assert tuple(m) == METRIC_KEYS
    assert len(set(METRIC_KEYS)) == 18


def test_perfect_hover():
    m = compute_metrics(_log(30.0, lambda t: {}), _scenario())
    assert m["balanced"] is True
    assert m["settling_time_s"] == 0.0
    for key in ("x", "y", "r", "s"):
        assert m[f"{key}_mae_mm"] == 0.0
        assert m[f"{key}_rms_mm"] == 0.0
    assert m["track_rmse_mm"] is None and m["knock_peak_r_mm"] is None
    assert m["knock_recovery_s"] is None
    assert m["max_tilt_deg"] == 0.0
    assert m["sim_seconds"] == 30.0 and m["wall_seconds"] == 0.5


def test_settling_is_the_last_band_violation():
    # r decays linearly from 30 mm to 0 at t = 4 s: |r| <= 10 mm from t = 8/3 s on;
    # x error 50 mm until t = 6 s, then 0: settling at 6 s.
    def fn(t):
        return {"r": max(0.0, 0.030 * (1 - t / 4.0)), "pos": (0.05 if t < 6.0 else 0.0, 0, 0.8)}

    m = compute_metrics(_log(30.0, fn), _scenario())
    assert m["settling_time_s"] == pytest.approx(6.0, abs=DT_S / 2)


def test_settling_for_step_counts_from_the_step_and_never_is_null():
    def fn(t):
        return {"ref": (0.0 if t < 5.0 else 1.0, 0, 0.8), "pos": (0.0 if t < 12.0 else 1.0, 0, 0.8)}

    m = compute_metrics(_log(30.0, fn), _scenario(step_time_s=5.0))
    assert m["settling_time_s"] == pytest.approx(7.0, abs=DT_S / 2)
    # a pendulum that still swings 15 mm at the end never settles
    m2 = compute_metrics(_log(30.0, lambda t: {"s": 0.015 * math.sin(t)}), _scenario())
    assert m2["settling_time_s"] is None


def test_mae_and_rms_over_the_last_ten_seconds():
    # A sine of amplitude 4 mm on x and 2 mm on s in the last 10 s, a 50 mm error before.
    def fn(t):
        if t < 20.0:
            return {"pos": (0.05, 0.0, 0.8), "r": 0.02}
        return {
            "pos": (0.004 * math.sin(2 * math.pi * t), 0.0, 0.8),
            "s": -0.002 * math.cos(2 * math.pi * t),
        }

    m = compute_metrics(_log(30.0, fn), _scenario())
    assert m["x_mae_mm"] == pytest.approx(4.0, rel=1e-3)
    assert m["x_rms_mm"] == pytest.approx(4.0 / math.sqrt(2), rel=1e-2)
    assert m["s_mae_mm"] == pytest.approx(2.0, rel=1e-6)
    assert m["s_rms_mm"] == pytest.approx(2.0 / math.sqrt(2), rel=1e-2)
    assert m["r_mae_mm"] == 0.0 and m["y_mae_mm"] == 0.0


def test_balanced_fails_on_fall_geofence_and_unfinished():
    scenario = _scenario()
    tilt_50 = math.radians(50.0)
    fell = compute_metrics(_log(30.0, lambda t: {"tilt": tilt_50 if t > 10 else 0.0}), scenario)
    assert fell["balanced"] is False
    below = compute_metrics(_log(30.0, lambda t: {"pos": (0, 0, 0.05 if t > 3 else 0.8)}), scenario)
    assert below["balanced"] is False
    outside_log = _log(30.0, lambda t: {"pos": (0, -3.2 if t > 3 else 0, 0.8)})
    outside = compute_metrics(outside_log, scenario)
    assert outside["balanced"] is False
    cut = compute_metrics(_log(30.0, lambda t: {}, finished=False), scenario)
    assert cut["balanced"] is False
    edge = compute_metrics(_log(30.0, lambda t: {"pos": (3.0, -3.0, 2.9)}), scenario)
    assert edge["balanced"] is True
    latched = _log(30.0, lambda t: {})
    latched.fallen = True
    assert compute_metrics(latched, scenario)["balanced"] is False


def test_knock_peaks_and_recovery():
    # Knock at 20 s: r jumps to 25 mm and decays to 0 by 23 s (inside 10 mm from 21.8 s);
    # x rises to -60 mm and falls back inside 20 mm at 20 + 1.5 + sqrt(ln 3) s.
    def fn(t):
        if t < 20.0:
            return {}
        dt = t - 20.0
        r = max(0.0, 0.025 * (1 - dt / 3.0))
        x = -0.060 * math.exp(-((dt - 1.5) ** 2)) if dt < 4.5 else 0.0
        return {"r": r, "pos": (x, 0.0, 0.8)}

    scenario = _scenario(duration_s=35.0, knocks=(Knock(20.0, 0.01),))
    m = compute_metrics(_log(35.0, fn), scenario)
    assert m["knock_peak_r_mm"] == pytest.approx(25.0, rel=1e-6)
    assert m["knock_peak_x_mm"] == pytest.approx(60.0, rel=1e-3)
    assert m["knock_recovery_s"] == pytest.approx(1.5 + math.sqrt(math.log(3.0)), abs=DT_S)
    # the hover settled at once, before the knock
    assert m["settling_time_s"] == 0.0


def test_knock_never_recovered_is_null():
    scenario = _scenario(duration_s=35.0, knocks=(Knock(20.0, 0.01),))
    m = compute_metrics(_log(35.0, lambda t: {"r": 0.03 if t >= 20 else 0.0}), scenario)
    assert m["knock_recovery_s"] is None
    assert m["knock_peak_r_mm"] == pytest.approx(30.0)


def test_tracking_over_full_laps_only():
    # 30 mm radial error during the laps (5..35 s), a 200 mm error outside them.
    def fn(t):
        if 5.0 <= t <= 35.0:
            ang = 2 * math.pi * (t - 5.0) / 10.0
            ref = (math.cos(ang), math.sin(ang), 0.8)
            return {"ref": ref, "pos": (1.03 * ref[0], 1.03 * ref[1], 0.8)}
        return {"pos": (0.2, 0.0, 0.8)}

    scenario = _scenario(duration_s=40.0, track_window_s=(5.0, 35.0))
    m = compute_metrics(_log(40.0, fn), scenario)
    assert m["track_rmse_mm"] == pytest.approx(30.0, rel=1e-6)
    assert m["track_max_mm"] == pytest.approx(30.0, rel=1e-6)


def test_max_tilt_is_the_commanded_tilt():
    roll, pitch = math.radians(10.0), math.radians(-20.0)
    expected = math.degrees(math.acos(math.cos(roll) * math.cos(pitch)))
    log = _log(30.0, lambda t: {"roll": roll, "pitch": pitch} if 3 < t < 4 else {})
    assert compute_metrics(log, _scenario())["max_tilt_deg"] == pytest.approx(expected)


def test_empty_log_is_not_balanced():
    m = compute_metrics(FlightLog(), _scenario())
    assert m["balanced"] is False and m["sim_seconds"] == 0.0


def test_pendulum_tilt_from_rs():
    assert pendulum_tilt_from_rs(0.39 * math.sin(0.3), 0.0, 0.39) == pytest.approx(0.3)
    assert pendulum_tilt_from_rs(1.0, 1.0, 0.39) == pytest.approx(math.pi / 2)
