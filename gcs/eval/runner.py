"""The lockstep loop of `flypend-eval`: simulator, mocap, controller and link in one process.

Time advances in whole physics steps (`SimParams.dt_s`, 1 ms). Between events the physics
runs in one `QuadPendulumSim.step(n)` call; the events are

- a camera frame every `1 / station.mocap_rate_hz` (100 Hz): both bodies sampled from the
  truth with seeded noise, encoded as a Vicon datagram (`mocap_model.py`);
- its arrival at the station `latency.mocap_s` later: decoded and stepped through the
  station's own core (`gcs.station.core.StationCore`: stamping, the plausibility gate,
  the supervisor, the reference, the command choice, the `station.link_rate_hz` rate gate
  and the SET_ATTITUDE_TARGET encoding), started in the mission at time 0;
- the command link (`link_model.py`) carrying the encoded set-point, which reaches the
  vehicle `latency.link_s` later and is decoded there as the vehicle decodes it
  (`vehicle_sim.setpoint`);
- the scenario's knocks (`apply_impulse` on the pendulum's centre of mass);
- with `host_pauses` (`host_pauses.py`), the station's pauses: no frame is read and no
  command written until each ends, then the newest frame that arrived meanwhile.

Latencies are rounded to whole physics steps. The metrics come from the simulator's
ground truth, one `FlightLog` row per control frame. A run stops early when the
pendulum falls (the simulator's 45° latch) or the vehicle leaves the geofence.

`run_scenario` is the one entry point for the CLI and for sweeps; `run_many` runs a list
of `RunSpec`s on a process pool.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.control.config import ControllerConfig
from gcs.control.protocol import (
    CONTROLLERS,  # noqa: F401 (re-export)
    Controller,
)
from gcs.core import frames
from gcs.core.geofence import LOWEST_FLIGHT_Z_M, Geofence
from gcs.core.metrics import FlightLog, compute_metrics
from gcs.core.profiles import (
    NOISE_PAPER,
    START_HOVER,
    LatencyProfile,
    NoiseProfile,
    StartState,
    parse_latency,
)
from gcs.core.scenarios import Scenario, get_scenario
from gcs.eval.frame_collector import FrameCollector
from gcs.eval.host_pauses import HostPauses, PauseSchedule
from gcs.eval.link_model import CommandLink
from gcs.eval.mocap_model import MocapModel
from gcs.eval.pool import default_workers, run_many  # noqa: F401 (re-export)
from gcs.eval.recording import Recorder
from gcs.eval.run_config import as_flypend_config, evaluation_config
from gcs.eval.snapshot import clone_sim
from gcs.mavlink.setpoint import ThrustSemantics
from gcs.mavlink.setpoint import decode as decode_setpoint
from gcs.station.config import FlypendConfig
from gcs.station.core import StationCore
from gcs.station.supervisor import LinkState
from gcs.station.telemetry import Telemetry
from vehicle_sim.params import SimParams
from vehicle_sim.setpoint import Rejection, decode_set_attitude_target
from vehicle_sim.vehicle import QuadPendulumSim

# The simulated vehicle's link: always up, armed, in the station's control mode.
_LINK_UP = LinkState(heartbeat_age_s=0.0, armed=True, engaged=True, in_control=True, landed=False)
# The simulator's vehicle reads SET_ATTITUDE_TARGET's thrust as PX4 does.
_SIM_SEMANTICS = ThrustSemantics.TILTED
_TARGET_IDS = (1, 1)


@dataclass
class RunResult:
    """One run: its metrics (the public keys), the flight log and what was run."""

    scenario: str
    controller: str
    metrics: dict[str, Any]
    log: FlightLog
    settings: dict[str, Any] = field(default_factory=dict)

    def row(self) -> dict[str, Any]:
        """`{"scenario", "controller", <metric keys>}`: one entry of the CLI's JSON runs."""
        return {"scenario": self.scenario, "controller": self.controller, **self.metrics}


def _steps(seconds: float, dt_s: float) -> int:
    return max(0, round(seconds / dt_s))


