"""Cascade ADRC: signs, yaw mapping, switch-on, rates, determinism, and closed-loop flight
on the bundled physics (`vehicle_sim.QuadPendulumSim`) with the paper's latencies."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np
import pytest

from gcs.control import cascade
from gcs.control.attitude import make_command, virtual_tilt_to_euler
from gcs.control.cascade import CascadeADRC, PendulumGains
from gcs.control.config import ControllerConfig
from gcs.core import frames
from gcs.core.types import Measurement, RefSample
from vehicle_sim.vehicle import QuadPendulumSim

L, G = 0.39, 9.81
HOVER = RefSample([0.0, 0.0, 0.8])


# --- a small lockstep loop: 1 kHz physics, 100 Hz mocap (+10 ms), 50 Hz link (+30 ms) ---


@dataclass
class Flight:
    t_s: np.ndarray
    pos_m: np.ndarray
    r_m: np.ndarray
    s_m: np.ndarray
    yaw_rad: np.ndarray
    fallen: bool


def fly(
    ctrl,
    seconds: float,
    ref=lambda t: HOVER,
    *,
    yaw_rad: float = 0.0,
    r_m: float = 0.02,
    s_m: float = -0.015,
    hold_pendulum: bool = False,
    seed: int = 0,
    knock_at_s: float | None = None,
    knock_Ns: float = 0.01,
) -> Flight:
    sim = QuadPendulumSim()
    sim.reset(pos_m=(0.0, 0.0, 0.8), r_m=r_m, s_m=s_m, yaw_rad=yaw_rad)
    sim.hold_pendulum(hold_pendulum)
    rng = np.random.default_rng(seed)
    in_flight: deque = deque()  # (tick due, command)
    pending = None  # the measurement captured one tick (10 ms) ago
    latest = None
    log = []
    for tick in range(round(seconds * 100)):
        if knock_at_s is not None and tick == round(knock_at_s * 100):
            sim.apply_impulse((knock_Ns, 0.0, 0.0), 0.01, target="pendulum")
        truth = sim.truth()
        log.append((tick * 0.01, *truth.pos_m, truth.r_m, truth.s_m, truth.quat_wxyz))
        if truth.fallen:
            break
        if pending is not None:
            latest = ctrl.update(replace(pending, t_s=tick * 0.01), ref(tick * 0.01))
        noise_q = frames.quat_from_axis_angle(rng.normal(size=3), rng.normal(0, 0.0035))
        pending = Measurement(
            0.0,
            truth.pos_m + rng.normal(0, 5e-4, 3),
            frames.quat_mul(truth.quat_wxyz, noise_q),
            truth.r_m + rng.normal(0, 7e-4),
            truth.s_m + rng.normal(0, 7e-4),
        )
        if latest is not None and tick % 2 == 0:
            in_flight.append((tick + 3, latest))
        while in_flight and in_flight[0][0] <= tick:
            cmd = in_flight.popleft()[1]
            sim.set_attitude_target(cmd.quat_wxyz, cmd.thrust_norm)
        sim.step(10)
    t = np.array([row[0] for row in log])
    pos = np.array([row[1:4] for row in log])
    yaw = np.array([frames.quat_to_euler(row[6])[2] for row in log])
    return Flight(
        t,
        pos,
        np.array([row[4] for row in log]),
        np.array([row[5] for row in log]),
        yaw,
        bool(sim.truth().fallen),
    )


# --- signs ----------------------------------------------------------------------------


def _eq4_rddot(r, s, xdd, g=G, length=L):
    """Eq. 4 of the paper with the pendulum at rest (ṙ = ṡ = 0, s̈ = 0) and z̈ = 0."""
    zeta = math.sqrt(length**2 - r**2 - s**2)
    den = length**2 - s**2
    return -0.75 * zeta**2 / den * xdd + 3.0 * r * zeta * g / (4.0 * den)


@pytest.mark.parametrize(("r", "s"), [(0.02, 0.0), (-0.05, 0.01), (0.1, -0.03)])
def test_b_x_sign_from_the_model(r, s):
    gains = PendulumGains(L, G)
    gains.update(r, s)
    zeta = math.sqrt(L**2 - r**2 - s**2)
    assert gains.b_x == pytest.approx(G / zeta) and gains.b_x > 0.0
    # the vehicle acceleration that keeps the lean steady (r̈ = 0) is b_x·r ...
    assert _eq4_rddot(r, s, gains.b_x * r) == pytest.approx(0.0, abs=1e-12)
    # ... and the paper's printed -g/ζ makes the pendulum fall away twice as fast
    falling = _eq4_rddot(r, s, 0.0)
    assert _eq4_rddot(r, s, -gains.b_x * r) == pytest.approx(2.0 * falling)
    assert math.copysign(1.0, falling) == math.copysign(1.0, r)


def test_b_x_sign_in_the_physics(monkeypatch):
    derived = fly(CascadeADRC(), 12.0)
    assert not derived.fallen
    assert np.abs(derived.pos_m[-100:, :2]).max() < 0.05

    original = PendulumGains.update

    def paper_sign(self, r_m, s_m):
        original(self, r_m, s_m)
        self.b_x = -self.b_x  # Eq. 21 as printed: b_x = -g/ζ

    monkeypatch.setattr(cascade.PendulumGains, "update", paper_sign)
    printed = fly(CascadeADRC(), 12.0)
    assert printed.fallen or np.abs(printed.pos_m[-1, :2]).max() > 1.0


def test_frame_signs_of_the_attitude_mapping():
    roll, pitch = virtual_tilt_to_euler(0.2, 0.0, 0.0)
    assert pitch > 0.0 and roll == pytest.approx(0.0)  # +x acceleration: pitch > 0
    roll, pitch = virtual_tilt_to_euler(0.0, -0.2, 0.0)
    assert roll > 0.0 and pitch == pytest.approx(0.0)  # -y acceleration: roll > 0
    rng = np.random.default_rng(1)
    for _ in range(50):
        v_x, v_y, yaw = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-3, 3)
        cmd = make_command(0.0, v_x, v_y, yaw, yaw, 0.6)
        axis = frames.rotate(cmd.quat_wxyz, [0.0, 0.0, 1.0])
        np.testing.assert_allclose(axis, np.array([v_x, v_y, 1.0]) / math.hypot(v_x, v_y, 1.0))
        assert cmd.yaw_rad == yaw
        assert cmd.thrust_norm * axis[2] == pytest.approx(cmd.thrust_norm_level)
        assert cmd.thrust_norm_level == pytest.approx(0.6)


def _falling(k: int, r0: float = 0.02) -> float:
    """A pendulum falling freely from r0 while the vehicle does not move yet."""
    return r0 * math.cosh(math.sqrt(0.75 * G / L) * 0.01 * k)


def test_middle_loop_leans_the_vehicle_towards_the_pendulum():
    ctrl = CascadeADRC()
    for k in range(25):
        m = Measurement(0.01 * k, [0, 0, 0.8], [1, 0, 0, 0], _falling(k), -_falling(k, 0.015))
        cmd = ctrl.update(m, HOVER)
        axis = frames.rotate(cmd.quat_wxyz, [0.0, 0.0, 1.0])
        assert axis[0] > -1e-9 and axis[1] < 1e-9  # never away from the pendulum
    assert axis[0] > 0.02 and axis[1] < -0.015  # accelerate under the falling pendulum


# --- yaw --------------------------------------------------------------------------------


def _commands_at_yaw(yaw):
    ctrl = CascadeADRC()
    q = frames.euler_to_quat(0.0, 0.0, yaw)
    out = []
    for k in range(40):
        m = Measurement(0.01 * k, [0, 0, 0.8], q, 0.02 * math.cos(0.05 * k), -0.01)
        cmd = ctrl.update(m, HOVER)
        out.append((frames.rotate(cmd.quat_wxyz, [0.0, 0.0, 1.0]), cmd.yaw_rad))
    return out


def test_a_vehicle_yawed_90_degrees_still_tilts_the_right_way_in_the_world():
    level = _commands_at_yaw(0.0)
    yawed = _commands_at_yaw(math.pi / 2)
    for (axis0, yaw0), (axis90, yaw90) in zip(level, yawed, strict=True):
        np.testing.assert_allclose(axis90, axis0, atol=1e-9)  # same world thrust direction
        assert yaw0 == pytest.approx(0.0) and yaw90 == pytest.approx(math.pi / 2)


def test_yawed_vehicle_balances_in_the_physics():
    flight = fly(CascadeADRC(), 12.0, yaw_rad=math.pi / 2)
    assert not flight.fallen
    assert np.abs(flight.r_m[-100:]).max() < 0.01
    assert np.abs(flight.pos_m[-100:, :2]).max() < 0.05
    assert np.abs(flight.yaw_rad - math.pi / 2).max() < 0.1  # the yaw set-point is held


# --- switch-on, bumpless engage, modes ---------------------------------------------------


def test_switch_on_waits_for_the_3cm_window_and_engages_without_a_bump():
    ctrl = CascadeADRC()
    tilts = []
    engaged_at = None
    for k in range(80):
        # brought upright by hand, released inside the window, then falling freely
        r = 0.05 - 0.0005 * k if engaged_at is None else _falling(k - engaged_at, 0.0295)
        cmd = ctrl.update(Measurement(0.01 * k, [0, 0, 0.8], [1, 0, 0, 0], r, 0.0), HOVER)
        tilts.append(cmd.pitch_rad)
        if engaged_at is None:
            if r >= 0.03:
                assert not ctrl.balancing
                assert abs(cmd.pitch_rad) < 1e-9  # hovering: no lean commanded
            elif ctrl.balancing:
                engaged_at = k
    assert engaged_at == 41  # |r| = 2.95 cm < 3 cm
    steps = np.abs(np.diff(tilts[engaged_at - 1 :]))
    assert steps[0] < 1e-9  # the first cascade command is the hover command
    blend = int(ControllerConfig().engage_blend_s / 0.01)
    assert steps[:blend].max() < 0.15 * max(tilts)  # ramped in, no jump
    assert max(tilts) > 0.03  # and then it balances: leans under the pendulum


def test_set_balancing_and_no_pendulum_mode():
    ctrl = CascadeADRC()
    ctrl.set_balancing(False)
    for k in range(20):
        ctrl.update(Measurement(0.01 * k, [0, 0, 0.8], [1, 0, 0, 0], 0.0, 0.0), HOVER)
    assert not ctrl.balancing
    ctrl.set_balancing(True)
    ctrl.update(Measurement(0.2, [0, 0, 0.8], [1, 0, 0, 0], 0.0, 0.0), HOVER)
    assert ctrl.balancing

    np_ctrl = CascadeADRC(ControllerConfig(no_pendulum=True))
    np_ctrl.set_balancing(True)
    flight = fly(np_ctrl, 8.0, lambda t: RefSample([0.3, -0.2, 1.0]), hold_pendulum=True)
    assert not np_ctrl.balancing
    np.testing.assert_allclose(flight.pos_m[-1], [0.3, -0.2, 1.0], atol=0.03)


def test_lost_pendulum_samples_hold_the_middle_loop():
    ctrl = CascadeADRC()
    for k in range(30):
        cmd = ctrl.update(Measurement(0.01 * k, [0, 0, 0.8], [1, 0, 0, 0], 0.01, 0.0), HOVER)
    held = ctrl.update(
        Measurement(0.30, [0, 0, 0.8], [1, 0, 0, 0], math.nan, math.nan, False), HOVER
    )
    assert math.isfinite(held.pitch_rad)
    assert held.pitch_rad == pytest.approx(cmd.pitch_rad, abs=0.02)


def test_pendulum_gaps_while_balancing_never_leave_a_nan_in_the_observers():
    """Frames without the pendulum (occluded, or refused by the station's gate) while
    balancing, some when the outer loop is due: every command and estimate stays finite."""
    ctrl = CascadeADRC()
    ctrl.set_balancing(True)
    for k in range(300):
        lost = k > 50 and k % 7 in (0, 3)
        if lost:
            meas = Measurement(0.01 * k, [0, 0, 0.8], [1, 0, 0, 0], math.nan, math.nan, False)
        else:
            meas = Measurement(0.01 * k, [0, 0, 0.8], [1, 0, 0, 0], 0.002, -0.001)
        cmd = ctrl.update(meas, HOVER)
        assert math.isfinite(cmd.roll_rad) and math.isfinite(cmd.pitch_rad), k
    assert ctrl.balancing
    assert all(math.isfinite(v) for v in ctrl.estimates().values() if isinstance(v, float))


# --- rates, determinism, telemetry --------------------------------------------------------


def test_outer_loop_runs_at_50hz_and_middle_at_100hz_from_time_stamps():
    # without the reference's derivatives, whose first-order hold moves r_d in between
    base = ControllerConfig()
    ctrl = CascadeADRC(
        replace(base, position=replace(base.position, pendulum_ref_derivatives=False))
    )
    refs, tilts = [], []
    for k in range(60):
        m = Measurement(0.01 * k, [0.002 * math.sin(k), 0, 0.8], [1, 0, 0, 0], 0.0, 0.0)
        cmd = ctrl.update(m, HOVER)
        refs.append(ctrl.estimates()["r_ref_m"])
        tilts.append(cmd.pitch_rad)
    changes = [k for k in range(11, 60) if refs[k] != refs[k - 1]]
    assert changes and all((k - changes[0]) % 2 == 0 for k in changes)  # every 20 ms
    assert len(changes) == 24
    assert all(tilts[k] != tilts[k - 1] for k in range(11, 60))  # every 10 ms


def test_same_measurements_twice_give_identical_commands():
    rng = np.random.default_rng(7)
    stream = [
        Measurement(
            0.01 * k + rng.uniform(-0.002, 0.002),
            np.array([0.0, 0.0, 0.8]) + rng.normal(0, 0.01, 3),
            frames.euler_to_quat(*rng.normal(0, 0.02, 3)),
            rng.normal(0, 0.01),
            rng.normal(0, 0.01),
        )
        for k in range(400)
    ]

    def run(ctrl):
        return np.array(
            [(*c.quat_wxyz, c.thrust_norm) for c in (ctrl.update(m, HOVER) for m in stream)]
        )

    a = CascadeADRC()
    first = run(a)
    a.reset()
    np.testing.assert_array_equal(first, run(a))
    np.testing.assert_array_equal(first, run(CascadeADRC()))


class _Switching(CascadeADRC):
    """Drops balancing at 4 s and asks for it again at 4.3 s; with `eager`, runs
    `complete_sample` right after each update, as the station does after the send."""

    def __init__(self, eager: bool) -> None:
        super().__init__()
        self.eager = eager

    def update(self, meas, ref):
        if 4.0 <= meas.t_s < 4.3 and self.balancing:
            self.set_balancing(False)
        elif meas.t_s >= 4.3 and not self._requested:
            self.set_balancing(True)
        cmd = super().update(meas, ref)
        if self.eager:
            self.complete_sample()
        return cmd


def test_work_after_the_set_point_gives_the_same_flight_bit_for_bit():
    """The hover loops' update while balancing and the loop-delay fit run in
    `complete_sample`; whether the caller runs it after the send (the station) or the
    next `update` does, the flight is the same, across a switch to hovering and back."""
    eager = fly(_Switching(eager=True), 8.0)
    lazy = fly(_Switching(eager=False), 8.0)
    assert not eager.fallen
    np.testing.assert_array_equal(eager.pos_m, lazy.pos_m)
    np.testing.assert_array_equal(eager.r_m, lazy.r_m)


def test_estimates_carry_every_observer_and_the_disturbances():
    ctrl = CascadeADRC()
    ctrl.set_balancing(False)  # hover: the pendulum falls freely, the observers watch
    for k in range(40):
        m = Measurement(0.01 * k, [0, 0, 0.8], [1, 0, 0, 0], _falling(k), 0.0)
        ctrl.update(m, HOVER)
    est = ctrl.estimates()
    for name in ("r", "s", "x", "y", "z"):
        for i in (1, 2, 3):
            assert math.isfinite(est[f"{name}_z{i}"])
    assert est["z_z3"] == pytest.approx(-G, abs=0.5)  # gravity is the altitude disturbance
    # f_r of Eq. 13 for a free pendulum is (3g/4L)·r
    assert est["r_z3"] == pytest.approx(0.75 * G / L * _falling(39), rel=0.1)
    assert est["r_z2"] == pytest.approx(
        0.02 * math.sqrt(0.75 * G / L) * math.sinh(math.sqrt(0.75 * G / L) * 0.39), rel=0.1
    )


# --- closed loop --------------------------------------------------------------------------


def test_hover_with_the_paper_latency():
    flight = fly(CascadeADRC(), 15.0)
    assert not flight.fallen
    last = flight.t_s >= 5.0
    assert np.abs(flight.r_m[last]).max() < 0.010
    assert np.abs(flight.s_m[last]).max() < 0.010
    assert np.abs(flight.pos_m[last, :2]).max() < 0.030
    assert np.abs(flight.pos_m[last, 2] - 0.8).max() < 0.03


def test_survives_the_default_knock():
    """The scenarios' knock: 0.01 N·s along +X on the pendulum's centre of mass."""
    flight = fly(CascadeADRC(), 22.0, knock_at_s=8.0)
    assert not flight.fallen
    after = flight.t_s > 8.0
    assert np.abs(flight.r_m[after]).max() > 0.05  # it was a real knock
    assert np.abs(flight.pos_m[:, :2]).max() < 2.5  # inside the 3 m geofence
    assert flight.pos_m[:, 2].min() > 0.15  # above the 0.1 m floor
    assert np.abs(flight.r_m[flight.t_s > 19.0]).max() < 0.01  # recovered


@pytest.mark.parametrize("latency_s", [0.04, 0.1])
def test_the_papers_td_extrapolation_alone_loses_this_pendulum(latency_s):
    """Kept selectable for comparison: Eq. 24-26 extrapolates the measurement over τ̂
    but feeds the observer the command of *now*, so the ~100 ms of effective delay
    (transport + hold + attitude loop) stays inside the observer's loop."""
    cfg = ControllerConfig()
    cfg = replace(cfg, delay=replace(cfg.delay, method="td", latency_s=latency_s))
    assert fly(CascadeADRC(cfg), 6.0).fallen
