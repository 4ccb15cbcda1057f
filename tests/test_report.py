"""`flypend-eval report`: the PNGs are written, and a missing matplotlib is one line, exit 2."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from gcs.eval import sweep_cli
from gcs.eval.frame_collector import FrameCollector
from gcs.eval.runner import run_scenario

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = (
    "fig04_pendulum.png",
    "fig05_position.png",
    "fig06_roll.png",
    "fig07_pitch.png",
    "fig08_disturbance.png",
    "fig09_fr_estimate.png",
    "fig10_circle_tracking.png",
    "fig11_circle_pendulum.png",
    "fig12_circle_attitude.png",
)


def test_frame_collector_keeps_estimates_and_truth_per_frame() -> None:
    collector = FrameCollector()
    result = run_scenario("hover", "adrc", "paper", 0, telemetry=collector)
    series = collector.series()
    n = len(result.log)
    assert len(series["t_s"]) == n > 0
    assert np.allclose(series["r_m"], result.log.r_m)
    assert np.allclose(series["x_m"], result.log.pos_m[:, 0])
    assert np.all(np.isfinite(series["est_r_z3"]))
    assert np.isfinite(series["true_r_z3"][1:]).all()  # differenced: from the 2nd frame on
    assert np.all(np.isfinite(series["cmd_pitch_rad"]))


def test_report_writes_the_paper_figures(tmp_path, capsys) -> None:
    pytest.importorskip("matplotlib", reason="the report needs the [plots] extra")
    out = tmp_path / "report"
    assert sweep_cli.main(["report", "--out", str(out), "--workers", "2"]) == 0
    printed = capsys.readouterr().out.split()
    for name in FIGURES:
        path = out / name
        assert str(path) in printed
        data = path.read_bytes()
        assert data.startswith(PNG_MAGIC)
        assert len(data) > 20_000  # a drawn figure, not an empty canvas
    table = (out / "metrics.txt").read_text().splitlines()
    assert len(table) == 5
    assert {line.split()[0] for line in table[1:]} == {"paper", "circle"}


def test_report_without_matplotlib_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    code = sweep_cli.main(["report", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert "matplotlib" in err and "[plots]" in err
    assert not (tmp_path / "r").exists()  # nothing flown or written before the check
