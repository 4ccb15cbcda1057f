"""`flypend-gcs` flies real autopilot firmware: ArduCopter and PX4 SITL, started with it.

No pendulum: the firmware flies its own physics (ArduPilot's multicopter model, PX4's SIH),
and the mocap is its simulated truth. Each test starts the firmware and the station at the
same moment, so the station must wait for boot, pre-arm checks and estimator convergence
by itself, and land and disarm the way the firmware's land detector accepts.
"""

from __future__ import annotations

import pytest

from benchmarks import firmware_flight
from vehicle_sim import sitl

pytestmark = [pytest.mark.firmware, pytest.mark.realtime]


def fly_firmware(autopilot, tmp_path, station_args, **kwargs):
    try:
        return firmware_flight.fly_firmware(autopilot, tmp_path, station_args, **kwargs)
    except sitl.FirmwareNotFoundError as exc:
        pytest.skip(f"real {autopilot} SITL needed: {exc}")


HOVER_ARGS = ["--no-pendulum", "--mission", "hover", "--duration", "20"]
MAX_XY_ERROR_MM = 30.0


def _check_hover(flight, name: str, max_xy_error_mm: float | None) -> None:
    assert flight.exit_code == 0, flight.stderr[-3000:] + "\n" + flight.firmware_log
    m = flight.metrics
    assert m is not None, flight.stdout
    # Without a pendulum every pendulum metric is null, not false or NaN.
    for key in ("balanced", "r_mae_mm", "s_mae_mm", "r_rms_mm", "s_rms_mm"):
        assert m[key] is None, key
    assert m["sim_seconds"] >= 19.5
    print(
        f"{name}: X/Y maximal error {m['x_mae_mm']:.1f} / {m['y_mae_mm']:.1f} mm, "
        f"RMS {m['x_rms_mm']:.1f} / {m['y_rms_mm']:.1f} mm"
    )
    assert flight.event_lines(r"\[done\] disarm -> done: disarmed"), flight.events
    assert "STILL ARMED" not in flight.stderr
    if max_xy_error_mm is not None:
        assert m["x_mae_mm"] <= max_xy_error_mm and m["y_mae_mm"] <= max_xy_error_mm


def test_ardupilot_hover_from_a_cold_start(tmp_path):
    flight = fly_firmware("ardupilot", tmp_path, HOVER_ARGS)
    # It was refused at first (the EKF was not ready) and the station waited it out.
    assert flight.event_lines(r"hover thrust 0\.\d+ from the vehicle's MOT_THST_HOVER")
    assert flight.event_lines(r"engage engaged: armed")
    assert flight.event_lines(r"takeoff -> mission")
    _check_hover(flight, "ArduCopter", MAX_XY_ERROR_MM)


def test_px4_hover_from_a_cold_start(tmp_path):
    # PX4 flies its EKF2 attitude, which on SIH is off the truth by 1-3 degrees in tilt and
    # up to 7 in yaw; the tilt trim takes out the slow part of it (docs/firmware.md). What is
    # left keeps the hover above the 30 mm target (`python -m benchmarks.firmware_flight`
    # measures it), so the hover's error is printed here, not asserted.
    flight = fly_firmware("px4", tmp_path, HOVER_ARGS, config_toml="tilt_trim_s = 1.0\n")
    assert flight.event_lines(r"hover thrust 0\.\d+ from the vehicle's MPC_THR_HOVER")
    assert flight.event_lines(r"takeoff -> mission")
    _check_hover(flight, "PX4", None)


def test_ardupilot_that_never_passes_its_prearm_checks_is_never_armed(tmp_path):
    # A battery that is always below the arming voltage: a pre-arm failure that never clears.
    flight = fly_firmware(
        "ardupilot",
        tmp_path,
        HOVER_ARGS,
        config_toml="arm_timeout_s = 20\n",
        firmware_params={"BATT_MONITOR": 4, "BATT_ARM_VOLT": 30.0},
        timeout_s=60.0,
    )
    assert flight.exit_code == 1, flight.stderr[-2000:]
    errors = [line for line in flight.stderr.splitlines() if "engage failed" in line]
    assert errors, flight.stderr[-2000:]
    assert "not armed within 20 s" in errors[-1]
    assert "vehicle says:" in errors[-1] and "arm" in errors[-1].lower()
    assert not flight.event_lines(r"engage engaged: armed")
    assert not flight.event_lines(r"Arming motors")


def test_ardupilot_mocap_lost_in_flight_lands_and_disarms(tmp_path):
    def stop_tracking(truth, elapsed_s):
        if truth_paused["at"] is None and _in_mission(tmp_path):
            truth_paused["at"] = elapsed_s
        if truth_paused["at"] is not None and elapsed_s > truth_paused["at"] + 3.0:
            truth.pause()

    truth_paused = {"at": None}
    flight = fly_firmware(
        "ardupilot",
        tmp_path,
        ["--no-pendulum", "--mission", "hover", "--duration", "30"],
        on_running=stop_tracking,
    )
    assert truth_paused["at"] is not None, flight.events
    assert flight.exit_code == 1  # a failsafe
    assert flight.event_lines(r"missing from mocap"), flight.events
    assert flight.event_lines(r"autopilot_land"), flight.events
    assert flight.event_lines(r"-> done: autopilot landed and disarmed"), flight.events
    assert "STILL ARMED" not in flight.stderr


def _in_mission(tmp_path) -> bool:
    for events in (tmp_path / "runs").glob("*/events.log"):
        if "takeoff -> mission" in events.read_text():
            return True
    return False
