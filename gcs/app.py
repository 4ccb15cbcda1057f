"""The realtime ground station: mocap frames in, SET_ATTITUDE_TARGET out, supervised.

One thread runs the loop; it sleeps in `select` on the mocap socket and the MAVLink link
(with a timeout, so that the failsafes and the 50 Hz command stream run even when the
mocap stalls), or with `busy_poll_ms` polls them awake just before each expected frame
(`frame_wait.py`); with `realtime_priority` set it runs on SCHED_FIFO (`loop_scheduling.py`).
Each mocap frame first passes the plausibility gate (`gcs.mocap_gate`: its frame number,
then its pose against physical bounds and the recent frames; a refused frame is a dropout),
then is turned into a `Measurement` stamped with the time it was taken
(`motion_capture.frame_clock`, from its frame number; or its arrival time with
`mocap_time_base = "arrival"`), fed to the controller (which schedules its middle and
outer loops by those time stamps and compensates the latency), and at the link rate the
newest command is written; the controller's bookkeeping that the command does not need
(`complete_sample`) runs after that. The station's own time (mission, failsafes, events)
follows the frames' (`_station_time`). Telemetry goes to
`gcs.telemetry.Telemetry`'s worker process, off the control path.

Once a second the counters that grew (malformed datagrams, foreign senders, refused
frames, link errors: `gcs.run_health`) go to the event log, and at the end all of them to
health.json and the summary. A write that fails (a full disk) never reaches the loop: the
flight goes on and the incomplete files are named (exit 3).

Per frame the loop records the compute time (datagram received -> command ready and, on
frames that send one, written), the frame age (time since the newest datagram when a
set-point is written) and the arrival jitter.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from gcs.config import FlypendConfig
from gcs.control.tilt_trim import TiltTrim
from gcs.control.types import AttitudeCommand, Measurement, RefSample
from gcs.core.knock import KnockSchedule
from gcs.engage import EngageSequence
from gcs.flight_log import (
    EventLog,
    FrameRecorder,
    RunFiles,
    new_run_dir,
    timing_summary,
    write_json,
)
from gcs.frame_store import FrameStore
from gcs.frame_wait import FrameWait
from gcs.link import ARDUCOPTER_MODE_GUIDED_NOGPS, PX4_MAIN_MODE_OFFBOARD
from gcs.loop_scheduling import take_realtime_priority
from gcs.metrics import FlightLog, compute_metrics, pendulum_tilt_from_rs
from gcs.mission import (
    MAV_CMD_USER_1,
    knock_command_params,
    mission_problem,
    start_position,
)
from gcs.mocap_gate import FrameNumberGuard, GateLimits, MocapGate, RejectionLog, RoomBox
from gcs.run_health import CounterWatch, anomalies, counters_of, describe
from gcs.scenarios import Scenario
from gcs.supervisor import Action, Event, LinkState, Output, Phase, Supervisor
from gcs.telemetry import TelemetryFrame
from motion_capture import frames
from motion_capture.frame_clock import FrameClock
from motion_capture.pendulum import observe

# Landed states of MAVLink's EXTENDED_SYS_STATE -> on the ground?
_LANDED = {1: True, 2: False, 3: False, 4: False}
# How long the loop waits for the named objects to show up in a running stream.
OBJECT_CHECK_S = 3.0
# How far the mocap stream's measured frame period may be from 1 / mocap_rate_hz.
RATE_TOLERANCE = 0.1
# Seconds the link keeps being polled after the end, so the last ACKs reach the tlog.
DRAIN_S = 0.3
# Exit status of a flight that went well but left some run files incomplete (a full disk).
EXIT_INCOMPLETE_FILES = 3
HEALTH_FILE = "health.json"


class StationError(Exception):
    """A usage problem found at run time (exit 2), e.g. object names not in the stream."""


@dataclass
class StationSettings:
    config: FlypendConfig
    mission: Scenario
    run_files: RunFiles | None = None
    no_pendulum: bool = False
    echo: TextIO | None = field(default_factory=lambda: sys.stderr)
    # Stop (interrupt -> land) after this much wall time, a guard for tests.
    max_wall_s: float | None = None
    # The frames count simulated time (firmware in the loop drives it): a stream slower
    # than mocap_rate_hz is a world slower than real time, which station time follows.
    frames_count_sim_time: bool = False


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


def make_controller(config: FlypendConfig) -> Any:
    if config.control.controller == "lqr":
        from gcs.control.lqr import LQRController

        return LQRController(config.control)
    from gcs.control.cascade import CascadeADRC

    return CascadeADRC(config.control)


class GroundStation:
    """The loop of one flight. `link` is a `gcs.link.MavLink`, `mocap` a `MocapSource`."""

    def __init__(
        self,
        settings: StationSettings,
        link: Any,
        mocap: Any,
        *,
        telemetry: Any | None = None,
        clock: Callable[[], float] = time.monotonic,
        knock_link: Any | None = None,
    ) -> None:
        self.settings = settings
        # None: knocks go to the vehicle (the bundled simulator applies them itself)
        self.knock_link = knock_link
        cfg = settings.config
        if settings.no_pendulum and not cfg.control.no_pendulum:
            cfg = dataclasses.replace(
                cfg, control=dataclasses.replace(cfg.control, no_pendulum=True)
            )
        if cfg.station.hover_thrust_norm is not None:
            altitude = dataclasses.replace(
                cfg.control.altitude, hover_thrust_norm=cfg.station.hover_thrust_norm
            )
            cfg = dataclasses.replace(
                cfg, control=dataclasses.replace(cfg.control, altitude=altitude)
            )
        self.config = cfg
        self.link = link
        self.mocap = mocap
        self.clock = clock
        self.mission = settings.mission
        self.require_pendulum = not cfg.control.no_pendulum
        self.supervisor = Supervisor(
            cfg.station,
            start_pos_m=start_position(self.mission),
            end_pos_m=tuple(self.mission.reference.sample(self.mission.duration_s).pos_m),
            mission_duration_s=self.mission.duration_s,
            require_pendulum=self.require_pendulum,
            pendulum_length_m=cfg.control.pendulum_length_m,
        )
        self.controller = make_controller(cfg)
        self.gate = MocapGate(
            RoomBox.around(
                cfg.station.geofence, self.supervisor.floor_z_m, GateLimits().room_margin_m
            ),
            cfg.control.pendulum_length_m,
        )
        self._rejections = RejectionLog()
        self._numbers = FrameNumberGuard(self.gate.counters)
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
        self.knocks = KnockSchedule(self.mission.knocks)
        self.engage: Any | None = None
        self._stop_requests = 0
        self._hover_thrust = cfg.control.altitude.hover_thrust_norm
        self._period_s = cfg.station.link_period_s
        self._nominal_frame_s = 1.0 / cfg.station.mocap_rate_hz
        self._frame_wait = FrameWait(
            self._nominal_frame_s, cfg.station.busy_poll_ms * 1e-3, clock=clock
        )
        self._frame_clock = (
            FrameClock(self._nominal_frame_s) if cfg.station.mocap_time_base == "frame" else None
        )
        self._t0_s = 0.0
        self._lag_s = 0.0  # the newest frame's arrival minus the time it was taken
        self._station_s = 0.0
        self._rate_checked = False
        # Set-points go out on the first frame within half a frame of each deadline, and
        # deadlines advance by whole periods, so the average rate is the link rate.
        self._next_send_s = -math.inf
        self._last_recv_s: float | None = None
        self._cmd: AttitudeCommand | None = None
        self._out = None
        self._names_seen: set[str] = set()
        self._frames_seen = 0
        self._first_frame_s: float | None = None
        self._objects_ok = False
        self._yaw_hold_rad = 0.0
        self._balancing_allowed: bool | None = None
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
        self._mission_time_s = 0.0
        self._disarm_command: Any | None = None
        self._hover_thrust_noted = cfg.station.hover_thrust_norm is not None
        self._handed_to_land = False
        self._on_ground_takeoff = False
        self._tilt_trim = TiltTrim(cfg.station.tilt_trim_s) if cfg.station.tilt_trim_s > 0 else None

    # ----------------------------------------------------------------- control

    def request_stop(self) -> None:
        """Ctrl-C: the first lands and finishes; a second one stops at once."""
        self._stop_requests += 1

    def now_s(self) -> float:
        """Station time: seconds since the start, on the mocap frames' time base."""
        return self._station_time(self.clock())

    def _station_time(self, now: float) -> float:
        # Wall time less the newest frame's lag behind its arrival, never going back: a
        # tracker's time runs with the wall clock and the lag is its jitter; a simulator
        # that slipped a host pause lags by what it slipped, and station time (mission,
        # timeouts, events) stays on the time of the world it measures.
        t_s = now - self._t0_s - self._lag_s
        if t_s > self._station_s:
            self._station_s = t_s
        return self._station_s

    def run(self) -> FlightResult:
        sup = self.supervisor
        self._t0_s = self.clock()
        wall_t0 = time.monotonic()
        self._event(0.0, "info", f"mission {self.mission.name!r}, {self.mission.duration_s:g} s")
        if self._hover_thrust_noted:
            self._event(0.0, "info", f"hover thrust {self._hover_thrust:g} from the configuration")
        fds = [fd for fd in (self._fileno(self.mocap), self._fileno(self.link)) if fd is not None]
        gc.freeze()  # what exists now is never garbage: keep it out of the collector's scans
        priority = take_realtime_priority(self.config.station.realtime_priority)
        if priority is not None:
            self._event(0.0, priority.level, priority.text)
        busy_ms = self.config.station.busy_poll_ms
        if busy_ms > 0.0:
            self._event(0.0, "info", f"busy_poll_ms {busy_ms:g}: polling awake before each frame")
        out = sup.step(0.0, self._link_state(self.clock()))
        self._handle(out, 0.0)
        try:
            while not sup.finished and self._stop_requests < 2:
                now = self.clock()
                if self._cmd is None:
                    wait_s = self._period_s
                else:  # wake for the resend if no frame comes first
                    wait_s = self._next_send_s + 0.25 * self._period_s - now
                    wait_s = min(max(wait_s, 0.0005), self._period_s)
                if fds:
                    self._frame_wait.wait(fds, now, wait_s, self._last_recv_s)
                received = self.mocap.poll()
                used = received is not None and self._on_frame(received)
                now = self.clock()
                if (
                    not used
                    and self._cmd is not None
                    and now >= self._next_send_s + 0.25 * self._period_s
                ):
                    self._send(now)
                self.link.poll(now)
                if self.knock_link is not None:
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
                out = sup.step(t_s, self._link_state(now), balancing=self.controller.balancing)
                self._handle(out, t_s)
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
            new = ", ".join(_address_text(a) for a in foreign[self._foreign_reported :])
            self._foreign_reported = len(foreign)
            stream = _address_text(tracker.sender) if tracker.sender else "none yet"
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
        """One frame in; False when the plausibility gate refused it (a dropout)."""
        t_recv = received.t_recv_s
        clock = self._frame_clock
        number = received.frame.frame_number
        t_s = (t_recv if clock is None else clock.peek(number, t_recv)) - self._t0_s
        objects = received.frame.objects
        self._frames_seen += 1
        if not self._objects_ok:
            self._check_objects(objects, t_s)
        # The frame's time first (its number), then its contents against that time.
        if clock is not None and not self._numbers.check(
            t_recv, number, clock.would_restart(number)
        ):
            if self._numbers.counters.frame_number_jumps == 1:
                self._event(
                    t_s,
                    "warn",
                    f"mocap frame {number} refused: its number breaks the stream's"
                    f" (after {clock.last_number}); a restart needs"
                    f" {self._numbers.confirm_frames} frames that agree",
                )
            return False
        obs = observe(objects, self.config.mocap)
        if obs is not None:
            obs = self._gated(t_s, obs)
            if obs is None:
                return False
        if clock is not None:
            t_s = clock.stamp(number, t_recv) - self._t0_s
            self._lag_s = clock.lag_s
            if not self._rate_checked:
                self._check_rate(clock)
        sup = self.supervisor
        if obs is None:
            sup.on_mocap(t_s, vehicle_pos_m=None)
            meas = None
        else:
            pos = obs.pos_m
            sup.on_mocap(
                t_s,
                vehicle_pos_m=pos.tolist(),
                r_m=obs.r_m if obs.pendulum_seen else None,
                s_m=obs.s_m if obs.pendulum_seen else None,
            )
            meas = Measurement(t_s, pos, obs.quat_wxyz, obs.r_m, obs.s_m, obs.pendulum_seen)
            if self._tilt_trim is not None:
                phase = self._out.phase if self._out is not None else None
                self._tilt_trim.observe(t_s, obs.quat_wxyz, phase in _TRIM_PHASES)
        jitter = (
            abs(t_recv - self._last_recv_s - self._nominal_frame_s)
            if self._last_recv_s is not None
            else math.nan
        )
        self._last_recv_s = t_recv

        out = self._out
        mission_time = self.supervisor.mission_time_s(t_s)
        if mission_time is not None:
            self._mission_time_s = mission_time
        ref = self._reference(out, meas)
        cmd = self._command(out, meas, ref, t_s)
        sent = False
        now = self.clock()
        if cmd is not None:
            self._cmd = cmd
            if now >= self._next_send_s - 0.5 * self._nominal_frame_s:
                self._send(now)
                sent = True
                now = self.clock()
        compute_s = now - t_recv
        age_s = now - t_recv if sent else math.nan
        self.controller.complete_sample()  # off the command path: after the send
        cmd = self._cmd
        self._record(
            t_s, t_recv - self._t0_s, meas, obs, ref, cmd, out, compute_s, age_s, jitter, sent
        )
        self._forward_odometry(now, meas)
        return True

    def _gated(self, t_s: float, obs: Any) -> Any | None:
        """The observation as the plausibility gate lets it through: None when the vehicle
        pose is refused, without the pendulum when only (r, s) is."""
        rs = (obs.r_m, obs.s_m) if obs.pendulum_seen else None
        verdict = self.gate.check(t_s, tuple(obs.pos_m.tolist()), tuple(obs.quat_wxyz.tolist()), rs)
        if not verdict.accepted:
            if verdict.reason != "acquiring":
                line = self._rejections.note(t_s, verdict)
                if line is not None:
                    self._event(t_s, "warn", line)
            return None
        if obs.pendulum_seen and not verdict.pendulum_ok:
            return dataclasses.replace(obs, r_m=math.nan, s_m=math.nan, pendulum_seen=False)
        return obs

    def _check_rate(self, clock: FrameClock) -> None:
        """The frame clock counts time in frames: the tracker must stream at mocap_rate_hz."""
        measured = clock.measured_period_s
        if measured is None:
            return
        self._rate_checked = True
        slowdown = measured / self._nominal_frame_s
        if abs(slowdown - 1.0) <= RATE_TOLERANCE:
            return
        if slowdown > 1.0 and self.settings.frames_count_sim_time:
            self._event(
                self.now_s(),
                "info",
                f"mocap frames arrive at {1.0 / measured:.0f} Hz: the simulated world runs at "
                f"{100.0 / slowdown:.0f} % of real time, and station time follows it",
            )
            return
        raise StationError(
            f"mocap frames arrive at {1.0 / measured:.0f} Hz but [station] mocap_rate_hz"
            f" is {1.0 / self._nominal_frame_s:g}: set it to the tracker's frame rate"
        )

    def _check_objects(self, objects: dict, t_s: float) -> None:
        self._names_seen.update(objects)
        if self._first_frame_s is None:
            self._first_frame_s = t_s
        mocap_cfg = self.config.mocap
        wanted = [mocap_cfg.vehicle_object]
        if self.require_pendulum:
            wanted.append(mocap_cfg.pendulum_object)
        missing = [name for name in wanted if name not in self._names_seen]
        if not missing:
            self._objects_ok = True
            return
        if t_s - self._first_frame_s > OBJECT_CHECK_S:
            have = ", ".join(sorted(self._names_seen)) or "no objects"
            raise StationError(
                f"object {' and '.join(repr(n) for n in missing)} not in the mocap stream "
                f"(it has: {have}); use --vehicle-object / --pendulum-object"
            )

    def _reference(self, out: Any, meas: Measurement | None) -> RefSample | None:
        if out is None:
            return None
        if out.mission_time_s is not None:
            return self.mission.reference.sample(self._mission_time_s)
        if out.setpoint is not None:
            return RefSample(np.asarray(out.setpoint.pos_m), np.asarray(out.setpoint.vel_m_s))
        return None

    def _level_command(self, t_s: float, thrust_norm: float) -> AttitudeCommand:
        yaw = self._yaw_hold_rad
        return AttitudeCommand(
            t_s, frames.euler_to_quat(0.0, 0.0, yaw), 0.0, 0.0, yaw, thrust_norm, thrust_norm
        )

    def _command(
        self, out: Any, meas: Measurement | None, ref: RefSample | None, t_s: float
    ) -> AttitudeCommand | None:
        if out is None or out.output is Output.NONE:
            return None
        if out.output is Output.IDLE:
            return self._level_command(t_s, 0.0)
        if out.phase is Phase.ARMING:
            # Not flying yet: a level hover command (the controller starts at arming).
            if meas is not None:
                self._yaw_hold_rad = frames.quat_to_euler(meas.quat_wxyz)[2]
            return self._level_command(t_s, self._hover_thrust)
        if meas is None or ref is None:
            return self._cmd  # flying on the estimate: hold the last command
        cmd = self.controller.update(meas, ref)
        if out.phase is Phase.TAKEOFF and self.supervisor.near_floor:
            # Still on the ground: tilt commands move nothing there, so the position
            # loops would wind up and tilt further (a firmware that keeps roll authority
            # first then never lifts off). Level, on the altitude loop's thrust, and the
            # controller starts afresh once the vehicle is off the floor.
            self._on_ground_takeoff = True
            return self._level_command(t_s, cmd.thrust_norm_level)
        if self._on_ground_takeoff:
            self._on_ground_takeoff = False
            self.controller.reset()
            cmd = self.controller.update(meas, ref)
        return cmd if self._tilt_trim is None else self._tilt_trim.apply(cmd)

    def _send(self, now: float) -> None:
        if self._cmd is not None and self.link.can_transmit:
            self.link.send_attitude_target(self._cmd)
            if self._last_recv_s is not None:
                self.setpoint_ages.append((self.clock() - self._last_recv_s,))
        nxt = self._next_send_s + self._period_s
        self._next_send_s = nxt if nxt > now - self._period_s else now + self._period_s

    def _forward_odometry(self, now: float, meas: Measurement | None) -> None:
        if self._odometry_period_s is None or meas is None:
            return
        if now - self._last_odometry_s >= self._odometry_period_s and self.link.can_transmit:
            self._last_odometry_s = now
            self.link.send_odometry(meas.pos_m, meas.quat_wxyz)

    def _record(
        self, t_s, t_recv_s, meas, obs, ref, cmd, out, compute_s, age_s, jitter, sent
    ) -> None:
        nan = math.nan
        if meas is not None:
            x, y, z = meas.pos_m
            r, s = meas.r_m, meas.s_m
        else:
            x = y = z = r = s = nan
        roll = cmd.roll_rad if cmd is not None else nan
        pitch = cmd.pitch_rad if cmd is not None else nan
        thrust = cmd.thrust_norm if cmd is not None else nan
        self.frames.add(
            t_s,
            t_recv_s,
            compute_s,
            age_s,
            jitter,
            1.0 if sent else 0.0,
            x,
            y,
            z,
            r,
            s,
            roll,
            pitch,
            thrust,
        )
        if (
            out is not None
            and out.mission_time_s is not None
            and meas is not None
            and ref is not None
            and self._mission_time_s < self.mission.duration_s
            # A frame without the pendulum (occluded, or refused by the gate) measured
            # nothing of it: the metrics are of the frames that did.
            and (meas.pendulum_valid or not self.require_pendulum)
        ):
            tilt = (
                pendulum_tilt_from_rs(r, s, self.config.control.pendulum_length_m)
                if meas.pendulum_valid
                else nan
            )
            self.log.append(self._mission_time_s, meas.pos_m, ref.pos_m, r, s, tilt, roll, pitch)
        if self.telemetry is not None and meas is not None:
            m_roll, m_pitch, _ = frames.quat_to_euler(meas.quat_wxyz)
            self.telemetry.log_frame(
                TelemetryFrame(
                    t_s=t_s,
                    pos_m=meas.pos_m,
                    quat_wxyz=meas.quat_wxyz,
                    r_m=r,
                    s_m=s,
                    ref_pos_m=ref.pos_m if ref is not None else meas.pos_m,
                    cmd_roll_rad=roll,
                    cmd_pitch_rad=pitch,
                    cmd_yaw_rad=cmd.yaw_rad if cmd is not None else nan,
                    cmd_thrust_norm=thrust,
                    roll_rad=m_roll,
                    pitch_rad=m_pitch,
                    cmd_thrust_level_norm=cmd.thrust_norm_level if cmd is not None else None,
                    pivot_m=obs.pivot_m if obs is not None else None,
                    estimates=self.controller.estimates() if out is not None else {},
                    supervisor_state=str(out.phase) if out is not None else None,
                    compute_s=compute_s,
                    frame_age_s=None if math.isnan(age_s) else age_s,
                    jitter_s=None if math.isnan(jitter) else jitter,
                )
            )

    # --------------------------------------------------------------- supervisor

    def _link_state(self, now: float) -> LinkState:
        status = self.link.status
        age = status.heartbeat_age_s(now) if status.last_heartbeat_s is not None else None
        engage = self.engage
        armed = status.armed
        if self._armed_by_ack is not None:
            # The heartbeat (1 Hz) lags the ACK: trust the ACK until a newer heartbeat.
            t_ack, value = self._armed_by_ack
            if status.last_heartbeat_s is None or status.last_heartbeat_s <= t_ack:
                armed = value
        in_control = None
        engaged_at = self._engaged_at_s
        heartbeat = status.last_heartbeat_s
        if engaged_at is not None and heartbeat is not None and heartbeat > engaged_at:
            in_control = self._in_control_mode()
        return LinkState(
            heartbeat_age_s=age,
            armed=armed,
            in_control=in_control,
            mode=status.mode,
            landed=_LANDED.get(status.landed_state),
            engaged=engage is not None and engage.engaged,
            engage_error=(engage.reason or "engage failed")
            if engage is not None and engage.failed
            else None,
        )

    def _in_control_mode(self) -> bool | None:
        vehicle = self.link.vehicle
        if vehicle is None:
            return None
        custom_mode = self.link.status.custom_mode
        if vehicle.autopilot == "px4":
            return (custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD
        if vehicle.autopilot == "ardupilot":
            return custom_mode == ARDUCOPTER_MODE_GUIDED_NOGPS
        return None

    def _poll_engage(self, now: float) -> None:
        engage = self.engage
        if engage is not None and not engage.done:
            engage.step(now)
            if engage.hover_thrust_note and not self._hover_thrust_noted:
                self._take_hover_thrust(engage.hover_thrust_norm, engage.hover_thrust_note)
            if engage.engaged:
                self._armed_by_ack = (now, True)
                self._engaged_at_s = now
        pending = self._disarm_command
        if pending is not None and pending.done:
            # Disarmed only when the vehicle's heartbeat says so: an accepted ACK is not enough.
            self._disarm_command = None
            if not pending.accepted:
                self._event(self._station_time(now), "warn", f"disarm: {pending.result_name}")
        if self._knock_commands and self._knock_commands[0][1].done:
            knock, pending = self._knock_commands.pop(0)
            if not pending.accepted:
                self._event(
                    self._station_time(now),
                    "warn",
                    f"knock at {knock.t_s:g} s not delivered: {pending.result_name}",
                )
        if engage is not None:
            history = engage.history
            while self._engage_history_seen < len(history):
                _, state, note = history[self._engage_history_seen]
                self._engage_history_seen += 1
                self._event(self._station_time(now), "info", f"engage {state}: {note}")

    def _take_hover_thrust(self, value: float | None, note: str) -> None:
        """The vehicle's hover thrust, read while engaging, replaces the controller's default.

        The controller is made anew: it has not flown yet (it starts at arming).
        """
        self._hover_thrust_noted = True
        t_s = self._station_time(self.clock())
        if value is None:
            self._event(t_s, "warn", f"hover thrust {self._hover_thrust:g}: the default ({note})")
            return
        cfg = self.config
        try:
            altitude = dataclasses.replace(cfg.control.altitude, hover_thrust_norm=value)
            control = dataclasses.replace(cfg.control, altitude=altitude)
        except ValueError as exc:
            self._event(t_s, "warn", f"hover thrust {value:g} {note} not usable: {exc}")
            return
        self.config = dataclasses.replace(cfg, control=control)
        self.controller = make_controller(self.config)
        self._balancing_allowed = None
        self._hover_thrust = value
        self._event(t_s, "info", f"hover thrust {value:g} {note}")

    def _on_statustext(self, msg: Any) -> None:
        text = msg.text.decode("utf-8", "replace") if isinstance(msg.text, bytes) else msg.text
        level = "warn" if msg.severity <= 4 else "info"
        self._event(self.now_s(), level, f"vehicle says: {text.rstrip(chr(0))}")

    def _handle(self, out: Any, t_s: float) -> None:
        previous = self._out
        self._out = out
        for event in out.events:
            self._event(event.t_s, event.level, event.text, event.phase)
        for action in out.actions:
            self._act(action, t_s)
        if (
            previous is not None
            and previous.phase is Phase.ARMING
            and out.phase is not Phase.ARMING
        ):
            self.controller.reset()
        if out.balancing_allowed != self._balancing_allowed:
            self._balancing_allowed = out.balancing_allowed
            self.controller.set_balancing(out.balancing_allowed)
        if out.mission_time_s is not None:
            for knock in self.knocks.due(out.mission_time_s):
                self._send_knock(knock, t_s)

    def _act(self, action: Action, t_s: float) -> None:
        link = self.link
        if action is Action.ENGAGE:
            self.engage = EngageSequence(
                link,
                arm_timeout_s=self.config.station.arm_timeout_s,
                read_hover_thrust=self.config.station.hover_thrust_norm is None,
            )
            self.engage.step(self.clock())
        elif action is Action.RESET_CONTROLLER:
            self.controller.reset()
            if self._tilt_trim is not None:
                self._tilt_trim.reset()
        elif action is Action.DISARM:
            vehicle = link.vehicle
            if (
                vehicle is not None
                and vehicle.autopilot == "ardupilot"
                and not self._handed_to_land
            ):
                # ArduCopter's land detector never confirms a touch-down in GUIDED_NOGPS
                # (its throttle mix stays at maximum without a descent demand), and it
                # refuses a GCS disarm until it does; LAND mode confirms it and disarms.
                self._handed_to_land = True
                link.land()
                self._event(
                    t_s, "info", "ArduPilot: LAND mode on the ground, to confirm the touch-down"
                )
            if self._disarm_command is None:  # one in flight at a time
                self._disarm_command = link.disarm()
        elif action is Action.AUTOPILOT_LAND:
            self._cmd = None
            link.land()
            self._event(t_s, "warn", "asked the autopilot to land on its own estimate")

    def _send_knock(self, knock: Any, t_s: float) -> None:
        for params in knock_command_params(knock):
            pending = (self.knock_link or self.link).command_long(MAV_CMD_USER_1, params, retries=0)
            self._knock_commands.append((knock, pending))
        self._event(
            t_s,
            "info",
            f"knock {knock.impulse_Ns:g} N·s along {tuple(round(a, 3) for a in knock.axis)}",
        )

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
        if self.knock_link is not None:
            with contextlib.suppress(Exception):
                self.knock_link.close()
        for store in (self.frames.store, self.log.rows, self.setpoint_ages):
            store.close()  # what was spilled stays on disk until _result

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
            "mocap_sender": _address_text(sender) if sender else None,
            "mocap_foreign_senders": [
                _address_text(a) for a in getattr(tracker, "foreign_senders", ())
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


_RERUN_LEVELS = {"info": "INFO", "warn": "WARN", "error": "ERROR"}
# Phases in which the vehicle is free to tilt: the tilt trim learns only then.
_TRIM_PHASES = frozenset({Phase.WAIT_BALANCE, Phase.MISSION, Phase.HOVER})


def _address_text(address: tuple) -> str:
    host, port = address[0], address[1]
    host = f"[{host}]" if ":" in host else host
    return f"{host}:{port}" if port is not None else host


def open_run(runs_dir: str | Path) -> RunFiles:
    return RunFiles(new_run_dir(runs_dir))


@dataclass(frozen=True)
class SimRequest:
    """`--sim`: the bundled simulator's settings (None = its defaults)."""

    latency: str | None = None
    seed: int | None = None
    extra_args: tuple[str, ...] = ()
    # real firmware on flypend-sim's physics: "ardupilot" or "px4" (None: the model)
    firmware: str | None = None
    firmware_build: Any = None


@dataclass
class FlightPlan:
    """Everything one run of `flypend-gcs` needs, from the CLI or from a test."""

    config: FlypendConfig
    mission: Scenario
    run_files: RunFiles
    telemetry_sink: str = "off"
    signing_key: bytes | None = None
    signing_key_text: str | None = None  # passed on to the simulator
    no_pendulum: bool = False
    sim: SimRequest | None = None
    handle_signals: bool = False
    echo: TextIO | None = field(default_factory=lambda: sys.stderr)
    # Tests: wrap the mocap source (e.g. to stop it mid-flight), watch the station start.
    wrap_mocap: Callable[[Any], Any] | None = None
    on_start: Callable[[GroundStation, Any], None] | None = None
    max_wall_s: float | None = None


def fly(plan: FlightPlan) -> FlightResult:
    """Open the link, the mocap receiver and telemetry (and start the simulator), fly.

    Raises StationError for what the user must fix (bad link string, port in use, object
    names missing from the stream, bad telemetry sink), SimLaunchError if `--sim` fails.
    """
    import signal

    from gcs.link import LinkError, MavLink
    from gcs.sim_launcher import SIM_VEHICLE_SYSID, private_key_argument, sim_command, start_sim
    from gcs.telemetry import Telemetry, TelemetryError
    from motion_capture.receiver import ViconReceiver

    config, files, st = plan.config, plan.run_files, plan.config.station
    problem = mission_problem(plan.mission, st.geofence, landed_height_m=st.landed_height_m)
    if problem is not None:
        raise StationError(problem)
    sim = link = receiver = telemetry = firmware = knock_link = None
    try:
        link_conn = "udpin:127.0.0.1:0" if plan.sim is not None else st.link
        if plan.sim is not None and plan.sim.firmware is not None:
            from gcs.firmware_sim import FirmwareSim
            from vehicle_sim.sitl import FirmwareNotFoundError

            try:
                firmware = FirmwareSim.launch(
                    plan.sim.firmware, plan.sim.firmware_build, files.folder
                )
            except FirmwareNotFoundError as exc:
                raise StationError(str(exc)) from None
            link_conn = firmware.link_conn
            _say(plan.echo, f"{plan.sim.firmware} firmware started (pid {firmware.firmware.pid})")
        # The simulator it starts is system 1 (so is the firmware --firmware starts):
        # nothing else on the link is taken for it.
        vehicle_sysid = SIM_VEHICLE_SYSID if plan.sim is not None else st.vehicle_sysid
        try:
            link = MavLink(
                link_conn,
                vehicle_sysid=vehicle_sysid,
                signing_key=plan.signing_key,
                tlog_path=files.tlog,
                # Signing timestamps must keep increasing across runs (docs/conventions.md).
                signing_timestamp_path=(
                    Path(st.runs_dir) / "signing_timestamp" if plan.signing_key else None
                ),
            )
        except LinkError as exc:
            raise StationError(str(exc)) from None
        knock_url = firmware.knock_link_conn if firmware is not None else st.knock_link
        if knock_url:
            from gcs.station.knock_link import KnockLink, KnockLinkError

            try:
                knock_link = KnockLink(knock_url)
            except KnockLinkError as exc:
                raise StationError(str(exc)) from None
        bind = "127.0.0.1:0" if plan.sim is not None else st.mocap_bind
        try:
            receiver = ViconReceiver(
                bind,
                None if plan.sim else (st.mocap_source or None),
                objects=(config.mocap.vehicle_object, config.mocap.pendulum_object),
            )
        except (ValueError, OSError) as exc:
            raise StationError(f"cannot receive mocap on {bind}: {exc}") from None
        try:
            telemetry = Telemetry(
                plan.telemetry_sink,
                "flypend-gcs",
                recording_name=f"{plan.mission.name} {config.control.controller}",
                pendulum_length_m=config.control.pendulum_length_m,
            )
        except TelemetryError as exc:
            raise StationError(str(exc)) from None
        if firmware is not None:
            sim = firmware.start_physics(
                mocap_port=receiver.address[1],
                log_path=files.folder / "sim.log",
                latency=plan.sim.latency,
                seed=plan.sim.seed,
                knock_port=knock_link.local_address[1],
                extra=plan.sim.extra_args,
            )
            _say(plan.echo, sim.ready_line)
            from gcs.firmware_sim import settle

            settle(receiver, st.mocap_rate_hz)
        elif plan.sim is not None:
            with private_key_argument(plan.signing_key_text) as key_argument:
                cmd = sim_command(
                    mavlink_port=link.local_address[1],
                    mocap_port=receiver.address[1],
                    latency=plan.sim.latency,
                    seed=plan.sim.seed,
                    signing_key=key_argument,
                    extra=plan.sim.extra_args,
                )
                sim = start_sim(cmd, files.folder / "sim.log")
            _say(plan.echo, sim.ready_line)
        host, port = receiver.address[:2]
        _say(plan.echo, f"mocap on {host}:{port}, link {link_conn}")
        _say(plan.echo, f"run folder {files.folder}, telemetry {plan.telemetry_sink}")
        mocap = plan.wrap_mocap(receiver) if plan.wrap_mocap is not None else receiver
        settings = StationSettings(
            config=config,
            mission=plan.mission,
            run_files=files,
            no_pendulum=plan.no_pendulum,
            echo=plan.echo,
            max_wall_s=plan.max_wall_s,
            frames_count_sim_time=firmware is not None,
        )
        station = GroundStation(settings, link, mocap, telemetry=telemetry, knock_link=knock_link)
        # the station closes them from here on
        link = receiver = telemetry = knock_link = None
        if plan.on_start is not None:
            plan.on_start(station, sim)
        previous = {}
        if plan.handle_signals:

            def on_signal(signum: int, _frame: object) -> None:
                station.request_stop()

            previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return station.run()
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
    finally:
        for obj in (telemetry, link, receiver, knock_link):
            if obj is not None:
                with contextlib.suppress(Exception):
                    obj.close()
        if firmware is not None:
            status, fw_status = firmware.stop()
            _say(
                plan.echo, f"simulator stopped (exit {status}), firmware stopped (exit {fw_status})"
            )
        elif sim is not None:
            status = sim.stop()
            _say(plan.echo, f"simulator stopped (exit {status})")


def _say(echo: TextIO | None, text: str) -> None:
    if echo is not None:
        print(f"flypend-gcs: {text}", file=echo, flush=True)