def run_scenario(
    scenario: Scenario | str,
    controller: str = "adrc",
    latency: LatencyProfile | str = "paper",
    seed: int = 0,
    *,
    sim_params: SimParams | None = None,
    config: FlypendConfig | ControllerConfig | None = None,
    delay_comp: bool = True,
    tau_hat_s: float | None = None,
    hover_thrust_norm: float | None = None,
    knock_impulse_Ns: float | None = None,
    noise: NoiseProfile = NOISE_PAPER,
    mocap_drop_prob: float = 0.0,
    host_pauses: HostPauses | None = None,
    start: StartState = START_HOVER,
    rrd_path: str | Path | None = None,
    telemetry: Telemetry | FrameCollector | None = None,
    stop_early: bool = True,
) -> RunResult:
    """Fly one scenario in lockstep and compute its metrics.

    `latency`: a `LatencyProfile` or `paper` / `ideal` / milliseconds. `tau_hat_s`: the
    compensation's latency estimate τ̂ (default: `control.delay.latency_s` from the
    config, 40 ms); `delay_comp=False` turns compensation off (`delay.method = "none"`).
    `hover_thrust_norm`: the controller's hover-thrust estimate (default: the config's),
    independent of the simulated vehicle's true value (`sim_params`). `rrd_path` (or an
    open `telemetry`) records the run with the shared Rerun layout. Deterministic given
    `seed` (mocap noise).
    """
    own_telemetry = telemetry is None and rrd_path is not None
    run = Lockstep(
        scenario,
        controller,
        latency,
        seed,
        sim_params=sim_params,
        config=config,
        delay_comp=delay_comp,
        tau_hat_s=tau_hat_s,
        hover_thrust_norm=hover_thrust_norm,
        knock_impulse_Ns=knock_impulse_Ns,
        noise=noise,
        mocap_drop_prob=mocap_drop_prob,
        host_pauses=host_pauses,
        start=start,
        stop_early=stop_early,
    )
    if own_telemetry:
        telemetry = Telemetry(
            f"save={rrd_path}",
            "flypend-eval",
            recording_name=f"{run.scenario.name} {controller} {run.profile.name}",
            pendulum_length_m=run.params.pendulum.com_length_m,
            pivot_offset_m=run.params.vehicle.pivot_offset_m,
            realtime=False,  # lockstep: wait for the worker rather than drop frames
        )
    try:
        if telemetry is not None and telemetry.enabled:
            run.recorder = Recorder(telemetry, run.params)
        run.advance()
    finally:
        run.recorder = None
        if own_telemetry and telemetry is not None:
            telemetry.close()
    return run.result()


