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
    # 1 m circle: 12.9 mm against 50.4 mm
    assert consistent["track_rmse_mm"] < 0.5 * blind["track_rmse_mm"]
