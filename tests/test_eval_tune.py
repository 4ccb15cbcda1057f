"""`flypend-eval tune`: the vehicle model, the written config, a small tune from a bad start."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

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
