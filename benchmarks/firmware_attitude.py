"""The attitude step response through real firmware on flypend's physics, next to the
bundled model's: `python -m benchmarks.firmware_attitude [--firmware ardupilot]`.

ArduCopter SITL (`FLYPEND_ARDUPILOT_SITL`, `FLYPEND_ARDUPILOT_DEFAULTS`) with the
project's parameter file flies `flypend-sim --hil ardupilot-json`'s physics, in-process
on loopback. The vehicle takes off in GUIDED_NOGPS on SET_ATTITUDE_TARGET (thrust 0..1,
GUID_OPTIONS 8), hovers with the pendulum on its stand (as `benchmarks.attitude_loop`
does), then takes 10° roll, pitch and yaw steps. The response is the physics' true
attitude at every 1 ms step, timed from when the set-point left this process: time to
90 % and overshoot, as `benchmarks.attitude_loop` reports them for the bundled model.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import shutil
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from benchmarks.attitude_loop import step_response as model_step_response
from gcs.core import frames
from vehicle_sim import sitl
from vehicle_sim.hil.ardupilot_json import ArduPilotJsonPhysics
from vehicle_sim.hil.firmware import start_ardupilot_json, start_px4_mavlink_sim
from vehicle_sim.hil.motor_model import MotorLayout
from vehicle_sim.hil.options import HilMode, HilOptions
from vehicle_sim.hil.px4_mavlink import Px4HilPhysics
from vehicle_sim.params import SimParams

AXES = ("roll", "pitch", "yaw")
MAV_SYS_STATUS_PREARM_CHECK = 1 << 28
COPTER_GUIDED_NOGPS = 20
PX4_OFFBOARD = 6  # main mode
ATTITUDE_ONLY_MASK = 0b111  # ignore body rates


@dataclass
class Recorder:
    """The physics' true attitude (W/B Euler, rad) and time at every step."""

    t_s: list[float] = field(default_factory=list)
    euler_rad: list[tuple[float, float, float]] = field(default_factory=list)
    z_m: list[float] = field(default_factory=list)

    def __call__(self, physics) -> None:
        truth = physics.truth()
        self.t_s.append(truth.t_s)
        self.euler_rad.append(frames.quat_to_euler(truth.quat_wxyz))
        self.z_m.append(float(truth.pos_m[2]))


