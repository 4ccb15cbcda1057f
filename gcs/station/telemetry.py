"""The one Rerun layout of flypend, shared by `flypend-gcs` and `flypend-eval --rrd`.

`Telemetry(sink)` takes one `TelemetryFrame` per control frame and events and hands
them to a worker process (`telemetry_worker.py`), which batches them into
`send_columns` calls (`RerunWriter`); the control loop pays for a pickle and a
non-blocking pipe write, and never waits for Rerun or for its GIL. Everything is on the
`flight_time` timeline (seconds since the start of the flight or run).

Entities (units in the last path component where it is not obvious):

    world                        view coordinates (Z up), static
    world/vehicle                Transform3D (measured pose); world/vehicle/body: Boxes3D
    world/pendulum               LineStrips3D, pivot -> tip (measured)
    world/reference              Points3D, the reference position
    world/trail                  LineStrips3D, the last `trail_s` of measured positions
    pendulum/r_mm/{measured,true}, pendulum/s_mm/{measured,true}      (paper Fig. 4)
    position/{x,y,z}_m/{measured,reference,true}                      (Fig. 5, 10)
    attitude/{roll,pitch}_deg/{commanded,measured}, attitude/yaw_deg/commanded (Fig. 6, 7)
    thrust/commanded_norm, thrust/level_norm
    observer/<estimate>/{estimate,true}   controller `estimates()` beside the truth
                                          the simulator knows (Fig. 8, 9)
    disturbance/force_N/{x,y,z}           true external force on the pendulum (simulator)
    supervisor/state                      TextLog, on every change
    events                                TextLog (`log_event`)
    timing/{compute_ms,frame_age_ms,jitter_ms}

Sinks: `save=PATH` (an .rrd file), `spawn` (the native viewer; needs a display),
`connect[=URL]` (a running viewer, default `rerun+http://127.0.0.1:9876/proxy`),
`serve[=[HOST:]PORT]` (a web viewer; starts `rerun --serve-web --bind HOST` with HOST
127.0.0.1 unless given, because the SDK's own `serve_grpc` listens on every interface;
gRPC on PORT, default 9876, and the web page on PORT + 1, default 9090), `off`.
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import select
import struct
import subprocess
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

TIMELINE = "flight_time"
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
DEFAULT_SERVE_HOST = "127.0.0.1"
DEFAULT_SERVE_PORT = 9876
DEFAULT_WEB_PORT = 9090
SINK_KINDS = ("save", "spawn", "connect", "serve", "off")

VEHICLE_HALF_SIZE_M = (0.17, 0.17, 0.03)


class TelemetryError(ValueError):
    """A bad sink string or a sink that cannot be opened, worded for the user."""


@dataclass
class TelemetryFrame:
    """What one control frame shows (W frame, SI units; None = not available)."""

    t_s: float
    pos_m: Any
    quat_wxyz: Any
    r_m: float
    s_m: float
    ref_pos_m: Any
    cmd_roll_rad: float
    cmd_pitch_rad: float
    cmd_yaw_rad: float
    cmd_thrust_norm: float
    roll_rad: float
    pitch_rad: float
    cmd_thrust_level_norm: float | None = None
    pivot_m: Any | None = None
    estimates: Mapping[str, float] = field(default_factory=dict)
    true_estimates: Mapping[str, float] = field(default_factory=dict)
    true_r_m: float | None = None
    true_s_m: float | None = None
    true_pos_m: Any | None = None
    true_disturbance_force_N: Any | None = None  # noqa: N815
    supervisor_state: str | None = None
    compute_s: float | None = None
    frame_age_s: float | None = None
    jitter_s: float | None = None


@dataclass(frozen=True)
class Sink:
    kind: str
    target: str | None = None  # path, URL, or HOST:PORT


def parse_sink(text: str) -> Sink:
    """`save=PATH`, `spawn`, `connect[=URL]`, `serve[=[HOST:]PORT]`, `off`."""
    kind, sep, target = text.strip().partition("=")
    kind = kind.strip().lower()
    if kind not in SINK_KINDS:
        raise TelemetryError(
            f"bad telemetry sink {text!r}: expected save=PATH, spawn, connect[=URL], "
            "serve[=[HOST:]PORT] or off"
        )
    target = target.strip() if sep else None
    if kind == "save" and not target:
        raise TelemetryError("telemetry sink save=PATH needs a path")
    if kind in ("spawn", "off") and target:
        raise TelemetryError(f"telemetry sink {kind} takes no argument, got {text!r}")
    if kind == "serve" and target:
        serve_address(target)
    return Sink(kind, target or None)


def serve_address(target: str | None) -> tuple[str, int]:
    if not target:
        return DEFAULT_SERVE_HOST, DEFAULT_SERVE_PORT
    host, sep, port_text = target.rpartition(":")
    if not sep:
        host, port_text = DEFAULT_SERVE_HOST, target
    host = host.strip("[]") or DEFAULT_SERVE_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise TelemetryError(f"bad serve address {target!r}: expected [HOST:]PORT") from None
    if not 0 < port < 65536:
        raise TelemetryError(f"bad serve port {port} in {target!r}")
    return host, port


def blueprint() -> Any:
    """The dashboard, laid out like the paper's figures."""
    import rerun.blueprint as rrb

    def series(origin: str, name: str) -> Any:
        return rrb.TimeSeriesView(origin=origin, name=name)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="3D: vehicle, pendulum, reference"),
                rrb.TextLogView(origin="/", contents=["supervisor/**", "events"], name="events"),
                row_shares=[3, 1],
            ),
            rrb.Grid(
                series("pendulum/r_mm", "pendulum r (mm), Fig. 4"),
                series("pendulum/s_mm", "pendulum s (mm), Fig. 4"),
                series("position/x_m", "x vs reference (m), Fig. 5"),
                series("position/y_m", "y vs reference (m), Fig. 5"),
                series("attitude/roll_deg", "roll commanded / measured (deg), Fig. 6"),
                series("attitude/pitch_deg", "pitch commanded / measured (deg), Fig. 7"),
                rrb.TimeSeriesView(
                    origin="observer",
                    contents=["+ $origin/r_z3/**", "+ $origin/s_z3/**"],
                    name="middle-loop disturbance f_r, f_s vs truth (m/s²), Fig. 8a, 9",
                ),
                rrb.TimeSeriesView(
                    origin="observer",
                    contents=["+ $origin/x_z3/**", "+ $origin/y_z3/**"],
                    name="outer-loop disturbance f_x, f_y (m/s²), Fig. 8b",
                ),
                series("disturbance", "true disturbance on the pendulum (N)"),
                series("position/z_m", "z vs reference (m)"),
                series("thrust", "collective thrust (normalised)"),
                series("timing", "loop timing (ms)"),
                grid_columns=2,
            ),
            column_shares=[2, 3],
        ),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=False,
    )


