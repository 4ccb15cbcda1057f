"""Sweeps on tiny grids, their CSV/JSON outputs, the CLI's errors and the ideal bound."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest

from gcs.eval import sweep_cli, sweeps
from gcs.eval.ideal_bound import (
    IdealStateFeedback,
    capture_impulse_Ns,
    ideal_bound,
    planar_capture_impulse_Ns,
    simulate_ideal_knocks,
    unstable_pole_1_s,
)
from gcs.eval.progress import Progress, parallel_map
from gcs.eval.sweep_summary import format_summary
from vehicle_sim.batch import BatchSim
from vehicle_sim.params import SimParams

ADRC = sweeps.ControlCase("adrc")


# --- ideal bound ---------------------------------------------------------------------------


def test_closed_form_bound_is_the_papers_vehicle_figure() -> None:
    lam = unstable_pole_1_s(0.39)
    assert lam == pytest.approx(math.sqrt(3 * 9.81 / (4 * 0.39)))
    j = capture_impulse_Ns(0.0135, 0.39, 13.1)
    assert j == pytest.approx(4 * 0.0135 * 0.39 * lam / 3 * 13.1 / 9.81)
    assert 0.039 < j < 0.042
    # linear in the acceleration limit and the rod's mass, like sqrt(L) in its length
    assert capture_impulse_Ns(0.0135, 0.39, 6.55) == pytest.approx(j / 2)
    assert capture_impulse_Ns(0.027, 0.39, 13.1) == pytest.approx(2 * j)
    assert capture_impulse_Ns(0.0135, 4 * 0.39, 13.1) == pytest.approx(2 * j)


def test_closed_form_agrees_with_bisection_on_the_linear_planar_pendulum() -> None:
    closed = capture_impulse_Ns(0.0135, 0.39, 13.1)
    numeric = planar_capture_impulse_Ns(
        0.0135, 0.39, 13.1, fall_tilt_deg=None, horizon_s=8.0, tol_Ns=1e-4
    )
    assert numeric == pytest.approx(closed, rel=0.01)


def test_a_blind_interval_shrinks_the_capture_region_by_the_unstable_mode_growth() -> None:
    # Blind for τ the pivot does not move and ξ = φ + φ̇/λ grows as e^{λτ}: the largest
    # knock caught shrinks by e^{-λτ}. Checked by bisection on the planar rod.
    lam = unstable_pole_1_s(0.39)
    delay_free = capture_impulse_Ns(0.0135, 0.39, 13.1)
    for tau_s in (0.04, 0.1):
        closed = capture_impulse_Ns(0.0135, 0.39, 13.1, latency_s=tau_s)
        assert closed == pytest.approx(delay_free * math.exp(-lam * tau_s))
        numeric = planar_capture_impulse_Ns(
            0.0135, 0.39, 13.1, fall_tilt_deg=None, latency_s=tau_s, horizon_s=8.0, tol_Ns=1e-4
        )
        assert numeric == pytest.approx(closed, rel=0.01)


def test_the_ideal_controller_blind_for_the_latency_holds_its_command_and_less() -> None:
    params = SimParams()
    knocks = np.array([0.011, 0.014])
    ok = simulate_ideal_knocks(knocks, params, horizon_s=4.0)
    blind = simulate_ideal_knocks(knocks, params, horizon_s=4.0, latency_s=0.04)
    assert ok.tolist() == [True, True]
    assert blind.tolist() == [True, False]
    # while blind it repeats its last command, whatever the truth does meanwhile
    ctrl = IdealStateFeedback(params)
    sim = BatchSim(1, params)
    sim.reset(r_m=np.zeros(1), s_m=np.zeros(1))
    quats, thrust = ctrl.commands(sim)
    sim.reset(r_m=np.full(1, 0.05), s_m=np.zeros(1))
    ctrl.blind = True
    held_quats, held_thrust = ctrl.commands(sim)
    np.testing.assert_array_equal(held_quats, quats)
    np.testing.assert_array_equal(held_thrust, thrust)
    ctrl.blind = False
    assert not np.array_equal(ctrl.commands(sim)[0], quats)


def test_fall_limit_nonlinearity_and_lag_only_lower_the_planar_bound() -> None:
    kw = {"tol_Ns": 2e-4, "horizon_s": 5.0}
    closed = capture_impulse_Ns(0.0135, 0.39, 13.1)
    fall45 = planar_capture_impulse_Ns(0.0135, 0.39, 13.1, **kw)
    nonlinear = planar_capture_impulse_Ns(0.0135, 0.39, 13.1, nonlinear=True, **kw)
    lagged = planar_capture_impulse_Ns(
        0.0135, 0.39, 13.1, nonlinear=True, actuator_lag_s=0.05, **kw
    )
    assert lagged < nonlinear < fall45 < closed
    assert fall45 > 0.8 * closed


def test_delay_free_controller_on_the_simulator_holds_small_knocks_not_impossible_ones() -> None:
    closed = capture_impulse_Ns(0.0135, 0.39, 13.1)
    ok = simulate_ideal_knocks(np.array([0.0, 0.002, 1.2 * closed]), horizon_s=3.0)
    assert ok.tolist() == [True, True, False]


def test_ideal_bound_without_simulation_reports_every_estimate() -> None:
    bound = ideal_bound(SimParams(), simulate=False, tilt_limit_deg=35.0)
    d = bound.as_dict()
    assert d["simulated_Ns"] is None
    assert d["planar_nonlinear_Ns"] < d["planar_linear_Ns"] < d["closed_form_Ns"]
    at_tilt = capture_impulse_Ns(0.0135, 0.39, 9.81 * math.tan(math.radians(35.0)))
    assert d["closed_form_at_tilt_limit_Ns"] == pytest.approx(at_tilt)
    assert "closed form" in d["method"]


# --- latency -------------------------------------------------------------------------------


def test_balanced_band_around_the_paper_latency() -> None:
    grid = [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0]
    ok = [False, False, True, True, True, True, False, True, False]
    band = sweeps.balanced_band(list(zip(grid, ok, strict=True)))
    assert band["min_balanced_latency_ms"] == 20.0
    assert band["max_balanced_latency_ms"] == 50.0
    assert band["first_unbalanced_above_ms"] == 60.0
    assert band["balanced_latencies_ms"] == [20.0, 30.0, 40.0, 50.0, 70.0]
    # 40 ms itself failing: the band of the balanced latency nearest to it
    near = sweeps.balanced_band([(0.0, True), (10.0, True), (40.0, False), (60.0, True)])
    assert (near["min_balanced_latency_ms"], near["max_balanced_latency_ms"]) == (60.0, 60.0)
    # balanced to the end of the grid: no failure above
    top = sweeps.balanced_band([(30.0, True), (50.0, True)])
    assert top["max_balanced_latency_ms"] == 50.0 and top["first_unbalanced_above_ms"] is None
    assert sweeps.balanced_band([(0.0, False)])["max_balanced_latency_ms"] is None


def test_latency_grid_and_cases() -> None:
    assert sweeps.latency_grid_ms(150.0, 10.0) == [10.0 * i for i in range(16)]
    assert sweeps.latency_grid_ms(25.0, 10.0, 5.0) == [5.0, 15.0, 25.0]
    with pytest.raises(ValueError):
        sweeps.latency_grid_ms(10.0, 0.0)
    assert sweeps.parse_case("adrc-nocomp") == sweeps.ControlCase("adrc", delay_comp=False)
    assert sweeps.parse_case("LQR").name == "lqr"
    with pytest.raises(ValueError, match="known"):
        sweeps.parse_case("pid")


def test_latency_sweep_two_latencies() -> None:
    doc = sweeps.latency_sweep(
        [0.0, 400.0], scenarios=["hover"], cases=[ADRC], workers=2, progress=False
    )
    assert [r["latency_ms"] for r in doc["runs"]] == [0.0, 400.0]
    ok = {r["latency_ms"]: r["balanced"] for r in doc["runs"]}
    assert ok[400.0] is False  # 400 ms is ~1.7 s of the rod's unstable time constants
    (limit,) = doc["limits"]
    assert limit["case"] == "adrc" and limit["scenario"] == "hover"
    assert limit["first_unbalanced_above_ms"] == (400.0 if ok[0.0] else None)
    assert limit["max_balanced_latency_ms"] == (0.0 if ok[0.0] else None)
    assert limit["balanced_latencies_ms"] == ([0.0] if ok[0.0] else [])
    assert doc["settings"]["tau_hat_ms"] == pytest.approx(40.0)
    json.dumps(doc)  # JSON-able as it is


# --- knock ---------------------------------------------------------------------------------


def test_knock_sweep_short_bisection_against_the_bound() -> None:
    doc = sweeps.knock_sweep(
        cases=[ADRC], hi_Ns=0.004, tol_Ns=0.004, simulate_bound=False, workers=1, progress=False
    )
    (found,) = doc["controllers"]
    runs = doc["runs"]
    assert found["bisection_runs"] == len(runs) >= 2
    assert runs[0]["impulse_Ns"] == 0.0
    balanced = [r["impulse_Ns"] for r in runs if r["balanced"]]
    failed = [r["impulse_Ns"] for r in runs if not r["balanced"]]
    assert found["knock_max_impulse_Ns"] == (max(balanced) if balanced else None)
    assert found["smallest_unbalanced_Ns"] == (min(failed) if failed else None)
    if balanced and failed:
        assert max(balanced) < min(failed)
    bound = doc["ideal_bound"]
    if found["knock_max_impulse_Ns"] is not None:
        expected = found["knock_max_impulse_Ns"] / bound["closed_form_Ns"]
        assert found["ratio_to_closed_form"] == pytest.approx(expected)
    assert found["ratio_to_simulated_ideal"] is None  # not simulated in this run
    assert found["ratio_to_simulated_ideal_at_latency"] is None
    assert bound["latency_s"] == pytest.approx(0.04)  # the paper profile
    assert bound["closed_form_at_latency_Ns"] < bound["closed_form_Ns"]
    text = format_summary(doc)
    assert "blind for the sweep's 40 ms latency: closed form" in text
    assert "/at_latency" in text
    # a result file written before the latency bound existed still prints
    for key in ("latency_s", "closed_form_at_latency_Ns", "simulated_at_latency_Ns"):
        del bound[key]
    del found["ratio_to_simulated_ideal_at_latency"]
    assert "blind for" not in format_summary(doc)


def test_knock_sweep_needs_a_knock() -> None:
    with pytest.raises(ValueError, match="no knock"):
        sweeps.knock_sweep(scenario="hover", progress=False)


# --- Monte Carlo ---------------------------------------------------------------------------


def test_draws_are_seeded_per_flight_and_inside_the_ranges() -> None:
    ranges = sweeps.MonteCarloRanges()
    a = sweeps.draw_flights(6, seed=1, ranges=ranges)
    assert a == sweeps.draw_flights(6, seed=1, ranges=ranges)
    assert a[:2] == sweeps.draw_flights(2, seed=1, ranges=ranges)
    assert a != sweeps.draw_flights(6, seed=2, ranges=ranges)
    nominal = SimParams()
    for d in a:
        assert abs(d.vehicle_mass_kg / 0.55 - 1) <= 0.1
        assert abs(d.Jxx_kg_m2 / 0.0023 - 1) <= 0.1
        assert abs(d.pendulum_length_m / 0.39 - 1) <= 0.1
        assert abs(d.pendulum_mass_kg / 0.0135 - 1) <= 0.1
        assert 20.0 <= d.latency_ms <= 80.0
        assert abs(d.hover_thrust_estimate_norm / d.true_hover_thrust_norm - 1) <= 0.1
        p = d.sim_params()
        assert p.max_rpm == pytest.approx(nominal.max_rpm)  # the same motors
        assert p.hover_thrust_norm == pytest.approx(d.true_hover_thrust_norm)
        assert p.pendulum.com_length_m == d.pendulum_length_m
    heavy = max(a, key=lambda d: d.vehicle_mass_kg + d.pendulum_mass_kg)
    light = min(a, key=lambda d: d.vehicle_mass_kg + d.pendulum_mass_kg)
    assert heavy.true_hover_thrust_norm > light.true_hover_thrust_norm


def test_distribution_ignores_missing_values() -> None:
    d = sweeps.distribution([1.0, None, 3.0, float("nan"), 2.0])
    assert d["n"] == 3 and d["median"] == 2.0 and d["mean"] == 2.0
    assert d["p5"] == pytest.approx(1.1) and d["p95"] == pytest.approx(2.9)
    assert sweeps.distribution([None])["median"] is None


def test_montecarlo_four_short_flights() -> None:
    doc = sweeps.montecarlo(4, controllers=[ADRC], duration_s=12.0, workers=2, progress=False)
    assert [r["flight"] for r in doc["runs"]] == [0, 1, 2, 3]
    (summary,) = doc["summary"]
    balanced = [r for r in doc["runs"] if r["balanced"]]
    assert summary["flights"] == 4
    assert summary["success_rate"] == len(balanced) / 4
    assert summary["failed_flights"] == [r["flight"] for r in doc["runs"] if not r["balanced"]]
    assert summary["metrics"]["r_mae_mm"]["n"] == sum(
        1 for r in balanced if r["r_mae_mm"] is not None
    )
    assert all(r["sim_seconds"] <= 12.0 + 1e-9 for r in doc["runs"])
    by_latency = summary["success_by_latency_ms"]
    assert sum(b["flights"] for b in by_latency) == 4
    assert by_latency[0]["from_ms"] == 20.0 and by_latency[-1]["to_ms"] == 80.0
    assert doc["settings"]["duration_s"] == 12.0


def test_montecarlo_tau_hat_follows_the_drawn_latency_when_matched() -> None:
    doc = sweeps.montecarlo(
        2, controllers=[ADRC], duration_s=2.0, tau_hat="match", workers=1, progress=False
    )
    assert [r["tau_hat_ms"] for r in doc["runs"]] == [
        pytest.approx(r["latency_ms"]) for r in doc["runs"]
    ]
    fixed = sweeps.montecarlo(2, controllers=[ADRC], duration_s=2.0, workers=1, progress=False)
    assert [r["tau_hat_ms"] for r in fixed["runs"]] == [pytest.approx(40.0)] * 2


def test_montecarlo_refuses_a_flight_that_ends_before_its_knock() -> None:
    with pytest.raises(ValueError, match="before the knock"):
        sweeps.montecarlo(2, scenario="knock", duration_s=10.0, progress=False)


# --- outputs, CLI, progress ----------------------------------------------------------------


def test_write_csv_takes_the_union_of_columns() -> None:
    text = sweeps.write_csv([{"a": 1, "b": None}, {"a": 2, "c": True}])
    rows = list(csv.DictReader(io.StringIO(text)))
    assert rows == [{"a": "1", "b": "", "c": ""}, {"a": "2", "b": "", "c": "True"}]


def test_cli_latency_sweep_writes_json_and_csv(tmp_path, capsys) -> None:
    out = tmp_path / "sweep"
    argv = ["sweep", "latency", "--max-ms", "400", "--step-ms", "400", "--scenarios", "hover"]
    argv += ["--cases", "adrc", "--quiet", "--out", str(out), "--csv", str(tmp_path / "x.csv")]
    assert sweep_cli.main([*argv, "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    on_disk = json.loads((out / "latency.json").read_text())
    assert printed["limits"] == on_disk["limits"]
    rows = list(csv.DictReader((out / "latency.csv").open()))
    assert [float(r["latency_ms"]) for r in rows] == [0.0, 400.0]
    assert rows[1]["balanced"] == "False"
    assert {"case", "scenario", "controller", "x_mae_mm"} <= set(rows[0])
    assert (tmp_path / "x.csv").read_text() == (out / "latency.csv").read_text()


@pytest.mark.parametrize(
    "argv",
    [
        ["sweep", "latency", "--step-ms", "0"],
        ["sweep", "latency", "--min-ms", "50", "--max-ms", "10"],
        ["sweep", "latency", "--cases", "pid"],
        ["sweep", "montecarlo", "--latency-ms", "80:20"],
        ["sweep", "montecarlo", "--scenario", "knock", "--duration", "10"],
        ["sweep", "knock", "--latency", "fast"],
        ["sweep", "knock", "--config", "/nonexistent/flypend.toml"],
        ["sweep", "warp"],
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(argv, capsys) -> None:
    try:
        code = sweep_cli.main([*argv, "--quiet"] if argv[1] != "warp" else argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_progress_on_a_pipe_prints_tenths_only() -> None:
    stream = io.StringIO()
    bar = Progress(40, "test", stream=stream)
    for _ in range(40):
        bar.advance()
    lines = stream.getvalue().splitlines()
    assert 2 <= len(lines) <= 11
    assert lines[-1].startswith("test [") and "40/40" in lines[-1]
    quiet = io.StringIO()
    Progress(3, "q", stream=quiet, enabled=False).advance()
    assert quiet.getvalue() == ""


def _square(x: int) -> int:
    return x * x


def test_parallel_map_keeps_the_order_and_ticks_once_per_item() -> None:
    stream = io.StringIO()
    bar = Progress(7, "map", stream=stream)
    assert parallel_map(_square, list(range(7)), workers=2, progress=bar) == [
        i * i for i in range(7)
    ]
    assert bar.done == 7
