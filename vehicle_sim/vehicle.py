"""`QuadPendulumSim`: one simulated vehicle with its pendulum and onboard autopilot at 1 kHz.

Pure and clock-free: `step(n)` advances n physics steps of `params.dt_s`; nothing here reads
a clock or touches a socket. Deterministic: the same calls give the same trajectory.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from gcs.core.frames import euler_to_quat, quat_normalize, quat_to_matrix
from vehicle_sim.autopilot import A_QSP, A_RATE_FF, A_THRUST, NA
from vehicle_sim.dynamics import (
    E_CMD,
    E_FP,
    E_FV,
    E_FVD,
    E_PB,
    E_PP,
    NE,
    NX,
    X_N,
    X_OMEGA,
    X_POS,
    X_QUAT,
    X_RPM,
    X_VEL,
    X_W,
    derivative,
    pack_params,
)
from vehicle_sim.params import SimParams
from vehicle_sim.stepper import (
    AUX_CMD,
    D_FP,
    D_FV,
    D_PB,
    D_PP,
    D_TP0,
    D_TP1,
    D_TV0,
    D_TV1,
    D_WIND,
    NAUX,
    ND,
    NS,
    S_ARMED,
    S_FALLEN,
    S_FROZEN,
    S_HOLD,
    S_LANDED,
    S_STEP,
    run_single,
    run_single_commanded,
)

TARGETS = ("pendulum", "vehicle")


@dataclass(frozen=True)
class GroundTruth:
    """The simulator's true state at `t_s` (W frame, SI units)."""

    t_s: float
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    quat_wxyz: np.ndarray
    omega_b_rad_s: np.ndarray
    pivot_m: np.ndarray
    pendulum_com_m: np.ndarray
    pendulum_quat_wxyz: np.ndarray
    r_m: float
    s_m: float
    zeta_m: float
    r_dot_m_s: float
    s_dot_m_s: float
    motor_rpm: np.ndarray
    thrust_N: float  # noqa: N815
    disturbance_force_N: np.ndarray  # noqa: N815
    disturbance_vehicle_force_N: np.ndarray  # noqa: N815
    fallen: bool
    landed: bool
    # beyond the contract: pendulum angular velocity (W, ⊥ rod) and the joint force on it
    pendulum_omega_rad_s: np.ndarray | None = None
    joint_force_N: np.ndarray | None = None  # noqa: N815


