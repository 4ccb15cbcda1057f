"""The Dask executor: the same Monte Carlo rows as the local pool, seed for seed, on a
two-worker cluster started on loopback; its flag's errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from gcs.eval import sweeps
from gcs.eval.executor import ExecutorError, dask_map, parse_executor

ADRC = sweeps.ControlCase("adrc")


def _without_wall(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k != "wall_seconds"} for row in rows]


def test_parse_executor() -> None:
    assert parse_executor("local").is_local
    spec = parse_executor("dask://127.0.0.1:8786")
    assert (spec.host, spec.port, spec.address) == ("127.0.0.1", 8786, "tcp://127.0.0.1:8786")
    assert str(spec) == "dask://127.0.0.1:8786"
    assert parse_executor("dask://[::1]:9000").address == "tcp://[::1]:9000"
    for bad in ("dask://host", "dask://:8786", "ray://h:1", "dask://h:0", "dask://h:x", "cluster"):
        with pytest.raises(ValueError):
            parse_executor(bad)


@pytest.mark.timeout(120)
def test_montecarlo_on_a_local_dask_cluster_matches_the_local_pool() -> None:
    distributed = pytest.importorskip("distributed")
    kw = {"controllers": (ADRC,), "duration_s": 3.0, "seed": 5, "progress": False}
    local = sweeps.montecarlo(6, workers=2, **kw)
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        address = cluster.scheduler_address.removeprefix("tcp://")
        remote = sweeps.montecarlo(6, executor=f"dask://{address}", **kw)
    assert remote["settings"]["executor"] == f"dask://{address}"
    assert len(remote["runs"]) == 6
    assert _without_wall(remote["runs"]) == _without_wall(local["runs"])
    assert remote["summary"][0]["success_rate"] == local["summary"][0]["success_rate"]
    # the rows differ between seeds, so equality above is not vacuous
    assert len({row["x_mae_mm"] for row in local["runs"]}) > 1


def test_unreachable_scheduler_is_one_line() -> None:
    pytest.importorskip("distributed")
    import socket

    with socket.socket() as s:  # a free port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ExecutorError, match="cannot reach the Dask scheduler"):
        dask_map(abs, [1], parse_executor(f"dask://127.0.0.1:{port}"), timeout_s=2.0)


def test_cli_executor_errors_exit_2() -> None:
    cmd = [sys.executable, "-m", "gcs.eval.cli", "sweep", "montecarlo", "-n", "1", "--quiet"]
    done = subprocess.run(
        [*cmd, "--executor", "ray://x"], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1
    assert "expected local or dask://HOST:PORT" in done.stderr


def test_missing_dask_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import fails as if not installed
    with pytest.raises(ExecutorError, match=r'pip install -e "\.\[cluster\]"'):
        dask_map(abs, [1], parse_executor("dask://127.0.0.1:8786"))
