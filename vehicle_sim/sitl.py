"""Real autopilot firmware as a child process: ArduCopter and PX4 SITL builds.

Each firmware runs in a working directory of its own (its parameters, logs and eeprom
live there, never beside the binary, which may be read-only) on loopback ports that are
free when it starts, and is stopped by its PID. Nothing here is flypend's physics: with
`--model +` ArduPilot flies its own multicopter model and with `sihsim` PX4 flies SIH;
with `--model JSON:...` or airframe 10016 they wait for an external simulator
(`flypend-sim --hil`).

Where to find a build is the caller's choice; the tests and `flypend-gcs --firmware` use
the environment variables below.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import socket
import subprocess
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

ENV_ARDUPILOT_SITL = "FLYPEND_ARDUPILOT_SITL"  # the arducopter binary
ENV_ARDUPILOT_DEFAULTS = "FLYPEND_ARDUPILOT_DEFAULTS"  # its defaults file (copter.parm)
ENV_PX4_SITL = "FLYPEND_PX4_SITL"  # a folder holding bin/px4 and etc/

# Canberra's model-flying field, ArduPilot's SITL default home (lat, lon, alt m, heading).
DEFAULT_HOME = (-35.363261, 149.165230, 584.0, 0.0)
STOP_TIMEOUT_S = 5.0


class FirmwareNotFoundError(Exception):
    """The firmware build is not where the caller (or the environment) says."""


def _port_free(port: int, kind: int = socket.SOCK_DGRAM) -> bool:
    """Whether `port` can be bound now: UDP on loopback, TCP on every address."""
    host = "127.0.0.1" if kind == socket.SOCK_DGRAM else "0.0.0.0"
    with socket.socket(socket.AF_INET, kind) as sock:
        try:
            sock.bind((host, port))
        except OSError:
            return False
    return True


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _pick_instance(
    candidates: Iterable[int], udp: Sequence[int], tcp: Sequence[int], step: int
) -> int:
    """The first instance whose fixed ports (base + step * instance) are all free."""
    for n in candidates:
        udp_free = all(_port_free(p + step * n) for p in udp)
        if udp_free and all(_port_free(p + step * n, socket.SOCK_STREAM) for p in tcp):
            return n
    raise OSError("no firmware instance with free ports")


@dataclass
class FirmwareProcess:
    """A running firmware: its PID, working directory and log."""

    name: str
    proc: subprocess.Popen
    workdir: Path
    log_path: Path
    ports: dict[str, int] = field(default_factory=dict)
    kill_only: bool = False  # ArduPilot waiting for JSON physics ignores SIGTERM

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_tail(self, lines: int = 20) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def stop(self) -> int | None:
        """Stop by PID (SIGTERM, then SIGKILL); returns the exit status."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGKILL if self.kill_only else signal.SIGTERM)
            try:
                self.proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    self.proc.kill()
                self.proc.wait(STOP_TIMEOUT_S)
        log = getattr(self.proc, "_flypend_log", None)
        if log is not None:
            log.close()
        return self.proc.returncode

    def __enter__(self) -> FirmwareProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _spawn(
    name: str,
    argv: Sequence[str],
    workdir: Path,
    env: Mapping[str, str] | None,
    ports: dict[str, int],
    kill_only: bool = False,
    unset: Sequence[str] = (),
) -> FirmwareProcess:
    log_path = workdir / f"{name}.log"
    log = open(log_path, "wb")  # noqa: SIM115 (closed in stop())
    child_env = dict(os.environ)
    if env:
        child_env.update(env)
    for name in unset:
        child_env.pop(name, None)
    try:
        proc = subprocess.Popen(
            list(argv),
            cwd=workdir,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env=child_env,
            start_new_session=True,  # a Ctrl-C for the station is not one for the firmware
        )
    except OSError as exc:
        log.close()
        raise FirmwareNotFoundError(f"cannot start {argv[0]}: {exc.strerror or exc}") from None
    proc._flypend_log = log  # type: ignore[attr-defined]
    return FirmwareProcess(name, proc, workdir, log_path, ports, kill_only)