_RECORD_HEADER = struct.Struct("<I")
# A stalled viewer costs the station memory up to this, then frames (counted), never time.
MAX_PENDING_BYTES = 32 << 20
WORKER_START_TIMEOUT_S = 60.0


def encode_record(obj: Any) -> bytes:
    """One length-prefixed pickle, the unit on the pipe to the worker."""
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return _RECORD_HEADER.pack(len(data)) + data


class RecordReader:
    """Length-prefixed pickles from a pipe; `eof` once the writer has closed it."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._buf = bytearray()
        self.eof = False

    def read(self, timeout_s: float | None) -> list[Any]:
        """The records complete after waiting up to `timeout_s` for more bytes."""
        if not self.eof:
            ready, _, _ = select.select([self._fd], [], [], timeout_s)
            if ready:
                chunk = os.read(self._fd, 1 << 20)
                if chunk:
                    self._buf += chunk
                else:
                    self.eof = True
        out = []
        buf = self._buf
        at = 0
        size = _RECORD_HEADER.size
        while len(buf) - at >= size:
            (n,) = _RECORD_HEADER.unpack_from(buf, at)
            if len(buf) - at - size < n:
                break
            out.append(pickle.loads(buf[at + size : at + size + n]))
            at += size + n
        del buf[:at]
        return out


class Telemetry:
    """Rerun telemetry in a worker process, off the control path and off its GIL.

    The control loop pays for pickling a frame and one non-blocking pipe write (tens of
    microseconds, after the set-point is out); the worker (`gcs.station.telemetry_worker`)
    batches the frames into `send_columns` calls. In the same process, a logging thread
    held the GIL for ~20 ms per batch, five times a second, and a frame arriving then
    waited for it. With `realtime` (the station), a worker that falls behind costs frames
    (counted in `dropped`) once `MAX_PENDING_BYTES` are waiting, never a blocked loop;
    without (`flypend-eval`, lockstep), writes block and nothing is dropped. `close`
    sends what is pending, lets the worker flush the sink, and collects its counts.
    """

    def __init__(
        self,
        sink: str = "off",
        app_id: str = "flypend",
        *,
        recording_name: str | None = None,
        batch_s: float = 0.2,
        trail_s: float = 5.0,
        pendulum_length_m: float = 0.39,
        pivot_offset_m: float = 0.07,
        realtime: bool = True,
    ) -> None:
        self.sink = parse_sink(sink)
        self.dropped = 0
        self.frames_logged = 0
        self.url: str | None = None
        self.last_error: str | None = None
        self._closed = False
        self._realtime = realtime
        self._pending = bytearray()
        self._proc: subprocess.Popen[bytes] | None = None
        if self.sink.kind == "off":
            return
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        # its own session: a Ctrl-C meant for the station must not cut the recording short
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.station.telemetry_worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            start_new_session=True,
        )
        self._fd = self._proc.stdin.fileno()  # type: ignore[union-attr]
        self._out_fd = self._proc.stdout.fileno()  # type: ignore[union-attr]
        self._out = bytearray()
        config = {
            "sink": sink,
            "app_id": app_id,
            "recording_name": recording_name,
            "trail_s": trail_s,
            "pendulum_length_m": pendulum_length_m,
            "pivot_offset_m": pivot_offset_m,
            "batch_s": batch_s,
        }
        deadline = time.monotonic() + WORKER_START_TIMEOUT_S
        reply = None
        if self._write_until(encode_record(config), deadline):
            reply = self._read_reply(deadline)
        if reply is None or "error" in reply:
            self._stop_worker(time.monotonic() + 5.0)
            detail = reply["error"] if reply else "the telemetry worker did not start"
            raise TelemetryError(detail)
        self.url = reply.get("url")
        if realtime:
            os.set_blocking(self._fd, False)

    # --- the control path ----------------------------------------------------------------

    @property
    def enabled(self) -> bool:
        return self._proc is not None

    def log_frame(self, frame: TelemetryFrame) -> None:
        if self._proc is None or self._closed:
            return
        self._queue(encode_record(("f", frame)), frames=1)

    def log_event(self, t_s: float, text: str, level: str = "INFO") -> None:
        if self._proc is None or self._closed:
            return
        self._queue(encode_record(("e", t_s, text, level)), frames=0)

    def _queue(self, record: bytes, frames: int) -> None:
        if not self._realtime:
            if not self._write_until(record, None):
                self.dropped += frames
            return
        if len(self._pending) + len(record) > MAX_PENDING_BYTES:
            self.dropped += frames
            return
        self._pending += record
        try:
            written = os.write(self._fd, self._pending)
        except BlockingIOError:
            return
        except OSError:
            self._lost_worker()
            return
        del self._pending[:written]

    # --- the worker ------------------------------------------------------------------------

    def _write_until(self, data: bytes | bytearray, deadline: float | None) -> bool:
        """Write all of `data` (waiting for the pipe up to `deadline`); False if it could not."""
        view = memoryview(data)
        while view:
            timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
            _, ready, _ = select.select([], [self._fd], [], timeout)
            if not ready:
                return False
            try:
                view = view[os.write(self._fd, view) :]
            except BlockingIOError:
                continue
            except OSError:
                self._lost_worker()
                return False
        return True

    def _read_reply(self, deadline: float) -> dict | None:
        """The worker's next JSON line on its stdout, or None if none came by `deadline`."""
        while b"\n" not in self._out:
            wait_s = max(0.0, deadline - time.monotonic())
            ready, _, _ = select.select([self._out_fd], [], [], wait_s)
            if not ready:
                return None
            chunk = os.read(self._out_fd, 65536)
            if not chunk:
                return None
            self._out += chunk
        line, _, rest = bytes(self._out).partition(b"\n")
        self._out = bytearray(rest)
        try:
            return json.loads(line)
        except ValueError:
            return None

    def _lost_worker(self) -> None:
        if self.last_error is None:
            self.last_error = "the telemetry worker exited"
        self._closed = True

    def _stop_worker(self, deadline: float) -> None:
        proc = self._proc
        if proc is None:
            return
        with contextlib.suppress(OSError):
            proc.stdin.close()  # type: ignore[union-attr]
        try:
            proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        with contextlib.suppress(OSError):
            proc.stdout.close()  # type: ignore[union-attr]

    def close(self, timeout_s: float = 10.0) -> None:
        """Send what is pending, let the worker flush the sink, collect its counts (idempotent)."""
        proc = self._proc
        if proc is None or proc.returncode is not None:
            self._closed = True
            return
        lost = self._closed
        self._closed = True
        deadline = time.monotonic() + timeout_s
        reply = None
        if not lost and self._write_until(self._pending + encode_record(("close",)), deadline):
            self._pending.clear()
            reply = self._read_reply(deadline)
        self._stop_worker(deadline)
        if reply is None:
            self.last_error = self.last_error or "the telemetry worker did not finish in time"
            return
        self.frames_logged = int(reply.get("frames_logged", 0))
        self.dropped += int(reply.get("dropped", 0))
        self.last_error = reply.get("last_error") or self.last_error

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
