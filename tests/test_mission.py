"""Missions: every scenario name, TOML way-point files, bad files, `--duration`, knock commands."""

import numpy as np
import pytest

from gcs.core.config_loader import ConfigError
from gcs.core.knock import Knock, KnockSchedule
from gcs.core.scenarios import SCENARIO_NAMES
from gcs.station.mission import (
    Waypoints,
    WaypointSpec,
    knock_command_params,
    load_mission,
    start_position,
    with_duration,
)

MISSION = """
name = "square"
[[waypoints]]
pos_m = [0.0, 0.0, 0.8]
[[waypoints]]
t_s = 5.0
pos_m = [1.0, 0.0, 0.8]
move_s = 2.0
[[waypoints]]
t_s = 10.0
pos_m = [1.0, 1.0, 1.0]
[[knocks]]
t_s = 20.0
impulse_Ns = 0.005
axis = [0.0, 2.0, 0.0]
"""


def test_every_scenario_name_is_a_mission():
    for name in ("hover", "step", "circle", "paper"):
        assert name in SCENARIO_NAMES
    for name in SCENARIO_NAMES:
        mission = load_mission(name)
        assert mission.name == name
        assert start_position(mission) == pytest.approx((0.0, 0.0, 0.8))


def test_mission_file_waypoints_and_knocks(tmp_path):
    path = tmp_path / "sq.toml"
    path.write_text(MISSION)
    m = load_mission(str(path))
    assert m.name == "square"
    # Last move starts at 10 s and lasts the default 4 s; 10 s of hover follow.
    assert m.duration_s == pytest.approx(30.0)
    assert m.step_time_s == 5.0
    assert m.knocks == (Knock(20.0, 0.005, (0.0, 1.0, 0.0)),)
    ref = m.reference
    np.testing.assert_allclose(ref.sample(4.9).pos_m, (0.0, 0.0, 0.8))
    mid = ref.sample(6.0)
    np.testing.assert_allclose(mid.pos_m, (0.5, 0.0, 0.8), atol=1e-12)  # half-way, by symmetry
    assert mid.vel_m_s[0] > 0.5  # faster than the mean speed (1 m in 2 s) in the middle
    np.testing.assert_allclose(ref.sample(9.0).pos_m, (1.0, 0.0, 0.8))
    np.testing.assert_allclose(ref.sample(14.0).pos_m, (1.0, 1.0, 1.0))
    np.testing.assert_allclose(ref.sample(14.0).vel_m_s, 0.0, atol=1e-12)


