"""What both controllers share: the attitude/thrust command, the altitude loop, the rates.

World-frame horizontal commands are "virtual tilts" v = (ẍ, ÿ)/g: at yaw 0 and level
flight v = (tan θ, -tan φ / cos θ) (Eq. 12). With a yaw ψ they are rotated into the
yaw frame first, a = Rz(-ψ) v, then θ = atan(a₁), φ = atan(-a₂ cos θ), which makes the
thrust axis of Rz(ψ)·Ry(θ)·Rx(φ) point along (v_x, v_y, 1) exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from gcs.control.config import (
    AltitudeLoopConfig,
    ControllerConfig,
    DelayCompensationConfig,
    Discretisation,
)
from gcs.control.ladrc import LADRCLoop
from gcs.core import frames
from gcs.core.types import AttitudeCommand, RefSample


def limit_tilt(v_x: float, v_y: float, tilt_limit_rad: float) -> tuple[float, float]:
    """Scale (v_x, v_y) so that the thrust axis (v_x, v_y, 1) tilts at most tilt_limit_rad."""
    limit = math.tan(tilt_limit_rad)
    norm = math.hypot(v_x, v_y)
    if norm > limit:
        scale = limit / norm
        return v_x * scale, v_y * scale
    return v_x, v_y


def headroom_tilt_limit_rad(
    level_demand_norm: float, thrust_max_norm: float, tilt_limit_rad: float, floor_rad: float
) -> float:
    """The tilt at which the collective thrust still holds altitude: thrust_level / cos(tilt)
    must stay within thrust_max, so tilt <= acos(demand / max), never below `floor_rad`
    (the pendulum needs some tilt to stay up) nor above `tilt_limit_rad`."""
    ratio = level_demand_norm / thrust_max_norm
    if ratio <= math.cos(tilt_limit_rad):
        return tilt_limit_rad
    return max(math.acos(min(ratio, 1.0)), min(floor_rad, tilt_limit_rad))


def limit_tilt_rate(
    v_new: tuple[float, float], v_old: tuple[float, float], max_step: float
) -> tuple[float, float]:
    """Move the virtual tilt from v_old towards v_new by at most max_step (norm)."""
    dx, dy = v_new[0] - v_old[0], v_new[1] - v_old[1]
    n = math.hypot(dx, dy)
    if n > max_step:
        return v_old[0] + dx * max_step / n, v_old[1] + dy * max_step / n
    return v_new


def smooth_tilt(
    v_new: tuple[float, float], v_old: tuple[float, float], dt_s: float, tau_s: float
) -> tuple[float, float]:
    """One step of a first-order low-pass (time constant tau_s) from v_old towards v_new."""
    a = math.exp(-dt_s / tau_s)
    return a * v_old[0] + (1.0 - a) * v_new[0], a * v_old[1] + (1.0 - a) * v_new[1]


def measured_virtual_tilt(n_x: float, n_y: float, n_z: float) -> tuple[float, float]:
    """The virtual tilt (ẍ, ÿ)/g of level flight for a thrust axis n = R e_z (world)."""
    n_z = max(n_z, 0.1)
    return n_x / n_z, n_y / n_z


def virtual_tilt_to_euler(v_x: float, v_y: float, yaw_rad: float) -> tuple[float, float]:
    """(roll, pitch) in radians whose thrust axis at yaw `yaw_rad` points along (v_x, v_y, 1)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    a1 = c * v_x + s * v_y
    a2 = -s * v_x + c * v_y
    pitch = math.atan(a1)
    roll = math.atan(-a2 * math.cos(pitch))
    return roll, pitch


def make_command(
    t_s: float,
    v_x: float,
    v_y: float,
    mapping_yaw_rad: float,
    yaw_setpoint_rad: float,
    thrust_norm_level: float,
    thrust_max_norm: float = 1.0,
) -> AttitudeCommand:
    """The attitude command for virtual tilts (v_x, v_y) and a level-flight thrust."""
    roll, pitch = virtual_tilt_to_euler(v_x, v_y, mapping_yaw_rad)
    quat = frames.euler_to_quat(roll, pitch, yaw_setpoint_rad)
    tilt_cos = math.cos(roll) * math.cos(pitch)
    thrust = min(thrust_norm_level / tilt_cos, thrust_max_norm)
    return AttitudeCommand(
        t_s=t_s,
        quat_wxyz=quat,
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw_setpoint_rad,
        thrust_norm=thrust,
        thrust_norm_level=thrust * tilt_cos,
    )


def hover_tilt(
    ref: RefSample,
    hover: tuple[LADRCLoop, LADRCLoop],
    config: ControllerConfig,
    tilt_limit_rad: float | None = None,
) -> tuple[float, float]:
    """Virtual tilts of the position-only (not balancing) loops, within the tilt limit."""
    g = config.gravity_m_s2
    x, vx, ax = ref.axis(0)
    y, vy, ay = ref.axis(1)
    v = hover[0].control(x, vx, g, ax), hover[1].control(y, vy, g, ay)
    return limit_tilt(*v, tilt_limit_rad if tilt_limit_rad is not None else config.tilt_limit_rad)


