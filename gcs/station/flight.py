"""`flypend-gcs`'s flight: open the link, the mocap receiver and telemetry, start the
simulator if asked, and fly the realtime station (`gcs.station.shell.GroundStation`)
around the station core (`gcs.station.core.StationCore`).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from gcs.core.scenarios import Scenario
from gcs.station.config import FlypendConfig
from gcs.station.core import StationError
from gcs.station.flight_end import EXIT_INCOMPLETE_FILES, HEALTH_FILE, FlightResult
from gcs.station.flight_log import RunFiles, new_run_dir
from gcs.station.mission import mission_problem
from gcs.station.shell import GroundStation, StationSettings

__all__ = [
    "EXIT_INCOMPLETE_FILES",
    "HEALTH_FILE",
    "FlightPlan",
    "FlightResult",
    "GroundStation",
    "SimRequest",
    "StationError",
    "StationSettings",
    "fly",
    "open_run",
]


def open_run(runs_dir: str | Path) -> RunFiles:
    return RunFiles(new_run_dir(runs_dir))


@dataclass(frozen=True)
class SimRequest:
    """`--sim`: the bundled simulator's settings (None = its defaults)."""

    latency: str | None = None
    seed: int | None = None
    extra_args: tuple[str, ...] = ()
    # real firmware on flypend-sim's physics: "ardupilot" or "px4" (None: the model)
    firmware: str | None = None
    firmware_build: Any = None


@dataclass
class FlightPlan:
    """Everything one run of `flypend-gcs` needs, from the CLI or from a test."""

    config: FlypendConfig
    mission: Scenario
    run_files: RunFiles
    telemetry_sink: str = "off"
    signing_key: bytes | None = None
    signing_key_text: str | None = None  # passed on to the simulator
    sim: SimRequest | None = None
    handle_signals: bool = False
    echo: TextIO | None = field(default_factory=lambda: sys.stderr)
    # Tests: wrap the mocap source (e.g. to stop it mid-flight), watch the station start.
    wrap_mocap: Callable[[Any], Any] | None = None
    on_start: Callable[[GroundStation, Any], None] | None = None
    max_wall_s: float | None = None


