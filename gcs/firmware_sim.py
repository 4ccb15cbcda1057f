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

from gcs.sim_launcher import SimProcess, start_sim
from vehicle_sim import sitl
from vehicle_sim.hil.firmware import start_ardupilot_json, start_px4_mavlink_sim

FIRMWARES = ("ardupilot", "px4")
# The firmware's boot runs the lockstep slower than real time (ArduCopter: seconds at
# 60-85 Hz of mocap frames); the station checks the tracker's frame rate on its first
# frames, so it starts once the stream has kept SETTLED_FRACTION of the nominal rate for
# a whole SETTLE_WINDOW_S (at most SETTLE_MAX_S), the stream's frames until then dropped.
SETTLE_WINDOW_S = 1.0
SETTLE_MAX_S = 30.0
SETTLED_FRACTION = 0.95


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
        self, *, mocap_port: int, log_path: Path, latency: str | None, seed: int | None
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
        if latency is not None:
            cmd += ["--latency", latency]
        if seed is not None:
            cmd += ["--seed", str(seed)]
        self.physics = start_sim(cmd, log_path)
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
    """Let the firmware boot on its physics until its mocap stream runs in real time.

    The stream's frame numbers count the physics' time; the stream is settled when they
    advance at SETTLED_FRACTION of `rate_hz` of wall time over SETTLE_WINDOW_S. Returns
    the frames dropped meanwhile (after `max_s` the station starts anyway, and its own
    rate check says what is wrong).
    """
    import time
    from collections import deque

    dropped = 0
    seen: deque[tuple[float, int]] = deque()
    t0 = time.monotonic()
    while time.monotonic() - t0 < max_s:
        while (received := receiver.poll()) is not None:
            dropped += 1
            seen.append((received.t_recv_s, received.frame.frame_number))
        now = time.monotonic()
        while seen and now - seen[0][0] > SETTLE_WINDOW_S:
            seen.popleft()
        if seen and now - t0 > SETTLE_WINDOW_S:
            span_s = seen[-1][0] - seen[0][0]
            frames = seen[-1][1] - seen[0][1]
            if span_s > 0.9 * SETTLE_WINDOW_S and frames >= SETTLED_FRACTION * rate_hz * span_s:
                break
        time.sleep(0.01)
    return dropped
