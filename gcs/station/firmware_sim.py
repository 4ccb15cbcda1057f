"""`flypend-gcs --sim --firmware ardupilot|px4`: real firmware on flypend's physics.

Three processes on loopback ports picked free: the firmware (ArduCopter SITL on its JSON
backend, or PX4 SITL with `simulator_mavlink`) with the project's parameter file,
`flypend-sim --hil ...` as its physics streaming the mocap to the station, and the
station itself flying the firmware over its own MAVLink link. The firmware is found
through FLYPEND_ARDUPILOT_SITL / FLYPEND_ARDUPILOT_DEFAULTS / FLYPEND_PX4_SITL unless a
path is given; it runs in `<run folder>/firmware` (its log and parameters stay there)
and is stopped by PID after the physics.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from gcs.station.sim_launcher import SimProcess, start_sim
from vehicle_sim import sitl
from vehicle_sim.hil.firmware import start_ardupilot_json, start_px4_mavlink_sim

FIRMWARES = ("ardupilot", "px4")
# The firmware's boot runs the lockstep in bursts (ArduCopter: seconds at 60-85 Hz of
# mocap frames); the station starts once the rate is steady (`settle`).
SETTLE_WINDOW_S = 1.0
SETTLE_MAX_S = 30.0
SETTLED_FRACTION = 0.95
STEADY_WINDOWS = 3
STEADY_TOLERANCE = 0.05


class FirmwareMissingError(Exception):
    """No firmware build to run (one line naming the variable to set)."""


def find_build(firmware: str, path: str | None):
    """The build to run: `path` (the arducopter binary, or PX4's folder) or the env."""
    try:
        if firmware == "ardupilot":
            if path is None:
                return sitl.ArduPilotBuild.from_env()
            defaults = os.environ.get(sitl.ENV_ARDUPILOT_DEFAULTS)
            if not defaults:
                beside = Path(path).expanduser().resolve().parent / "copter.parm"
                if not beside.is_file():
                    raise sitl.FirmwareNotFoundError(
                        f"set {sitl.ENV_ARDUPILOT_DEFAULTS} to ArduPilot's copter.parm "
                        f"(none beside {path})"
                    )
                defaults = str(beside)
            return sitl.ArduPilotBuild.at(path, defaults)
        if path is None:
            return sitl.PX4Build.from_env()
        return sitl.PX4Build.at(path)
    except sitl.FirmwareNotFoundError as exc:
        raise FirmwareMissingError(str(exc)) from None


@dataclass
class FirmwareSim:
    """The firmware and, once started, its physics."""

    firmware: sitl.FirmwareProcess
    kind: str
    link_conn: str
    physics: SimProcess | None = None
    # the station's end of the physics' knock port (the firmware ignores MAV_CMD_USER_1)
    knock_link_conn: str = "udpin:127.0.0.1:0"

    @classmethod
    def launch(cls, kind: str, build, run_folder: Path) -> FirmwareSim:
        workdir = run_folder / "firmware"
        if kind == "ardupilot":
            station_port = sitl.free_udp_port()
            fw = start_ardupilot_json(build, workdir, gcs_port=station_port)
        else:
            fw = start_px4_mavlink_sim(build, workdir)
            station_port = fw.ports["offboard"]
        return cls(fw, kind, f"udpin:127.0.0.1:{station_port}")

    def hil_mode(self) -> str:
        if self.kind == "ardupilot":
            return f"ardupilot-json:127.0.0.1:{self.firmware.ports['json']}"
        return f"px4-tcp:{self.firmware.ports['simulator_tcp']}"

    def start_physics(
        self,
        *,
        mocap_port: int,
        log_path: Path,
        latency: str | None,
        seed: int | None,
        knock_port: int | None = None,
        extra: tuple[str, ...] = (),
    ) -> SimProcess:
        cmd = [
            sys.executable,
            "-m",
            "vehicle_sim.cli",
            "--hil",
            self.hil_mode(),
            "--mocap-out",
            f"127.0.0.1:{mocap_port}",
        ]
        if knock_port is not None:
            cmd += ["--mavlink", f"udpout:127.0.0.1:{knock_port}"]
        if latency is not None:
            cmd += ["--latency", latency]
        if seed is not None:
            cmd += ["--seed", str(seed)]
        self.physics = start_sim([*cmd, *extra], log_path)
        return self.physics

    def stop(self) -> tuple[int | None, int | None]:
        """(physics exit status, firmware exit status)."""
        physics = None
        if self.physics is not None:
            physics = self.physics.stop()
        with contextlib.suppress(Exception):
            return physics, self.firmware.stop()
        return physics, None


def settle(receiver, rate_hz: float, max_s: float = SETTLE_MAX_S) -> int:
    """Let the firmware boot on its physics until its mocap stream runs at a steady rate.

    The stream's frame numbers count the physics' time. Booting, the lockstep runs in
    bursts; then it settles at real time or, on a loaded host, at a steady fraction of it,
    which the station follows (`frames_count_sim_time`). Settled: over SETTLE_WINDOW_S the
    frames advance at SETTLED_FRACTION of `rate_hz` of wall time, or STEADY_WINDOWS windows
    in a row agree within STEADY_TOLERANCE. Returns the frames dropped meanwhile (after
    `max_s` the station starts anyway).
    """
    import time

    dropped = 0
    window: list[tuple[float, int]] = []
    rates: list[float] = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < max_s:
        while (received := receiver.poll()) is not None:
            dropped += 1
            window.append((received.t_recv_s, received.frame.frame_number))
        if window and window[-1][0] - window[0][0] >= SETTLE_WINDOW_S:
            span_s = window[-1][0] - window[0][0]
            rates.append((window[-1][1] - window[0][1]) / span_s)
            window = window[-1:]
            if rates[-1] >= SETTLED_FRACTION * rate_hz:
                break
            last = rates[-STEADY_WINDOWS:]
            steady = len(last) == STEADY_WINDOWS and min(last) > 0.0
            if steady and max(last) / min(last) - 1.0 <= STEADY_TOLERANCE:
                break
        time.sleep(0.01)
    return dropped
