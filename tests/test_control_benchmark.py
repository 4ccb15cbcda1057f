"""`python -m benchmarks.control_robustness`: bad arguments are one line and exit 2."""

from __future__ import annotations

import pytest

from benchmarks.control_robustness import main


@pytest.mark.parametrize(
    "argv",
    [
        ["--only", "nope"],
        ["--only", ","],
        ["--only", "montecarlo", "--mc-flights", "3", "--mc-first", "3"],
        ["--targets", "--seeds", "0"],
        ["--only", "circle_fast", "--config", "/nonexistent/flypend.toml"],
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("control_robustness: error:")
