"""`flypend-sim`'s loop: physics, autopilot, MAVLink and the mocap stream in real time.

One thread, one loop. Each pass asks the `Pacer` how many 1 ms steps are due, reads the
MAVLink links once (non-blocking), then advances the physics in chunks cut at every
event inside the pass — a message arriving after the link latency, an autopilot update
(every `STACK_PERIOD_STEPS`), a camera frame or its release, a telemetry message, a
knock — so each of them happens at its exact simulated time. Then it sleeps until the
next step.

Start states:

- `hover`: at `START_HOVER` (0.8 m, pendulum at r = +20 mm, s = −15 mm), the physics
  frozen (time runs, nothing moves) until the vehicle is armed in OFFBOARD (PX4) or
  GUIDED / GUIDED_NOGPS (ArduPilot) with set-points streaming; then released for good.
- `ground`: landed at the origin, motors stopped, the pendulum held upright by a stand
  (it still loads the vehicle) until the vehicle is `STAND_RELEASE_HEIGHT_M` up; then
  free for the rest of the run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from gcs.core import frames
from gcs.core.knock import (
    KnockSchedule,
    axis_name,
)
from gcs.core.profiles import START_HOVER
from vehicle_sim.ardupilot import ArduCopterFlightStack, add_ardupilot_params
from vehicle_sim.flight_stack import (
    MAV_SEVERITY_CRITICAL,
    MAV_SEVERITY_INFO,
    FlightStack,
    VehicleCommand,
)
from vehicle_sim.knock_impulse import KnockApplier
from vehicle_sim.mavlink_vehicle import MavlinkVehicle
from vehicle_sim.mocap_out import MocapOut
from vehicle_sim.pacing import Pacer, PacingStats
from vehicle_sim.params import SimParams
from vehicle_sim.px4 import Px4FlightStack, add_px4_params
from vehicle_sim.sim_knobs import SimKnobs
from vehicle_sim.sim_options import SimOptions
from vehicle_sim.sim_params import ParamTable
from vehicle_sim.vehicle import GroundTruth, QuadPendulumSim

STACK_PERIOD_STEPS = 4
SETPOINT_IDS = frozenset({82})  # SET_ATTITUDE_TARGET
COMMAND_IDS = frozenset({75, 76, 11})  # COMMAND_INT, COMMAND_LONG, SET_MODE
STAND_RELEASE_HEIGHT_M = 0.3
STOP_CATCHUP_WALL_S = 0.2


def _tick_of(t_s: float | None, dt_s: float) -> int | None:
    return None if t_s is None else math.ceil(t_s / dt_s - 1e-6)


class RealtimeSimulator(SimKnobs):
    """The simulated vehicle as a process: build it, `run(should_stop)`, `close()`."""

    def __init__(
        self,
        options: SimOptions,
        *,
        sim_params: SimParams | None = None,
        pacer: Pacer | None = None,
        connect: Callable[..., object] | None = None,
    ) -> None:
        self.options = options
        self.sim = QuadPendulumSim(sim_params or SimParams(), seed=options.seed)
        self._knocker = KnockApplier(self.sim)
        self.dt_s = self.sim.params.dt_s
        self.pacer = pacer or Pacer(
            self.dt_s, options.speed, max_catchup_s=options.max_catchup_ms / 1e3
        )
        hover = self.sim.params.hover_thrust_norm
        self.param_table = ParamTable(bytewise_ints=options.autopilot == "px4")
        self.stack: FlightStack
        if options.autopilot == "px4":
            add_px4_params(self.param_table, hover)
            self.stack = Px4FlightStack(self.param_table, hover)
        else:
            add_ardupilot_params(self.param_table, hover)
            self.stack = ArduCopterFlightStack(self.param_table, hover)
        self._add_knob_params()
        self.knocks = KnockSchedule(options.knocks, t0_s=None)
        self.mocap: MocapOut | None = None
        self.vehicle: MavlinkVehicle | None = None
        self._tick = 0
        self._next_stack_tick = 0
        self._truth: GroundTruth | None = None
        self._rate_quat: np.ndarray | None = None
        self._rate_tick = 0
        self._released_at_s: float | None = None
        self._stand_released_at_s: float | None = None
        self._fallen_reported = False
        self._stopped_pacing: PacingStats | None = None
        self.counters: dict[str, int] = {"knocks": 0}
        try:
            if options.mocap_out is not None:
                self.mocap = MocapOut(
                    options.mocap_out,
                    latency_s=options.latency.mocap_s,
                    noise=options.noise,
                    seed=options.seed,
                )
            kwargs = {} if connect is None else {"connect": connect}
            self.vehicle = MavlinkVehicle(
                list(options.mavlink),
                self.stack,
                self.param_table,
                signing_key=options.signing_key,
                link_latency_s=options.latency.link_s,
                knock=self._knock_command,
                station_sysid=options.station_sysid,
                **kwargs,
            )
        except Exception:
            self.close()
            raise
        self._warm_up()
        self._reset_start_state()

    # --- set-up ---------------------------------------------------------------------

    def _warm_up(self) -> None:
        """Load the JIT-compiled kernels now, not in the first paced pass."""
        scratch = QuadPendulumSim(self.sim.params)
        scratch.step(1)
        scratch.truth()

    def _reset_start_state(self) -> None:
        sim = self.sim
        if self.options.start == "hover":
            sim.reset(START_HOVER.pos_m, START_HOVER.r_m, START_HOVER.s_m, landed=False)
            sim.freeze(True)
        else:
            sim.reset((0.0, 0.0, 0.0), 0.0, 0.0, landed=True)
            sim.hold_pendulum(True)
        sim.set_armed(False)

    # --- disturbances ---------------------------------------------------------------

    def knock(
        self, impulse_Ns: float, axis: str | Sequence[float], target: str = "pendulum"
    ) -> str | None:
        """Knock now; a one-line refusal when the physics cannot take it."""
        refusal = self._knocker.refusal(impulse_Ns, target)
        if refusal is not None:
            return refusal
        self._knocker.apply(self.t_s, impulse_Ns, axis, target)
        self.counters["knocks"] += 1
        self.stack.say(
            MAV_SEVERITY_INFO, f"knock {impulse_Ns:g} Ns along {axis_name(axis)} ({target})"
        )
        return None

    # --- the loop -------------------------------------------------------------------

    @property
    def t_s(self) -> float:
        return self._tick * self.dt_s

    def truth(self) -> GroundTruth:
        if self._truth is None:
            self._truth = self.sim.truth()
        return self._truth

    def run(self, should_stop: Callable[[], bool], max_sim_s: float | None = None) -> None:
        """Run in real time until `should_stop()` (checked every pass) or `max_sim_s`."""
        if not self.pacer.started:
            self.pacer.start()
        while not should_stop():
            if max_sim_s is not None and self.t_s >= max_sim_s:
                return
            self.run_pass()
            self.pacer.sleep_until_next_step()
        # Stop at "now": a stall just before the stop request is caught up (for at most
        # STOP_CATCHUP_WALL_S), not dropped.
        deadline = time.monotonic() + STOP_CATCHUP_WALL_S
        while self.run_pass() and time.monotonic() < deadline:
            pass
        # What the stop line reports: the pacing as it stopped, not after a host pause
        # that lands while the process shuts down.
        self._stopped_pacing = self.pacer.stats()

    def run_pass(self) -> int:
        """One loop pass: read links, run the due steps with their events, send telemetry."""
        n = self.pacer.due_steps()
        assert self.vehicle is not None
        # What arrived since the last pass arrived by "now", the end of this chunk: never
        # apply a message at a simulated time before it was sent, even after a stall.
        self.vehicle.receive(self.t_s + n * self.dt_s)
        self.advance(n)
        self.pacer.advance(n)
        self.vehicle.send_telemetry(self.t_s, self.truth)
        return n

    def advance(self, n_steps: int) -> None:
        """Advance n_steps physics steps, handling every event at its own step."""
        assert self.vehicle is not None
        target = self._tick + n_steps
        while True:
            self._handle_events()
            if self._tick >= target:
                return
            candidates = [
                target,
                self._next_stack_tick,
                _tick_of(self.vehicle.next_arrival_s(), self.dt_s),
                _tick_of(self.knocks.next_s(), self.dt_s),
                _tick_of(self.mocap.next_event_s(), self.dt_s) if self.mocap else None,
                _tick_of(self.vehicle.next_telemetry_s(), self.dt_s),
            ]
            nxt = min(c for c in candidates if c is not None)
            k = max(1, nxt - self._tick)
            self.sim.step(k)
            self._tick += k
            self._truth = None

    def _handle_events(self) -> None:
        assert self.vehicle is not None
        t = self.t_s
        arrived = self.vehicle.process(t, self.truth)
        for knock in self.knocks.due(t):
            refusal = self.knock(knock.impulse_Ns, knock.axis)
            if refusal is not None:
                self.stack.say(MAV_SEVERITY_CRITICAL, refusal)
        if arrived or self._tick >= self._next_stack_tick:
            self._update_stack(t)
            self._next_stack_tick = self._tick + STACK_PERIOD_STEPS
        if self.mocap is not None:
            nxt = self.mocap.next_event_s()
            if nxt is None or t >= nxt - 1e-9:
                self.mocap.tick(t, self.truth)
        # Telemetry at its simulated times, also inside a catch-up chunk.
        nxt = self.vehicle.next_telemetry_s()
        if nxt is not None and t >= nxt - 1e-9:
            self.vehicle.send_telemetry(t, self.truth)

    def _update_stack(self, t: float) -> None:
        truth = self.truth()
        command = self.stack.update(t, truth)
        if self.sim.frozen and self.stack.under_external_control(t):
            self.sim.freeze(False)
            self._released_at_s = t
            self.knocks.start(t)
            self.stack.say(MAV_SEVERITY_INFO, "sim: physics released")
        if self.sim.holding_pendulum and truth.pos_m[2] >= STAND_RELEASE_HEIGHT_M:
            self.sim.hold_pendulum(False)
            self._stand_released_at_s = t
            self.knocks.start(t)
            self.stack.say(MAV_SEVERITY_INFO, "sim: stand released the pendulum")
        if truth.fallen and not self._fallen_reported:
            self._fallen_reported = True
            self.stack.say(MAV_SEVERITY_CRITICAL, "sim: pendulum fell")
        self.sim.set_armed(self.stack.armed)
        self._apply(command, truth)

    def _apply(self, command: VehicleCommand, truth: GroundTruth) -> None:
        if command.quat_wxyz is not None:
            self._rate_quat = None
            self.sim.set_attitude_target(
                command.quat_wxyz, command.thrust_norm, command.body_rates_rad_s
            )
            return
        # Rate mode: the attitude set-point integrates the commanded body rates.
        rates = np.asarray(command.body_rates_rad_s, dtype=float)
        if self._rate_quat is None:
            self._rate_quat = np.asarray(truth.quat_wxyz, dtype=float)
        else:
            angle = float(np.linalg.norm(rates)) * (self._tick - self._rate_tick) * self.dt_s
            if angle > 0.0:
                step = frames.quat_from_axis_angle(rates, angle)
                self._rate_quat = frames.quat_normalize(frames.quat_mul(self._rate_quat, step))
        self._rate_tick = self._tick
        self.sim.set_attitude_target(self._rate_quat, command.thrust_norm, rates)

    # --- reporting ------------------------------------------------------------------

    def pacing(self) -> PacingStats:
        """The pacer's figures: now, or as they were when `run` stopped."""
        if self._stopped_pacing is not None:
            return self._stopped_pacing
        return self.pacer.stats()

    def summary(self) -> str:
        """One line of counters (printed at shutdown)."""
        p = self.pacing()
        v = self.vehicle
        c = self.stack.counters
        vc = v.counters if v is not None else {}
        sc = v.signing_counters if v is not None else None
        items = {
            "sim_s": f"{p.sim_s:.3f}",
            "wall_s": f"{p.wall_s:.3f}",
            "steps": p.steps,
            "overruns": p.overruns,
            "max_lag_ms": f"{p.max_lag_s * 1e3:.2f}",
            "slipped_ms": f"{p.slipped_s * 1e3:.1f}",
            "rx": sum(link.received for link in v.links) if v else 0,
            "bad_data": vc.get("bad_data", 0),
            "truncated": vc.get("truncated", 0),
            "not_from_station": vc.get("not_from_station", 0),
            "other_senders": vc.get("other_senders", 0),
            "setpoints_accepted": c["setpoints_accepted"],
            "setpoints_rejected": c["setpoints_rejected"],
            "setpoints_ignored": c["setpoints_ignored"],
            "rejected_unsigned": sum(sc.unsigned.values()) if sc else 0,
            "rejected_bad_signature": sum(sc.bad_signature.values()) if sc else 0,
            "signing_rejected_setpoints": sc.rejected(SETPOINT_IDS) if sc else 0,
            "signing_rejected_commands": sc.rejected(COMMAND_IDS) if sc else 0,
            "commands": vc.get("commands", 0),
            "commands_unsupported": vc.get("commands_unsupported", 0),
            "failsafes": c["failsafes"],
            "knocks": self.counters["knocks"],
            "mocap_frames": self.mocap.frames_sent if self.mocap else 0,
        }
        return " ".join(f"{k}={val}" for k, val in items.items())

    def close(self) -> None:
        if self.vehicle is not None:
            self.vehicle.close()
        if self.mocap is not None:
            self.mocap.close()
