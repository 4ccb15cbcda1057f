"""The run folder: timestamped and never reused, the event log, timing summary, JSON output."""

import datetime as dt
import io
import json
import math

import numpy as np
import pytest

from gcs.station.flight_log import (
    FRAME_COLUMNS,
    EventLog,
    FrameRecorder,
    new_run_dir,
    read_events,
    timing_summary,
    write_json,
)


def test_run_dirs_are_timestamped_and_never_reused(tmp_path):
    now = dt.datetime(2026, 12, 12, 5, 30, 1)
    a = new_run_dir(tmp_path / "runs", now)
    b = new_run_dir(tmp_path / "runs", now)
    assert a.name == "20261212-053001" and b.name == "20261212-053001-2"
    assert a.is_dir() and b.is_dir()


def test_event_log_round_trips_and_echoes(tmp_path):
    echo = io.StringIO()
    log = EventLog(tmp_path / "events.log", echo=echo)
    log.write(1.25, "warn", "mission", "vehicle missing from mocap: flying on the estimate")
    log.write(2.5, "info", "land", "mission -> land: mission complete")
    log.close()
    assert read_events(tmp_path / "events.log") == [
        (1.25, "warn", "mission", "vehicle missing from mocap: flying on the estimate"),
        (2.5, "info", "land", "mission -> land: mission complete"),
    ]
    assert echo.getvalue().count("flypend-gcs:") == 2


def test_timing_summary_in_milliseconds(tmp_path):
    rec = FrameRecorder()
    for i in range(100):
        compute_s = 0.0002 if i < 99 else 0.005
        rec.add(i * 0.01, i * 0.01, compute_s, compute_s, 0.0001, float(i % 2), *([0.0] * 8))
    summary = timing_summary(rec, [0.0003] * 50)
    assert summary["frames"] == 100 and summary["setpoints"] == 50
    assert summary["compute_median_ms"] == pytest.approx(0.2)
    assert summary["compute_max_ms"] == pytest.approx(5.0)
    assert summary["frame_age_median_ms"] == pytest.approx(0.3)
    assert summary["jitter_median_ms"] == pytest.approx(0.1)
    rec.save(tmp_path / "frames.npz")
    saved = np.load(tmp_path / "frames.npz")
    assert set(saved.files) == set(FRAME_COLUMNS)
    np.testing.assert_allclose(saved["compute_s"], rec.column("compute_s"))


def test_write_json_turns_non_finite_into_null(tmp_path):
    write_json(tmp_path / "m.json", {"a": math.nan, "b": np.float64(2.5), "c": None, "d": True})
    assert json.loads((tmp_path / "m.json").read_text()) == {
        "a": None,
        "b": 2.5,
        "c": None,
        "d": True,
    }
