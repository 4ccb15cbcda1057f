"""`flypend-eval tune`: the vehicle model, the written config, a small tune from a bad start."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.core.profiles import parse_latency
from gcs.eval.montecarlo import draw_flights
from gcs.eval.progress import parallel_map
from gcs.eval.sweep_runs import run_job
from gcs.eval.tune import Objective, score, with_values
from gcs.eval.tune_cli import config_toml, main
from gcs.eval.tune_vehicle import VehicleDescription, flight_draws, step_times_s
from gcs.station.config import FlypendConfig, load_config

BAD = """\
[control.pendulum]
omega_c_rad_s = 3.0
omega_o_rad_s = 5.0

[control.position]
omega_c_rad_s = 0.5
omega_o_rad_s = 1.5
"""


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gcs.eval.cli", "tune", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--attitude-t90", "5"], "--attitude-t90"),
        (["--population", "1"], "--population"),
        (["--noise", "a,b"], "--noise"),
        (["--executor", "dask://nowhere"], "--executor"),
        (["--out", "/nonexistent-folder/x.toml"], "cannot write"),
        (["--vehicle", "VEHICLE", "--out", "OUT"], "unknown config key 'vehicle.wheels'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, args: list[str], message: str) -> None:
    vehicle = tmp_path / "v.toml"
    vehicle.write_text("[vehicle]\nwheels = 4\n")
    args = [str(vehicle) if a == "VEHICLE" else str(tmp_path / "o.toml") if a == "OUT" else a
            for a in args]  # fmt: skip
    done = _cli(*args)
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert message in done.stderr


def test_written_config_loads_back_to_the_same_configuration(tmp_path: Path) -> None:
    base = FlypendConfig()
    control = with_values(
        base.control,
        {"pendulum.omega_c_rad_s": 7.123456789012345, "lqr.q_r": 31.0, "lqr.q_x_dot": 1e-4},
    )
    control = dataclasses.replace(control, controller="lqr", tilt_limit_deg=40.0)
    config = dataclasses.replace(base, control=control)
    path = tmp_path / "tuned.toml"
    path.write_text(config_toml(config, ["a header"]))
    assert load_config(path) == config
    assert load_config(path).control.lqr.q_diag[:4] == (31.0, 0.0, 31.0, 0.0)


def test_attitude_loop_is_fitted_to_the_measured_step() -> None:
    desc = VehicleDescription(attitude_t90_s=0.110)
    _, t90 = step_times_s(desc.simulator())
    assert t90 == pytest.approx(0.110, abs=0.003)
    _, t90_default = step_times_s(VehicleDescription().simulator())
    assert t90_default < 0.08
    with pytest.raises(ValueError, match="outside what the simulated attitude loop"):
        VehicleDescription(attitude_t90_s=0.021).simulator()


def test_monte_carlo_draws_follow_the_described_vehicle() -> None:
    bundled = draw_flights(4, 3)
    same = flight_draws(VehicleDescription(), 4, 3)
    heavy = flight_draws(VehicleDescription(vehicle_mass_kg=1.1, pendulum_length_m=0.78), 4, 3)
    for d, (s, _), (h, params) in zip(bundled, same, heavy, strict=True):
        assert s.vehicle_mass_kg == pytest.approx(d.vehicle_mass_kg, rel=1e-12)
        assert s.latency_ms == d.latency_ms and s.seed == d.seed
        assert h.vehicle_mass_kg == pytest.approx(2 * d.vehicle_mass_kg, rel=1e-12)
        assert params.pendulum.com_length_m == pytest.approx(2 * d.pendulum_length_m)


@pytest.mark.timeout(300)
def test_small_tune_from_a_bad_start_writes_a_config_no_worse_than_the_start(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    start_path, out = tmp_path / "bad.toml", tmp_path / "tuned.toml"
    start_path.write_text(BAD)
    code = main(
        ["tune", "--config", str(start_path), "--out", str(out), "--population", "3",
         "--max-generations", "1", "--flights", "2", "--hover-seeds", "1",
         "--hover-duration", "8", "--extra-scenarios", "--verify-seeds", "1",
         "--verify-flights", "1", "--quiet", "--json"]
    )  # fmt: skip
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    (result,) = doc["tune"]
    assert result["generations"] == 1 and result["evaluations"] == 4
    assert result["verification"]["hover_seeds"] == 1
    assert result["verification"]["hover_duration_s"] == 30.0
    assert result["verification"]["montecarlo_flights"] == 1
    tuned = load_config(out)
    assert tuned.control.controller == "adrc"
    # fly the written file again: the objective is deterministic, so it scores exactly
    # what the tuner reported for its best, which is no worse than the start
    objective = Objective(VehicleDescription(), flights=2, hover_seeds=1, duration_s=8.0, extras=())
    again = score(parallel_map(run_job, objective.jobs("adrc", tuned, 0)))
    start_cost = result["start"]["score"]["cost"]
    assert again["cost"] == pytest.approx(result["best"]["score"]["cost"], rel=1e-12)
    assert again["cost"] <= start_cost
    assert tuned.control.pendulum.omega_c_rad_s == pytest.approx(
        result["best"]["values"]["pendulum.omega_c_rad_s"], rel=1e-12
    )


def test_the_knock_is_also_flown_at_the_latency_ranges_top_and_the_circle_fast() -> None:
    desc = VehicleDescription(latency_ms=40.0, latency_range_ms=(20.0, 90.0))
    jobs = Objective(desc, flights=0, hover_seeds=1).jobs("adrc", FlypendConfig(), 0)
    by_role = {job.extra["role"]: job.spec for job in jobs}
    assert set(by_role) == {"hover", "knock", "knock_late", "circle", "circle-fast"}
    assert by_role["knock"].latency == by_role["hover"].latency
    assert by_role["knock_late"].scenario == "knock"
    assert by_role["knock_late"].latency == parse_latency("90")
    assert by_role["circle-fast"].scenario == "circle-fast"

    def row(role: str, balanced: bool = True, **values: float) -> dict:
        return {"role": role, "balanced": balanced, **values}

    hover = row("hover", settling_time_s=2.5, x_mae_mm=8, y_mae_mm=8, r_mae_mm=2, s_mae_mm=2)
    rows = [
        hover,
        row("knock", knock_peak_r_mm=50.0),
        row("knock_late", knock_peak_r_mm=150.0),
        row("circle", track_rmse_mm=25.0),
        row("circle-fast", track_rmse_mm=75.0),
    ]
    s = score(rows)
    assert s["knock_term"] == pytest.approx(1.0)  # (0.5 + 1.5) / 2
    assert s["tracking_term"] == pytest.approx(1.0)  # (0.5 + 1.5) / 2
    assert s["knock_late_peak_r_mm"] == 150.0 and s["circle_fast_track_rmse_mm"] == 75.0
    assert s["cost"] == pytest.approx(1.0 + 0.3 + 0.3)
    # a late knock that falls costs its share of the fixed runs and a fall's term
    fell = score([*rows[:2], row("knock_late", balanced=False), *rows[3:]])
    assert fell["fixed_runs_fallen"] == 1
    assert fell["knock_term"] == pytest.approx((0.5 + 10.0) / 2)
    assert fell["cost"] == pytest.approx(100.0 / 5 + 1.0 + 0.3 * 5.25 + 0.3)


def test_both_controllers_go_into_one_file_flying_the_better(tmp_path: Path) -> None:
    from gcs.eval.tune_cli import _merge

    base = FlypendConfig()
    adrc = dataclasses.replace(
        base, control=with_values(base.control, {"pendulum.omega_c_rad_s": 7.0})
    )
    lqr = dataclasses.replace(base, control=with_values(base.control, {"lqr.q_r": 50.0}))
    results = [
        {"controller": "adrc", "config": adrc, "best": {"score": {"cost": 3.0}}},
        {"controller": "lqr", "config": lqr, "best": {"score": {"cost": 2.0}}},
    ]
    merged = _merge(results)
    assert merged.control.controller == "lqr"
    assert merged.control.pendulum.omega_c_rad_s == 7.0
    assert merged.control.lqr.q_diag[0] == 50.0


def test_vehicle_file_and_flags(tmp_path: Path) -> None:
    from gcs.eval.tune_cli import build_parser, vehicle_from_args
    from gcs.eval.tune_vehicle import load_vehicle

    path = tmp_path / "v.toml"
    path.write_text("[vehicle]\nvehicle_mass_kg = 0.8\nlatency_range_ms = [30, 110]\n")
    assert load_vehicle(path).latency_range_ms == (30.0, 110.0)
    args = build_parser().parse_args(
        ["tune", "--vehicle", str(path), "--mass", "0.9", "--attitude-t90", "95"]
    )
    desc = vehicle_from_args(args)
    assert desc.vehicle_mass_kg == 0.9 and desc.attitude_t90_s == pytest.approx(0.095)
    assert desc.latency_range_ms == (30.0, 110.0)
