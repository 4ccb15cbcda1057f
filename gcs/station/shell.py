"""The realtime ground station: a select/socket/clock shell around the station core.

One thread runs the loop; it sleeps in `select` on the mocap socket and the MAVLink link
(with a timeout, so that the failsafes and the 50 Hz command stream run even when the
mocap stalls), or with `busy_poll_ms` polls them awake just before each expected frame
(`frame_wait.py`); with `realtime_priority` set it runs on SCHED_FIFO (`loop_scheduling.py`).
Each mocap frame goes to `gcs.station.core.StationCore.step` with its arrival time; what
comes back is written: the SET_ATTITUDE_TARGET it made due on the command link, the knocks
on the link the vehicle takes them on, the supervisor's link actions (engage, disarm,
autopilot land) through `gcs.station.engage` and the link. The station's own time (mission,
failsafes, events) follows the frames' (`StationCore.station_time`). Telemetry goes to
`gcs.station.telemetry.Telemetry`'s worker process, off the control path.

Once a second the counters that grew (malformed datagrams, foreign senders, refused
frames, link errors: `gcs.station.run_health`) go to the event log, and at the end all of them to
health.json and the summary (`flight_end.py`). A write that fails (a full disk) never
reaches the loop: the flight goes on and the incomplete files are named (exit 3).

Per frame the loop records the compute time (datagram received -> command ready and, on
frames that send one, written), the frame age (time since the newest datagram when a
set-point is written) and the arrival jitter.
"""

from __future__ import annotations

import contextlib
import gc
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

from gcs.core.frame_store import FrameStore
from gcs.core.metrics import FlightLog
from gcs.core.scenarios import Scenario
from gcs.core.types import Measurement
from gcs.mavlink.setpoint import AttitudeTarget
from gcs.station.config import FlypendConfig
from gcs.station.core import Outbound, StationCore
from gcs.station.flight_end import FlightEnd, FlightResult, address_text
from gcs.station.flight_log import EventLog, FrameRecorder, RunFiles
from gcs.station.frame_wait import FrameWait
from gcs.station.loop_scheduling import take_realtime_priority
from gcs.station.recording import FrameTiming, record_frame
from gcs.station.run_health import CounterWatch
from gcs.station.supervisor import Phase
from gcs.station.vehicle_actions import VehicleActions

# How long the loop waits for the named objects to show up in a running stream.
OBJECT_CHECK_S = 3.0
# Seconds the link keeps being polled after the end, so the last ACKs reach the tlog.
DRAIN_S = 0.3
_RERUN_LEVELS = {"info": "INFO", "warn": "WARN", "error": "ERROR"}


@dataclass
class StationSettings:
    config: FlypendConfig
    mission: Scenario
    run_files: RunFiles | None = None
    echo: TextIO | None = field(default_factory=lambda: sys.stderr)
    # Stop (interrupt -> land) after this much wall time, a guard for tests.
    max_wall_s: float | None = None
    # The frames count simulated time (firmware in the loop drives it): a stream slower
    # than mocap_rate_hz is a world slower than real time, which station time follows.
    frames_count_sim_time: bool = False


