"""The telemetry worker's writer: batches of `TelemetryFrame`s into Rerun columns
(`send_columns`), events as text logs, the static scene and blueprint, and the sink it
records to (a file, a spawned or connected viewer, a served web viewer). It runs in the
worker process (`gcs.station.telemetry_worker`), never on the control path.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import subprocess
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from gcs.core import frames
from gcs.station.telemetry import (
    DEFAULT_CONNECT_URL,
    DEFAULT_WEB_PORT,
    TIMELINE,
    VEHICLE_HALF_SIZE_M,
    TelemetryError,
    TelemetryFrame,
    blueprint,
    parse_sink,
    serve_address,
)


class RerunWriter:
    """The Rerun side, synchronous: opens the sink, logs the static scene, then takes
    batches of frames (`send`) and events. `Telemetry` runs one in its worker process."""

    def __init__(
        self,
        sink: str,
        app_id: str = "flypend",
        *,
        recording_name: str | None = None,
        trail_s: float = 5.0,
        pendulum_length_m: float = 0.39,
        pivot_offset_m: float = 0.07,
    ) -> None:
        import rerun as rr

        self.sink = parse_sink(sink)
        self.dropped = 0
        self.frames_logged = 0
        self.last_error: str | None = None
        self.url: str | None = None
        self._server: subprocess.Popen[bytes] | None = None
        self._trail: deque[tuple[float, float, float, float]] = deque()
        self._trail_s = trail_s
        self._L = pendulum_length_m
        self._pivot_offset = np.array([0.0, 0.0, pivot_offset_m])
        self._last_state: str | None = None
        self._rr = rr
        self._rec = rr.RecordingStream(app_id)
        if recording_name:
            self._rec.send_recording_name(recording_name)
        self._open_sink()
        self._log_static()

    def close(self, timeout_s: float = 10.0) -> None:
        """Flush and disconnect; stop the web server of a `serve` sink."""
        try:
            self._rec.flush(timeout_sec=timeout_s)
            self._rec.disconnect()
        finally:
            if self._server is not None:
                _stop_web_server(self._server)

    def _open_sink(self) -> None:
        rec, kind, target = self._rec, self.sink.kind, self.sink.target
        bp = blueprint()
        if kind == "save":
            path = Path(target)  # type: ignore[arg-type]
            if path.parent and not path.parent.exists():
                path.parent.mkdir(parents=True, exist_ok=True)
            try:
                rec.save(path, default_blueprint=bp)
            except Exception as exc:  # rerun raises its own error types
                raise TelemetryError(f"cannot write recording {path}: {exc}") from None
            self.url = str(path)
        elif kind == "spawn":
            rec.spawn(default_blueprint=bp)
        elif kind == "connect":
            self.url = target or DEFAULT_CONNECT_URL
            rec.connect_grpc(self.url, default_blueprint=bp)
        elif kind == "serve":
            host, port = serve_address(target)
            web_port = DEFAULT_WEB_PORT if target is None else port + 1
            self._server = _start_web_server(host, port, web_port)
            self.url = (
                f"http://{_url_host(host)}:{web_port}/?url=rerun+http://"
                f"{_url_host(host)}:{port}/proxy"
            )
            rec.connect_grpc(f"rerun+http://{_url_host(host)}:{port}/proxy", default_blueprint=bp)

    def _log_static(self) -> None:
        rr, rec = self._rr, self._rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            "world/vehicle/body",
            rr.Boxes3D(half_sizes=[VEHICLE_HALF_SIZE_M], colors=[(90, 140, 220)]),
            static=True,
        )
        series = {
            "pendulum/r_mm/measured": "r measured",
            "pendulum/r_mm/true": "r true",
            "pendulum/s_mm/measured": "s measured",
            "pendulum/s_mm/true": "s true",
            "attitude/roll_deg/commanded": "roll commanded",
            "attitude/roll_deg/measured": "roll measured",
            "attitude/pitch_deg/commanded": "pitch commanded",
            "attitude/pitch_deg/measured": "pitch measured",
        }
        for axis in "xyz":
            for kind in ("measured", "reference", "true"):
                series[f"position/{axis}_m/{kind}"] = f"{axis} {kind}"
        for path, name in series.items():
            rec.log(path, rr.SeriesLines(names=name), static=True)

    # --- batches and events -------------------------------------------------------------

    def event(self, t_s: float, text: str, level: str) -> None:
        rr, rec = self._rr, self._rec
        rec.set_time(TIMELINE, duration=t_s)
        rec.log("events", rr.TextLog(text, level=level))

    def send(self, batch: list[TelemetryFrame]) -> None:
        """Log a batch of frames as columns; a failure drops the batch (counted), never raises."""
        if not batch:
            return
        try:
            self._send_columns(batch)
        except Exception as exc:  # never let the viewer kill the flight
            self.dropped += len(batch)
            self.last_error = repr(exc)
        else:
            self.frames_logged += len(batch)

    def _columns(self, path: str, indexes: Any, columns: Any) -> None:
        self._rec.send_columns(path, indexes=indexes, columns=columns)

    def _send_columns(self, batch: list[TelemetryFrame]) -> None:
        rr, rec = self._rr, self._rec
        n = len(batch)
        t = np.array([f.t_s for f in batch], dtype=float)
        pos = np.array([np.asarray(f.pos_m, dtype=float) for f in batch]).reshape(n, 3)
        quat = np.array([np.asarray(f.quat_wxyz, dtype=float) for f in batch]).reshape(n, 4)
        ref = np.array([np.asarray(f.ref_pos_m, dtype=float) for f in batch]).reshape(n, 3)
        r = np.array([f.r_m for f in batch], dtype=float)
        s = np.array([f.s_m for f in batch], dtype=float)

        def scalars(path: str, values: Any, times: np.ndarray = t) -> None:
            v = np.asarray(values, dtype=float)
            keep = np.isfinite(v)
            if not np.any(keep):
                return
            self._columns(
                path,
                indexes=[rr.TimeColumn(TIMELINE, duration=times[keep])],
                columns=rr.Scalars.columns(scalars=v[keep]),
            )

        def optional(getter: Any) -> np.ndarray:
            return np.array([_nan_if_none(getter(f)) for f in batch], dtype=float)

        index = [rr.TimeColumn(TIMELINE, duration=t)]
        ok = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(quat), axis=1)
        if np.any(ok):
            self._columns(
                "world/vehicle",
                indexes=[rr.TimeColumn(TIMELINE, duration=t[ok])],
                columns=rr.Transform3D.columns(
                    translation=pos[ok], quaternion=quat[ok][:, [1, 2, 3, 0]]
                ),
            )
        self._columns("world/reference", indexes=index, columns=rr.Points3D.columns(positions=ref))
        strips = self._pendulum_strips(batch, pos, quat, r, s)
        good = np.all(np.isfinite(strips), axis=(1, 2))
        if np.any(good):
            self._columns(
                "world/pendulum",
                indexes=[rr.TimeColumn(TIMELINE, duration=t[good])],
                columns=rr.LineStrips3D.columns(strips=strips[good]),
            )
        self._log_trail(t, pos)

        scalars("pendulum/r_mm/measured", 1e3 * r)
        scalars("pendulum/s_mm/measured", 1e3 * s)
        scalars("pendulum/r_mm/true", 1e3 * optional(lambda f: f.true_r_m))
        scalars("pendulum/s_mm/true", 1e3 * optional(lambda f: f.true_s_m))
        true_pos = np.array(
            [np.asarray(f.true_pos_m, float) if f.true_pos_m is not None else [math.nan] * 3
             for f in batch]
        ).reshape(n, 3)  # fmt: skip
        for i, axis in enumerate("xyz"):
            scalars(f"position/{axis}_m/measured", pos[:, i])
            scalars(f"position/{axis}_m/reference", ref[:, i])
            scalars(f"position/{axis}_m/true", true_pos[:, i])
        scalars("attitude/roll_deg/commanded", np.degrees([f.cmd_roll_rad for f in batch]))
        scalars("attitude/roll_deg/measured", np.degrees([f.roll_rad for f in batch]))
        scalars("attitude/pitch_deg/commanded", np.degrees([f.cmd_pitch_rad for f in batch]))
        scalars("attitude/pitch_deg/measured", np.degrees([f.pitch_rad for f in batch]))
        scalars("attitude/yaw_deg/commanded", np.degrees([f.cmd_yaw_rad for f in batch]))
        scalars("thrust/commanded_norm", [f.cmd_thrust_norm for f in batch])
        scalars("thrust/level_norm", optional(lambda f: f.cmd_thrust_level_norm))

        keys = sorted({k for f in batch for k in f.estimates})
        for key in keys:
            scalars(f"observer/{key}/estimate", optional(lambda f, k=key: f.estimates.get(k)))
        true_keys = sorted({k for f in batch for k in f.true_estimates})
        for key in true_keys:
            scalars(f"observer/{key}/true", optional(lambda f, k=key: f.true_estimates.get(k)))
        if any(f.true_disturbance_force_N is not None for f in batch):
            force = np.array(
                [np.asarray(f.true_disturbance_force_N, float)
                 if f.true_disturbance_force_N is not None else [math.nan] * 3 for f in batch]
            ).reshape(n, 3)  # fmt: skip
            for i, axis in enumerate("xyz"):
                scalars(f"disturbance/force_N/{axis}", force[:, i])

        scalars("timing/compute_ms", 1e3 * optional(lambda f: f.compute_s))
        scalars("timing/frame_age_ms", 1e3 * optional(lambda f: f.frame_age_s))
        scalars("timing/jitter_ms", 1e3 * optional(lambda f: f.jitter_s))

        for f in batch:
            if f.supervisor_state is not None and f.supervisor_state != self._last_state:
                self._last_state = f.supervisor_state
                rec.set_time(TIMELINE, duration=f.t_s)
                rec.log("supervisor/state", rr.TextLog(f.supervisor_state, level="INFO"))

    def _pendulum_strips(
        self,
        batch: list[TelemetryFrame],
        pos: np.ndarray,
        quat: np.ndarray,
        r: np.ndarray,
        s: np.ndarray,
    ) -> np.ndarray:
        """(n, 2, 3) pivot -> tip of a uniform rod whose centre of mass is L from the pivot."""
        n = len(batch)
        strips = np.full((n, 2, 3), math.nan)
        L = self._L
        for i, f in enumerate(batch):
            if not (math.isfinite(r[i]) and math.isfinite(s[i])):
                continue
            if f.pivot_m is not None:
                pivot = np.asarray(f.pivot_m, dtype=float)
            elif np.all(np.isfinite(quat[i])):
                pivot = pos[i] + frames.rotate(quat[i], self._pivot_offset)
            else:
                continue
            zeta = math.sqrt(max(0.0, L * L - r[i] ** 2 - s[i] ** 2))
            strips[i, 0] = pivot
            strips[i, 1] = pivot + 2.0 * np.array([r[i], s[i], zeta])
        return strips

    def _log_trail(self, t: np.ndarray, pos: np.ndarray) -> None:
        rr, rec = self._rr, self._rec
        trail = self._trail
        for ti, p in zip(t, pos, strict=True):
            if np.all(np.isfinite(p)):
                trail.append((float(ti), float(p[0]), float(p[1]), float(p[2])))
        while trail and trail[0][0] < t[-1] - self._trail_s:
            trail.popleft()
        if len(trail) >= 2:
            rec.set_time(TIMELINE, duration=float(t[-1]))
            points = np.array([row[1:] for row in trail])
            rec.log("world/trail", rr.LineStrips3D([points], colors=[(230, 160, 40)]))


def _nan_if_none(value: float | None) -> float:
    return math.nan if value is None else float(value)


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def _start_web_server(host: str, port: int, web_port: int) -> subprocess.Popen[bytes]:
    exe = shutil.which("rerun")
    if exe is None:
        raise TelemetryError("telemetry sink serve needs the `rerun` command (rerun-sdk) on PATH")
    cmd = [
        exe,
        "--serve-web",
        "--bind",
        host,
        "--port",
        str(port),
        "--web-viewer-port",
        str(web_port),
    ]
    try:
        # its own process group: the `rerun` on PATH is a Python wrapper that runs the
        # real server as a child, which a signal to the wrapper alone leaves running
        server = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
        )
    except OSError as exc:
        raise TelemetryError(f"cannot start the Rerun web server: {exc}") from None
    time.sleep(0.5)
    if server.poll() is not None:
        raise TelemetryError(f"the Rerun web server on {host}:{port} exited at once (port in use?)")
    return server


def _stop_web_server(server: subprocess.Popen[bytes]) -> None:
    """SIGTERM to the server's whole process group, SIGKILL if it has not gone in 5 s."""
    for sig, wait_s in ((signal.SIGTERM, 5.0), (signal.SIGKILL, None)):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(server.pid, sig)
        try:
            server.wait(timeout=wait_s)
            return
        except subprocess.TimeoutExpired:
            continue
