"""The outer loop's flat-output reference from the mission's preview: the stable
inversion F - λ·F̈ = x of `gcs.core.reference.flat_target`, checked against closed forms
and finite differences, the vectorised reference sampling it integrates, the station
attaching it, and what it changes in flight."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gcs.control.config import ControllerConfig
from gcs.core.reference import Circle, Hover, Preview, SmoothStep, flat_target
from gcs.core.scenarios import get_scenario
from gcs.eval.runner import run_scenario
from gcs.station.command import reference
from gcs.station.mission import Waypoints, WaypointSpec
from gcs.station.supervisor_types import Output, Phase, Setpoint, SupervisorOutput

LAM = 4.0 / 3.0 * 0.39 / 9.81  # the bundled vehicle's (4/3)·L/g
CIRCLE = Circle((0.2, -0.1, 0.8), 0.5, 3.0, t0_s=5.0)
REFERENCES = {
    "hover": Hover((0.3, -0.2, 1.0)),
    "step": SmoothStep((0.0, 0.0, 0.8), (1.0, -0.5, 1.1), t0_s=5.0, duration_s=3.0),
    "circle": CIRCLE,
    "waypoints": Waypoints(
        [
            WaypointSpec((0.0, 0.0, 0.8)),
            WaypointSpec((1.0, 0.0, 0.8), t_s=2.0, move_s=2.0),
            WaypointSpec((1.0, 1.0, 0.6), t_s=5.0, move_s=1.5),
        ]
    ),
}


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_samples_are_the_samples_one_by_one(name):
    ref = REFERENCES[name]
    times = np.random.default_rng(3).uniform(-3.0, 25.0, 400)
    pos, vel, acc = ref.samples(times)
    for k, t in enumerate(times):
        one = ref.sample(float(t))
        np.testing.assert_allclose(pos[k], one.pos_m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(vel[k], one.vel_m_s, rtol=0, atol=1e-12)
        np.testing.assert_allclose(acc[k], one.acc_m_s2, rtol=0, atol=1e-12)


def test_on_a_circle_the_flat_reference_is_the_reference_over_1_plus_lambda_omega2():
    omega = 2.0 * math.pi / 3.0
    shrink = 1.0 / (1.0 + LAM * omega**2)  # 0.81 here; the first-order x + λẍ gives 0.77
    centre = CIRCLE.center_m
    for t in (12.0, 14.3, 27.9):  # after the spin-up (5-8 s) and the kernel's reach
        f = flat_target(CIRCLE, t, LAM)
        x = CIRCLE.sample(t)
        close = {"rtol": 1e-5, "atol": 1e-8}
        np.testing.assert_allclose(f.pos_m, centre + shrink * (x.pos_m - centre), **close)
        np.testing.assert_allclose(f.vel_m_s, shrink * x.vel_m_s, **close)
        np.testing.assert_allclose(f.acc_m_s2, shrink * x.acc_m_s2, **close)
        np.testing.assert_allclose(f.jerk_m_s3, -(omega**2) * shrink * x.vel_m_s, **close)
        np.testing.assert_allclose(f.snap_m_s4, -(omega**2) * shrink * x.acc_m_s2, **close)


# F - λ·F̈ = x (the vehicle sits on the reference) to 2 µm, also around the ends of the
# way-points' 1.5-2 s moves, where the blend's fifth derivative jumps
# (`gcs.core.reference._exponential_rule`).
@pytest.mark.parametrize("name", ["step", "circle", "waypoints"])
def test_the_flat_reference_solves_its_equation_and_its_derivatives_are_its_own(name):
    ref = REFERENCES[name]
    h = 1e-3
    for t in np.linspace(1.0, 12.0, 23):
        before, now, after = (flat_target(ref, t + d, LAM) for d in (-h, 0.0, h))
        x = ref.sample(t).pos_m
        np.testing.assert_allclose(now.pos_m - LAM * now.acc_m_s2, x, atol=2e-6)
        pairs = (
            (before.pos_m, after.pos_m, now.vel_m_s, 1e-5),
            (before.vel_m_s, after.vel_m_s, now.acc_m_s2, 5e-5),
            (before.acc_m_s2, after.acc_m_s2, now.jerk_m_s3, 5e-3),
            (before.jerk_m_s3, after.jerk_m_s3, now.snap_m_s4, 5e-3),
        )
        for lo, hi, derivative, tol in pairs:
            np.testing.assert_allclose((hi - lo) / (2 * h), derivative, atol=tol)


def test_a_hover_is_its_own_flat_reference():
    f = flat_target(REFERENCES["hover"], 3.0, LAM)
    np.testing.assert_allclose(f.pos_m, [0.3, -0.2, 1.0], atol=1e-12)
    for d in (f.vel_m_s, f.acc_m_s2, f.jerk_m_s3, f.snap_m_s4):
        np.testing.assert_allclose(d, 0.0, atol=1e-12)


def test_the_station_gives_mission_samples_a_preview_and_set_points_none():
    mission = get_scenario("circle-fast")
    flying = SupervisorOutput(Phase.MISSION, Output.CONTROL, mission_time_s=7.5)
    sample = reference(flying, mission, 7.5)
    assert isinstance(sample.preview, Preview)
    np.testing.assert_array_equal(sample.pos_m, mission.reference.sample(7.5).pos_m)
    expected = flat_target(mission.reference, 7.5, LAM).pos_m
    np.testing.assert_array_equal(sample.preview.flat_target(LAM).pos_m, expected)
    holding = SupervisorOutput(Phase.HOVER, Output.CONTROL, setpoint=Setpoint((0.0, 0.0, 0.8)))
    assert reference(holding, mission, 7.5).preview is None


def _without_preview() -> ControllerConfig:
    c = ControllerConfig()
    return dataclasses.replace(c, position=dataclasses.replace(c.position, reference_preview=False))


def test_the_preview_flies_circle_fast_on_its_radius_and_the_step_without_lag():
    # circle-fast: 29 mm against 61 mm from the sample alone (which flies inside the
    # radius); the step settles in 2.7 s against 4.5 s
    with_preview = run_scenario("circle-fast", "adrc").metrics
    alone = run_scenario("circle-fast", "adrc", config=_without_preview()).metrics
    assert with_preview["balanced"] and alone["balanced"]
    assert with_preview["track_rmse_mm"] <= 50.0
    assert with_preview["track_rmse_mm"] < 0.6 * alone["track_rmse_mm"]
    step = run_scenario("step", "adrc").metrics
    step_alone = run_scenario("step", "adrc", config=_without_preview()).metrics
    assert step["settling_time_s"] < step_alone["settling_time_s"] - 1.0


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_a_reference_is_still_only_where_it_does_not_move(name):
    ref = REFERENCES[name]
    rng = np.random.default_rng(5)
    for t0 in rng.uniform(-3.0, 20.0, 60):
        t1 = t0 + rng.uniform(0.0, 4.0)
        pos, vel, acc = ref.samples(np.linspace(t0, t1, 200))
        moving = np.ptp(pos, axis=0).max() > 0.0 or np.abs(np.hstack([vel, acc])).max() > 0.0
        if ref.still(t0, t1):
            assert not moving, (name, t0, t1)
        elif t1 - t0 > 0.1:
            assert moving, (name, t0, t1)
