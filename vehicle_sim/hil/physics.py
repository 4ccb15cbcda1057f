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
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from gcs.core import frames
from gcs.core.knock import Knock, KnockSchedule, axis_name
from vehicle_sim.hil.motor_model import MotorLayout, ThrustCurve
from vehicle_sim.knock_impulse import KnockApplier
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
        self.knocks = KnockSchedule(knocks, t0_s=None)
        self._log = log
        self.sim = QuadPendulumSim(params)
        self.sim.reset((0.0, 0.0, 0.0), 0.0, 0.0, landed=True)
        self.sim.hold_pendulum(True)
        self.sim.set_armed(True)
        self.sim.set_motor_commands(np.zeros(4))
        self.sim.step(0)
        self._knocker = KnockApplier(self.sim)
        self._q_bf = layout.body_quat_wxyz
        self._turned = layout.frame != "plus"
        self._truth: GroundTruth | None = None
        self._vel_before = (0.0, 0.0, 0.0)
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
        x = self.sim.state_view
        for _ in range(n_steps):
            self._vel_before = (float(x[3]), float(x[4]), float(x[5]))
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
        """The sensors' view after the last step. The accelerometer reads the step's mean
        acceleration (its change of velocity over dt, as an integrating IMU does) minus
        gravity; everything is read straight from the state, once per firmware frame."""
        x = self.sim.state_view
        dt = self.params.dt_s
        v0 = self._vel_before
        ax = (x[3] - v0[0]) / dt
        ay = (x[4] - v0[1]) / dt
        az = (x[5] - v0[2]) / dt + self.params.g_m_s2
        q0, q1, q2, q3 = (float(v) for v in x[6:10])
        wx, wy, wz = float(x[10]), float(x[11]), float(x[12])
        if self._turned:
            b0, b1, b2, b3 = (float(v) for v in self._q_bf)
            q0, q1, q2, q3 = (
                q0 * b0 - q1 * b1 - q2 * b2 - q3 * b3,
                q0 * b1 + q1 * b0 + q2 * b3 - q3 * b2,
                q0 * b2 - q1 * b3 + q2 * b0 + q3 * b1,
                q0 * b3 + q1 * b2 - q2 * b1 + q3 * b0,
            )
            # rotate the rates into F: R(q_bf)ᵀ ω, a turn about Z only
            c = 1.0 - 2.0 * b3 * b3
            s_ = 2.0 * b0 * b3
            wx, wy = c * wx + s_ * wy, -s_ * wx + c * wy
        # specific force into the body: R(q)ᵀ a
        r00 = 1.0 - 2.0 * (q2 * q2 + q3 * q3)
        r01 = 2.0 * (q1 * q2 - q0 * q3)
        r02 = 2.0 * (q1 * q3 + q0 * q2)
        r10 = 2.0 * (q1 * q2 + q0 * q3)
        r11 = 1.0 - 2.0 * (q1 * q1 + q3 * q3)
        r12 = 2.0 * (q2 * q3 - q0 * q1)
        r20 = 2.0 * (q1 * q3 - q0 * q2)
        r21 = 2.0 * (q2 * q3 + q0 * q1)
        r22 = 1.0 - 2.0 * (q1 * q1 + q2 * q2)
        fx = r00 * ax + r10 * ay + r20 * az
        fy = r01 * ax + r11 * ay + r21 * az
        fz = r02 * ax + r12 * ay + r22 * az
        return FirmwareState(
            t_s=self.sim.t_s,
            gyro_frd_rad_s=np.array([wx, -wy, -wz]),
            accel_frd_m_s2=np.array([fx, -fy, -fz]),
            pos_ned_m=np.array([x[0], -x[1], -x[2]]),
            vel_ned_m_s=np.array([x[3], -x[4], -x[5]]),
            quat_ned_frd_wxyz=np.array([q0, q1, -q2, -q3]),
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
        for knock in self.knocks.due(t):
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
        refusal = self.knock_now(knock.impulse_Ns, knock.axis)
        if refusal is not None:
            self._log(f"sim: scheduled {refusal}")

    def knock_now(
        self, impulse_Ns: float, axis: str | Sequence[float], target: str = "pendulum"
    ) -> str | None:
        """Knock at the current physics time; a one-line refusal when it cannot be taken."""
        refusal = self._knocker.refusal(impulse_Ns, target)
        if refusal is not None:
            return refusal
        self._knocker.apply(self.t_s, impulse_Ns, axis, target)
        self.knocks_delivered += 1
        self._log(
            f"sim: knock {impulse_Ns:g} Ns along {axis_name(axis)} ({target}) at t={self.t_s:.3f} s"
        )
        return None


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

    def __init__(
        self,
        speed: float | None = 1.0,
        rebase_s: float = 0.01,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.speed = speed
        self.rebase_s = rebase_s
        self._clock = clock
        self._sleep = sleep
        self._origin: tuple[float, float] | None = None  # (wall, sim)
        self.slept_s = 0.0

    def wait(self, sim_t_s: float) -> None:
        if self.speed is None:
            return
        now = self._clock()
        if self._origin is None:
            self._origin = (now, sim_t_s)
            return
        wall0, sim0 = self._origin
        target = wall0 + (sim_t_s - sim0) / self.speed
        ahead = target - now
        if ahead > 0.002:
            self._sleep(ahead)
            self.slept_s += ahead
        elif ahead < -self.rebase_s:
            self._origin = (now, sim_t_s)
