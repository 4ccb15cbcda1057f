"""The station's per-frame path, pure: one mocap frame in, what to send out.

`StationCore.step(frame, t_recv_s, link)` takes one decoded Vicon frame and the time it
arrived (the caller's clock, seconds) and returns an `Outbound`:

1. **stamp**: the frame's time from its number (`FrameClock`; `mocap_time_base =
   "arrival"`: its arrival), after the frame-number guard;
2. **observe**: the vehicle pose and the pendulum's (r, s) (`motion_capture.pendulum`),
   through the plausibility gate (`gcs.station.mocap_gate`; a refused frame is a dropout);
3. **supervise**: the supervisor sees the frame and steps, and its decision acts on this
   frame's command;
4. **reference** and **command** (`gcs.station.command`);
5. **rate gate**: a set-point goes out on the first frame within half a frame of each
   deadline, and deadlines advance by whole periods, so the average rate is the link rate;
6. **encode**: the wire-ready SET_ATTITUDE_TARGET in the autopilot's thrust semantics
   (`gcs.mavlink.setpoint`), and the knocks that fell due.

`tick(now_s, link)` steps the supervisor between frames (failsafes, timeouts, the 50 Hz
stream when the mocap stalls: `resend`). The caller sends what comes out, on the links it
chooses: the core has no sockets, reads no clock, starts no thread and writes no file, so
the realtime station (`gcs.station.flight.GroundStation`) and the lockstep evaluator
(`gcs.eval.runner`) fly the same core.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from gcs.control.protocol import Controller, make_controller
from gcs.control.tilt_trim import TiltTrim
from gcs.core.knock import KnockSchedule
from gcs.core.scenarios import Scenario
from gcs.core.types import AttitudeCommand, Measurement, RefSample
from gcs.mavlink.setpoint import AttitudeTarget, ThrustSemantics, encode
from gcs.station.command import CommandChoice, TakeoffThrust, reference
from gcs.station.config import FlypendConfig
from gcs.station.mission import start_position
from gcs.station.mocap_gate import FrameNumberGuard, GateLimits, MocapGate, RejectionLog, RoomBox
from gcs.station.supervisor import Action, Event, LinkState, Phase, Supervisor, SupervisorOutput
from motion_capture.frame_clock import FrameClock
from motion_capture.pendulum import MocapObservation, observe

# How long the stream may go without the named objects before that is a usage error.
OBJECT_CHECK_S = 3.0
# How far the mocap stream's measured frame period may be from 1 / mocap_rate_hz.
RATE_TOLERANCE = 0.1
# The supervisor's one-shot requests that only the link can carry out.
LINK_ACTIONS = frozenset({Action.ENGAGE, Action.DISARM, Action.FORCE_DISARM, Action.AUTOPILOT_LAND})


class StationError(Exception):
    """A usage problem found at run time (exit 2), e.g. object names not in the stream."""


@dataclass
class Outbound:
    """What one step decided. `setpoint` is due on the command link now (None: nothing)."""

    t_s: float
    supervisor: SupervisorOutput | None
    used: bool = False  # a frame that reached the controller (not refused)
    measurement: Measurement | None = None
    observation: MocapObservation | None = None
    reference: RefSample | None = None
    command: AttitudeCommand | None = None  # the newest command (held when none was new)
    setpoint: AttitudeTarget | None = None
    knocks: list[Any] = field(default_factory=list)  # `gcs.station.mission.Knock`s due now
    actions: list[Action] = field(default_factory=list)  # ENGAGE / DISARM / AUTOPILOT_LAND
    events: list[Event] = field(default_factory=list)
    mission_time_s: float | None = None


def _with_hover_thrust(config: FlypendConfig) -> tuple[FlypendConfig, bool]:
    """The one place the configured hover thrust reaches the controller: `[station]
    hover_thrust_norm`, when set, is the vehicle's (and is not read from it while
    engaging); otherwise the controller's default, `[control.altitude]`, until the vehicle
    reports its own (`take_hover_thrust`)."""
    value = config.station.hover_thrust_norm
    if value is None:
        return config, False
    altitude = dataclasses.replace(config.control.altitude, hover_thrust_norm=value)
    control = dataclasses.replace(config.control, altitude=altitude)
    return dataclasses.replace(config, control=control), True


class StationCore:
    """One flight's per-frame logic. `airborne=True` starts it flying the mission at
    time 0 (the lockstep evaluator's vehicle starts hovering with the pendulum up).
    `frames_count_sim_time`: the frames count simulated time (firmware in the loop drives
    it), so a stream slower than mocap_rate_hz is a world slower than real time, which
    station time follows, not a wrong setting."""

    def __init__(
        self,
        config: FlypendConfig,
        mission: Scenario,
        *,
        semantics: ThrustSemantics = ThrustSemantics.TILTED,
        airborne: bool = False,
        frames_count_sim_time: bool = False,
    ) -> None:
        config, self.hover_thrust_configured = _with_hover_thrust(config)
        self.config = config
        self.mission = mission
        self.semantics = semantics
        st = config.station
        self.require_pendulum = not config.control.no_pendulum
        self.supervisor = Supervisor(
            st,
            start_pos_m=start_position(mission),
            end_pos_m=tuple(mission.reference.sample(mission.duration_s).pos_m),
            mission_duration_s=mission.duration_s,
            require_pendulum=self.require_pendulum,
            pendulum_length_m=config.control.pendulum_length_m,
        )
        if airborne:
            self.supervisor.start_in_mission(0.0)
        self.controller: Controller = make_controller(config.control)
        self.gate = MocapGate(
            RoomBox.around(st.geofence, self.supervisor.floor_z_m, GateLimits().room_margin_m),
            config.control.pendulum_length_m,
        )
        self.rejections = RejectionLog()
        self.numbers = FrameNumberGuard(self.gate.counters)
        self.knocks = KnockSchedule(mission.knocks)
        trim = TiltTrim(st.tilt_trim_s) if st.tilt_trim_s > 0 else None
        self.choice = CommandChoice(
            config.control.altitude.hover_thrust_norm,
            trim,
            TakeoffThrust(st.takeoff_thrust_rise_per_s, st.takeoff_thrust_max_ratio),
        )
        self.period_s = st.link_period_s
        self.frame_period_s = 1.0 / st.mocap_rate_hz
        self.frames_count_sim_time = frames_count_sim_time
        self.frame_clock = (
            FrameClock(self.frame_period_s) if st.mocap_time_base == "frame" else None
        )
        self.t0_s = 0.0
        self.lag_s = 0.0  # the newest frame's arrival minus the time it was taken
        self.frames_seen = 0
        self.mission_time_s = 0.0
        self.next_send_s = -math.inf
        self._station_s = 0.0
        self._out: SupervisorOutput | None = None
        self._balancing_allowed: bool | None = None
        self._rate_checked = False
        self._names_seen: set[str] = set()
        self._first_frame_s: float | None = None
        self._objects_ok = False
        self._events: list[Event] = []

    # ------------------------------------------------------------------ time

    def start(self, t0_s: float, link: LinkState) -> Outbound:
        """The flight starts at `t0_s` on the caller's clock: the supervisor's first step."""
        self.t0_s = t0_s
        return self.tick(t0_s, link)

    def station_time(self, now_s: float) -> float:
        """Seconds since the start on the frames' time base, never going back.

        Wall time less the newest frame's lag behind its arrival: a tracker's time runs
        with the wall clock and the lag is its jitter; a simulator that slipped a host
        pause lags by what it slipped, and station time (mission, timeouts, events) stays
        on the time of the world it measures.
        """
        t_s = now_s - self.t0_s - self.lag_s
        if t_s > self._station_s:
            self._station_s = t_s
        return self._station_s

    @property
    def phase(self) -> Phase:
        return self.supervisor.phase

    @property
    def command(self) -> AttitudeCommand | None:
        return self.choice.last

    def note(self, t_s: float, level: str, text: str) -> None:
        """An event of the core's own (the next `Outbound` carries it)."""
        self._events.append(Event(t_s, text, level, self.supervisor.phase))

    # ---------------------------------------------------------------- between frames

    def tick(self, now_s: float, link: LinkState) -> Outbound:
        """The supervisor's step at `now_s` without a frame."""
        t_s = self.station_time(now_s)
        out = Outbound(t_s, None)
        out.supervisor = self._supervise(t_s, link, out)
        return self._finish(out)

    def resend_due_s(self) -> float | None:
        """When the last command is to go out again if no frame comes first (caller's clock)."""
        if self.choice.last is None:
            return None
        return self.next_send_s + 0.25 * self.period_s

    def resend(self, now_s: float) -> AttitudeTarget | None:
        """The last command again (the mocap stalled): due at `resend_due_s`."""
        due = self.resend_due_s()
        if due is None or now_s < due:
            return None
        return self._send(now_s)

    def _send(self, now_s: float) -> AttitudeTarget | None:
        nxt = self.next_send_s + self.period_s
        self.next_send_s = nxt if nxt > now_s - self.period_s else now_s + self.period_s
        cmd = self.choice.last
        return encode(cmd, self.semantics) if cmd is not None else None

    # ------------------------------------------------------------------- frames

    def step(self, frame: Any, t_recv_s: float, link: LinkState) -> Outbound:
        """One decoded mocap frame (`motion_capture.vicon_udp.ViconFrame`) received at
        `t_recv_s`, the link's state then."""
        clock = self.frame_clock
        number = frame.frame_number
        t_s = (t_recv_s if clock is None else clock.peek(number, t_recv_s)) - self.t0_s
        objects = frame.objects
        self.frames_seen += 1
        if not self._objects_ok:
            self._check_objects(objects, t_s)
        out = Outbound(t_s, self._out)
        # The frame's time first (its number), then its contents against that time.
        if clock is not None and not self.numbers.check(
            t_recv_s, number, clock.would_restart(number)
        ):
            if self.numbers.counters.frame_number_jumps == 1:
                self.note(
                    t_s,
                    "warn",
                    f"mocap frame {number} refused: its number breaks the stream's"
                    f" (after {clock.last_number}); a restart needs"
                    f" {self.numbers.confirm_frames} frames that agree",
                )
            return self._finish(out)
        obs = observe(objects, self.config.mocap)
        if obs is not None:
            obs = self._gated(t_s, obs)
            if obs is None:
                return self._finish(out)
        if clock is not None:
            t_s = clock.stamp(number, t_recv_s) - self.t0_s
            self.lag_s = clock.lag_s
            if not self._rate_checked:
                self._check_rate(clock)
        out.t_s, out.used, out.observation = t_s, True, obs
        sup = self.supervisor
        meas = None
        if obs is None:
            sup.on_mocap(t_s, vehicle_pos_m=None)
        else:
            seen = obs.pendulum_seen
            sup.on_mocap(
                t_s,
                vehicle_pos_m=obs.pos_m.tolist(),
                r_m=obs.r_m if seen else None,
                s_m=obs.s_m if seen else None,
            )
            meas = Measurement(t_s, obs.pos_m, obs.quat_wxyz, obs.r_m, obs.s_m, seen)
        # The supervisor decides on this frame before its command is chosen.
        decision = self._supervise(self.station_time(t_recv_s), link, out)
        out.supervisor, out.measurement = decision, meas
        if meas is not None:
            self.choice.observe(t_s, meas.quat_wxyz, decision.phase)
        mission_time = sup.mission_time_s(t_s)
        if mission_time is not None:
            self.mission_time_s = mission_time
        out.mission_time_s = mission_time
        ref = reference(decision, self.mission, self.mission_time_s)
        cmd = self.choice.choose(
            decision, meas, ref, t_s, self.controller, sup.near_floor, sup.floor_z_m
        )
        out.reference = ref
        if cmd is not None:
            self.choice.last = cmd
            if t_recv_s >= self.next_send_s - 0.5 * self.frame_period_s:
                out.setpoint = self._send(t_recv_s)
        self.controller.complete_sample()  # off the command path: after the encode
        out.command = self.choice.last
        return self._finish(out)

    def _finish(self, out: Outbound) -> Outbound:
        out.events[:0] = self._events
        self._events = []
        return out

    # --------------------------------------------------------------- supervisor

    def _supervise(self, t_s: float, link: LinkState, out: Outbound) -> SupervisorOutput:
        decision = self.supervisor.step(t_s, link, balancing=self.controller.balancing)
        previous = self._out
        self._out = decision
        out.events.extend(decision.events)
        for action in decision.actions:
            if action is Action.RESET_CONTROLLER:
                self.controller.reset()
                self.choice.reset()
            elif action is Action.AUTOPILOT_LAND:
                self.choice.last = None  # no more set-points: the autopilot lands
            if action in LINK_ACTIONS:
                out.actions.append(action)
        if (
            previous is not None
            and previous.phase is Phase.ARMING
            and decision.phase is not Phase.ARMING
        ):
            self.controller.reset()
        if decision.balancing_allowed != self._balancing_allowed:
            self._balancing_allowed = decision.balancing_allowed
            self.controller.set_balancing(decision.balancing_allowed)
        if decision.mission_time_s is not None:
            out.knocks.extend(self.knocks.due(decision.mission_time_s))
        return decision

    # ---------------------------------------------------------------- hover thrust

    def take_hover_thrust(self, value: float, note: str, t_s: float) -> bool:
        """The vehicle's hover thrust, read while engaging, replaces the configured one.

        The controller is made anew: it has not flown yet (it starts at arming). False
        (and a warning) when the value is not usable.
        """
        cfg = self.config
        try:
            altitude = dataclasses.replace(cfg.control.altitude, hover_thrust_norm=value)
            control = dataclasses.replace(cfg.control, altitude=altitude)
        except ValueError as exc:
            self.note(t_s, "warn", f"hover thrust {value:g} {note} not usable: {exc}")
            return False
        self.config = dataclasses.replace(cfg, control=control)
        self.controller = make_controller(control)
        self._balancing_allowed = None
        self.choice.hover_thrust_norm = value
        self.note(t_s, "info", f"hover thrust {value:g} {note}")
        return True

    # ------------------------------------------------------------------ checks

    def _gated(self, t_s: float, obs: MocapObservation) -> MocapObservation | None:
        """The observation as the plausibility gate lets it through: None when the vehicle
        pose is refused, without the pendulum when only (r, s) is."""
        rs = (obs.r_m, obs.s_m) if obs.pendulum_seen else None
        verdict = self.gate.check(t_s, tuple(obs.pos_m.tolist()), tuple(obs.quat_wxyz.tolist()), rs)
        if not verdict.accepted:
            if verdict.reason != "acquiring":
                line = self.rejections.note(t_s, verdict)
                if line is not None:
                    self.note(t_s, "warn", line)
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
        slowdown = measured / self.frame_period_s
        if abs(slowdown - 1.0) <= RATE_TOLERANCE:
            return
        if slowdown > 1.0 and self.frames_count_sim_time:
            self.note(
                self._station_s,
                "info",
                f"mocap frames arrive at {1.0 / measured:.0f} Hz: the simulated world runs at "
                f"{100.0 / slowdown:.0f} % of real time, and station time follows it",
            )
            return
        raise StationError(
            f"mocap frames arrive at {1.0 / measured:.0f} Hz but [station] mocap_rate_hz"
            f" is {1.0 / self.frame_period_s:g}: set it to the tracker's frame rate"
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