def test_waypoint_reference_is_continuous():
    ref = Waypoints(
        [
            WaypointSpec((0, 0, 1)),
            WaypointSpec((1, 0, 1), 1.0, 1.0),
            WaypointSpec((1, 2, 1), 2.0, 3.0),
        ]
    )
    dt = 0.001
    samples = [ref.sample(ti) for ti in np.arange(0.0, 6.0, dt)]
    pos = np.array([r.pos_m for r in samples])
    vel = np.array([r.vel_m_s for r in samples])
    # No jumps: every step is what the reference's own velocity accounts for.
    steps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    speeds = np.linalg.norm(vel, axis=1)
    assert np.all(steps <= np.maximum(speeds[:-1], speeds[1:]) * dt * 1.01 + 1e-12)
    assert np.any(steps > 0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[[waypoints]]\nt_s = 1\n", "pos_m"),
        ("[[waypoints]]\npos_m = [0, 0]\n", "expected 3 values"),
        ("speed = 3\n[[waypoints]]\npos_m = [0, 0, 1]\n", "unknown mission key 'speed'"),
        ("[[waypoints]]\npos_m = [0, 0, 1]\n[[knocks]]\nt_s = 1\n", "impulse_Ns"),
        ("duration_s = 0\n[[waypoints]]\npos_m = [0, 0, 1]\n", "duration_s"),
        (
            "[[waypoints]]\npos_m = [0,0,1]\n[[waypoints]]\nt_s = 1\npos_m = [1,0,1]\n"
            "[[waypoints]]\nt_s = 2\npos_m = [2,0,1]\n",
            "starts before the move",
        ),
        ("name = 3\n", "name"),
    ],
)
def test_bad_mission_files(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_mission(str(path))


def test_unknown_mission_lists_the_names():
    with pytest.raises(ConfigError, match="paper"):
        load_mission("papr")


def test_duration_cuts_knocks_laps_and_step():
    paper = load_mission("paper", duration_s=10.0)
    assert paper.duration_s == 10.0 and paper.knocks == ()
    assert paper.step_time_s == 5.0
    hover = load_mission("step", duration_s=4.0)
    assert hover.step_time_s is None
    circle = load_mission("circle")
    t0, _ = circle.track_window_s
    period = circle.reference.period_s
    short = with_duration(circle, t0 + 2.5 * period)
    assert short.track_window_s == pytest.approx((t0, t0 + 2 * period))
    assert with_duration(circle, t0 + 0.5 * period).track_window_s is None
    with pytest.raises(ConfigError, match="--duration"):
        with_duration(circle, -1.0)


def test_knock_schedule_hands_out_each_knock_once():
    knocks = [Knock(2.0, 0.01), Knock(1.0, 0.02, (0, 1, 0))]
    schedule = KnockSchedule(knocks)
    assert schedule.due(0.5) == []
    assert [k.t_s for k in schedule.due(1.5)] == [1.0]
    assert schedule.due(1.6) == []
    assert [k.t_s for k in schedule.due(5.0)] == [2.0]
    assert schedule.remaining == 0


def test_knock_command_params_one_command_per_axis():
    assert knock_command_params(Knock(3.0, 0.02)) == [(0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]
    (y, z) = knock_command_params(Knock(3.0, 0.02, (0.0, -3.0, 4.0)))
    assert y[:3] == pytest.approx((-0.012, 1.0, 0.0))
    assert z[:3] == pytest.approx((0.016, 2.0, 0.0))


@pytest.mark.parametrize(
    ("pos_m", "needle"),
    [
        ((0.0, 0.0, -0.5), "below 0.15 m, the height that counts as landed"),
        ((100.0, 0.0, 0.8), "outside the geofence"),
        ((0.0, 2.95, 0.8), "outside the geofence"),
        ((0.0, 0.0, 2.95), "outside the geofence"),
    ],
)
def test_missions_outside_the_fence_or_into_the_floor_are_refused(tmp_path, pos_m, needle):
    from gcs.core.geofence import Geofence
    from gcs.station.mission import mission_problem

    path = tmp_path / "bad.toml"
    path.write_text(
        "duration_s = 10.0\n[[waypoints]]\npos_m = [0.0, 0.0, 0.8]\n"
        f"[[waypoints]]\nt_s = 2.0\npos_m = [{pos_m[0]}, {pos_m[1]}, {pos_m[2]}]\n"
    )
    problem = mission_problem(load_mission(str(path)), Geofence())
    assert problem is not None and needle in problem
    assert "\n" not in problem


def test_every_named_scenario_fits_the_default_fence():
    from gcs.core.geofence import Geofence
    from gcs.core.scenarios import SCENARIO_NAMES
    from gcs.station.mission import mission_problem

    for name in SCENARIO_NAMES:
        assert mission_problem(load_mission(name), Geofence()) is None, name


def test_cli_refuses_a_mission_into_the_floor_in_one_line(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "floor.toml"
    path.write_text(
        "duration_s = 10.0\n[[waypoints]]\npos_m = [0.0, 0.0, 0.8]\n"
        "[[waypoints]]\nt_s = 2.0\npos_m = [0.0, 0.0, -0.5]\n"
    )
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "--mission", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "below 0.15 m" in proc.stderr, proc.stderr
    assert not (tmp_path / "runs").exists()