def vehicle_command(
    t_s: float,
    v: tuple[float, float],
    z_m: float,
    ref: RefSample,
    *,
    hover: tuple[LADRCLoop, LADRCLoop],
    altitude: AltitudeLoop,
    config: ControllerConfig,
    yaw_measured_rad: float,
    yaw_setpoint_rad: float,
) -> AttitudeCommand:
    """The command for the virtual tilts `v` that both controllers end every update with.

    The hover observers are fed the tilt actually commanded (so they stay ready for a
    bumpless switch), the altitude loop runs, the tilts map through the measured yaw
    (the yaw the vehicle has, so the thrust axis points where the law asked even while
    the yaw is off its set-point), and the altitude observer is fed the thrust after limits.
    """
    v_x, v_y = v
    g = config.gravity_m_s2
    hover[0].apply(t_s, g * v_x)
    hover[1].apply(t_s, g * v_y)
    thrust_level = altitude.update(t_s, z_m, *ref.axis(2))
    cmd = make_command(
        t_s,
        v_x,
        v_y,
        yaw_measured_rad,
        yaw_setpoint_rad,
        thrust_level,
        config.altitude.thrust_max_norm,
    )
    altitude.applied(t_s, cmd.thrust_norm_level)
    return cmd


class RateGate:
    """Decides, from measurement time stamps, when a loop of `rate_hz` is due.

    A loop runs at the first sample at or after its due time (with a quarter-period of
    tolerance for jitter); after a gap it restarts from the sample that ran it.
    """

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self._due_s: float | None = None

    def reset(self) -> None:
        self._due_s = None

    def due(self, t_s: float) -> bool:
        if self._due_s is None or t_s >= self._due_s - 0.25 * self.period_s:
            if self._due_s is None or t_s - self._due_s > self.period_s:
                self._due_s = t_s + self.period_s
            else:
                self._due_s += self.period_s
            return True
        return False


class AltitudeLoop:
    """Independent LADRC on z: z̈ = (g / hover_thrust) · thrust_level + f (f ≈ -g at hover)."""

    def __init__(
        self,
        config: AltitudeLoopConfig,
        delay: DelayCompensationConfig,
        discretisation: Discretisation,
        gravity_m_s2: float,
    ) -> None:
        self.config = config
        self.gravity_m_s2 = gravity_m_s2
        self.b0 = gravity_m_s2 / config.hover_thrust_norm
        self._delay = delay
        self._discretisation = discretisation
        self.gate = RateGate(config.rate_hz)
        self.reset()

    def reset(self) -> None:
        self.loop = LADRCLoop(self.config, self._delay, self._discretisation)
        self.gate.reset()
        self.thrust_norm_level = self.config.hover_thrust_norm
        self.demand_norm = self.config.hover_thrust_norm

    def update(self, t_s: float, z_m: float, z_ref_m: float, vz_ref: float, az_ref: float) -> float:
        """Level-flight normalised thrust (before the tilt compensation)."""
        if not self.loop.initialised:
            hover = self.config.hover_thrust_norm
            self.loop.reset(t_s, z_m, 0.0, -self.gravity_m_s2, self.b0 * hover)
            self.loop.apply(t_s, self.b0 * hover)
            self.gate.due(t_s)
            self.demand_norm = hover
            return hover
        if not self.gate.due(t_s):
            return self.thrust_norm_level
        self.loop.update(t_s, z_m)
        u = self.loop.control(z_ref_m, vz_ref, self.b0, az_ref)
        self.demand_norm = u
        self.thrust_norm_level = min(
            max(u, self.config.thrust_min_norm), self.config.thrust_max_norm
        )
        return self.thrust_norm_level

    def applied(self, t_s: float, thrust_norm_level: float) -> None:
        """Record the level thrust actually commanded (after the thrust_norm clamp)."""
        self.thrust_norm_level = thrust_norm_level
        self.loop.apply(t_s, self.b0 * thrust_norm_level)

    def tilt_limit_rad(self, tilt_limit_rad: float) -> float:
        """`tilt_limit_rad`, lowered to keep the thrust the altitude loop asks for
        (`AltitudeLoopConfig.tilt_headroom_min_deg`)."""
        floor_deg = self.config.tilt_headroom_min_deg
        if floor_deg is None:
            return tilt_limit_rad
        floor = math.radians(floor_deg)
        return headroom_tilt_limit_rad(
            self.demand_norm, self.config.thrust_max_norm, tilt_limit_rad, floor
        )

    def estimates(self) -> dict[str, float]:
        z1, z2, z3 = self.loop.eso.state
        return {"z_z1": z1, "z_z2": z2, "z_z3": z3}


def yaw_of(quat_wxyz: Sequence[float]) -> float:
    return frames.quat_to_euler(quat_wxyz)[2]
