"""The outer loop's model of the lean it is given: with lever compensation that is the
middle loop's y = r + ¾·d·n_x, and ẍ + (4/3k)·ÿ = g/(L·k)·y with k = 1 + (3g/4L)·d/g
(`gcs/control/position_loop.py`). Identified here from the bundled physics, not from the
controller's formula."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.control.cascade import CascadeADRC, PendulumGains
from gcs.control.config import ControllerConfig
from gcs.control.position_loop import OuterAxis
from gcs.core import frames
from gcs.core.profiles import NOISE_OFF
from gcs.eval.runner import Lockstep

DEFAULT = ControllerConfig()
L, G, D = DEFAULT.pendulum_length_m, DEFAULT.gravity_m_s2, DEFAULT.pivot_offset_m
K = 1.0 + 0.75 * G / L * D / G


def test_b_x_is_divided_by_the_lever_gain():
    gains = PendulumGains(L, G, K)
    gains.update(0.03, -0.02)
    zeta = math.sqrt(L**2 - 0.03**2 - 0.02**2)
    assert gains.b_x == pytest.approx(G / (zeta * K))
    assert OuterAxis(DEFAULT, K).flat_gain == pytest.approx(4.0 / (3.0 * K))
    assert OuterAxis(DEFAULT, K).lean_gain_s2 == pytest.approx(4.0 / 3.0 * L / G)


class _Recording(CascadeADRC):
    """The default cascade, keeping what it measured: (t, x, lean y = r + ¾·d·n_x)."""

    def reset(self) -> None:
        super().reset()
        self.rows: list[tuple[float, float, float]] = []

    def update(self, meas, ref):
        n_x = frames.thrust_axis(meas.quat_wxyz.tolist())[0]
        self.rows.append((float(meas.t_s), float(meas.pos_m[0]), float(meas.r_m) + 0.75 * D * n_x))
        return super().update(meas, ref)


class _LeverBlindOuterLoop(CascadeADRC):
    """The outer loop taking the lever-compensated lean for r (k = 1 in its model)."""

    def reset(self) -> None:
        super().reset()
        self._x, self._y = OuterAxis(self.config), OuterAxis(self.config)
        self._gains = PendulumGains(L, G)


def _fly(scenario: str, ctrl: CascadeADRC, noise=None):
    run = Lockstep(scenario, "adrc", "paper", 0, **({"noise": noise} if noise else {}))
    run.ctrl = ctrl
    run.advance()
    return run.result().metrics


def test_the_physics_gives_the_lever_models_flat_output():
    ctrl = _Recording()
    assert _fly("circle-fast", ctrl, NOISE_OFF)["balanced"]
    t, x, y = np.array(ctrl.rows).T
    keep = (t >= 8.0) & (t <= 38.0)
    dt = np.median(np.diff(t))
    xdd, ydd = (np.gradient(np.gradient(v, dt), dt) for v in (x, y))
    # least squares for ẍ = -a·ÿ + b·y over the full laps
    A = np.column_stack([-ydd[keep], y[keep]])
    (a, b), *_ = np.linalg.lstsq(A, xdd[keep], rcond=None)
    assert a == pytest.approx(4.0 / (3.0 * K), rel=0.05)
    assert b == pytest.approx(G / (L * K), rel=0.05)
    # and not the model of the lean taken for r, 13 % away
    assert abs(b - G / L) > 2.0 * abs(b - G / (L * K))


def test_the_lever_model_tracks_the_circle():
    consistent = _fly("circle", CascadeADRC())
    blind = _fly("circle", _LeverBlindOuterLoop())
    assert consistent["balanced"] and blind["balanced"]
    # 1 m circle: 7.1 mm against 37.8 mm
    assert consistent["track_rmse_mm"] < 0.5 * blind["track_rmse_mm"]


class _FeedbackDerivatives(CascadeADRC):
    """The default cascade, keeping the outer law's feedback part of dr_d/dt, d²r_d/dt²."""

    def reset(self) -> None:
        super().reset()
        self.fb: list[tuple[float, float, float]] = []

    def _outer_step(self, t, x, y, r, s, ref):
        super()._outer_step(t, x, y, r, s, ref)
        self.fb.append((t, self._x.fb_rate_m_s, self._x.fb_acc_m_s2))


def test_on_a_reference_the_feedback_derivatives_stay_inside_their_bounds():
    # The bounds are for knocks. Flying circle-fast, the law's own derivatives of r_d
    # (d/dt of its feedback terms, with F_d⁽³⁾ and the lean's rate at the outer sample)
    # stay inside them (12 and 27 mm/s² of 40); taking the lean's rate from the end of the
    # middle loop's prediction instead (100 ms ahead) pins d²r_d/dt² at its bound.
    ctrl = _FeedbackDerivatives()
    assert _fly("circle-fast", ctrl, NOISE_OFF)["balanced"]
    t, rate, acc = np.array(ctrl.fb).T
    laps = (t >= 11.0) & (t <= 38.0)  # after the spin-up (5-8 s), where they do reach them
    position = DEFAULT.position
    assert np.abs(rate[laps]).max() < 0.5 * position.pendulum_ref_rate_limit_m_s
    assert np.abs(acc[laps]).max() < 0.8 * position.pendulum_ref_acc_limit_m_s2
