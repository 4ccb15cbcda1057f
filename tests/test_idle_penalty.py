"""`benchmarks.idle_penalty`: the replay is the lockstep's work, and the CLI's contract."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from benchmarks import idle_penalty


@pytest.fixture(scope="module")
def recording() -> idle_penalty.Recording:
    return idle_penalty.record_inputs("adrc", 120)


def test_the_replay_reproduces_the_lockstep_commands(recording) -> None:
    assert len(recording.calls) == 120
    times = idle_penalty.replay(recording)
    assert times.shape == (120,) and np.all(times > 0.0)


def test_a_replay_that_departs_from_the_lockstep_is_refused(recording) -> None:
    calls = list(recording.calls)
    meas, ref, cmd = calls[60]
    calls[60] = (meas, ref, dataclasses.replace(cmd, thrust_norm=cmd.thrust_norm + 1e-12))
    with pytest.raises(RuntimeError, match="update 60"):
        idle_penalty.replay(dataclasses.replace(recording, calls=calls))


def test_each_gap_really_passes_before_the_update() -> None:
    import time

    for make in (idle_penalty.spin, idle_penalty.sleep):
        wait = make(0.003)
        t0 = time.perf_counter()
        wait()
        assert time.perf_counter() - t0 >= 0.003


def test_json_report(capsys) -> None:
    assert idle_penalty.main(["--json", "--samples", "60", "--gaps-ms", "0.5"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["controller"] == "adrc" and report["timed_samples"] == 48
    assert report["hot"]["ratio"] == 1.0
    assert list(report["after_gap"]) == ["0.5ms"]
    row = report["after_gap"]["0.5ms"]
    for mode in ("spin", "sleep"):
        stats = row[mode]
        assert stats["median_us"] > 0.0 and stats["p90_us"] >= stats["median_us"]
        assert stats["ratio"] == pytest.approx(stats["median_us"] / report["hot"]["median_us"])


@pytest.mark.parametrize(
    "argv", [["--samples", "10"], ["--samples", "x"], ["--gaps-ms", "0"], ["--gaps-ms", "a,2"]]
)
def test_bad_arguments_exit_2(argv, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        idle_penalty.main(argv)
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err
