"""Dated result files: what a measuring command printed with `--json`, kept apart from prose.

`flypend-eval ... --json --results-dir DIR` and `python -m benchmarks --json --results-dir
DIR` each write one file `DIR/<kind>-<UTC time>.json`:

    {"kind": "eval", "command": "flypend-eval hover --json ...", "measured_utc": "...",
     "host": {"cpus": 2, "load_avg_1m": 0.8, "python": "3.11.9", "platform": "..."},
     "result": {... the document the command printed ...}}

The guides quote the newest file of a command (`latest`), so a figure in the docs always
has the command that measures it next to it, and measuring again adds a file instead of
rewriting a paragraph. The repository keeps them under `docs/results/`.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

STAMP_FORMAT = "%Y%m%dT%H%M%SZ"


def check_results_dir(directory: str | Path) -> Path:
    """Create `directory` if needed and make sure a file can be written there (ValueError)."""
    path = Path(directory)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create results directory {path}: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK):
        raise ValueError(f"results directory {path} is not writable")
    return path


def _host() -> dict[str, Any]:
    try:
        load = round(os.getloadavg()[0], 2)
    except OSError:
        load = None
    return {
        "cpus": os.cpu_count(),
        "load_avg_1m": load,
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def write_result(
    directory: str | Path,
    kind: str,
    result: dict[str, Any],
    command: Sequence[str],
    now: datetime | None = None,
) -> Path:
    """Write `result` as a new dated file in `directory` and return its path."""
    folder = check_results_dir(directory)
    now = now or datetime.now(UTC)
    stamp = now.strftime(STAMP_FORMAT)
    path = folder / f"{kind}-{stamp}.json"
    n = 1
    while path.exists():  # two measurements within one second
        n += 1
        path = folder / f"{kind}-{stamp}-{n}.json"
    document = {
        "kind": kind,
        "command": shlex.join(command),
        "measured_utc": now.isoformat(timespec="seconds"),
        "host": _host(),
        "result": result,
    }
    try:
        path.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def load_results(directory: str | Path, kind: str) -> list[dict[str, Any]]:
    """Every result file of `kind` in `directory`, oldest first (by their UTC stamp)."""
    docs = []
    for path in Path(directory).glob(f"{kind}-*.json"):
        doc = json.loads(path.read_text(encoding="utf-8"))
        if doc.get("kind") == kind:
            doc["path"] = str(path)
            docs.append(doc)
    return sorted(docs, key=lambda d: (d["measured_utc"], d["path"]))


def latest(directory: str | Path, kind: str, command: str | None = None) -> dict[str, Any] | None:
    """The newest result file of `kind` (and of exactly `command`, when given), or None."""
    docs = load_results(directory, kind)
    if command is not None:
        docs = [d for d in docs if d["command"] == command]
    return docs[-1] if docs else None