class GroundStation(VehicleActions, FlightEnd):
    """The loop of one flight. `link` is a `gcs.station.link.MavLink`, `mocap` a `MocapSource`."""

    def __init__(
        self,
        settings: StationSettings,
        link: Any,
        mocap: Any,
        *,
        telemetry: Any | None = None,
        clock: Callable[[], float] = time.monotonic,
        core: StationCore | None = None,
        knock_link: Any | None = None,
    ) -> None:
        """`core`: the station core to fly (default: one on the settings, from preflight).
        `knock_link`: where the mission's knocks go (default: the vehicle's `link`), e.g. the
        simulator's own link when the vehicle is firmware in the loop; polled and closed
        with the vehicle's."""
        self.settings = settings
        cfg = settings.config
        self.link = link
        self.knock_link = knock_link if knock_link is not None else link
        self.mocap = mocap
        self.clock = clock
        self.mission = settings.mission
        self.core = core or StationCore(
            cfg,
            self.mission,
            semantics=link.thrust_semantics,
            frames_count_sim_time=settings.frames_count_sim_time,
        )
        self.config = cfg = self.core.config
        self.supervisor = self.core.supervisor
        self.require_pendulum = self.core.require_pendulum
        self.gate = self.core.gate
        self._watch = CounterWatch(
            {
                "mocap receiver": lambda: getattr(self.mocap, "counters", None),
                "mocap gate": lambda: self.gate.counters,
                "link": lambda: getattr(self.link, "counters", None),
            }
        )
        self._foreign_reported = 0
        self._write_errors_reported: set[str] = set()
        self.telemetry = telemetry
        self.events = (
            EventLog(settings.run_files.events, echo=settings.echo)
            if settings.run_files is not None
            else None
        )
        # Per-frame rows stay in memory one block at a time, the rest goes to the run
        # folder until the end of the flight (no run folder: all in memory).
        files = settings.run_files
        self.frames = FrameRecorder(spill_path=files.frames_spill if files else None)
        # Per set-point written: seconds since the newest mocap datagram (grows in a stall).
        self.setpoint_ages = FrameStore(
            ("age_s",), spill_path=files.setpoint_ages_spill if files else None
        )
        self.log = FlightLog(spill_path=files.flight_log_spill if files else None)
        self.engage: Any | None = None
        self._stop_requests = 0
        self._period_s = cfg.station.link_period_s
        self._nominal_frame_s = 1.0 / cfg.station.mocap_rate_hz
        self._frame_wait = FrameWait(
            self._nominal_frame_s, cfg.station.busy_poll_ms * 1e-3, clock=clock
        )
        self._last_recv_s: float | None = None
        self._frames_seen_any = False
        self._engage_history_seen = 0
        if hasattr(link, "add_listener"):
            link.add_listener("STATUSTEXT", self._on_statustext)
        if hasattr(link, "on_notice"):  # other systems and senders on the link
            link.on_notice = lambda now, text: self._event(self._station_time(now), "warn", text)
        self._odometry_period_s = (
            1.0 / cfg.station.odometry_rate_hz if cfg.station.odometry_rate_hz > 0 else None
        )
        self._last_odometry_s = -math.inf
        self._knock_commands: list[Any] = []
        self._armed_by_ack: tuple[float, bool] | None = None
        self._diagnosed = False
        self._engaged_at_s: float | None = None
        self._disarm_command: Any | None = None
        self._hover_thrust_noted = self.core.hover_thrust_configured
        self._handed_to_land = False

    @property
    def controller(self) -> Any:
        return self.core.controller

    @property
    def _frames_seen(self) -> int:
        return self.core.frames_seen

    # ----------------------------------------------------------------- control

    def request_stop(self) -> None:
        """Ctrl-C: the first lands and finishes; a second one stops at once."""
        self._stop_requests += 1

    def now_s(self) -> float:
        """Station time: seconds since the start, on the mocap frames' time base."""
        return self._station_time(self.clock())

    def _station_time(self, now: float) -> float:
        return self.core.station_time(now)

    def run(self) -> FlightResult:
        sup, core = self.supervisor, self.core
        t0_s = self.clock()
        wall_t0 = time.monotonic()
        self._event(0.0, "info", f"mission {self.mission.name!r}, {self.mission.duration_s:g} s")
        if self._hover_thrust_noted:
            hover = core.choice.hover_thrust_norm
            self._event(0.0, "info", f"hover thrust {hover:g} from the configuration")
        fds = [fd for fd in (self._fileno(self.mocap), self._fileno(self.link)) if fd is not None]
        gc.freeze()  # what exists now is never garbage: keep it out of the collector's scans
        priority = take_realtime_priority(self.config.station.realtime_priority)
        if priority is not None:
            self._event(0.0, priority.level, priority.text)
        busy_ms = self.config.station.busy_poll_ms
        if busy_ms > 0.0:
            self._event(0.0, "info", f"busy_poll_ms {busy_ms:g}: polling awake before each frame")
        self._apply(core.start(t0_s, self._link_state(t0_s)))
        try:
            while not sup.finished and self._stop_requests < 2:
                now = self.clock()
                due = core.resend_due_s()
                if due is None:
                    wait_s = self._period_s
                else:  # wake for the resend if no frame comes first
                    wait_s = min(max(due - now, 0.0005), self._period_s)
                if fds:
                    self._frame_wait.wait(fds, now, wait_s, self._last_recv_s)
                received = self.mocap.poll()
                used = received is not None and self._on_frame(received)
                now = self.clock()
                if not used:
                    target = core.resend(now)
                    if target is not None:
                        self._send_setpoint(target)
                self.link.poll(now)
                if self.knock_link is not self.link:
                    self.knock_link.poll(now)
                t_s = self._station_time(now)
                self._poll_engage(now)
                if self._watch.due(t_s):
                    self._watch_health(t_s)
                if self._stop_requests == 1 and not sup.interrupted:
                    sup.interrupt()
                limit = self.settings.max_wall_s
                if limit is not None and time.monotonic() - wall_t0 > limit and not sup.interrupted:
                    self._event(t_s, "warn", f"wall-time limit of {limit:g} s reached")
                    sup.interrupt()
                if not self._diagnosed and t_s > OBJECT_CHECK_S:
                    self._diagnose_inputs(t_s)
                self._apply(core.tick(now, self._link_state(now)))
            self._drain()
        finally:
            if priority is not None:
                priority.restore()  # the caller's thread (a benchmark, a test) goes on as before
            self._close()
        wall_s = time.monotonic() - wall_t0
        return self._result(wall_s)

    def _diagnose_inputs(self, t_s: float) -> None:
        """Once, a few seconds in: say plainly if the mocap or the vehicle is silent."""
        self._diagnosed = True
        if self._frames_seen == 0:
            c = getattr(self.mocap, "counters", None)
            detail = (
                f" (datagrams received {c.received}, malformed {c.malformed}, "
                f"from other senders {c.filtered + getattr(c, 'foreign', 0)})"
                if c is not None
                else ""
            )
            self._event(t_s, "warn", f"no mocap frames yet on {self._mocap_address()}{detail}")
        if self.link.status.last_heartbeat_s is None:
            self._event(t_s, "warn", f"no vehicle heartbeat yet on {self.link_description()}")

    def _watch_health(self, t_s: float) -> None:
        """Once a second: counters that grew, new foreign mocap senders, failed writes."""
        for line in self._watch.changes(t_s):
            self._event(t_s, "warn", line)
        tracker = getattr(self.mocap, "tracker", None)
        foreign = getattr(tracker, "foreign_senders", ())
        if len(foreign) > self._foreign_reported:
            new = ", ".join(address_text(a) for a in foreign[self._foreign_reported :])
            self._foreign_reported = len(foreign)
            stream = address_text(tracker.sender) if tracker.sender else "none yet"
            self._event(
                t_s,
                "warn",
                f"mocap frames from another sender ignored: {new} (the stream is {stream};"
                " --mocap-source IP:PORT picks one)",
            )
        for error in self._write_errors():
            if error not in self._write_errors_reported:
                self._write_errors_reported.add(error)
                self._event(t_s, "warn", f"cannot write {error}: flying on, the file is incomplete")

    def _write_errors(self) -> list[str]:
        """What failed to be written during the flight so far (a full disk)."""
        errors = [
            getattr(self.link, "tlog_error", None),
            self.events.write_error if self.events is not None else None,
            self.frames.store.write_error,
            self.log.rows.write_error,
            self.setpoint_ages.write_error,
        ]
        return [e for e in errors if isinstance(e, str)]

    def _mocap_address(self) -> str:
        address = getattr(self.mocap, "address", None)
        if isinstance(address, tuple) and len(address) >= 2:
            return f"{address[0]}:{address[1]}"
        return self.config.station.mocap_bind

    def link_description(self) -> str:
        return str(getattr(self.link, "conn_str", self.config.station.link))

    # ------------------------------------------------------------------- frames

    def _on_frame(self, received: Any) -> bool:
        """One frame in; False when the station core refused it (a dropout)."""
        t_recv = received.t_recv_s
        self.core.semantics = self.link.thrust_semantics
        out = self.core.step(received.frame, t_recv, self._link_state(t_recv))
        previous_recv_s = self._last_recv_s
        if out.used:  # the newest datagram the set-point ages count from
            self._last_recv_s = t_recv
        sent = False
        if out.setpoint is not None:
            sent = self._send_setpoint(out.setpoint)
        self._apply(out)
        if not out.used:
            return False
        now = self.clock()
        jitter = (
            abs(t_recv - previous_recv_s - self._nominal_frame_s)
            if previous_recv_s is not None
            else math.nan
        )
        compute_s = now - t_recv
        timing = FrameTiming(
            t_recv - self.core.t0_s, compute_s, compute_s if sent else math.nan, jitter, sent
        )
        record_frame(
            out,
            timing,
            recorder=self.frames,
            log=self.log,
            telemetry=self.telemetry,
            controller=self.core.controller,
            mission_duration_s=self.mission.duration_s,
            require_pendulum=self.require_pendulum,
            pendulum_length_m=self.config.control.pendulum_length_m,
            mission_time_s=self.core.mission_time_s,
        )
        self._forward_odometry(now, out.measurement)
        return True

    def _send_setpoint(self, target: AttitudeTarget) -> bool:
        if not self.link.can_transmit:
            return False
        self.link.send_setpoint(target)
        if self._last_recv_s is not None:
            self.setpoint_ages.append((self.clock() - self._last_recv_s,))
        return True

    def _forward_odometry(self, now: float, meas: Measurement | None) -> None:
        if self._odometry_period_s is None or meas is None:
            return
        if now - self._last_odometry_s >= self._odometry_period_s and self.link.can_transmit:
            self._last_odometry_s = now
            self.link.send_odometry(meas.pos_m, meas.quat_wxyz)

    def _on_statustext(self, msg: Any) -> None:
        text = msg.text.decode("utf-8", "replace") if isinstance(msg.text, bytes) else msg.text
        level = "warn" if msg.severity <= 4 else "info"
        self._event(self.now_s(), level, f"vehicle says: {text.rstrip(chr(0))}")

    def _apply(self, out: Outbound) -> None:
        """Carry out what one core step decided besides the set-point."""
        for event in out.events:
            self._event(event.t_s, event.level, event.text, event.phase)
        for action in out.actions:
            self._act(action, out.t_s)
        for knock in out.knocks:
            self._send_knock(knock, out.t_s)

    def _event(self, t_s: float, level: str, text: str, phase: Phase | None = None) -> None:
        phase_name = str(phase or self.supervisor.phase)
        if self.events is not None:
            self.events.write(t_s, level, phase_name, text)
        elif self.settings.echo is not None:
            print(
                f"flypend-gcs: {t_s:8.3f} {level:<5} [{phase_name}] {text}", file=self.settings.echo
            )
        if self.telemetry is not None:
            self.telemetry.log_event(
                t_s, f"[{phase_name}] {text}", _RERUN_LEVELS.get(level, "INFO")
            )

    # ------------------------------------------------------------------ the end

    def _drain(self) -> None:
        end = self.clock() + DRAIN_S
        while self.clock() < end:
            self.link.poll(self.clock())
            time.sleep(0.01)

    def _close(self) -> None:
        if self.telemetry is not None:
            try:
                self.telemetry.close()
            except Exception as exc:  # a viewer problem must not lose the logs
                self._event(self.now_s(), "warn", f"telemetry close failed: {exc}")
        with contextlib.suppress(Exception):  # closing a dead link
            self.link.close()
        with contextlib.suppress(Exception):
            self.mocap.close()
        if self.knock_link is not self.link:
            with contextlib.suppress(Exception):
                self.knock_link.close()
        for store in (self.frames.store, self.log.rows, self.setpoint_ages):
            store.close()  # what was spilled stays on disk until _result

    @staticmethod
    def _fileno(obj: Any) -> int | None:
        try:
            fd = obj.fileno()
        except (AttributeError, OSError, ValueError):
            return None
        return fd if isinstance(fd, int) and fd >= 0 else None
