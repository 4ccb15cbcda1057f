"""The coupled quadrotor-pendulum physics stepped by a firmware's clock.

No pacing, no autopilot model: the firmware's motor outputs drive the rotors directly and
every step happens when the firmware asks for it, so simulated time is the firmware's
time. The vehicle starts landed at the origin, motors stopped, with the pendulum upright
on its stand; the stand lets go once the vehicle is `STAND_RELEASE_HEIGHT_M` up, and the
`--knock` schedule counts from then. The mocap stream of both bodies runs on the same
simulated time.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from motion_capture import frames
from vehicle_sim.disturbances import KNOCK_DURATION_S, Knock, KnockSchedule, axis_vector
from vehicle_sim.hil.motor_model import MotorLayout, ThrustCurve
from vehicle_sim.mocap_out import MocapOut
from vehicle_sim.params import SimParams
from vehicle_sim.vehicle import GroundTruth, QuadPendulumSim

STAND_RELEASE_HEIGHT_M = 0.3


@dataclass(frozen=True)
class FirmwareState:
    """What the firmware's sensors see, in MAVLink's frames: NED world, FRD body."""

    t_s: float
    gyro_frd_rad_s: np.ndarray
    # specific force (what an accelerometer reads): level at rest (0, 0, -g)
    accel_frd_m_s2: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    quat_ned_frd_wxyz: np.ndarray


class HilPhysics:
    """One vehicle with its pendulum, advanced in whole physics steps by the firmware."""

    def __init__(
        self,
        params: SimParams,
        layout: MotorLayout,
        curve: ThrustCurve,
        *,
        mocap: MocapOut | None = None,
        knocks: tuple[Knock, ...] = (),
        log: Callable[[str], None] = print,
        stand_release_height_m: float | None = STAND_RELEASE_HEIGHT_M,
    ) -> None:
        self.params = params
        # None: the stand holds the pendulum for the whole run (attitude benchmarks)
        self.stand_release_height_m = stand_release_height_m
        self.layout = layout
        self.curve = curve
        self.mocap = mocap
        self.knocks = KnockSchedule(list(knocks))
        self._log = log
        self.sim = QuadPendulumSim(params)
        self.sim.reset((0.0, 0.0, 0.0), 0.0, 0.0, landed=True)
        self.sim.hold_pendulum(True)
        self.sim.set_armed(True)
        self.sim.set_motor_commands(np.zeros(4))
        self.sim.step(0)
        self._q_bf = layout.body_quat_wxyz
        self._turned = layout.frame != "plus"
        self._truth: GroundTruth | None = None
        self.stand_released_at_s: float | None = None
        self.fell_at_s: float | None = None
        self.knocks_delivered = 0
        # called after every step with this object (benchmarks record the truth)
        self.observers: list[Callable[[HilPhysics], None]] = []

    @property
    def dt_s(self) -> float:
        return self.params.dt_s

    @property
    def t_s(self) -> float:
        return self.sim.t_s

    def set_step(self, dt_s: float) -> None:
        self.sim.set_step(physics_params(self.params, dt_s).dt_s)
        self.params = self.sim.params

    def command(self, outputs) -> None:
        """The firmware's first four motor outputs (its own units and order)."""
        self.sim.set_motor_commands(self.layout.rotor_rpm(outputs, self.curve, self.params.max_rpm))

    def advance(self, n_steps: int = 1) -> None:
        for _ in range(n_steps):
            self.sim.step(1)
            self._truth = None
            self._after_step()

    def truth(self) -> GroundTruth:
        """Ground truth with the vehicle's attitude and rates in the firmware's body frame."""
        if self._truth is None:
            truth = self.sim.truth()
            if self._turned:
                q = frames.quat_mul(truth.quat_wxyz, self._q_bf)
                omega = frames.rotate(frames.quat_conj(self._q_bf), truth.omega_b_rad_s)
                truth = dataclasses.replace(truth, quat_wxyz=q, omega_b_rad_s=omega)
            self._truth = truth
        return self._truth

    def firmware_state(self) -> FirmwareState:
        truth = self.truth()
        q = truth.quat_wxyz
        specific_w = truth.acc_m_s2 + np.array([0.0, 0.0, self.params.g_m_s2])
        specific_b = frames.rotate(frames.quat_conj(q), specific_w)
        return FirmwareState(
            t_s=truth.t_s,
            gyro_frd_rad_s=frames.w_to_ned(truth.omega_b_rad_s),
            accel_frd_m_s2=frames.w_to_ned(specific_b),
            pos_ned_m=frames.w_to_ned(truth.pos_m),
            vel_ned_m_s=frames.w_to_ned(truth.vel_m_s),
            quat_ned_frd_wxyz=frames.quat_w_to_ned(q),
        )

    def _after_step(self) -> None:
        t = self.sim.t_s
        sim = self.sim
        release = self.stand_release_height_m
        if release is not None and sim.holding_pendulum:
            z = float(sim.state_vector()[2])
            if z >= release:
                sim.hold_pendulum(False)
                self.stand_released_at_s = t
                self.knocks.start(t)
                self._log(f"sim: stand released the pendulum at t={t:.3f} s")
        for knock in self.knocks.pop_due(t):
            self._knock(knock)
        if self.mocap is not None:
            nxt = self.mocap.next_event_s()
            if nxt is None or t >= nxt - 1e-9:
                self.mocap.tick(t, self.truth)
        for observer in self.observers:
            observer(self)
        if self.fell_at_s is None and sim.fallen:
            self.fell_at_s = t
            self._log(f"sim: pendulum fell at t={t:.3f} s")

    def _knock(self, knock: Knock) -> None:
        impulse = axis_vector(knock.axis) * knock.impulse_Ns
        self.sim.apply_impulse(impulse, KNOCK_DURATION_S, "pendulum")
        self.knocks_delivered += 1
        self._log(f"sim: knock {knock.impulse_Ns:g} Ns along {knock.axis} at t={self.t_s:.3f} s")


