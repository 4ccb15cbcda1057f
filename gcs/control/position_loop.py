"""The outer (position) loop of the cascade, one horizontal axis: Eq. 20-23.

ẍ = b_x r_d + f_x with b_x = +g/ζ (`cascade.PendulumGains`). The observer tracks the
flat output x + (4/3)·r by default (`PositionLoopConfig.output`), and the law turns the
reference's position, velocity, acceleration, jerk and snap into the pendulum reference
r_d and the derivatives the middle loop follows it with.

With the middle loop's lever compensation the lean this loop is given and asks for is
the middle loop's y = r + ¾·d·n_x (`PendulumLoopConfig.lever_compensation`), not r.
The linearised Eq. 4 with ẍ = g·n_x gives ÿ = (3g/4L)·y - ¾·k·ẍ, k = 1 + (3g/4L)·d/g,
so ẍ + (4/3k)·ÿ = (g/(L·k))·y: the flat output is x + (4/3k)·y and b_x is divided by k
(`lever_gain`). Taken as r, y is about k times too large (13 % at d = 7 cm), a gain
error the observer absorbs only slowly: on a fast circle the vehicle flies inside the
radius.

The flat output's reference F_d solves F_d - λ·F̈_d = x_d (λ = (4/3)·L/g, the same for
y and r): F̈_d/b_x is the lean that flies x_d exactly. With the reference's preview (a
mission, known in advance) F_d is that equation's stable two-sided solution
(`gcs.core.reference.flat_target`); from one sample alone it is the first-order
x_d + λ·ẍ_d, which on circle-fast (λΩ² = 0.23) asks for 6 % too little lean.
r_d's derivatives for the middle loop are those of the law: the reference's part
F_d⁽³⁾/b_x and F_d⁽⁴⁾/b_x, and the feedback part from the observer's states with the
lean's current rate (bounded, `pendulum_ref_rate_limit_m_s`, `..._acc_limit_m_s2`).
"""

from __future__ import annotations

from gcs.control.config import ControllerConfig
from gcs.control.ladrc import LADRCLoop


class OuterAxis:
    """One horizontal axis of the outer loop: position (or flat output) -> pendulum ref."""

    def __init__(self, config: ControllerConfig, lever_gain: float = 1.0) -> None:
        self.config = config.position
        flat = self.config.output == "flat"
        self.flat_gain = 4.0 / (3.0 * lever_gain) if flat else 0.0
        # the flat output's reference carries the steady lean L·a/g of the reference
        lean = 4.0 / 3.0 * config.pendulum_length_m / config.gravity_m_s2
        self.lean_gain_s2 = lean if flat else 0.0
        self.loop = LADRCLoop(config.position, config.delay, config.eso_discretisation)
        if self.config.observer_input == "pendulum":
            # input (b_x·r) and output (x + 4r/3) come from the same mocap sample: nothing
            # to predict over (over the loop delay it turned 50-65 ms hovers into limit
            # cycles of r ≈ 110 mm)
            self.loop.set_horizon(0.0)
        self.ref_m = 0.0
        self.ref_rate_m_s = 0.0
        self.ref_acc_m_s2 = 0.0
        self.ff_rate_m_s = self.ff_acc_m_s2 = 0.0
        self.fb_rate_m_s = self.fb_acc_m_s2 = 0.0
        self.t_s = 0.0
        # jerk and snap of the reference, and the derivatives of the target acceleration
        self._reference_jerk = _Differences()
        self._target_jerk = _Differences()

    def output(self, pos_m: float, lean_m: float) -> float:
        return pos_m + self.flat_gain * lean_m

    def reset(self, t_s: float, pos_m: float, vel_m_s: float, lean_m: float) -> None:
        self.loop.reset(t_s, self.output(pos_m, lean_m), vel_m_s)
        self.ref_m, self.ref_rate_m_s, self.ref_acc_m_s2, self.t_s = 0.0, 0.0, 0.0, t_s
        self._reference_jerk = _Differences()
        self._target_jerk = _Differences()

    def step(
        self,
        t_s: float,
        pos_m: float,
        lean_m: float,
        lean_rate_m_s: float,
        ref_pos_m: float,
        ref_vel_m_s: float,
        ref_acc_m_s2: float,
        b_x: float,
        flat: tuple[float, float, float, float, float] | None = None,
    ) -> float:
        """Observer update and the Eq. 22 law; returns the (unlimited) pendulum reference.

        `flat`: the flat output's reference and its first four derivatives from the
        reference's preview (`gcs.core.reference.flat_target`); without it they come
        from the sample alone (F_d ≈ x + λ·ẍ, its derivatives by finite differences).
        """
        cfg = self.config
        lp = self.loop
        lp.update(t_s, self.output(pos_m, lean_m))
        acc, vel = ref_acc_m_s2, ref_vel_m_s
        # kept running with a preview too, so that they are current when it ends
        jerk, snap = self._reference_jerk(t_s, acc)
        lean_gain = self.lean_gain_s2
        target = ref_pos_m + lean_gain * acc
        target_rate = vel + lean_gain * jerk
        target_acc = acc + lean_gain * snap
        # the reference's own part of r_d's derivatives (feed-forward): those of
        # target_acc/b_x, whose lean part (a circle's: -λΩ² of it) the reference's own
        # jerk and snap leave out
        target_jerk, target_snap = self._target_jerk(t_s, target_acc)
        if flat is not None:
            target, target_rate, target_acc, target_jerk, target_snap = flat
        r_d = lp.control(target, target_rate, b_x, target_acc)
        self.ff_rate_m_s, self.ff_acc_m_s2 = target_jerk / b_x, target_snap / b_x
        self.fb_rate_m_s, self.fb_acc_m_s2 = 0.0, 0.0
        if cfg.pendulum_ref_derivatives:
            _, rate, f = lp.state
            acc_hat = b_x * lean_m + f
            self.fb_rate_m_s = (lp.kp * (target_rate - rate) + lp.kd * (target_acc - acc_hat)) / b_x
            self.fb_acc_m_s2 = (
                lp.kp * (target_acc - acc_hat) + lp.kd * (target_jerk - b_x * lean_rate_m_s)
            ) / b_x
            self.fb_rate_m_s = _clip(self.fb_rate_m_s, cfg.pendulum_ref_rate_limit_m_s)
            self.fb_acc_m_s2 = _clip(self.fb_acc_m_s2, cfg.pendulum_ref_acc_limit_m_s2)
        self.ref_m = r_d
        self.t_s = t_s
        return r_d

    def reference_at(self, t_s: float) -> tuple[float, float, float]:
        """(r_d, dr_d/dt, d²r_d/dt²) for the middle loop at `t_s` (first-order hold)."""
        dt = t_s - self.t_s
        return self.ref_m + self.ref_rate_m_s * dt, self.ref_rate_m_s, self.ref_acc_m_s2


class _Differences:
    """First and second derivative of a sampled signal by finite differences (zero until
    there are samples to difference)."""

    def __init__(self) -> None:
        self._last: tuple[float, float] | None = None
        self._last_rate: float | None = None

    def __call__(self, t_s: float, value: float) -> tuple[float, float]:
        rate, rate2 = 0.0, 0.0
        last = self._last
        if last is not None and t_s > last[0]:
            dt = t_s - last[0]
            rate = (value - last[1]) / dt
            if self._last_rate is not None:
                rate2 = (rate - self._last_rate) / dt
            self._last_rate = rate
        self._last = (t_s, value)
        return rate, rate2


def _clip(value: float, limit: float | None) -> float:
    if limit is None:
        return value
    return min(max(value, -limit), limit)
