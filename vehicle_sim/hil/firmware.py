"""The project's parameter files for real firmware on the HIL physics, and starting that
firmware in its firmware-in-the-loop configuration (through `vehicle_sim.sitl`).

- ArduCopter: `--model JSON:127.0.0.1` plus `ardupilot-flypend.parm` after its own SITL
  defaults; it sends servo packets to UDP 9002 + 10 x instance.
- PX4: airframe 10016 (none_iris) with no PX4_SIMULATOR, so that it runs
  `simulator_mavlink` and connects to TCP 4560 + instance; `px4-flypend.params` goes in
  as PX4_PARAM_<NAME> environment variables, which PX4's start-up applies after the
  airframe's defaults.
"""

from __future__ import annotations

import os
from pathlib import Path

from vehicle_sim import sitl

PARAMS_DIR = Path(__file__).resolve().parent.parent / "firmware_params"
ARDUPILOT_PARAMS = PARAMS_DIR / "ardupilot-flypend.parm"
PX4_PARAMS = PARAMS_DIR / "px4-flypend.params"
PX4_HIL_AIRFRAME = 10016


def px4_param_env(params_file: str | os.PathLike = PX4_PARAMS) -> dict[str, str]:
    """`NAME VALUE` lines -> {PX4_PARAM_NAME: VALUE}."""
    env = {}
    for raw in Path(params_file).read_text().splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2:
            raise ValueError(f"{params_file}: expected 'NAME VALUE', got {raw!r}")
        env[f"PX4_PARAM_{parts[0]}"] = parts[1]
    return env


def start_ardupilot_json(
    build: sitl.ArduPilotBuild,
    workdir: str | os.PathLike,
    *,
    gcs_port: int,
    instance: int | None = None,
    extra_defaults: tuple[str | os.PathLike, ...] = (),
) -> sitl.FirmwareProcess:
    """ArduCopter SITL on JSON physics; `ports["json"]` is where flypend-sim must listen
    (SITL resends an unanswered frame every second, so binding it afterwards is fine).
    `extra_defaults` are applied after the project's file."""
    return sitl.start_ardupilot(
        build,
        workdir,
        serial0=f"udpclient:127.0.0.1:{gcs_port}",
        model="JSON:127.0.0.1",
        extra_defaults=[ARDUPILOT_PARAMS, *extra_defaults],
        instance=instance,
    )


def start_px4_mavlink_sim(
    build: sitl.PX4Build,
    workdir: str | os.PathLike,
    *,
    instance: int | None = None,
    params_file: str | os.PathLike | None = PX4_PARAMS,
) -> sitl.FirmwareProcess:
    """PX4 SITL with `simulator_mavlink`, system id 1 whatever the instance;
    `ports["simulator_tcp"]` is where flypend-sim must listen (PX4 retries until it is)."""
    env = {"PX4_PARAM_MAV_SYS_ID": "1"}
    if params_file is not None:
        env.update(px4_param_env(params_file))
    return sitl.start_px4(
        build, workdir, autostart=PX4_HIL_AIRFRAME, simulator=None, instance=instance, env=env
    )
