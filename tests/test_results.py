"""Dated result files: written by `--results-dir`, named by kind and UTC time, newest found."""

from __future__ import annotations

import json
from datetime import UTC, datetime

import pytest

from gcs.core.results import latest, load_results, write_result
from gcs.eval.cli import main as eval_main


def test_write_and_find_the_newest(tmp_path):
    first = write_result(tmp_path, "eval", {"x": 1}, ["flypend-eval", "hover"],
                         now=datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC))  # fmt: skip
    second = write_result(tmp_path, "eval", {"x": 2}, ["flypend-eval", "hover"],
                          now=datetime(2026, 1, 2, 3, 4, 6, tzinfo=UTC))  # fmt: skip
    other = write_result(tmp_path, "eval", {"x": 3}, ["flypend-eval", "knock", "--json"],
                         now=datetime(2026, 1, 2, 3, 4, 7, tzinfo=UTC))  # fmt: skip
    assert first.name == "eval-20260102T030405Z.json"
    assert [d["result"]["x"] for d in load_results(tmp_path, "eval")] == [1, 2, 3]
    assert latest(tmp_path, "eval")["path"] == str(other)
    assert latest(tmp_path, "eval", "flypend-eval hover")["path"] == str(second)
    assert latest(tmp_path, "eval", "flypend-eval step") is None
    assert latest(tmp_path, "benchmarks") is None
    doc = json.loads(second.read_text())
    assert doc["command"] == "flypend-eval hover" and doc["host"]["cpus"] >= 1


def test_same_second_gets_a_new_name(tmp_path):
    now = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)
    a = write_result(tmp_path, "eval", {}, ["a"], now=now)
    b = write_result(tmp_path, "eval", {}, ["b"], now=now)
    assert a != b and a.exists() and b.exists()


def test_flypend_eval_writes_its_json_document(tmp_path, capsys):
    code = eval_main(["hover", "--json", "--results-dir", str(tmp_path), "--workers", "1"])
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    (path,) = tmp_path.glob("eval-*.json")
    doc = json.loads(path.read_text())
    assert doc["kind"] == "eval"
    assert doc["command"] == f"flypend-eval hover --json --results-dir {tmp_path} --workers 1"
    assert doc["result"]["runs"] == printed["runs"]


def test_an_unwritable_results_dir_is_one_line_and_exit_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    code = eval_main(["hover", "--results-dir", str(blocker / "sub")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "results directory" in err


@pytest.mark.parametrize("argv", [["--results-dir"], ["nope", "--results-dir", "x"]])
def test_benchmarks_runner_refuses_bad_usage(argv):
    from benchmarks.__main__ import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