class ArduPilotInTheLoop:
    """ArduCopter SITL flying the HIL physics in a thread, and a pymavlink link to it."""

    def __init__(
        self, build: sitl.ArduPilotBuild, *, keep_stand: bool = False, log=None, frame="plus"
    ):
        self.physics_server: ArduPilotJsonPhysics | None = None
        self.firmware: sitl.FirmwareProcess | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_target = ((0.0, 0.0, 0.0), 0.0)
        self.yaw0_rad = 0.0
        self.workdir = Path(tempfile.mkdtemp(prefix="flypend-hil-ardupilot-"))
        self.gcs_port = sitl.free_udp_port()
        self.mav = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{self.gcs_port}", source_system=245, dialect="ardupilotmega"
        )
        try:
            extra = ()
            if frame == "x":  # FRAME_TYPE 1 after the project's file
                x_parm = self.workdir / "frame-x.parm"
                x_parm.write_text("FRAME_TYPE 1\n")
                extra = (x_parm,)
            self.firmware = start_ardupilot_json(
                build, self.workdir, gcs_port=self.gcs_port, extra_defaults=extra
            )
            self.physics_server = ArduPilotJsonPhysics(
                "127.0.0.1",
                self.firmware.ports["json"],
                layout=MotorLayout(frame),
                mocap=None,
                silence_timeout_s=30.0,
                log=log or (lambda line: None),
                physics_options={"stand_release_height_m": None} if keep_stand else {},
            )
        except BaseException:
            self.close()
            raise
        self._thread = threading.Thread(
            target=self.physics_server.run, args=(self._stop.is_set,), daemon=True
        )
        self._thread.start()

    @property
    def physics(self):
        return self.physics_server.physics if self.physics_server else None

    def sim_time_s(self) -> float:
        p = self.physics
        return p.t_s if p is not None else 0.0

    def wait_heartbeat(self, timeout_s: float) -> None:
        if self.mav.wait_heartbeat(timeout=timeout_s) is None:
            raise TimeoutError(f"no HEARTBEAT in {timeout_s:g} s: {self.firmware.log_tail()}")
        for msg_id, interval_us in ((1, 100_000), (30, 20_000)):  # SYS_STATUS, ATTITUDE
            self.mav.mav.command_long_send(1, 1, 511, 0, msg_id, interval_us, 0, 0, 0, 0, 0)

    def wait_prearm_ok(self, timeout_s: float) -> float:
        """Wall seconds until SYS_STATUS says the pre-arm checks pass."""
        t0 = time.monotonic()
        texts = []
        while time.monotonic() - t0 < timeout_s:
            msg = self.mav.recv_match(type=["SYS_STATUS", "STATUSTEXT"], blocking=True, timeout=1)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                texts.append(msg.text)
            elif msg.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK:
                return time.monotonic() - t0
        raise TimeoutError(f"pre-arm checks did not pass in {timeout_s:g} s: {texts[-5:]}")

    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.mav.mav.command_long_send(1, 1, command, 0, *p)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ack = self.mav.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if ack is not None and ack.command == command:
                return ack.result
        raise TimeoutError(f"no COMMAND_ACK for command {command}")

    def set_mode(self, custom_mode: int) -> int:
        return self.command(176, 1, custom_mode)  # MAV_CMD_DO_SET_MODE, custom mode enabled

    def arm(self) -> int:
        return self.command(400, 1)  # MAV_CMD_COMPONENT_ARM_DISARM

    def attitude_target(self, euler_w_rad, thrust: float) -> None:
        """Roll, pitch and yaw (W/B) with yaw relative to the heading at `hold_heading`."""
        self._last_target = (tuple(euler_w_rad), thrust)
        roll, pitch, yaw = euler_w_rad
        q = frames.quat_w_to_ned(frames.euler_to_quat(roll, pitch, yaw + self.yaw0_rad))
        self.mav.mav.set_attitude_target_send(
            0, 1, 1, ATTITUDE_ONLY_MASK, [float(v) for v in q], 0.0, 0.0, 0.0, thrust
        )

    def hold_heading(self) -> None:
        """Make yaw set-points relative to the vehicle's heading now (an X-frame firmware
        sits 45° from the physics' arms, and no yaw step should ride on the take-off)."""
        self.yaw0_rad = frames.quat_to_euler(self.physics.truth().quat_wxyz)[2]

    def hold(self, euler_w_rad, thrust: float, sim_s: float, rate_hz: float = 50.0) -> None:
        """Stream one set-point for sim_s of simulated time."""
        t_end = self.sim_time_s() + sim_s
        wall_end = time.monotonic() + 20.0 * sim_s + 5.0
        while self.sim_time_s() < t_end and time.monotonic() < wall_end:
            self.attitude_target(euler_w_rad, thrust)
            self.mav.recv_match(blocking=False)
            time.sleep(1.0 / rate_hz)

    def close(self) -> None:
        self._stop.set()
        if self.firmware is not None:
            self.firmware.stop()
        if self._thread is not None:
            self._thread.join(5.0)
        if self.physics_server is not None:
            self.physics_server.close()
        if self.mav is not None:
            self.mav.close()
        shutil.rmtree(self.workdir, ignore_errors=True)


