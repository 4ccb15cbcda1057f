"""What `flypend-sim --hil MODE` is told: the firmware interface and the world around it."""

from __future__ import annotations

import math
from dataclasses import dataclass

from gcs.core.knock import Knock
from gcs.core.profiles import NOISE_PAPER, NoiseProfile
from vehicle_sim.hil.motor_model import FRAMES

MODES = ("ardupilot-json", "px4-tcp", "px4-serial")
PX4_TCP_PORT = 4560
PX4_SERIAL_BAUD = 921600


@dataclass(frozen=True)
class HilMode:
    """One parsed `--hil` value."""

    name: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def text(self) -> str:
        if self.name == "ardupilot-json":
            return f"{self.name}:{self.host}:{self.port}"
        if self.name == "px4-tcp":
            return f"{self.name}:{self.port}"
        return f"{self.name}:{self.device}:{self.baud}"


def _port(text: str, what: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise ValueError(f"--hil {what}: port {text!r} is not a number") from None
    if not 0 < port < 65536:
        raise ValueError(f"--hil {what}: port {port} is out of range 1..65535")
    return port


def parse_hil_mode(text: str) -> HilMode:
    """`ardupilot-json[:HOST:PORT]`, `px4-tcp[:PORT]` or `px4-serial:DEVICE[:BAUD]`."""
    name, _, rest = text.partition(":")
    if name not in MODES:
        raise ValueError(f"--hil must be one of {', '.join(MODES)} (got {text!r})")
    if name == "ardupilot-json":
        from vehicle_sim.hil.ardupilot_json import DEFAULT_HOST, DEFAULT_PORT

        if not rest:
            return HilMode(name, host=DEFAULT_HOST, port=DEFAULT_PORT)
        host, sep, port = rest.rpartition(":")
        if not sep or not host:
            raise ValueError(f"--hil ardupilot-json wants HOST:PORT, got {rest!r}")
        return HilMode(name, host=host.strip("[]"), port=_port(port, name))
    if name == "px4-tcp":
        return HilMode(name, host="127.0.0.1", port=_port(rest, name) if rest else PX4_TCP_PORT)
    if not rest:
        raise ValueError("--hil px4-serial needs a device: px4-serial:DEVICE[:BAUD]")
    device, sep, baud_text = rest.rpartition(":")
    if sep and baud_text.isdigit():
        baud = int(baud_text)
    else:
        device, baud = rest, PX4_SERIAL_BAUD
    if not device or baud <= 0:
        raise ValueError(f"--hil px4-serial: bad device or baud in {rest!r}")
    return HilMode(name, device=device, baud=baud)


@dataclass(frozen=True)
class HilOptions:
    mode: HilMode
    frame: str = "plus"
    mocap_out: str | None = "127.0.0.1:51001"
    mocap_latency_s: float = 0.010
    noise: NoiseProfile = NOISE_PAPER
    seed: int = 0
    knocks: tuple[Knock, ...] = ()
    # px4-serial: where the board's other MAVLink traffic is forwarded (knocks taken out);
    # ardupilot-json / px4-tcp: endpoints on which the physics answers knocks only
    mavlink: tuple[str, ...] = ()
    silence_timeout_s: float = 5.0
    # the lockstep runs at most this fraction of real time (below 1: a slow host, on purpose)
    speed: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and 0.05 <= self.speed <= 1.0):
            raise ValueError(
                f"--speed with --hil must be 0.05..1 (the firmware's lockstep at most real "
                f"time), got {self.speed!r}"
            )
        if self.frame not in FRAMES:
            raise ValueError(f"--frame must be one of {', '.join(FRAMES)}, got {self.frame!r}")
        if not (math.isfinite(self.silence_timeout_s) and 0.5 <= self.silence_timeout_s <= 600):
            raise ValueError(f"--hil-timeout-s must be 0.5..600, got {self.silence_timeout_s!r}")