def fly(plan: FlightPlan) -> FlightResult:
    """Open the link, the mocap receiver and telemetry (and start the simulator), fly.

    Raises StationError for what the user must fix (bad link string, port in use, object
    names missing from the stream, bad telemetry sink), SimLaunchError if `--sim` fails.
    """
    import signal

    from gcs.station.link import LinkError, MavLink
    from gcs.station.sim_launcher import (
        SIM_VEHICLE_SYSID,
        private_key_argument,
        sim_command,
        start_sim,
    )
    from gcs.station.telemetry import Telemetry, TelemetryError
    from motion_capture.receiver import ViconReceiver

    config, files, st = plan.config, plan.run_files, plan.config.station
    problem = mission_problem(plan.mission, st.geofence, landed_height_m=st.landed_height_m)
    if problem is not None:
        raise StationError(problem)
    sim = link = receiver = telemetry = firmware = knock_link = None
    try:
        link_conn = "udpin:127.0.0.1:0" if plan.sim is not None else st.link
        if plan.sim is not None and plan.sim.firmware is not None:
            from gcs.station.firmware_sim import FirmwareSim
            from vehicle_sim.sitl import FirmwareNotFoundError

            try:
                firmware = FirmwareSim.launch(
                    plan.sim.firmware, plan.sim.firmware_build, files.folder
                )
            except FirmwareNotFoundError as exc:
                raise StationError(str(exc)) from None
            link_conn = firmware.link_conn
            _say(plan.echo, f"{plan.sim.firmware} firmware started (pid {firmware.firmware.pid})")
        # The simulator it starts is system 1 (so is the firmware --firmware starts):
        # nothing else on the link is taken for it.
        vehicle_sysid = SIM_VEHICLE_SYSID if plan.sim is not None else st.vehicle_sysid
        try:
            link = MavLink(
                link_conn,
                vehicle_sysid=vehicle_sysid,
                signing_key=plan.signing_key,
                tlog_path=files.tlog,
                # Signing timestamps must keep increasing across runs (docs/conventions.md).
                signing_timestamp_path=(
                    Path(st.runs_dir) / "signing_timestamp" if plan.signing_key else None
                ),
            )
        except LinkError as exc:
            raise StationError(str(exc)) from None
        knock_url = firmware.knock_link_conn if firmware is not None else st.knock_link
        if knock_url:
            from gcs.station.knock_link import KnockLink, KnockLinkError

            try:
                knock_link = KnockLink(knock_url)
            except KnockLinkError as exc:
                raise StationError(str(exc)) from None
        bind = "127.0.0.1:0" if plan.sim is not None else st.mocap_bind
        try:
            receiver = ViconReceiver(
                bind,
                None if plan.sim else (st.mocap_source or None),
                objects=(config.mocap.vehicle_object, config.mocap.pendulum_object),
            )
        except (ValueError, OSError) as exc:
            raise StationError(f"cannot receive mocap on {bind}: {exc}") from None
        try:
            telemetry = Telemetry(
                plan.telemetry_sink,
                "flypend-gcs",
                recording_name=f"{plan.mission.name} {config.control.controller}",
                pendulum_length_m=config.control.pendulum_length_m,
            )
        except TelemetryError as exc:
            raise StationError(str(exc)) from None
        if firmware is not None:
            sim = firmware.start_physics(
                mocap_port=receiver.address[1],
                log_path=files.folder / "sim.log",
                latency=plan.sim.latency,
                seed=plan.sim.seed,
                knock_port=knock_link.local_address[1],
                extra=plan.sim.extra_args,
            )
            _say(plan.echo, sim.ready_line)
            from gcs.station.firmware_sim import settle

            settle(receiver, st.mocap_rate_hz)
        elif plan.sim is not None:
            with private_key_argument(plan.signing_key_text) as key_argument:
                cmd = sim_command(
                    mavlink_port=link.local_address[1],
                    mocap_port=receiver.address[1],
                    latency=plan.sim.latency,
                    seed=plan.sim.seed,
                    signing_key=key_argument,
                    extra=plan.sim.extra_args,
                )
                sim = start_sim(cmd, files.folder / "sim.log")
            _say(plan.echo, sim.ready_line)
        host, port = receiver.address[:2]
        _say(plan.echo, f"mocap on {host}:{port}, link {link_conn}")
        _say(plan.echo, f"run folder {files.folder}, telemetry {plan.telemetry_sink}")
        mocap = plan.wrap_mocap(receiver) if plan.wrap_mocap is not None else receiver
        settings = StationSettings(
            config=config,
            mission=plan.mission,
            run_files=files,
            echo=plan.echo,
            max_wall_s=plan.max_wall_s,
            frames_count_sim_time=firmware is not None,
        )
        station = GroundStation(settings, link, mocap, telemetry=telemetry, knock_link=knock_link)
        # the station closes them from here on
        link = receiver = telemetry = knock_link = None
        if plan.on_start is not None:
            plan.on_start(station, sim)
        previous = {}
        if plan.handle_signals:

            def on_signal(signum: int, _frame: object) -> None:
                station.request_stop()

            previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return station.run()
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
    finally:
        for obj in (telemetry, link, receiver, knock_link):
            if obj is not None:
                with contextlib.suppress(Exception):
                    obj.close()
        if firmware is not None:
            status, fw_status = firmware.stop()
            _say(
                plan.echo, f"simulator stopped (exit {status}), firmware stopped (exit {fw_status})"
            )
        elif sim is not None:
            status = sim.stop()
            _say(plan.echo, f"simulator stopped (exit {status})")


def _say(echo: TextIO | None, text: str) -> None:
    if echo is not None:
        print(f"flypend-gcs: {text}", file=echo, flush=True)