class Px4InTheLoop(ArduPilotInTheLoop):
    """PX4 SITL (simulator_mavlink) flying the HIL physics in a thread, offboard link."""

    def __init__(self, build: sitl.PX4Build, *, keep_stand: bool = False, log=None):
        self.physics_server = None
        self.firmware = None
        self._stop = threading.Event()
        self._thread = None
        self._last_target = ((0.0, 0.0, 0.0), 0.0)
        self.yaw0_rad = 0.0
        self.workdir = Path(tempfile.mkdtemp(prefix="flypend-hil-px4-"))
        self.mav = None
        try:
            self.firmware = start_px4_mavlink_sim(build, self.workdir)
            self.mav = mavutil.mavlink_connection(
                f"udpin:127.0.0.1:{self.firmware.ports['offboard']}", source_system=245
            )
            mode = HilMode("px4-tcp", host="127.0.0.1", port=self.firmware.ports["simulator_tcp"])
            self.physics_server = Px4HilPhysics(
                HilOptions(mode=mode, frame="x", mocap_out=None, silence_timeout_s=30.0),
                log=log or (lambda line: None),
                physics_options={"stand_release_height_m": None} if keep_stand else {},
            )
        except BaseException:
            self.close()
            raise
        self._thread = threading.Thread(
            target=self.physics_server.run, args=(self._stop.is_set,), daemon=True
        )
        self._thread.start()

    @property
    def physics(self):
        return self.physics_server.physics if self.physics_server else None

    def wait_heartbeat(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            hb = self.mav.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
            if hb is not None and hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1:
                return
        raise TimeoutError(f"no HEARTBEAT in {timeout_s:g} s: {self.firmware.log_tail()}")

    def _until_heartbeat(self, command: int, params, check, timeout_s: float = 5.0) -> int:
        """Send a command and wait for the HEARTBEAT that shows its effect (the COMMAND_ACK
        can be lost among PX4's telemetry on a busy host): 0 when it shows, else 1."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.mav.mav.command_long_send(1, 1, command, 0, *p)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            hb = self.mav.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None and hb.get_srcSystem() == 1 and check(hb):
                return 0
            self.attitude_target(*self._last_target)
        return 1

    def set_mode(self, custom_mode: int) -> int:
        # main mode in param2 and in bits 16..23 of HEARTBEAT.custom_mode
        return self._until_heartbeat(
            176, (1, custom_mode), lambda hb: (hb.custom_mode >> 16) & 0xFF == custom_mode
        )

    def arm(self) -> int:
        return self._until_heartbeat(400, (1,), lambda hb: bool(hb.base_mode & 128))


def take_off_px4(hil: Px4InTheLoop, height_m: float, hover: float, timeout_s: float) -> None:
    """Offboard: stream set-points, switch to OFFBOARD, arm, climb, then hover thrust."""
    climb = min(1.0, hover + 0.12)
    hil.hold_heading()
    hil.hold((0.0, 0.0, 0.0), 0.0, 1.0)
    result = hil.set_mode(PX4_OFFBOARD)
    if result != 0:
        raise RuntimeError(f"OFFBOARD refused: result {result}")
    hil.attitude_target((0.0, 0.0, 0.0), 0.0)
    result = hil.arm()
    if result != 0:
        raise RuntimeError(f"arming refused: result {result}")
    deadline = time.monotonic() + timeout_s
    while hil.physics.truth().pos_m[2] < height_m:
        if time.monotonic() > deadline:
            raise TimeoutError(f"did not reach {height_m} m: z = {hil.physics.truth().pos_m[2]}")
        hil.attitude_target((0.0, 0.0, 0.0), climb)
        hil.mav.recv_match(blocking=False)
        time.sleep(0.02)


def take_off(hil: ArduPilotInTheLoop, height_m: float, hover: float, timeout_s: float) -> None:
    """GUIDED_NOGPS, arm, climb on thrust until height_m, then hover thrust."""
    hil.hold_heading()
    result = hil.set_mode(COPTER_GUIDED_NOGPS)
    if result != 0:
        raise RuntimeError(f"GUIDED_NOGPS refused: result {result}")
    result = hil.arm()
    if result != 0:
        raise RuntimeError(f"arming refused: result {result}")
    deadline = time.monotonic() + timeout_s
    while hil.physics.truth().pos_m[2] < height_m:
        if time.monotonic() > deadline:
            raise TimeoutError(f"did not reach {height_m} m: z = {hil.physics.truth().pos_m[2]}")
        hil.attitude_target((0.0, 0.0, 0.0), min(1.0, hover + 0.12))
        time.sleep(0.02)


def analyse_step(rec: Recorder, axis: int, t0_s: float, step_rad: float, window_s: float):
    n = min(len(rec.t_s), len(rec.euler_rad))  # the physics thread keeps appending
    t = np.asarray(rec.t_s[:n])
    y = np.unwrap(np.asarray(rec.euler_rad[:n])[:, axis])
    sel = (t >= t0_s) & (t <= t0_s + window_s)
    tt = t[sel] - t0_s
    base = float(y[np.searchsorted(t, t0_s) - 1]) if np.any(t < t0_s) else 0.0
    yy = (y[sel] - base) / step_rad
    reached = np.nonzero(yy >= 0.9)[0]
    return {
        "t90_s": float(tt[reached[0]]) if len(reached) else None,
        "overshoot": float(max(0.0, yy.max() - 1.0)) if len(yy) else None,
        "final": float(yy[-50:].mean()) if len(yy) else None,
    }


def firmware_steps(firmware: str, step_deg: float = 10.0) -> dict:
    if firmware == "ardupilot":
        hil = ArduPilotInTheLoop(sitl.ArduPilotBuild.from_env(), keep_stand=True)
    else:
        hil = Px4InTheLoop(sitl.PX4Build.from_env(), keep_stand=True)
    rec = Recorder()
    try:
        hil.wait_heartbeat(30.0)
        ready_s = hil.wait_prearm_ok(120.0)
        hil.physics.observers.append(rec)
        hover = SimParams().hover_thrust_norm
        if firmware == "ardupilot":
            take_off(hil, 1.0, hover, 30.0)
        else:
            take_off_px4(hil, 1.0, hover, 30.0)
        level = [0.0, 0.0, 0.0]
        hil.hold(level, hover, 2.0)
        result: dict = {"prearm_wall_s": ready_s}
        step = math.radians(step_deg)
        for axis, name in enumerate(AXES):
            target = [0.0, 0.0, 0.0]
            target[axis] = step
            t0 = hil.sim_time_s()
            hil.hold(target, hover, 1.5)
            result[f"{name}_step"] = analyse_step(rec, axis, t0, step, 1.0)
            hil.hold(level, hover, 1.5)
        return result
    finally:
        if hil.physics is not None:
            hil.physics.observers.clear()
        hil.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.firmware_attitude", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--firmware", choices=("ardupilot", "px4"), default="ardupilot")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    args = parser.parse_args(argv)
    p = SimParams()
    try:
        fw = firmware_steps(args.firmware)
    except sitl.FirmwareNotFoundError as exc:
        print(f"firmware_attitude: {exc}", file=sys.stderr)
        return 2
    result = {
        "bundled": {f"{n}_step": model_step_response(p, a) for a, n in enumerate(AXES)},
        args.firmware: fw,
    }
    if args.json:
        print(json.dumps(result))
        return 0
    print("10° attitude steps, pendulum on its stand: time to 90 %, overshoot")
    for name in AXES:
        row = [f"  {name:<5}"]
        for who in ("bundled", args.firmware):
            s = result[who][f"{name}_step"]
            t90 = f"{1000 * s['t90_s']:.0f} ms" if s["t90_s"] is not None else "never"
            row.append(f"{who}: {t90}, {100 * s['overshoot']:.1f} %")
        print("  |  ".join(row))
    return 0


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        sys.exit(main())