# --- ArduPilot ---------------------------------------------------------------------------

# ArduPilot SITL's fixed ports, + 10 per instance (-I N): serial 0-2 on TCP, the RC input,
# and the JSON physics backend's two UDP ports.
_ARDUPILOT_TCP = (5760, 5762, 5763)
_ARDUPILOT_UDP = (5501, 9002, 9003)


@dataclass(frozen=True)
class ArduPilotBuild:
    binary: Path
    defaults: Path

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> ArduPilotBuild:
        env = os.environ if environ is None else environ
        binary, defaults = env.get(ENV_ARDUPILOT_SITL), env.get(ENV_ARDUPILOT_DEFAULTS)
        if not binary:
            raise FirmwareNotFoundError(f"set {ENV_ARDUPILOT_SITL} to an arducopter SITL binary")
        if not defaults:
            raise FirmwareNotFoundError(
                f"set {ENV_ARDUPILOT_DEFAULTS} to its defaults file (ArduPilot's copter.parm)"
            )
        return cls.at(binary, defaults)

    @classmethod
    def at(cls, binary: str | Path, defaults: str | Path) -> ArduPilotBuild:
        b, d = Path(binary).expanduser().resolve(), Path(defaults).expanduser().resolve()
        if not (b.is_file() and os.access(b, os.X_OK)):
            raise FirmwareNotFoundError(f"{b} is not an executable arducopter SITL binary")
        if not d.is_file():
            raise FirmwareNotFoundError(f"{d}: no such ArduPilot defaults file")
        return cls(b, d)


def start_ardupilot(
    build: ArduPilotBuild,
    workdir: str | Path,
    *,
    serial0: str,
    serial1: str | None = None,
    model: str = "+",
    extra_defaults: Sequence[str | Path] = (),
    home: tuple[float, float, float, float] = DEFAULT_HOME,
    instance: int | None = None,
) -> FirmwareProcess:
    """Start ArduCopter SITL with wiped parameters; SERIALn are pymavlink-style strings.

    `serial0="udpclient:127.0.0.1:PORT"` pushes MAVLink to a listener and boots at once.
    `extra_defaults` are parameter files applied after `build.defaults`.
    """
    workdir = Path(workdir).resolve()  # the firmware runs there: its own paths must not be relative
    workdir.mkdir(parents=True, exist_ok=True)
    if instance is None:
        instance = _pick_instance(
            random.sample(range(10, 200), 190), _ARDUPILOT_UDP, _ARDUPILOT_TCP, 10
        )
    defaults = ",".join(str(Path(p).resolve()) for p in (build.defaults, *extra_defaults))
    argv = [
        str(build.binary),
        "--model",
        model,
        "--speedup",
        "1",
        "--defaults",
        defaults,
        "-w",
        "--home",
        ",".join(f"{v:g}" for v in home),
        "-I",
        str(instance),
        "--serial0",
        serial0,
    ]
    if serial1 is not None:
        argv += ["--serial1", serial1]
    ports = {"instance": instance, "json": 9002 + 10 * instance}
    return _spawn("arducopter", argv, workdir, None, ports, kill_only=model.startswith("JSON"))


# --- PX4 ---------------------------------------------------------------------------------

# PX4 SITL's fixed ports, + 1 per instance (-i N, N = 0..9): MAVLink on UDP (the offboard
# link sends to 14540 + N), the simulator's TCP 4560 + N.
_PX4_UDP = (14540, 14580, 18570, 14280, 13030, 19450, 19410)
_PX4_TCP = (4560,)
PX4_MAX_INSTANCE = 9  # from 10 on, PX4 shares one offboard port between instances


