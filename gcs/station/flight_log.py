"""The run folder of one flight and its event log.

runs/<YYYYmmdd-HHMMSS>/
    flight.tlog     every MAVLink message sent and received (the link writes it;
                    `mavlogdump.py flight.tlog` reads it)
    flight.rrd      the Rerun recording (unless --rerun sends it elsewhere)
    events.log      one line per supervisor event: time, level, phase, text
    frames.npz      per-frame loop timing and what the station measured and commanded
    metrics.json    the metrics of docs/conventions.md (missions with a name or file)
    timing.json     the loop's compute time, frame age and jitter (median, p99, max)
    health.json     every counter of the mocap receiver, the plausibility gate and the
                    link, the mocap sender locked onto, and the files left incomplete
    *.spill         only during a flight (or after a crash): the per-frame rows beyond the
                    one block kept in memory, raw float64 (`gcs.core.frame_store.read_spill`):
                    frames.spill (FRAME_COLUMNS), flight_log.spill
                    (gcs.core.metrics.FLIGHT_LOG_COLUMNS), setpoint_ages.spill (one column);
                    deleted once frames.npz and metrics.json are written
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, TextIO

import numpy as np
from numpy.typing import ArrayLike

from gcs.core.cli_toolkit import clean_json
from gcs.core.frame_store import FrameStore


def new_run_dir(runs_dir: str | Path, now: _dt.datetime | None = None) -> Path:
    """A fresh `runs_dir/<timestamp>` (suffixed -2, -3, ... when the name is taken)."""
    stamp = (now or _dt.datetime.now()).strftime("%Y%m%d-%H%M%S")
    base = Path(runs_dir)
    base.mkdir(parents=True, exist_ok=True)
    for n in range(1, 1000):
        path = base / (stamp if n == 1 else f"{stamp}-{n}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise OSError(f"cannot create a run folder under {base}")


@dataclass(frozen=True)
class RunFiles:
    folder: Path

    @property
    def tlog(self) -> Path:
        return self.folder / "flight.tlog"

    @property
    def rrd(self) -> Path:
        return self.folder / "flight.rrd"

    @property
    def events(self) -> Path:
        return self.folder / "events.log"

    @property
    def frames(self) -> Path:
        return self.folder / "frames.npz"

    @property
    def metrics(self) -> Path:
        return self.folder / "metrics.json"

    @property
    def frames_spill(self) -> Path:
        return self.folder / "frames.spill"

    @property
    def flight_log_spill(self) -> Path:
        return self.folder / "flight_log.spill"

    @property
    def setpoint_ages_spill(self) -> Path:
        return self.folder / "setpoint_ages.spill"


class EventLog:
    """Append-only text log, flushed per line so that a crash loses nothing.

    A write that fails (a full disk) never reaches the caller: the log says so once on
    `echo` (or stderr), stops writing the file, and keeps echoing; `write_error` and
    `lines_lost` tell the end-of-run summary that the file is incomplete.
    """

    def __init__(self, path: str | Path, echo: TextIO | None = None) -> None:
        self.path = Path(path)
        self._fh = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 (closed in close())
        self._echo = echo
        self.count = 0
        self.write_error: str | None = None
        self.lines_lost = 0

    def write(self, t_s: float, level: str, phase: str, text: str) -> None:
        line = f"{t_s:9.3f} {level:<5} [{phase}] {text}"
        if self.write_error is None:
            try:
                self._fh.write(line + "\n")
                self._fh.flush()
            except OSError as exc:
                self._failed(exc)
        if self.write_error is not None:
            self.lines_lost += 1
        self.count += 1
        if self._echo is not None:
            print(f"flypend-gcs: {line.strip()}", file=self._echo, flush=True)

    def _failed(self, exc: OSError) -> None:
        self.write_error = f"{self.path}: {exc.strerror or exc}"
        with contextlib.suppress(OSError):
            self._fh.close()
        print(
            f"flypend-gcs: cannot write {self.write_error}; events from here on are only printed",
            file=self._echo or sys.stderr,
            flush=True,
        )

    def close(self) -> None:
        if not self._fh.closed:
            try:
                self._fh.close()
            except OSError as exc:
                self._failed(exc)


def read_events(path: str | Path) -> list[tuple[float, str, str, str]]:
    """(t_s, level, phase, text) of each line of an event log."""
    out = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        t_text, level, rest = line.split(None, 2)
        phase, _, text = rest.partition("] ")
        out.append((float(t_text), level, phase.lstrip("["), text))
    return out


FRAME_COLUMNS = (
    "t_s",  # when the frame was taken (`[station] mocap_time_base`), s since start
    "t_recv_s",  # when its datagram was received, s since start
    "compute_s",  # datagram received -> command ready (and written, when one was sent)
    "frame_age_s",  # time since the newest datagram, when the command was written
    "jitter_s",  # |inter-arrival time - nominal mocap period|
    "sent",  # 1 when a set-point was written for this frame
    "x_m",
    "y_m",
    "z_m",
    "r_m",
    "s_m",
    "cmd_roll_rad",
    "cmd_pitch_rad",
    "cmd_thrust_norm",
)


class FrameRecorder:
    """Per-frame numbers (`FRAME_COLUMNS`), one row per frame, in a `FrameStore`.

    With a `spill_path` at most one block of rows is in memory, the rest in that file;
    `save` writes frames.npz and deletes the file (the rows come back into memory).
    """

    def __init__(self, spill_path: str | Path | None = None) -> None:
        self.store = FrameStore(FRAME_COLUMNS, spill_path=spill_path)

    def add(self, *values: float) -> None:
        self.store.append(values)

    def __len__(self) -> int:
        return len(self.store)

    def array(self) -> np.ndarray:
        return self.store.array()

    def column(self, name: str) -> np.ndarray:
        return self.store.column(name)

    def save(self, path: str | Path) -> None:
        """Write frames.npz (whole or not at all: `atomic_write`), then delete the spill file;
        OSError if the write fails (the spill file stays)."""
        a = self.array()
        with atomic_write(path) as fh:
            np.savez_compressed(fh, **{name: a[:, i] for i, name in enumerate(FRAME_COLUMNS)})
        self.store.load_spill()


def timing_summary(
    recorder: FrameRecorder, setpoint_ages_s: ArrayLike | None = None
) -> dict[str, float | int]:
    """Median / p99 / max of compute time, frame age (per set-point) and jitter, in ms."""
    if not len(recorder):
        return {"frames": 0}
    a = recorder.array()
    compute = a[:, FRAME_COLUMNS.index("compute_s")] * 1e3
    sent = a[:, FRAME_COLUMNS.index("sent")] > 0.5
    ages_s = np.asarray(setpoint_ages_s, dtype=float) if setpoint_ages_s is not None else None
    if ages_s is not None and ages_s.size:
        age = ages_s.reshape(-1) * 1e3
    else:
        age = a[sent, FRAME_COLUMNS.index("frame_age_s")] * 1e3
    jitter = a[:, FRAME_COLUMNS.index("jitter_s")] * 1e3
    out: dict[str, float | int] = {
        "frames": len(a),
        "setpoints": int(np.count_nonzero(sent)),
        "compute_median_ms": float(np.median(compute)),
        "compute_p99_ms": float(np.percentile(compute, 99)),
        "compute_max_ms": float(np.max(compute)),
    }
    if age.size:
        out["frame_age_median_ms"] = float(np.median(age))
        out["frame_age_p99_ms"] = float(np.percentile(age, 99))
    finite = jitter[np.isfinite(jitter)]
    if finite.size:
        out["jitter_median_ms"] = float(np.median(finite))
        out["jitter_p99_ms"] = float(np.percentile(finite, 99))
    return out


@contextlib.contextmanager
def atomic_write(path: str | Path) -> Iterator[BinaryIO]:
    """A binary file that appears at `path` only once everything was written and synced;
    on an error (a full disk) the partial file is removed and the OSError raised, so a
    truncated file never stands where a complete one is expected."""
    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    try:
        with open(tmp, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_json(path: str | Path, data: dict[str, Any]) -> None:
    text = json.dumps(clean_json(data), indent=2) + "\n"
    with atomic_write(path) as fh:
        fh.write(text.encode("utf-8"))