class Lockstep:
    """One run's whole state: simulator, mocap model, controller, link, log.

    `advance(until_step)` runs it forward; a `copy.deepcopy` of a paused run is an
    independent snapshot (the bisections restart from just before the knock instead of
    flying the first 20 s again).
    """

    def __init__(
        self,
        scenario: Scenario | str,
        controller: str = "adrc",
        latency: LatencyProfile | str = "paper",
        seed: int = 0,
        *,
        sim_params: SimParams | None = None,
        config: FlypendConfig | ControllerConfig | None = None,
        delay_comp: bool = True,
        tau_hat_s: float | None = None,
        hover_thrust_norm: float | None = None,
        knock_impulse_Ns: float | None = None,
        noise: NoiseProfile = NOISE_PAPER,
        mocap_drop_prob: float = 0.0,
        host_pauses: HostPauses | None = None,
        start: StartState = START_HOVER,
        stop_early: bool = True,
    ) -> None:
        if isinstance(scenario, str):
            scenario = get_scenario(scenario)
        if knock_impulse_Ns is not None:
            scenario = scenario.with_knock_impulse(knock_impulse_Ns)
        self.scenario = scenario
        self.controller_name = controller
        self.profile = parse_latency(latency) if isinstance(latency, str) else latency
        self.params = params = sim_params if sim_params is not None else SimParams()
        self.seed = seed
        self.delay_comp = delay_comp
        flypend = evaluation_config(
            as_flypend_config(config),
            controller,
            delay_comp=delay_comp,
            tau_hat_s=tau_hat_s,
            hover_thrust_norm=hover_thrust_norm,
        )
        self.core = StationCore(flypend, scenario, semantics=_SIM_SEMANTICS, airborne=True)
        self.core.start(0.0, _LINK_UP)
        self.control = self.core.config.control  # what the controller flies with
        station = flypend.station
        self.dt = dt = params.dt_s
        self.sim = QuadPendulumSim(params, seed=seed)
        self.sim.reset(pos_m=start.pos_m, r_m=start.r_m, s_m=start.s_m)
        self.mocap = MocapModel(
            flypend.mocap,
            noise,
            period_steps=max(1, _steps(1.0 / station.mocap_rate_hz, dt)),
            latency_steps=_steps(self.profile.mocap_s, dt),
            dt_s=dt,
            seed=seed,
            drop_prob=mocap_drop_prob,
        )
        self.link = CommandLink(_steps(self.profile.link_s, dt))
        self.setpoints_rejected = 0
        self.knocks = [(_steps(k.t_s, dt), k) for k in scenario.knocks]
        self.pauses = PauseSchedule(host_pauses, seed, dt) if host_pauses is not None else None
        self._held: Any | None = None
        self._paused_now = False
        self.resends = 0  # set-points sent again for want of a frame
        self.end_step = _steps(scenario.duration_s, dt)
        self.stop_early = stop_early
        self.fence = Geofence()
        self.log = FlightLog()
        self.recorder: Recorder | None = None
        self.step = 0
        self.stopped = False
        self.wall_s = 0.0
        self._events_done_at: int | None = None

    @property
    def ctrl(self) -> Controller:
        """The station core's controller."""
        return self.core.controller

    @ctrl.setter
    def ctrl(self, controller: Controller) -> None:
        self.core.controller = controller

    @property
    def done(self) -> bool:
        return self.stopped or self.step >= self.end_step

    def snapshot(self) -> Lockstep | None:
        """An independent copy of this paused run, or None when the simulator cannot be
        copied (see `gcs.eval.snapshot.clone_sim`)."""
        sim_copy = clone_sim(self.sim)
        if sim_copy is None:
            return None
        sim, recorder = self.sim, self.recorder
        self.sim, self.recorder = None, None  # type: ignore[assignment]
        try:
            clone = copy.deepcopy(self)
        finally:
            self.sim, self.recorder = sim, recorder
        clone.sim = sim_copy
        return clone

    def set_knock_impulse(self, impulse_Ns: float) -> None:
        """Change the knocks still to come (and the scenario the metrics see)."""
        self.scenario = self.scenario.with_knock_impulse(impulse_Ns)
        self.knocks = [(s, dataclasses.replace(k, impulse_Ns=impulse_Ns)) for s, k in self.knocks]

    def advance(self, until_step: int | None = None) -> None:
        """Run up to `until_step` (default: the end); events at `until_step` stay pending."""
        wall_start = time.perf_counter()
        target = self.end_step if until_step is None else min(until_step, self.end_step)
        sim = self.sim
        while True:
            if self._events_done_at != self.step:
                if self.step >= target and until_step is not None and self.step < self.end_step:
                    break
                self._events()
                self._events_done_at = self.step
            if self.done or self.step >= target:
                break
            nxt = min(self._next_event_step(), target)
            sim.step(nxt - self.step)
            self.step = nxt
        self.wall_s += time.perf_counter() - wall_start

    def _next_event_step(self) -> int:
        mocap, link = self.mocap, self.link
        return min(
            s
            for s in (
                mocap.next_capture_step,
                mocap.next_arrival_step(),
                link.next_delivery_step(),
                self.knocks[0][0] if self.knocks else None,
                self.pauses.resume_step if self._held is not None else None,
                self._resend_due_step(),
                self.end_step,
            )
            if s is not None
        )

    def _events(self) -> None:
        step, sim, mocap, dt = self.step, self.sim, self.mocap, self.dt
        recorder = self.recorder
        while self.knocks and self.knocks[0][0] <= step:
            knock = self.knocks.pop(0)[1]
            sim.apply_impulse(knock.impulse_vec_Ns, knock.duration_s, target="pendulum")
            if recorder is not None:
                recorder.event(step * dt, f"knock {knock.impulse_Ns:g} N·s along {knock.axis}")
        self._deliver(step)
        truth = None
        if step >= mocap.next_capture_step:
            truth = sim.truth()
            mocap.capture(step, truth)
        arrivals = mocap.arrivals(step)
        pauses = self.pauses
        self._paused_now = pauses is not None and pauses.paused(step)
        if pauses is not None:
            if self._paused_now:
                if arrivals:
                    self._held = arrivals[-1]  # the receiver keeps only the newest frame
                arrivals = []
            elif self._held is not None:
                if not arrivals:
                    arrivals = [self._held]
                self._held = None
        used = False
        for arrival in arrivals:
            truth, used_now = self._serve(step, arrival, truth)
            used = used or used_now
        if not used and not self._paused_now:
            self._resend(step)
        # a zero-latency link delivers in the same step
        self._deliver(step)

    def _resend_due_step(self) -> int | None:
        """When the station core is to send its last command again (no frame came)."""
        due_s = self.core.resend_due_s()
        if due_s is None:
            return None
        if self._paused_now:  # a paused station sends nothing before the pause ends
            return self.pauses.resume_step if self.pauses is not None else None
        return max(self.step + 1, math.ceil(due_s / self.dt - 1e-9))

    def _resend(self, step: int) -> None:
        """The realtime loop's resend when the mocap stalls (a frame lost or refused)."""
        due_s = self.core.resend_due_s()
        if due_s is None or step < math.ceil(due_s / self.dt - 1e-9):
            return
        # `due_s` within the step's rounding: the step is when the loop wakes for it
        target = self.core.resend(max(step * self.dt, due_s))
        if target is not None:
            self.link.send(step, target.payload(round(step * self.dt * 1e3), *_TARGET_IDS))
            self.resends += 1

    def _deliver(self, step: int) -> None:
        """The set-points that reach the vehicle now, decoded as the vehicle decodes them."""
        for payload in self.link.deliveries(step):
            setpoint = decode_set_attitude_target(decode_setpoint(payload))
            if isinstance(setpoint, Rejection):
                self.setpoints_rejected += 1
                continue
            self.sim.set_attitude_target(setpoint.quat_wxyz, setpoint.thrust)

    def _serve(self, step: int, arrival: Any, truth: Any) -> tuple[Any, bool]:
        """The station core's turn for one frame; returns the truth at `step` and whether
        the core took the frame (not refused)."""
        sim, dt, recorder = self.sim, self.dt, self.recorder
        out = self.core.step(arrival.frame, step * dt, _LINK_UP)
        if out.setpoint is not None:
            time_boot_ms = round(step * dt * 1e3)
            self.link.send(step, out.setpoint.payload(time_boot_ms, *_TARGET_IDS))
        meas, ref, cmd = out.measurement, out.reference, out.command
        if meas is None or ref is None or cmd is None:
            return truth, out.used  # a dropout: nothing measured, nothing logged
        if truth is None:
            truth = sim.truth()
        self.log.append(
            meas.t_s,
            truth.pos_m,
            ref.pos_m,
            truth.r_m,
            truth.s_m,
            frames.tilt_rad(truth.pendulum_quat_wxyz),
            cmd.roll_rad,
            cmd.pitch_rad,
            frames.tilt_rad(truth.quat_wxyz),
        )
        if recorder is not None:
            age_s = (step - arrival.captured_step) * dt
            recorder.frame(meas, ref.pos_m, cmd, self.ctrl, truth, age_s)
        if self.stop_early and (
            truth.fallen or not self.fence.contains(truth.pos_m, z_min_m=LOWEST_FLIGHT_Z_M)
        ):
            self.stopped = True
        return truth, True

    def result(self) -> RunResult:
        log = self.log
        log.fallen = bool(self.sim.truth().fallen)
        log.finished = not self.stopped and self.step >= self.end_step
        log.sim_seconds = self.step * self.dt
        log.wall_seconds = self.wall_s
        metrics = compute_metrics(log, self.scenario)
        scenario, control = self.scenario, self.control
        settings = {
            "latency": self.profile.name,
            "latency_ms": 1e3 * self.profile.total_s,
            "delay_comp": self.delay_comp,
            "tau_hat_ms": 1e3 * control.delay.latency_s,
            "delay_method": control.delay.method,
            "hover_thrust_norm": control.altitude.hover_thrust_norm,
            "seed": self.seed,
            "host_pauses": self.pauses.count if self.pauses is not None else 0,
            "knock_impulse_Ns": scenario.knocks[0].impulse_Ns if scenario.knocks else None,
        }
        return RunResult(scenario.name, self.controller_name, metrics, log, settings)


@dataclass(frozen=True)
class RunSpec:
    """Arguments of one `run_scenario` call, picklable for the process pool."""

    scenario: Scenario | str
    controller: str = "adrc"
    latency: LatencyProfile | str = "paper"
    seed: int = 0
    options: dict[str, Any] = field(default_factory=dict)

    def run(self) -> RunResult:
        return run_scenario(self.scenario, self.controller, self.latency, self.seed, **self.options)
