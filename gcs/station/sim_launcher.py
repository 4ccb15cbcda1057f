"""`flypend-gcs --sim`: the bundled simulator as a subprocess, wired to this station.

The station opens its sockets first on free loopback ports (the MAVLink `udpin` link and
the mocap receiver, both bound to port 0), then starts `flypend-sim` streaming to exactly
those ports with the requested latency profile, seed and signing key, and flies. At the
end the simulator gets SIGINT (then SIGKILL if it does not stop within a few seconds).
Its output goes to `sim.log` in the run folder.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

# the station's own (gcs.mavlink.link_endpoint); not imported: that loads pymavlink
GCS_SYSTEM_ID = 255
SIM_READY_PREFIX = "flypend-sim ready:"
SIM_VEHICLE_SYSID = 1  # the simulated vehicle's MAVLink system id
SIM_START_TIMEOUT_S = 30.0
SIM_STOP_TIMEOUT_S = 5.0


class SimLaunchError(RuntimeError):
    """The simulator did not start (one line for the user)."""


@dataclass
class SimProcess:
    """A running `flypend-sim` child."""

    proc: subprocess.Popen
    log_path: Path | None
    ready_line: str = ""
    _log: IO | None = field(default=None, repr=False)

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> int | None:
        """SIGINT, wait, then SIGKILL; the exit status (None if it had to be killed)."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(SIM_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                self._close_log()
                return None
        self._close_log()
        return self.proc.returncode

    def _close_log(self) -> None:
        if self._log is not None and not self._log.closed:
            self._log.close()


# The simulator slips what a host pause costs it beyond this (wall ms): a pause stops
# the simulated world with the station, which on one host is usually paused too.
SIM_MAX_CATCHUP_MS = 5.0


def sim_command(
    *,
    mavlink_port: int,
    mocap_port: int,
    latency: str | None = None,
    seed: int | None = None,
    signing_key: str | None = None,
    extra: Sequence[str] = (),
) -> list[str]:
    cmd = [
        sys.executable,
        "-m",
        "vehicle_sim.cli",
        "--mavlink",
        f"udpout:127.0.0.1:{mavlink_port}",
        "--mocap-out",
        f"127.0.0.1:{mocap_port}",
        "--start",
        "hover",
        "--max-catchup-ms",
        f"{SIM_MAX_CATCHUP_MS:g}",
        # Commands and parameters only from this station (its socket is the only one the
        # simulator's link is connected to; this is its system id).
        "--station-sysid",
        str(GCS_SYSTEM_ID),
    ]
    if latency is not None:
        cmd += ["--latency", latency]
    if seed is not None:
        cmd += ["--seed", str(seed)]
    if signing_key is not None:
        cmd += ["--signing-key", signing_key]
    return cmd + list(extra)


@contextlib.contextmanager
def private_key_argument(signing_key: str | None) -> Iterator[str | None]:
    """The `--signing-key` value to hand the simulator without putting the key itself on
    its command line (which every user of the machine can read in `ps`).

    `@FILE` passes through; a hex key is written to a file only this user can read, for
    as long as the block runs (the simulator reads it before it says it is ready).
    """
    if signing_key is None or signing_key.strip().startswith("@"):
        yield signing_key
        return
    fd, path = tempfile.mkstemp(prefix="flypend-sim-key-")  # mode 0600
    try:
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(signing_key.strip())
        yield f"@{path}"
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)


def start_sim(cmd: Sequence[str], log_path: Path | None) -> SimProcess:
    """Start the simulator and wait for its `ready` line (SimLaunchError otherwise)."""
    log = open(log_path, "w", encoding="utf-8") if log_path is not None else None  # noqa: SIM115
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    try:
        proc = subprocess.Popen(
            list(cmd),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            env=env,
            start_new_session=True,  # the terminal's Ctrl-C goes to the station only
        )
    except OSError as exc:
        if log is not None:
            log.close()
        raise SimLaunchError(f"cannot start flypend-sim: {exc}") from None
    sim = SimProcess(proc, log_path, _log=log)
    deadline = time.monotonic() + SIM_START_TIMEOUT_S
    lines: list[str] = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line.rstrip())
        if log is not None:
            log.write(line)
            log.flush()
        if line.startswith(SIM_READY_PREFIX):
            sim.ready_line = line.strip()
            _pump_output(proc, log)
            return sim
    sim.stop()
    tail = lines[-1] if lines else "no output"
    raise SimLaunchError(f"flypend-sim did not start: {tail}")


def _pump_output(proc: subprocess.Popen, log: IO | None) -> None:
    """Copy the simulator's remaining output to its log from a daemon thread."""
    import threading

    def pump() -> None:
        for line in proc.stdout:
            if log is not None and not log.closed:
                with contextlib.suppress(ValueError):
                    log.write(line)
                    log.flush()

    threading.Thread(target=pump, name="sim-output", daemon=True).start()
