"""`flypend-eval`: the JSON document, the table, recordings and the exit codes."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from gcs.core.metrics import METRIC_KEYS
from gcs.eval.cli import _rrd_paths, main
from tests.test_telemetry import read_recording


def _json(capsys, argv: list[str]) -> dict:
    assert main(argv) == 0
    out = capsys.readouterr().out
    return json.loads(out)  # exactly one document: json.loads rejects trailing data


def test_json_has_one_row_per_scenario_and_controller_with_every_metric(capsys):
    doc = _json(capsys, ["hover", "--controller", "both", "--json", "--latency", "ideal"])
    runs = doc["runs"]
    assert [(r["scenario"], r["controller"]) for r in runs] == [("hover", "adrc"), ("hover", "lqr")]
    for row in runs:
        assert list(row)[:2] == ["scenario", "controller"]
        assert set(METRIC_KEYS) <= set(row)
        assert isinstance(row["balanced"], bool)
        assert row["sim_seconds"] > 0.0
    assert doc["settings"]["latency_ms"] == 0.0


def test_same_seed_gives_the_same_document(capsys):
    argv = ["knock", "--json", "--seed", "7", "--knock-impulse", "0.012"]
    first, second = _json(capsys, argv), _json(capsys, argv)
    other = _json(capsys, ["knock", "--json", "--seed", "8", "--knock-impulse", "0.012"])

    def strip(doc):
        return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in doc["runs"]]

    assert strip(first) == strip(second)
    assert strip(first) != strip(other)
    assert first["settings"]["knock_impulse_Ns"] == 0.012


def test_table_without_json(capsys):
    assert main(["hover", "--latency", "ideal", "--no-delay-comp", "--noise", "0.1,0.05"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:3] == ["scenario", "ctrl", "balanced"]
    assert out[1].split()[:2] == ["hover", "adrc"]
    assert "compensation off" in out[-1]


def test_rrd_is_written_and_readable(tmp_path, capsys):
    path = tmp_path / "runs" / "hover.rrd"
    assert main(["hover", "--rrd", str(path), "--json"]) == 0
    capsys.readouterr()
    rec = read_recording(path)
    assert len(rec["/pendulum/r_mm/measured"]["Scalars:scalars"]) > 100
    assert "/observer/r_z3/true" in rec and "/world/vehicle" in rec


def test_rrd_names_for_several_runs():
    assert _rrd_paths("out/a.rrd", [("hover", "adrc")]) == ["out/a.rrd"]
    assert _rrd_paths("out/a.rrd", [("hover", "adrc"), ("knock", "lqr")]) == [
        "out/a-hover-adrc.rrd",
        "out/a-knock-lqr.rrd",
    ]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["hovr"], "unknown scenario 'hovr'"),
        (["hover", "--knock-impulse", "abc"], "--knock-impulse"),
        (["hover", "--knock-impulse", "-1"], "--knock-impulse"),
        (["hover", "--seed", "1.5"], "--seed"),
        (["hover", "--latency", "fast"], "bad latency"),
        (["hover", "--latency", "-5"], "bad latency"),
        (["hover", "--controller", "pid"], "--controller"),
        (["hover", "--config", "/nonexistent/flypend.toml"], "cannot read config"),
        (["hover", "--find-max"], "--find-max needs scenarios with a knock"),
        (["knock", "--find-max", "--rrd", "x.rrd"], "--rrd"),
        (["hover", "--workers", "0"], "--workers"),
        (["hover", "--noise", "loud"], "bad noise"),
        (["hover", "--rrd", "/proc/no/such/dir/x.rrd"], "cannot write recording"),
        (["hover", "--noise", "0.5,-1"], "bad noise"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        sys.exit(main(argv))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err
    assert "Traceback" not in err


def test_bad_config_key_is_named(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[control.pendulum]\nomega_c = 6.0\n")
    assert main(["hover", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "control.pendulum.omega_c" in err and err.count("\n") == 1


def test_console_script_exit_code():
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.eval.cli", "nosuch"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("flypend-eval: error: unknown scenario")
    assert proc.stdout == ""


def test_sweep_and_report_are_handed_to_the_sweep_cli(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sweep", "latency", "--no-such-flag"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--no-such-flag" in err
    with pytest.raises(SystemExit) as exc:
        main(["report", "--help"])
    assert exc.value.code == 0
    assert "--out" in capsys.readouterr().out


def test_find_max_row_has_the_largest_impulse_and_the_metrics_of_that_run(capsys):
    doc = _json(capsys, ["knock", "--find-max", "--json"])
    (row,) = doc["runs"]
    assert set(METRIC_KEYS) <= set(row)
    assert row["knock_max_impulse_Ns"] > 0.0
    assert row["balanced"] is True  # the run at the largest survived impulse
    assert row["bisection_runs"] >= 3
