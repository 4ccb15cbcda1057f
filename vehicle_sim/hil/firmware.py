"""Starting real autopilot firmware (SITL builds) for firmware-in-the-loop runs.

Each firmware runs in its own temporary working directory (its parameters, logs and
eeprom land there), on ports offset by an instance number, and is stopped by its PID.
The binaries are the user's own: nothing here downloads or vendors firmware.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

PARAMS_DIR = Path(__file__).resolve().parent.parent / "firmware_params"
ARDUPILOT_PARAMS = PARAMS_DIR / "ardupilot-flypend.parm"
PX4_PARAMS = PARAMS_DIR / "px4-flypend.params"
# CMAC, Canberra: where ArduPilot's own SITL tests fly
DEFAULT_HOME = "-35.363261,149.165230,584,353"


def ardupilot_json_port(instance: int) -> int:
    """UDP port ArduPilot SITL instance N sends its servo packets to."""
    return 9002 + 10 * instance


@dataclass
class FirmwareProcess:
    """A running firmware; `stop()` ends it by PID and removes its working directory."""

    proc: subprocess.Popen
    workdir: Path
    log_path: Path
    keep_workdir: bool = False
    _log_file: object = field(default=None, repr=False)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_tail(self, n_chars: int = 2000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n_chars:]
        except OSError:
            return ""

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.proc.poll() is None:
            # ArduPilot SITL waiting for physics ignores SIGTERM; the group holds only it
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        if not self.keep_workdir:
            shutil.rmtree(self.workdir, ignore_errors=True)


def start_arducopter(
    binary: str | os.PathLike,
    defaults: list[str | os.PathLike],
    *,
    instance: int,
    gcs_port: int,
    speedup: float = 1.0,
    home: str = DEFAULT_HOME,
    json_host: str = "127.0.0.1",
    extra_args: tuple[str, ...] = (),
) -> FirmwareProcess:
    """ArduCopter SITL with the JSON physics backend (`flypend-sim --hil ardupilot-json`
    must listen on `ardupilot_json_port(instance)`); MAVLink 2 pushed to UDP `gcs_port`."""
    workdir = Path(tempfile.mkdtemp(prefix="flypend-ardupilot-"))
    log_path = workdir / "firmware.log"
    log = log_path.open("w")
    cmd = [
        str(binary),
        "--model",
        f"JSON:{json_host}",
        "-I",
        str(instance),
        "--speedup",
        f"{speedup:g}",
        "-w",
        "--defaults",
        ",".join(str(Path(d).resolve()) for d in defaults),
        "--home",
        home,
        "--serial0",
        f"udpclient:127.0.0.1:{gcs_port}",
        *extra_args,
    ]
    proc = subprocess.Popen(cmd, cwd=workdir, stdout=log, stderr=subprocess.STDOUT)
    return FirmwareProcess(proc, workdir, log_path, _log_file=log)
