"""The lockstep runner with the real simulator, mocap model and controllers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.core.metrics import METRIC_KEYS
from gcs.core.profiles import NOISE_OFF
from gcs.core.reference import Hover
from gcs.core.scenarios import Knock, Scenario
from gcs.eval.find_max import find_max_impulse, find_max_latency
from gcs.eval.runner import Lockstep, RunSpec, run_many, run_scenario
from gcs.station.mocap_gate import GateLimits
from tests.test_telemetry import read_recording

HOVER_M = (0.0, 0.0, 0.8)


def _short_knock(impulse_Ns: float = 0.01, duration_s: float = 8.0) -> Scenario:
    return Scenario("short-knock", duration_s, Hover(HOVER_M), knocks=(Knock(3.0, impulse_Ns),))


@pytest.fixture(scope="module")
def adrc_hover():
    return run_scenario("hover", "adrc", "paper", seed=0)


def test_adrc_balances_the_hover_with_the_paper_latency(adrc_hover):
    m = adrc_hover.metrics
    assert tuple(m) == METRIC_KEYS
    assert m["balanced"] is True, m
    assert m["sim_seconds"] == pytest.approx(30.0)
    assert adrc_hover.log.finished and not adrc_hover.log.fallen


def test_adrc_hover_beats_the_papers_table_ii(adrc_hover):
    m = adrc_hover.metrics
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 7.53
    assert m["x_mae_mm"] < 41.0
    assert m["y_mae_mm"] < 48.0
    assert m["r_mae_mm"] < 28.0
    assert m["s_mae_mm"] < 34.0


def test_log_is_the_truth_once_per_mocap_frame(adrc_hover):
    log = adrc_hover.log
    t = log.t_s
    # the first frame arrives 10 ms after the first exposure, then one every 10 ms; the
    # station's plausibility gate holds the first `acquire_frames` while it confirms the track
    held = GateLimits().acquire_frames
    assert t[0] == pytest.approx(0.010 * (1 + held))
    np.testing.assert_allclose(np.diff(t), 0.010, atol=1e-12)
    assert len(log) == 3000 - held
    np.testing.assert_array_equal(log.ref_pos_m, np.tile(HOVER_M, (len(log), 1)))


def test_same_seed_same_run_different_seed_different_noise():
    scenario = _short_knock(duration_s=4.0)
    a = run_scenario(scenario, "adrc", "paper", seed=3)
    b = run_scenario(scenario, "adrc", "paper", seed=3)
    c = run_scenario(scenario, "adrc", "paper", seed=4)
    np.testing.assert_array_equal(a.log.array, b.log.array)
    assert {k: v for k, v in a.metrics.items() if k != "wall_seconds"} == {
        k: v for k, v in b.metrics.items() if k != "wall_seconds"
    }
    assert not np.array_equal(a.log.array, c.log.array)


def test_process_pool_gives_the_same_results_as_one_process():
    specs = [RunSpec(_short_knock(duration_s=3.0), c, "paper", 1) for c in ("adrc", "lqr")]
    pooled = run_many(specs, workers=2)
    single = run_many(specs, workers=1)
    for p, s in zip(pooled, single, strict=True):
        assert (p.scenario, p.controller) == (s.scenario, s.controller)
        np.testing.assert_array_equal(p.log.array, s.log.array)


def test_a_snapshot_before_the_knock_continues_exactly_like_a_straight_run():
    scenario = _short_knock(duration_s=5.0)
    straight = run_scenario(scenario, "adrc", "paper", 5, knock_impulse_Ns=0.004, noise=NOISE_OFF)
    paused = Lockstep(scenario, "adrc", "paper", 5, noise=NOISE_OFF)
    paused.advance(3000)  # the knock step: the knock is still pending
    assert paused.step == 3000 and not paused.done
    probe = paused.snapshot()
    probe.set_knock_impulse(0.004)
    probe.advance()
    resumed = probe.result()
    np.testing.assert_array_equal(resumed.log.array, straight.log.array)
    assert resumed.settings["knock_impulse_Ns"] == 0.004
    assert len(paused.log) < len(resumed.log)  # the original is untouched


def test_latency_and_compensation_settings_reach_the_controller():
    scenario = _short_knock(duration_s=1.0)
    run = run_scenario(scenario, "adrc", "60", 0, delay_comp=False)
    assert run.settings["latency_ms"] == pytest.approx(60.0)
    assert run.settings["delay_method"] == "none"
    tuned = run_scenario(scenario, "adrc", "ideal", 0, tau_hat_s=0.025, hover_thrust_norm=0.55)
    assert tuned.settings["tau_hat_ms"] == pytest.approx(25.0)
    assert tuned.settings["hover_thrust_norm"] == 0.55
    assert tuned.settings["latency_ms"] == 0.0


def test_a_knock_too_hard_to_survive_ends_the_run_early():
    run = run_scenario(_short_knock(impulse_Ns=0.2), "adrc", "paper", 0, noise=NOISE_OFF)
    assert run.metrics["balanced"] is False
    assert run.log.fallen
    assert run.metrics["sim_seconds"] < 8.0
    assert run.metrics["knock_peak_r_mm"] > 100.0


def test_find_max_impulse_brackets_the_threshold():
    scenario = _short_knock(duration_s=6.0)
    found = find_max_impulse(
        scenario, "adrc", "paper", 0, hi_Ns=0.02, tol_Ns=0.002, noise=NOISE_OFF
    )
    assert found.best is not None and found.worst is not None
    assert 0.0 < found.best < found.worst <= found.best + 0.002
    assert found.best_run.metrics["balanced"] is True
    fails = run_scenario(
        scenario.with_knock_impulse(found.worst), "adrc", "paper", 0, noise=NOISE_OFF
    )
    assert fails.metrics["balanced"] is False


def test_find_max_latency_searches_upwards_from_the_paper_latency():
    scenario = Scenario("short-hover", 4.0, Hover(HOVER_M))
    found = find_max_latency(scenario, "adrc", 0, tau_hat="match", tol_ms=5.0, noise=NOISE_OFF)
    assert found.evaluations[0] == (40.0, True)
    assert found.best is not None and found.best >= 40.0
    if found.worst is not None:
        assert found.worst - found.best <= 5.0
        assert all(ok == (value <= found.best) for value, ok in found.evaluations)
    assert found.best_run.settings["latency_ms"] == pytest.approx(found.best)
    assert found.best_run.settings["tau_hat_ms"] == pytest.approx(found.best)


def test_recording_has_the_shared_layout_with_truth_beside_the_estimates(tmp_path):
    path = tmp_path / "knock.rrd"
    scenario = _short_knock(duration_s=4.0)
    run = run_scenario(scenario, "adrc", "paper", 0, rrd_path=path, noise=NOISE_OFF)
    rec = read_recording(path)
    for entity in (
        "/world/vehicle",
        "/world/pendulum",
        "/world/reference",
        "/pendulum/r_mm/measured",
        "/pendulum/r_mm/true",
        "/position/x_m/measured",
        "/position/x_m/reference",
        "/attitude/roll_deg/commanded",
        "/attitude/roll_deg/measured",
        "/thrust/commanded_norm",
        "/observer/r_z3/estimate",
        "/observer/r_z3/true",
        "/timing/frame_age_ms",
    ):
        assert "flight_time" in rec[entity], entity
    true_r = np.array([v[0] for v in rec["/pendulum/r_mm/true"]["Scalars:scalars"]])
    np.testing.assert_allclose(true_r, 1e3 * run.log.r_m, rtol=1e-9, atol=1e-9)
    # the knock: 1 N along +X on the pendulum for 10 ms from t = 3 s
    fx = np.array([v[0] for v in rec["/disturbance/force_N/x"]["Scalars:scalars"]])
    t_fx = np.array(rec["/disturbance/force_N/x"]["flight_time"])
    on = t_fx[fx > 0.5]
    assert on.min() == pytest.approx(3.0) and on.max() < 3.01
    np.testing.assert_allclose(fx[fx > 0.5], 1.0)
    ages = [v[0] for v in rec["/timing/frame_age_ms"]["Scalars:scalars"]]
    np.testing.assert_allclose(ages, 10.0)  # the paper profile's mocap latency
    assert math.isfinite(run.metrics["r_mae_mm"])