def warm_up(params: SimParams) -> None:
    """Load the JIT-compiled kernels before the firmware's first frame."""
    scratch = QuadPendulumSim(params)
    scratch.set_motor_commands(np.zeros(4))
    scratch.step(1)
    scratch.truth()


def physics_params(base: SimParams, dt_s: float) -> SimParams:
    if not (math.isfinite(dt_s) and 0.0 < dt_s <= 0.01):
        raise ValueError(f"physics step must be 0..10 ms, got {dt_s!r}")
    return dataclasses.replace(base, dt_s=dt_s)


class RealTimeCap:
    """Holds a lockstep exchange to at most real time.

    Lockstep firmware runs as fast as the host allows (PX4 SITL about 1.2x here, ArduPilot
    while it catches up after boot); a station, a tracker and a person watching all expect
    at most real time. Slower stays possible: a host pause slows the whole loop, and the
    cap does not make the lost time up afterwards (it re-bases once behind by `rebase_s`),
    so a station that checks the tracker's frame rate never sees a burst.
    """

    def __init__(self, speed: float | None = 1.0, rebase_s: float = 0.01) -> None:
        self.speed = speed
        self.rebase_s = rebase_s
        self._origin: tuple[float, float] | None = None  # (wall, sim)
        self.slept_s = 0.0

    def wait(self, sim_t_s: float) -> None:
        if self.speed is None:
            return
        now = time.monotonic()
        if self._origin is None:
            self._origin = (now, sim_t_s)
            return
        wall0, sim0 = self._origin
        target = wall0 + (sim_t_s - sim0) / self.speed
        ahead = target - now
        if ahead > 0.002:
            time.sleep(ahead)
            self.slept_s += ahead
        elif ahead < -self.rebase_s:
            self._origin = (now, sim_t_s)