@dataclass(frozen=True)
class PX4Build:
    root: Path  # holds bin/px4 and etc/

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> PX4Build:
        env = os.environ if environ is None else environ
        root = env.get(ENV_PX4_SITL)
        if not root:
            raise FirmwareNotFoundError(f"set {ENV_PX4_SITL} to a PX4 SITL folder (bin/px4, etc/)")
        return cls.at(root)

    @classmethod
    def at(cls, root: str | Path) -> PX4Build:
        r = Path(root).expanduser().resolve()
        px4 = r / "bin" / "px4"
        if not (px4.is_file() and os.access(px4, os.X_OK)) or not (r / "etc").is_dir():
            raise FirmwareNotFoundError(f"{r} is not a PX4 SITL folder (needs bin/px4 and etc/)")
        return cls(r)


def _px4_bin(build: PX4Build, workdir: Path) -> Path:
    """bin/ with px4 and its px4-<module> aliases as symlinks.

    PX4's start-up script runs each module as `px4-<module>`, a symlink to px4 in a build
    tree. Copies of a build (a package, a read-only folder) often turn those symlinks into
    small text files naming their target, so they are made anew here.
    """
    bin_dir = workdir / "bin"
    bin_dir.mkdir(exist_ok=True)
    (bin_dir / "px4").unlink(missing_ok=True)
    (bin_dir / "px4").symlink_to(build.root / "bin" / "px4")
    for src in (build.root / "bin").iterdir():
        if not src.name.startswith("px4-"):
            continue
        dst = bin_dir / src.name
        dst.unlink(missing_ok=True)
        if src.is_symlink() or src.stat().st_size < 64:
            dst.symlink_to("px4")
        else:  # a real script (px4-alias.sh)
            dst.write_bytes(src.read_bytes())
            dst.chmod(0o755)
    return bin_dir / "px4"


def start_px4(
    build: PX4Build,
    workdir: str | Path,
    *,
    autostart: int = 10040,
    simulator: str | None = "sihsim",
    instance: int | None = None,
    env: Mapping[str, str] | None = None,
) -> FirmwareProcess:
    """Start PX4 SITL (`-d`, no shell) with fresh parameters in `workdir`.

    `ports["offboard"]` is the UDP port the offboard link sends to (listen there);
    `ports["simulator_tcp"]` the TCP port simulator_mavlink connects to.
    """
    workdir = Path(workdir).resolve()  # the firmware runs there: its own paths must not be relative
    workdir.mkdir(parents=True, exist_ok=True)
    if instance is None:
        instance = _pick_instance(
            random.sample(range(PX4_MAX_INSTANCE + 1), PX4_MAX_INSTANCE + 1),
            _PX4_UDP,
            _PX4_TCP,
            1,
        )
    if not 0 <= instance <= PX4_MAX_INSTANCE:
        raise ValueError(f"PX4 instance must be 0..{PX4_MAX_INSTANCE}, got {instance}")
    px4 = _px4_bin(build, workdir)
    rootfs = workdir / "rootfs"
    rootfs.mkdir(exist_ok=True)
    child_env = {"PX4_SYS_AUTOSTART": str(autostart)}
    if simulator:
        child_env["PX4_SIMULATOR"] = simulator
    if env:
        child_env.update(env)
    argv = [str(px4), "-i", str(instance), "-d", str(build.root / "etc"), "-w", str(rootfs)]
    ports = {
        "instance": instance,
        "offboard": 14540 + instance,
        "offboard_local": 14580 + instance,
        "gcs_local": 18570 + instance,
        "simulator_tcp": 4560 + instance,
    }
    unset = () if simulator else ("PX4_SIMULATOR",)
    return _spawn("px4", argv, workdir, child_env, ports, unset=unset)


def wait_for_log(fw: FirmwareProcess, text: str, timeout_s: float) -> bool:
    """Poll the firmware's log for `text` (bounded); False on timeout or exit."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if text in fw.log_tail(400):
            return True
        if not fw.alive():
            return False
        time.sleep(0.1)
    return False