def _vec3(value, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite 3-vector, got {value!r}")
    return v


def pendulum_quat(n) -> np.ndarray:
    """Pendulum body attitude (Z_P along n, no spin): the shortest arc from Z_W to n,
    a half turn about X when hanging straight down (as `dynamics.pendulum_point_arm`)."""
    w = 1.0 + float(n[2])
    if w < 1e-9:
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.array([w, -float(n[1]), float(n[0]), 0.0])
    return q / math.sqrt(float(q @ q))


def pendulum_frame_matrix(n) -> np.ndarray:
    """Rotation matrix of `pendulum_quat(n)`."""
    return quat_to_matrix(pendulum_quat(n))


def initial_state(
    params: SimParams,
    pos_m=(0.0, 0.0, 0.8),
    r_m: float = 0.02,
    s_m: float = -0.015,
    landed: bool = False,
    yaw_rad: float = 0.0,
    vel_m_s=(0.0, 0.0, 0.0),
) -> np.ndarray:
    """State vector at rest (rotors at hover speed in the air, stopped on the ground)."""
    L = params.pendulum.com_length_m
    pos = _vec3(pos_m, "pos_m")
    vel = _vec3(vel_m_s, "vel_m_s")
    if not (math.isfinite(r_m) and math.isfinite(s_m)) or r_m * r_m + s_m * s_m >= L * L:
        raise ValueError(f"(r_m, s_m) = ({r_m!r}, {s_m!r}) must be finite and inside L = {L}")
    x = np.zeros(NX)
    if landed:
        pos = pos.copy()
        pos[2] = 0.0
        vel = np.zeros(3)
    x[X_POS : X_POS + 3] = pos
    x[X_VEL : X_VEL + 3] = vel
    x[X_QUAT : X_QUAT + 4] = euler_to_quat(0.0, 0.0, yaw_rad)
    zeta = math.sqrt(L * L - r_m * r_m - s_m * s_m)
    x[X_N : X_N + 3] = np.array([r_m, s_m, zeta]) / L
    hover_rpm = math.sqrt(params.total_mass_kg * params.g_m_s2 / (4 * params.vehicle.kf_N_per_rpm2))
    x[X_RPM : X_RPM + 4] = 0.0 if landed else hover_rpm
    return x


class QuadPendulumSim:
    """The 1 kHz simulated vehicle: physics, motors and the onboard attitude loop."""

    def __init__(self, params: SimParams | None = None, seed: int = 0) -> None:
        self.params = params if params is not None else SimParams()
        # The model is deterministic; the seed is kept for callers that add noise.
        self.seed = seed
        self._P = pack_params(self.params)
        # one column of the kernel's structure-of-arrays layout, with row views
        self._X = np.zeros((NX, 1))
        self._A = np.zeros((NA, 1))
        self._D = np.zeros((ND, 1))
        self._S = np.zeros((NS, 1))
        self._AUX = np.zeros((NAUX, 1))
        # rotor speed commands (rpm) while the motors are driven from outside
        self._C = np.zeros((4, 1))
        self._commanded = False
        self._x = self._X[:, 0]
        self._a = self._A[:, 0]
        self._d = self._D[:, 0]
        self._s = self._S[:, 0]
        self._aux = self._AUX[:, 0]
        self.reset()

    # --- set-up ----------------------------------------------------------------------

    def reset(
        self,
        pos_m=(0.0, 0.0, 0.8),
        r_m: float = 0.02,
        s_m: float = -0.015,
        landed: bool = False,
        yaw_rad: float = 0.0,
        vel_m_s=(0.0, 0.0, 0.0),
    ) -> None:
        """Vehicle level at rest at pos_m (z = 0 if landed), pendulum at (r, s), t = 0.

        In the air the rotors start at hover speed and the set-point is level hover thrust;
        on the ground they are stopped and the thrust set-point is 0.
        """
        self._x[:] = initial_state(self.params, pos_m, r_m, s_m, landed, yaw_rad, vel_m_s)
        self._d[:] = 0.0
        self._d[[D_TP0, D_TP1, D_TV0, D_TV1]] = -1.0
        self._s[:] = 0.0
        self._s[S_LANDED] = float(landed)
        self._s[S_ARMED] = 1.0
        self._aux[:] = 0.0
        self._a[:] = 0.0
        self._a[A_QSP : A_QSP + 4] = euler_to_quat(0.0, 0.0, yaw_rad)
        self._a[A_THRUST] = 0.0 if landed else self.params.hover_thrust_norm

    def set_attitude_target(self, quat_wxyz, thrust_norm: float, body_rates_rad_s=None) -> None:
        """Attitude set-point (body -> W), collective thrust 0..1 of T_max (PX4 semantics),
        optional body-rate feed-forward (rad/s, B)."""
        q = np.asarray(quat_wxyz, dtype=float).reshape(-1)
        if q.shape != (4,) or not np.all(np.isfinite(q)):
            raise ValueError(f"quat_wxyz must be a finite 4-vector, got {quat_wxyz!r}")
        if not math.isfinite(thrust_norm):
            raise ValueError(f"thrust_norm must be finite, got {thrust_norm!r}")
        self._a[A_QSP : A_QSP + 4] = quat_normalize(q)
        self._a[A_THRUST] = min(max(float(thrust_norm), 0.0), 1.0)
        rates = np.zeros(3) if body_rates_rad_s is None else _vec3(body_rates_rad_s, "body_rates")
        self._a[A_RATE_FF : A_RATE_FF + 3] = rates

    def apply_impulse(
        self, impulse_Ns, duration_s: float = 0.01, target: str = "pendulum", point_b=None
    ) -> None:
        """A constant force impulse/duration (W) from now for duration_s.

        target "pendulum": point_b is in the pendulum frame (origin at its centre of mass,
        Z toward the tip; default the centre of mass, (0, 0, L) is the tip). target
        "vehicle": point_b is in B relative to its centre of mass (default the centre).
        The rod has no inertia about its own axis: the part of a moment about that axis
        (from a point off the axis) has no effect.
        A new impulse on a target replaces the one acting on it.
        """
        J = _vec3(impulse_Ns, "impulse_Ns")
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"duration_s must be positive, got {duration_s!r}")
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        point = np.zeros(3) if point_b is None else _vec3(point_b, "point_b")
        t0 = self.t_s
        d = self._d
        if target == "pendulum":
            d[D_FP : D_FP + 3] = J / duration_s
            d[D_PP : D_PP + 3] = point
            d[D_TP0], d[D_TP1] = t0, t0 + duration_s
        else:
            d[D_FV : D_FV + 3] = J / duration_s
            d[D_PB : D_PB + 3] = point
            d[D_TV0], d[D_TV1] = t0, t0 + duration_s

    def set_wind(self, force_N) -> None:
        """Constant force on the vehicle's centre of mass (W), until changed."""
        self._d[D_WIND : D_WIND + 3] = _vec3(force_N, "force_N")

    def hold_pendulum(self, enabled: bool) -> None:
        """A stand keeps the pendulum upright in W and at rest (it still loads the vehicle)."""
        self._s[S_HOLD] = float(bool(enabled))
        if enabled:
            self._x[X_N : X_N + 3] = (0.0, 0.0, 1.0)
            self._x[X_W : X_W + 3] = 0.0

    def freeze(self, enabled: bool) -> None:
        """While frozen, step() only advances time: the physics is held still."""
        self._s[S_FROZEN] = float(bool(enabled))

    def set_armed(self, armed: bool) -> None:
        """Disarmed: rotor speed commands are zero (the rotors spin down with their lag)."""
        self._s[S_ARMED] = float(bool(armed))

    def set_step(self, dt_s: float) -> None:
        """Change the physics step from now on (simulated time carries on unchanged)."""
        t = self.t_s
        self.params = dataclasses.replace(self.params, dt_s=dt_s)
        self._P = pack_params(self.params)
        self._s[S_STEP] = t / self.params.dt_s

    def set_motor_commands(self, rpm) -> None:
        """Drive the four rotors directly (rpm, in the order of `vehicle_sim.motors`): the
        onboard attitude loop is bypassed from now on, as when real firmware flies the
        vehicle. The rotors still follow with their lag, and only while armed."""
        c = np.asarray(rpm, dtype=float).reshape(-1)
        if c.shape != (4,) or not np.all(np.isfinite(c)):
            raise ValueError(f"rpm must be a finite 4-vector, got {rpm!r}")
        self._C[:, 0] = np.clip(c, 0.0, self.params.max_rpm)
        self._commanded = True

    @property
    def motors_commanded(self) -> bool:
        """True once `set_motor_commands` took the rotors over from the onboard loop."""
        return self._commanded

    # --- running ---------------------------------------------------------------------

    def step(self, n: int = 1) -> None:
        if n < 0:
            raise ValueError(f"n must be non-negative, got {n!r}")
        if n and self._commanded:
            run_single_commanded(self._X, self._P, self._C, self._D, self._S, self._AUX, int(n))
        elif n:
            run_single(self._X, self._P, self._A, self._D, self._S, self._AUX, int(n))

    @property
    def t_s(self) -> float:
        return float(self._s[S_STEP]) * self.params.dt_s

    @property
    def armed(self) -> bool:
        return bool(self._s[S_ARMED])

    @property
    def frozen(self) -> bool:
        return bool(self._s[S_FROZEN])

    @property
    def fallen(self) -> bool:
        return bool(self._s[S_FALLEN])

    @property
    def holding_pendulum(self) -> bool:
        return bool(self._s[S_HOLD])

    def copy(self) -> QuadPendulumSim:
        """An independent simulator in exactly the same state (set-points, loads, modes)."""
        clone = QuadPendulumSim(self.params, seed=self.seed)
        for name in ("_X", "_A", "_D", "_S", "_AUX", "_C"):
            np.copyto(getattr(clone, name), getattr(self, name))
        clone._commanded = self._commanded
        return clone

    def __deepcopy__(self, memo) -> QuadPendulumSim:
        return self.copy()

    @property
    def state_view(self) -> np.ndarray:
        """The live raw state (read it, do not write it): no copy, for per-step readers."""
        view = self._x[:]
        view.flags.writeable = False
        return view

    def state_vector(self) -> np.ndarray:
        """Copy of the raw state (layout in `vehicle_sim.dynamics`)."""
        return self._x[:].copy()

    def set_state_vector(self, x: np.ndarray) -> None:
        """Replace the raw state (tests and studies); quaternion and n must be unit."""
        x = np.asarray(x, dtype=float)
        if x.shape != (NX,) or not np.all(np.isfinite(x)):
            raise ValueError(f"state must be a finite {NX}-vector")
        self._x[:] = x

    def _derivative_now(self, on_p: bool, on_v: bool) -> tuple[np.ndarray, np.ndarray]:
        """State derivative and joint force with the loads acting now."""
        d = self._d
        E = np.zeros(NE)
        E[E_FVD : E_FVD + 3] = d[D_FV : D_FV + 3] * on_v
        E[E_FV : E_FV + 3] = d[D_WIND : D_WIND + 3] + E[E_FVD : E_FVD + 3]
        E[E_PB : E_PB + 3] = d[D_PB : D_PB + 3]
        E[E_FP : E_FP + 3] = d[D_FP : D_FP + 3] * on_p
        E[E_PP : E_PP + 3] = d[D_PP : D_PP + 3]
        E[E_CMD : E_CMD + 4] = self._aux[AUX_CMD : AUX_CMD + 4]
        xd = np.zeros(NX)
        fj = np.zeros(3)
        derivative(self._x, self._P, E, bool(self._s[S_LANDED]), bool(self._s[S_HOLD]), xd, fj)
        return xd, fj

    def truth(self) -> GroundTruth:
        x = self._x
        p = self.params
        L = p.pendulum.com_length_m
        t = self.t_s
        d = self._d
        on_p = d[D_TP0] <= t < d[D_TP1]
        on_v = d[D_TV0] <= t < d[D_TV1]
        xd, fj = self._derivative_now(on_p, on_v)
        q = x[X_QUAT : X_QUAT + 4].copy()
        n = x[X_N : X_N + 3].copy()
        w = x[X_W : X_W + 3].copy()
        pos = x[X_POS : X_POS + 3].copy()
        h = p.vehicle.pivot_offset_m
        q0, q1, q2, q3 = q
        pivot = pos + h * np.array(
            [2.0 * (q1 * q3 + q0 * q2), 2.0 * (q2 * q3 - q0 * q1), 1.0 - 2.0 * (q1 * q1 + q2 * q2)]
        )  # pos + R (0, 0, h)
        rel = L * n
        r_dot = L * (w[1] * n[2] - w[2] * n[1])  # L (w × n)
        s_dot = L * (w[2] * n[0] - w[0] * n[2])
        rpm = x[X_RPM : X_RPM + 4].copy()
        return GroundTruth(
            t_s=t,
            pos_m=pos,
            vel_m_s=x[X_VEL : X_VEL + 3].copy(),
            acc_m_s2=xd[X_VEL : X_VEL + 3].copy(),
            quat_wxyz=q,
            omega_b_rad_s=x[X_OMEGA : X_OMEGA + 3].copy(),
            pivot_m=pivot,
            pendulum_com_m=pivot + rel,
            pendulum_quat_wxyz=pendulum_quat(n),
            r_m=float(rel[0]),
            s_m=float(rel[1]),
            zeta_m=float(rel[2]),
            r_dot_m_s=float(r_dot),
            s_dot_m_s=float(s_dot),
            motor_rpm=rpm,
            thrust_N=float(p.vehicle.kf_N_per_rpm2 * np.sum(rpm**2)),
            disturbance_force_N=d[D_FP : D_FP + 3].copy() if on_p else np.zeros(3),
            disturbance_vehicle_force_N=d[D_FV : D_FV + 3].copy() if on_v else np.zeros(3),
            fallen=bool(self._s[S_FALLEN]),
            landed=bool(self._s[S_LANDED]),
            pendulum_omega_rad_s=w,
            joint_force_N=fj,
        )
