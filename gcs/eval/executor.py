"""Where the evaluator's runs execute: the forked local pool, or a Dask distributed cluster.

`--executor local` (the default) is `progress.parallel_map`'s forked process pool on this
machine. `--executor dask://HOST:PORT` hands the same jobs to the Dask distributed
scheduler at that address and gathers the results in submission order, so a sweep, a
Monte Carlo run or a tune is the same document either way: every run depends only on
its own `RunSpec` (seed included), never on which process flew it. Only `wall_seconds`
differs, and the rows are bit-for-bit the same when the workers run the same code on
the same kind of machine (the physics is compiled by numba for the worker's CPU).

Dask distributed rather than Ray: the jobs are plain picklable functions over small
dataclasses, which is what `Client.map` takes; its scheduler and workers are two
pure-Python commands (`dask scheduler`, `dask worker ADDRESS --nthreads 1`) started on any
machine with the project installed, and its in-process `LocalCluster` lets a test start a
real two-process cluster on loopback in a second. Ray brings a large compiled runtime
and its own object store for a workload that needs neither. Dask is optional:
`pip install -e ".[cluster]"`.
"""

from __future__ import annotations

import ipaddress
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

INSTALL_HINT = 'pip install -e ".[cluster]"'
CONNECT_TIMEOUT_S = 10.0


class ExecutorError(ValueError):
    """The executor cannot be used (not installed, unreachable); one line for the user."""


class _Advance(Protocol):
    def advance(self, n: int = 1) -> None: ...


@dataclass(frozen=True)
class ExecutorSpec:
    """`local`, or a Dask scheduler at `host:port`."""

    kind: str = "local"  # "local" | "dask"
    host: str | None = None
    port: int | None = None

    @property
    def is_local(self) -> bool:
        return self.kind == "local"

    @property
    def address(self) -> str | None:
        """The scheduler's address as Dask takes it (`tcp://HOST:PORT`)."""
        if self.is_local:
            return None
        host = f"[{self.host}]" if self.host and ":" in self.host else self.host
        return f"tcp://{host}:{self.port}"

    def __str__(self) -> str:
        return "local" if self.is_local else f"dask://{self.address.removeprefix('tcp://')}"


LOCAL = ExecutorSpec()


def parse_executor(text: str) -> ExecutorSpec:
    """`local` or `dask://HOST:PORT` (HOST a name, an IPv4 or a bracketed IPv6 address)."""
    key = text.strip()
    if key.lower() == "local":
        return LOCAL
    scheme, sep, rest = key.partition("://")
    if not sep or scheme.lower() != "dask":
        raise ValueError(f"bad executor {text!r}: expected local or dask://HOST:PORT")
    if rest.startswith("["):
        host, close, port_text = rest[1:].partition("]")
        port_text = port_text.removeprefix(":") if close else ""
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise ValueError(f"bad executor {text!r}: {host!r} is not an IPv6 address") from None
    else:
        host, _, port_text = rest.rpartition(":")
    if not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(f"bad executor {text!r}: expected dask://HOST:PORT, port 1-65535")
    return ExecutorSpec("dask", host, int(port_text))


def as_executor(value: ExecutorSpec | str | None) -> ExecutorSpec:
    if value is None:
        return LOCAL
    return value if isinstance(value, ExecutorSpec) else parse_executor(value)


def _client(spec: ExecutorSpec, timeout_s: float) -> Any:
    try:
        from distributed import Client
    except ImportError:
        raise ExecutorError(
            f"--executor {spec} needs Dask distributed, which is not installed: {INSTALL_HINT}"
        ) from None
    try:
        return Client(spec.address, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        message = f"cannot reach the Dask scheduler at {spec.address}: {reason}"
        raise ExecutorError(message) from None


def dask_map(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    spec: ExecutorSpec,
    progress: _Advance | None = None,
    timeout_s: float = CONNECT_TIMEOUT_S,
) -> list[Any]:
    """[fn(item) for item in items] on the Dask cluster at `spec`, in order.

    Each item is its own task (`pure=False`: two equal items are still flown twice, as
    the local pool does); a task that raises re-raises here.
    """
    if not (math.isfinite(timeout_s) and timeout_s > 0.0):
        raise ValueError(f"timeout must be positive, got {timeout_s!r}")
    if not items:
        return []
    client = _client(spec, timeout_s)
    from distributed import as_completed

    try:
        futures = client.map(fn, list(items), pure=False)
        where = {future.key: i for i, future in enumerate(futures)}
        results: list[Any] = [None] * len(items)
        for future in as_completed(futures, loop=client.loop):
            results[where[future.key]] = future.result()
            if progress is not None:
                progress.advance()
        return results
    finally:
        client.close()


def _executor_arg(text: str) -> ExecutorSpec:
    import argparse

    try:
        return parse_executor(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_executor_flag(parser: Any) -> None:
    """`--executor local|dask://HOST:PORT` on an argparse parser (the CLIs share it)."""
    parser.add_argument(
        "--executor",
        type=_executor_arg,
        default=LOCAL,
        metavar="local|dask://HOST:PORT",
        help="where the runs execute: the local process pool (--workers), or the Dask "
        'distributed scheduler at HOST:PORT (pip install -e ".[cluster]"); the same '
        "results either way (default: local)",
    )
