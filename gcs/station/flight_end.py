"""The end of a realtime flight: the metrics, the run files, health.json, the result.

`FlightEnd` is the part of `gcs.station.shell.GroundStation` that runs once the loop has
stopped. A write that fails (a full disk) never raises: the file is named incomplete and
the exit status says so (3).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.core.metrics import FlightLog, compute_metrics
from gcs.station.flight_log import FrameRecorder, RunFiles, timing_summary, write_json
from gcs.station.run_health import anomalies, counters_of, describe
from gcs.station.supervisor import Event, Phase

# Exit status of a flight that went well but left some run files incomplete (a full disk).
EXIT_INCOMPLETE_FILES = 3
HEALTH_FILE = "health.json"


@dataclass
class FlightResult:
    exit_code: int
    phase: Phase
    failsafes: list[str]
    events: list[Event]
    log: FlightLog
    metrics: dict[str, Any] | None
    timing: dict[str, Any]
    interrupted: bool
    mission_completed: bool
    frames: FrameRecorder
    setpoint_ages_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    vehicle_armed: bool = False  # at the end: the last heartbeat, or a newer arm/disarm ACK
    vehicle_landed_state: int = 0  # MAV_LANDED_STATE at the end (1 on the ground)
    # Every counter of the flight (health.json) and the run files left incomplete: name ->
    # what happened to it.
    health: dict[str, Any] = field(default_factory=dict)
    incomplete_files: dict[str, str] = field(default_factory=dict)


def address_text(address: tuple) -> str:
    host, port = address[0], address[1]
    host = f"[{host}]" if ":" in host else host
    return f"{host}:{port}" if port is not None else host


class FlightEnd:
    """The end-of-flight half of the ground station (mixed into `GroundStation`)."""

    settings: Any
    supervisor: Any
    link: Any
    mocap: Any
    telemetry: Any
    events: Any
    frames: FrameRecorder
    log: FlightLog
    setpoint_ages: Any
    mission: Any
    require_pendulum: bool

    def _result(self, wall_s: float) -> FlightResult:
        sup = self.supervisor
        self.log.finished = sup.mission_completed and not sup.failsafes
        self.log.sim_seconds = float(self.log.t_s[-1]) if len(self.log) else 0.0
        self.log.wall_seconds = wall_s
        metrics = (
            compute_metrics(self.log, self.mission, pendulum=self.require_pendulum)
            if len(self.log)
            else None
        )
        setpoint_ages_s = self.setpoint_ages.column("age_s")
        timing = timing_summary(self.frames, setpoint_ages_s)
        health = self._health()
        timing["mocap"] = health["mocap_receiver"]
        timing["link"] = health["link"]
        exit_code = sup.exit_code
        balanced = metrics is not None and bool(metrics.get("balanced"))
        if exit_code == 0 and self.require_pendulum and not balanced:
            exit_code = 1
        t_end = self.now_s()
        still_armed = self._link_state(self.clock()).armed
        if still_armed:
            self._event(t_end, "error", "THE VEHICLE IS STILL ARMED: disarm it by hand")
            if exit_code in (0, 130):
                exit_code = 1
        self._log_counters(t_end)
        files = self.settings.run_files
        incomplete: dict[str, str] = {}
        if files is not None:
            self._save(files.frames, self.frames.save, incomplete)
            if metrics is not None:
                self._save(files.metrics, lambda p: write_json(p, metrics), incomplete)
            flat = {k: v for k, v in timing.items() if not isinstance(v, dict)}
            self._save(files.folder / "timing.json", lambda p: write_json(p, flat), incomplete)
            incomplete.update(self._incomplete_during_flight(files))
            health["incomplete_files"] = dict(incomplete)
            self._save(files.folder / HEALTH_FILE, lambda p: write_json(p, health), incomplete)
            health["incomplete_files"] = dict(incomplete)
            if incomplete:
                listed = "; ".join(f"{name} ({why})" for name, why in incomplete.items())
                self._event(t_end, "error", f"incomplete run files: {listed}")
        # The run's files are written: the spill files go, except those that hold rows a
        # file could not be written with.
        self.frames.store.load_spill(delete="frames.npz" not in incomplete)
        self.log.load_spill(delete="metrics.json" not in incomplete)
        self.setpoint_ages.load_spill(delete="timing.json" not in incomplete)
        if self.events is not None:
            self.events.close()
        if exit_code == 0 and incomplete:
            exit_code = EXIT_INCOMPLETE_FILES
        return FlightResult(
            exit_code=exit_code,
            phase=sup.phase,
            failsafes=list(sup.failsafes),
            events=list(sup.events),
            log=self.log,
            metrics=metrics,
            timing=timing,
            interrupted=sup.interrupted,
            mission_completed=sup.mission_completed,
            frames=self.frames,
            setpoint_ages_s=setpoint_ages_s,
            vehicle_armed=still_armed,
            vehicle_landed_state=int(self.link.status.landed_state),
            health=health,
            incomplete_files=incomplete,
        )

    def _health(self) -> dict[str, Any]:
        """Every counter of the flight, by group (health.json, the summary)."""
        tracker = getattr(self.mocap, "tracker", None)
        sender = getattr(tracker, "sender", None)
        return {
            "mocap_receiver": counters_of(getattr(self.mocap, "counters", None)),
            "mocap_sender": address_text(sender) if sender else None,
            "mocap_foreign_senders": [
                address_text(a) for a in getattr(tracker, "foreign_senders", ())
            ],
            "mocap_gate": counters_of(self.gate.counters),
            "link": counters_of(getattr(self.link, "counters", None)),
            "write_errors": self._write_errors(),
        }

    def _log_counters(self, t_s: float) -> None:
        """One events.log line per group of counters with anything unusual in it."""
        groups = {
            "mocap receiver": getattr(self.mocap, "counters", None),
            "mocap gate": self.gate.counters,
            "link": getattr(self.link, "counters", None),
        }
        for name, counters in groups.items():
            values = counters_of(counters)
            if anomalies(values):
                self._event(t_s, "warn", f"{name} counters: {describe(values)}")

    def _save(self, path: Path, write: Callable[[Path], None], incomplete: dict) -> None:
        """Write one run file; a failure (a full disk) is noted, never raised."""
        try:
            write(path)
        except OSError as exc:
            incomplete[path.name] = f"not written: {exc.strerror or exc}"

    def _incomplete_during_flight(self, files: RunFiles) -> dict[str, str]:
        """The files written while flying whose writes failed, and why."""
        out: dict[str, str] = {}
        tlog_error = getattr(self.link, "tlog_error", None)
        if tlog_error:
            out[files.tlog.name] = f"cut short: {tlog_error}"
        if self.events is not None and self.events.write_error:
            lost = self.events.lines_lost
            out[files.events.name] = f"{lost} lines missing: {self.events.write_error}"
        telemetry = self.telemetry
        sink = getattr(telemetry, "sink", None)
        if getattr(sink, "kind", None) == "save":
            name = Path(sink.target).name
            if getattr(telemetry, "last_error", None):
                out[name] = f"recording failed: {telemetry.last_error}"
            elif getattr(telemetry, "dropped", 0):
                out[name] = f"{telemetry.dropped} frames dropped"
            elif out and Path(sink.target).parent.resolve() == files.folder.resolve():
                out[name] = "written to the same full disk: may be cut short"
        return out

    @staticmethod
    def _fileno(obj: Any) -> int | None:
        try:
            fd = obj.fileno()
        except (AttributeError, OSError, ValueError):
            return None
        return fd if isinstance(fd, int) and fd >= 0 else None
