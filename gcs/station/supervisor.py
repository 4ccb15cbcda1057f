"""The flight supervisor: a pure state machine from preflight to disarm, with the failsafes.

    preflight -> arming -> [takeoff] -> wait_balance -> mission -> land -> disarm -> done

Failsafes (each one an `Event`, and a reason the run ends with exit status 1):

- a body missing from the stream longer than `estimate_timeout_s` (100 ms): keep flying
  on the estimate (warning);
- longer than `mocap_lost_land_s` (0.5 s): the vehicle body -> `autopilot_land` (stop the
  set-points, ask the autopilot to land on its own estimate); the pendulum -> stop
  balancing and land on the vehicle's mocap pose;
- pendulum fallen (leaning more than `fallen_lean_deg`): stop balancing, hover, land;
- geofence breach: land;
- vehicle heartbeat lost: `aborted` at once (nothing more can be commanded);
- interrupt (Ctrl-C): land, then done;
- a disarm refused after touch-down: asked again; forced once the mocap shows the vehicle
  at rest on the floor (`force_disarm_after_s`); the flight aborts loudly, still armed,
  after `disarm_timeout_s`.

Time is passed in; nothing here reads a clock or touches a socket. The station calls
`on_mocap` for every frame and `step` once per loop iteration, and acts on the returned
`SupervisorOutput`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from gcs.station.failsafes import Failsafes
from gcs.station.station_config import StationConfig
from gcs.station.supervisor_types import (  # noqa: F401 (the supervisor's vocabulary, re-exported)
    AIRBORNE,
    ENGAGE_REPORT_MARGIN_S,
    TERMINAL,
    Action,
    BodyTrack,
    Event,
    LinkState,
    Output,
    Phase,
    Setpoint,
    Stillness,
    SupervisorOutput,
)


class Supervisor(Failsafes):
    """State machine of one flight.

    `start_pos_m` is where the mission begins (its reference at time 0), `end_pos_m` where
    it ends (the landing starts there); `mission_duration_s` how long the mission phase
    lasts; `require_pendulum=False` is `--no-pendulum`.
    """

    def __init__(
        self,
        config: StationConfig,
        *,
        start_pos_m: tuple[float, float, float],
        mission_duration_s: float,
        require_pendulum: bool = True,
        pendulum_length_m: float = 0.39,
        floor_z_m: float = 0.0,
        end_pos_m: tuple[float, float, float] | None = None,
    ) -> None:
        self.config = config
        self.start_pos_m = tuple(float(v) for v in start_pos_m)
        self.mission_duration_s = float(mission_duration_s)
        self.require_pendulum = require_pendulum
        self.pendulum_length_m = pendulum_length_m
        self.floor_z_m = floor_z_m
        self.end_pos_m = tuple(float(v) for v in end_pos_m) if end_pos_m is not None else None
        self.phase = Phase.PREFLIGHT
        self.failsafes: list[str] = []
        self.interrupted = False
        self.fell = False
        self.mission_completed = False
        self.events: list[Event] = []
        self._vehicle = BodyTrack(config.preflight_window_s)
        self._pendulum = BodyTrack(config.preflight_window_s)
        self._pos_m: tuple[float, float, float] | None = None
        self._still = Stillness()
        self._disarm_forced = False
        self._lean_rad: float | None = None
        self._t0_s: float | None = None
        self._phase_t_s = 0.0
        self._link_seen = False
        self._interrupt_pending = False
        self._pending: list[Event] = []
        self._actions: list[Action] = []
        self._on_estimate = False
        self._balancing_off = False
        self._ramp_from: tuple[float, float, float] = self.start_pos_m
        self._ramp_to: tuple[float, float, float] = self.start_pos_m
        self._ramp_speed_m_s = 0.0
        self._ramp_t0_s = 0.0
        self._hold: tuple[float, float, float] = self.start_pos_m
        self._takeoff_legs: list[tuple[float, float, float]] = []
        self._mission_t0_s = 0.0
        self._disarm_at_s: float | None = None
        self._landed_contradiction = False
        self._link = LinkState()

    # ------------------------------------------------------------------ inputs

    def on_mocap(
        self,
        t_s: float,
        *,
        vehicle_pos_m: Sequence[float] | None,
        r_m: float | None = None,
        s_m: float | None = None,
    ) -> None:
        """One mocap frame: the vehicle position (None: not in the frame) and (r, s)."""
        if vehicle_pos_m is not None:
            self._vehicle.seen(t_s)
            x, y, z = vehicle_pos_m
            self._pos_m = (float(x), float(y), float(z))
            self._still.update(t_s, self._pos_m)
        if r_m is not None and s_m is not None and math.isfinite(r_m) and math.isfinite(s_m):
            self._pendulum.seen(t_s)
            lean = math.hypot(r_m, s_m) / self.pendulum_length_m
            self._lean_rad = math.asin(min(1.0, lean))

    def start_in_mission(self, t_s: float) -> None:
        """Begin in the mission at `t_s`, armed and in the air with the link up and both
        bodies just seen: the lockstep evaluator's start (its vehicle hovers at the
        mission's start with the pendulum up). The failsafes run from here as in any
        flight."""
        self._t0_s = t_s
        self._vehicle.last_s = self._pendulum.last_s = t_s
        self._link_seen = True
        self._link = LinkState(heartbeat_age_s=0.0, armed=True, engaged=True, in_control=True)
        self.phase = Phase.MISSION
        self._phase_t_s = t_s
        self._mission_t0_s = t_s

    def interrupt(self) -> None:
        """Ctrl-C: land (if flying) and finish."""
        self._interrupt_pending = True

    # ---------------------------------------------------------------- queries

    @property
    def finished(self) -> bool:
        return self.phase in TERMINAL

    @property
    def exit_code(self) -> int:
        """0: flew and landed without a failsafe; 1: a failsafe or abort; 130: interrupted."""
        if self.phase is Phase.ABORTED or self.failsafes:
            return 1
        if self.interrupted:
            return 130
        return 0

    def mission_time_s(self, t_s: float) -> float | None:
        """Mission clock at station time `t_s` (0..duration), or None outside the mission."""
        if self.phase is not Phase.MISSION:
            return None
        return min(max(t_s - self._mission_t0_s, 0.0), self.mission_duration_s)

    def vehicle_rate_hz(self, t_s: float) -> float:
        return self._vehicle.rate_hz(t_s)

    def pendulum_rate_hz(self, t_s: float) -> float:
        return self._pendulum.rate_hz(t_s)

    # ------------------------------------------------------------------- step

    def step(self, t_s: float, link: LinkState, *, balancing: bool = False) -> SupervisorOutput:
        """Advance to time `t_s` given the link state and whether the controller balances."""
        self._link = link
        if self._t0_s is None:
            self._t0_s = t_s
            self._phase_t_s = t_s
        if not self.finished:
            self._check_failsafes(t_s, link)
        if not self.finished:
            self._advance(t_s, link, balancing)
        out = self._output(t_s)
        self._pending = []
        self._actions = []
        return out

    # --------------------------------------------------------------- internals

    def _event(self, t_s: float, text: str, level: str = "info") -> None:
        event = Event(t_s, text, level, self.phase)
        self._pending.append(event)
        self.events.append(event)

    def _go(self, t_s: float, phase: Phase, reason: str, level: str = "info") -> None:
        old = self.phase
        self.phase = phase
        self._phase_t_s = t_s
        self._event(t_s, f"{old} -> {phase}: {reason}", level)
        pos = self._pos_m or self.start_pos_m
        if phase is Phase.TAKEOFF:
            # Straight up to the take-off height, then across to the mission's start.
            up = (pos[0], pos[1], self.floor_z_m + self.config.takeoff_height_m)
            self._takeoff_legs = [up, self.start_pos_m]
            self._start_ramp(t_s, pos, up, self.config.takeoff_speed_m_s)
            self._actions.append(Action.RESET_CONTROLLER)
        elif phase is Phase.WAIT_BALANCE or phase is Phase.HOVER:
            self._hold = self.start_pos_m if phase is Phase.WAIT_BALANCE else pos
        elif phase is Phase.MISSION:
            self._mission_t0_s = t_s
        elif phase is Phase.LAND:
            # After the mission: straight down from where it ended (the vehicle is there);
            # otherwise from where the vehicle is, inside the fence.
            if self.mission_completed and self.end_pos_m is not None:
                x, y, z = self.end_pos_m
            else:
                (x, y), z = self._clamp_xy(pos), pos[2]
            below_floor = (x, y, self.floor_z_m - 0.2)
            self._start_ramp(t_s, (x, y, z), below_floor, self.config.land_descent_rate_m_s)
        elif phase is Phase.AUTOPILOT_LAND:
            self._actions.append(Action.AUTOPILOT_LAND)
        elif phase is Phase.DISARM:
            self._disarm_at_s = None

    def _failsafe(self, t_s: float, phase: Phase, reason: str) -> None:
        self.failsafes.append(reason)
        self._go(t_s, phase, f"failsafe: {reason}", "error" if phase is Phase.ABORTED else "warn")

    def _clamp_xy(self, pos: tuple[float, float, float]) -> tuple[float, float]:
        fence = self.config.geofence
        margin = 0.1
        x = min(max(pos[0], fence.x_m[0] + margin), fence.x_m[1] - margin)
        y = min(max(pos[1], fence.y_m[0] + margin), fence.y_m[1] - margin)
        return x, y

    def _start_ramp(self, t_s, from_m, to_m, speed_m_s) -> None:
        self._ramp_from = tuple(float(v) for v in from_m)
        self._ramp_to = tuple(float(v) for v in to_m)
        self._ramp_speed_m_s = speed_m_s
        self._ramp_t0_s = t_s

    def _ramp(self, t_s: float) -> tuple[Setpoint, bool]:
        a, b = self._ramp_from, self._ramp_to
        delta = [bj - aj for aj, bj in zip(a, b, strict=True)]
        length = math.sqrt(sum(d * d for d in delta))
        if length < 1e-9:
            return Setpoint(b), True
        travelled = self._ramp_speed_m_s * (t_s - self._ramp_t0_s)
        if travelled >= length:
            return Setpoint(b), True
        f = travelled / length
        pos = tuple(aj + f * dj for aj, dj in zip(a, delta, strict=True))
        vel = tuple(self._ramp_speed_m_s * dj / length for dj in delta)
        return Setpoint(pos, vel), False

    def _preflight_problems(self, t_s: float, link: LinkState) -> list[str]:
        cfg = self.config
        need_hz = cfg.preflight_rate_fraction * cfg.mocap_rate_hz
        problems = []
        if link.heartbeat_age_s is None or self._heartbeat_lost(link):
            problems.append("no vehicle heartbeat")
        if t_s - self._t0_s < cfg.preflight_window_s:
            problems.append("measuring the mocap rate")
        rate = self._vehicle.rate_hz(t_s)
        if rate < need_hz:
            problems.append(f"vehicle tracked at {rate:.0f} Hz < {need_hz:.0f} Hz")
        if self.require_pendulum:
            rate = self._pendulum.rate_hz(t_s)
            if rate < need_hz:
                problems.append(f"pendulum tracked at {rate:.0f} Hz < {need_hz:.0f} Hz")
            elif self._lean_rad is None or self._lean_rad > math.radians(
                cfg.preflight_max_lean_deg
            ):
                lean = math.degrees(self._lean_rad or 0.0)
                problems.append(f"pendulum leaning {lean:.0f} deg (> {cfg.preflight_max_lean_deg})")
        return problems

    @property
    def near_floor(self) -> bool:
        """The newest mocap height is within landed_height_m of the floor."""
        return self._near_floor()

    def _near_floor(self) -> bool:
        pos = self._pos_m
        return pos is not None and pos[2] < self.floor_z_m + self.config.landed_height_m

    def _should_force_disarm(self, t_s: float, in_phase_s: float) -> bool:
        return (
            not self._disarm_forced
            and in_phase_s >= self.config.disarm_delay_s + self.config.force_disarm_after_s
            and self._vehicle.age_s(t_s) <= 0.1
            and self._near_floor()
            and self._still.still_for_s(t_s) >= 1.0
        )

    def _landed(self, link: LinkState) -> bool:
        return link.landed if link.landed is not None else self._near_floor()

    def _advance(self, t_s: float, link: LinkState, balancing: bool) -> None:
        cfg = self.config
        in_phase_s = t_s - self._phase_t_s
        if self.phase is Phase.PREFLIGHT:
            problems = self._preflight_problems(t_s, link)
            if not problems:
                self._go(t_s, Phase.ARMING, "preflight checks passed")
                self._actions.append(Action.ENGAGE)
            elif in_phase_s > cfg.preflight_timeout_s:
                self._failsafe(t_s, Phase.ABORTED, "preflight timed out: " + "; ".join(problems))
        elif self.phase is Phase.ARMING:
            if link.engage_error:
                self._failsafe(t_s, Phase.ABORTED, f"engage failed: {link.engage_error}")
            elif link.engaged and link.armed:
                if self._landed(link):
                    self._go(t_s, Phase.TAKEOFF, "armed on the ground")
                elif self._balancing_wanted():
                    self._go(t_s, Phase.WAIT_BALANCE, "armed in the air")
                else:
                    self._go(t_s, Phase.MISSION, "armed in the air (no pendulum)")
            elif in_phase_s > cfg.arm_timeout_s + ENGAGE_REPORT_MARGIN_S:
                # The engage sequence reports its own timeout, with the vehicle's reasons.
                self._failsafe(t_s, Phase.ABORTED, f"not armed within {cfg.arm_timeout_s:g} s")
        elif self.phase is Phase.TAKEOFF:
            if len(self._takeoff_legs) == 2 and self._near_floor():
                # The climb starts where and when the vehicle leaves the floor: a ramp
                # running while it sits there would be far above it at lift-off.
                pos = self._pos_m
                self._start_ramp(
                    t_s, pos, (pos[0], pos[1], self._takeoff_legs[0][2]), self._ramp_speed_m_s
                )
            _, done = self._ramp(t_s)
            if done and len(self._takeoff_legs) > 1:
                self._takeoff_legs.pop(0)
                self._start_ramp(
                    t_s, self._ramp_to, self._takeoff_legs[0], self.config.takeoff_speed_m_s
                )
                done = False
            pos = self._pos_m
            if done and pos is not None and abs(pos[2] - self.start_pos_m[2]) < 0.05:
                if self._balancing_wanted():
                    self._go(t_s, Phase.WAIT_BALANCE, "take-off height reached")
                else:
                    self._go(t_s, Phase.MISSION, "take-off height reached (no pendulum)")
        elif self.phase is Phase.WAIT_BALANCE:
            if balancing:
                self._go(t_s, Phase.MISSION, "pendulum inside the switch-on window: balancing")
            elif in_phase_s > cfg.balance_wait_s:
                self._failsafe(t_s, Phase.LAND, f"not balancing after {cfg.balance_wait_s:g} s")
        elif self.phase is Phase.MISSION:
            if t_s - self._mission_t0_s >= self.mission_duration_s + cfg.post_mission_hover_s:
                self.mission_completed = True
                self._go(t_s, Phase.LAND, "mission complete")
        elif self.phase is Phase.HOVER:
            if in_phase_s >= cfg.fall_hover_s:
                self._go(t_s, Phase.LAND, "hovered after the fall")
        elif self.phase is Phase.LAND:
            self._advance_land(t_s, link)
        elif self.phase is Phase.DISARM:
            self._advance_disarm(t_s, link, in_phase_s)
        elif self.phase is Phase.AUTOPILOT_LAND:
            if not link.armed:
                self._go(t_s, Phase.DONE, "autopilot landed and disarmed")
            elif in_phase_s > cfg.autopilot_land_timeout_s:
                self._failsafe(t_s, Phase.ABORTED, "autopilot did not land and disarm")

    def _advance_disarm(self, t_s: float, link: LinkState, in_phase_s: float) -> None:
        """Disarm, again every disarm_retry_s while refused: a land detector takes a while.

        Done only once the vehicle's own heartbeat says disarmed; an autopilot that disarms
        itself after touch-down (PX4) ends the phase the same way. Refused for
        `force_disarm_after_s` while the mocap shows the vehicle at rest on the floor, the
        disarm is forced once.
        """
        cfg = self.config
        if not link.armed:
            self._go(t_s, Phase.DONE, "disarmed")
        elif in_phase_s > cfg.disarm_delay_s + cfg.disarm_timeout_s:
            self._failsafe(
                t_s,
                Phase.ABORTED,
                f"VEHICLE STILL ARMED: it refused to disarm for {cfg.disarm_timeout_s:g} s; "
                "disarm it by hand (RC kill switch or the autopilot's own ground station)",
            )
        elif self._should_force_disarm(t_s, in_phase_s):
            self._disarm_forced = True
            self._actions.append(Action.FORCE_DISARM)
            self._event(
                t_s,
                f"disarm refused for {in_phase_s - cfg.disarm_delay_s:.0f} s with the vehicle"
                " at rest on the floor (mocap): forcing it",
                "warn",
            )
        elif in_phase_s >= cfg.disarm_delay_s and (
            self._disarm_at_s is None or t_s >= self._disarm_at_s
        ):
            first = self._disarm_at_s is None
            self._disarm_at_s = t_s + cfg.disarm_retry_s
            self._actions.append(Action.DISARM)
            self._event(t_s, "disarming" if first else "still armed: disarming again")

    def _advance_land(self, t_s: float, link: LinkState) -> None:
        """Touch-down needs the mocap height at the floor, and the autopilot's land state or
        the end of the descent ramp: a land detector that says "landed" in the air is not
        believed (the contradiction is logged once, and the descent goes on)."""
        _, ramp_done = self._ramp(t_s)
        near_floor = self._near_floor()
        if not link.armed:
            self._go(t_s, Phase.DONE, "vehicle disarmed while landing")
        elif near_floor and (link.landed is True or ramp_done):
            how = "the autopilot agrees" if link.landed is True else "at the end of the descent"
            self._go(t_s, Phase.DISARM, f"touched down ({how})")
        elif link.landed is True and not self._landed_contradiction:
            self._landed_contradiction = True
            z = "unknown" if self._pos_m is None else f"{self._pos_m[2]:.2f} m"
            self._event(
                t_s,
                f"the autopilot reports landed but the mocap height is {z}: "
                "not believed, still descending",
                "warn",
            )

    def _output(self, t_s: float) -> SupervisorOutput:
        phase = self.phase
        setpoint = None
        mission_time = None
        output = Output.CONTROL
        if phase in (Phase.PREFLIGHT, Phase.AUTOPILOT_LAND) or phase in TERMINAL:
            output = Output.NONE
        elif phase is Phase.DISARM:
            output = Output.IDLE
        elif phase is Phase.ARMING:
            if self._landed(self._link):
                output = Output.IDLE
            setpoint = Setpoint(self._pos_m or self.start_pos_m)
        elif phase in (Phase.TAKEOFF, Phase.LAND):
            setpoint, _ = self._ramp(t_s)
        elif phase in (Phase.WAIT_BALANCE, Phase.HOVER):
            setpoint = Setpoint(self._hold)
        elif phase is Phase.MISSION:
            mission_time = min(t_s - self._mission_t0_s, self.mission_duration_s)
        allowed = self._balancing_wanted() and output is Output.CONTROL
        return SupervisorOutput(
            phase=phase,
            output=output,
            setpoint=setpoint,
            mission_time_s=mission_time,
            balancing_allowed=allowed,
            on_estimate=self._on_estimate,
            actions=tuple(self._actions),
            events=tuple(self._pending),
        )
