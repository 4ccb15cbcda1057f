"""What every sweep is made of: the controller cases, one run per job, CSV, τ̂.

A sweep builds `Job`s (a `RunSpec` and the columns it varied), runs them with
`run_job` on a process pool, and gets one JSON-able row per run: what was varied plus
the public metric keys, non-finite floats as None.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.eval.runner import RunSpec
from gcs.station.config import FlypendConfig


@dataclass(frozen=True)
class ControlCase:
    """A controller and whether its latency compensation is on; `name` as in the CLI."""

    controller: str
    delay_comp: bool = True

    @property
    def name(self) -> str:
        return self.controller if self.delay_comp else f"{self.controller}-nocomp"


CASE_NAMES = ("adrc", "adrc-nocomp", "lqr", "lqr-nocomp")


def parse_case(name: str) -> ControlCase:
    """`adrc`, `adrc-nocomp`, `lqr`, `lqr-nocomp` (ValueError otherwise)."""
    key = name.strip().lower()
    if key not in CASE_NAMES:
        raise ValueError(f"unknown controller case {name!r} (known: {', '.join(CASE_NAMES)})")
    controller, _, suffix = key.partition("-")
    return ControlCase(controller, delay_comp=suffix != "nocomp")


def finite(value: Any) -> Any:
    """`value` as JSON takes it: non-finite floats become None, numpy scalars Python ones."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return finite(value.item())
    return value


def _row(spec: RunSpec, extra: dict[str, Any]) -> dict[str, Any]:
    result = spec.run()
    return {**extra, **{k: finite(v) for k, v in result.row().items()}}


@dataclass(frozen=True)
class Job:
    spec: RunSpec
    extra: dict[str, Any]


def run_job(job: Job) -> dict[str, Any]:
    return _row(job.spec, job.extra)


def write_csv(rows: Sequence[dict[str, Any]], path: str | Path | None = None) -> str:
    """The rows as CSV (columns: the union of keys, first-seen order); written to `path`
    when given. Lists and dicts are stored as JSON-ish text."""
    columns: list[str] = []
    for row in rows:
        for key in row:
            if key not in columns:
                columns.append(key)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if row.get(k) is None else row.get(k) for k in columns})
    text = buffer.getvalue()
    if path is not None:
        Path(path).write_text(text, encoding="utf-8")
    return text


def resolve_tau_hat_s(tau_hat: str | float | None, latency_ms: float) -> float | None:
    """τ̂ in seconds: None keeps the config's, "match" is the run's latency, else ms."""
    if tau_hat == "match":
        return latency_ms / 1e3
    if tau_hat is not None:
        return float(tau_hat) / 1e3
    return None


def config_tau_hat_ms(config: FlypendConfig | None) -> float:
    """The τ̂ a config flies with, in ms."""
    cfg = config if config is not None else FlypendConfig()
    return 1e3 * cfg.control.delay.latency_s
