"""`flypend-gcs`: the ground station.

    flypend-gcs [--link STR] [--vehicle-sysid N] [--mocap HOST:PORT] [--mocap-source IP[:PORT]]
                [--vehicle-object NAME] [--pendulum-object NAME] [--controller adrc|lqr]
                [--mission NAME|FILE] [--config FILE] [--rerun MODE] [--signing-key KEY]
                [--duration S] [--no-pendulum] [--sim [--latency PROFILE] [--seed N]
                [--firmware ardupilot|px4 [--firmware-path PATH]]]

Exit status: 0 the mission was flown and landed (with the pendulum balanced), 1 a
failsafe, a fall or an abort, 2 bad usage, 3 flown and landed but some run files could
not be written whole (a full disk: the summary lists them), 130 interrupted (Ctrl-C:
lands first).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gcs.core.cli_toolkit import (
    EXIT_INTERRUPTED,
    CliParser,
    UsageError,
    report_internal_error,
    report_usage,
)

PROG = "flypend-gcs"


def build_parser() -> argparse.ArgumentParser:
    p = CliParser(
        prog=PROG,
        description="Balance an inverted pendulum on a quadrotor: motion capture in, "
        "cascade ADRC (or LQR), SET_ATTITUDE_TARGET out over MAVLink, live Rerun telemetry.",
    )
    p.add_argument(
        "--link",
        metavar="STR",
        help="pymavlink connection string: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
        "tcpin:HOST:PORT or a serial device DEV[:BAUD] (default udpin:0.0.0.0:14540)",
    )
    p.add_argument(
        "--mocap",
        metavar="HOST:PORT",
        help="where to receive the Vicon UDP stream (default 0.0.0.0:51001)",
    )
    p.add_argument(
        "--mocap-source",
        metavar="IP[:PORT]",
        help="accept mocap datagrams only from this sender (default: the first sender of the "
        "vehicle or pendulum object, locked onto for the flight; others are counted)",
    )
    p.add_argument(
        "--vehicle-sysid",
        type=int,
        metavar="N",
        help="the vehicle's MAVLink system id (1-255): no other system is taken for it "
        "(default: the first autopilot heard)",
    )
    p.add_argument(
        "--knock-link",
        metavar="STR",
        help="pymavlink connection string the mission's knocks are sent on instead of the "
        "vehicle link: the physics' end when firmware is the vehicle (flypend-sim --hil "
        "--mavlink)",
    )
    p.add_argument(
        "--vehicle-object", metavar="NAME", help="mocap object of the vehicle (default quad)"
    )
    p.add_argument(
        "--pendulum-object", metavar="NAME", help="mocap object of the pendulum (default pendulum)"
    )
    p.add_argument("--controller", choices=("adrc", "lqr"), help="control law (default adrc)")
    p.add_argument(
        "--mission",
        metavar="NAME|FILE",
        help="hover, step, knock, paper, circle, circle-fast or a TOML mission file "
        "(default hover; paper with --sim)",
    )
    p.add_argument(
        "--config", metavar="FILE", help="TOML configuration ([control], [mocap], [station])"
    )
    p.add_argument(
        "--rerun",
        metavar="MODE",
        help="telemetry: spawn, connect[=URL], serve[=[HOST:]PORT], save[=PATH] or off "
        "(default: spawn the viewer when a display is there, else save runs/<time>/flight.rrd)",
    )
    p.add_argument(
        "--signing-key", metavar="KEY", help="MAVLink 2 signing key: 64 hex digits or @FILE"
    )
    p.add_argument("--duration", type=float, metavar="S", help="fly the mission for S seconds only")
    p.add_argument(
        "--no-pendulum",
        action="store_true",
        help="position control without the pendulum (only the vehicle object is needed)",
    )
    p.add_argument(
        "--sim",
        action="store_true",
        help="start the bundled simulator (flypend-sim) on free loopback ports and fly it",
    )
    p.add_argument("--latency", metavar="PROFILE", help="with --sim: paper (default), ideal or ms")
    p.add_argument("--seed", type=int, metavar="N", help="with --sim: the simulator's noise seed")
    p.add_argument(
        "--firmware",
        choices=("ardupilot", "px4"),
        help="with --sim: fly real firmware (SITL) on flypend-sim's physics instead of its "
        "autopilot model (found through FLYPEND_ARDUPILOT_SITL and FLYPEND_ARDUPILOT_DEFAULTS, "
        "or FLYPEND_PX4_SITL)",
    )
    p.add_argument(
        "--firmware-path",
        metavar="PATH",
        help="with --firmware: the arducopter SITL binary, or PX4's SITL folder (bin/px4, etc/)",
    )
    return p


def _has_display() -> bool:
    if sys.platform == "darwin" or os.name == "nt":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def resolve_rerun(mode: str, rrd_path: str) -> str:
    """The telemetry sink for `--rerun MODE` (`auto`: spawn with a display, else save)."""
    mode = mode.strip()
    if mode == "auto":
        return "spawn" if _has_display() else f"save={rrd_path}"
    if mode == "save":
        return f"save={rrd_path}"
    return mode


def _load(args: argparse.Namespace) -> tuple[Any, Any, bytes | None]:
    from gcs.station.config import ConfigError, load_config, with_overrides
    from gcs.station.mission import load_mission

    if not args.sim and (args.latency is not None or args.seed is not None):
        raise UsageError("--latency and --seed only apply with --sim")
    if not args.sim and (args.firmware is not None or args.firmware_path is not None):
        raise UsageError("--firmware and --firmware-path only apply with --sim")
    if args.firmware_path is not None and args.firmware is None:
        raise UsageError("--firmware-path needs --firmware ardupilot|px4")
    if args.firmware is not None and args.signing_key is not None:
        raise UsageError("--signing-key is not supported with --firmware (set it on the firmware)")
    if args.sim and (
        args.link is not None
        or args.mocap is not None
        or args.mocap_source
        or args.knock_link is not None
    ):
        raise UsageError(
            "--sim picks its own loopback link, knock link and mocap ports;"
            " drop --link/--mocap/--knock-link"
        )
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be a positive number of seconds, got {args.duration!r}")
    try:
        config = load_config(args.config)
        station: dict[str, Any] = {}
        if args.link is not None:
            station["link"] = args.link
        if args.mocap is not None:
            station["mocap_bind"] = args.mocap
        if args.mocap_source is not None:
            station["mocap_source"] = args.mocap_source
        if args.vehicle_sysid is not None:
            station["vehicle_sysid"] = args.vehicle_sysid
        if args.knock_link is not None:
            station["knock_link"] = args.knock_link
        if args.rerun is not None:
            station["rerun"] = args.rerun
        mocap: dict[str, Any] = {}
        if args.vehicle_object is not None:
            mocap["vehicle_object"] = args.vehicle_object
        if args.pendulum_object is not None:
            mocap["pendulum_object"] = args.pendulum_object
        control: dict[str, Any] = {}
        if args.controller is not None:
            control["controller"] = args.controller
        if args.no_pendulum:
            control["no_pendulum"] = True
        config = with_overrides(config, station=station, mocap=mocap, control=control)
        from gcs.station.sim_launcher import SIM_VEHICLE_SYSID

        if args.sim and config.station.vehicle_sysid not in (None, SIM_VEHICLE_SYSID):
            raise UsageError(
                f"--sim flies system {SIM_VEHICLE_SYSID}; vehicle_sysid is"
                f" {config.station.vehicle_sysid}"
            )
        mission = load_mission(args.mission or ("paper" if args.sim else "hover"), args.duration)
    except (ConfigError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    from gcs.station.mission import mission_problem

    problem = mission_problem(
        mission, config.station.geofence, landed_height_m=config.station.landed_height_m
    )
    if problem is not None:
        raise UsageError(problem)
    key = None
    if args.signing_key is not None:
        from gcs.mavlink.signing_key import parse_signing_key

        try:
            key = parse_signing_key(args.signing_key)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    if args.latency is not None:
        from gcs.core.profiles import parse_latency

        try:
            parse_latency(args.latency)
        except ValueError as exc:
            raise UsageError(f"--latency: {exc}") from None
    return config, mission, key


def _sim_request(args: argparse.Namespace) -> Any:
    from gcs.station.flight import SimRequest

    if args.firmware is None:
        return SimRequest(latency=args.latency, seed=args.seed)
    from gcs.station.firmware_sim import FirmwareMissingError, find_build

    try:
        build = find_build(args.firmware, args.firmware_path)
    except FirmwareMissingError as exc:
        raise UsageError(str(exc)) from None
    return SimRequest(
        latency=args.latency, seed=args.seed, firmware=args.firmware, firmware_build=build
    )


def run(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    config, mission, key = _load(args)

    from gcs.station.flight import FlightPlan, StationError, fly, open_run
    from gcs.station.sim_launcher import SimLaunchError

    try:
        run_files = open_run(config.station.runs_dir)
    except OSError as exc:
        where = config.station.runs_dir
        raise UsageError(f"cannot create the run folder under {where}: {exc}") from None
    plan = FlightPlan(
        config=config,
        mission=mission,
        run_files=run_files,
        telemetry_sink=resolve_rerun(config.station.rerun, str(run_files.rrd)),
        signing_key=key,
        signing_key_text=args.signing_key,
        sim=_sim_request(args) if args.sim else None,
        handle_signals=True,
    )
    try:
        result = fly(plan)
    except StationError as exc:
        _remove_if_empty(run_files.folder)
        raise UsageError(str(exc)) from None
    except SimLaunchError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 1
    _print_summary(result, mission, run_files)
    if plan.telemetry_sink.startswith("save="):
        rrd = Path(plan.telemetry_sink.removeprefix("save="))
        if rrd.name in result.incomplete_files:
            print(f"recording: {rrd} is incomplete ({result.incomplete_files[rrd.name]})")
        else:
            print(f"recording: rerun {rrd}")
    return result.exit_code


def _remove_if_empty(folder: Path) -> None:
    """A flight that never started (bad link, port in use) leaves no empty run folder."""
    with contextlib.suppress(OSError):
        folder.rmdir()


def _print_summary(result: Any, mission: Any, run_files: Any) -> None:
    if result.vehicle_armed:
        print(f"{PROG}: WARNING: THE VEHICLE IS STILL ARMED; disarm it by hand", file=sys.stderr)
    reasons = "; ".join(result.failsafes) if result.failsafes else "none"
    print(f"{PROG}: finished in {result.phase} (failsafes: {reasons}); exit {result.exit_code}")
    print(f"run folder: {run_files.folder}")
    if result.metrics is not None:
        print(f"metrics of mission {mission.name!r} (from what the station measured):")
        for key, value in result.metrics.items():
            print(f"  {key:<18} {_fmt(value)}")
    else:
        print(f"no metrics: mission {mission.name!r} did not start")
    from gcs.station.run_health import describe

    for group in ("mocap_receiver", "mocap_gate", "link"):
        counters = result.health.get(group)
        if counters:
            print(f"{group.replace('_', ' ')}: {describe(counters)}")
    sender = result.health.get("mocap_sender")
    foreign = result.health.get("mocap_foreign_senders")
    if sender or foreign:
        others = f"; ignored: {', '.join(foreign)}" if foreign else ""
        print(f"mocap sender: {sender or 'none'}{others}")
    if result.incomplete_files:
        print("INCOMPLETE run files (the flight went on; these are cut short or missing):")
        for name, why in result.incomplete_files.items():
            print(f"  {name:<18} {why}")
    t = result.timing
    if t.get("frames"):
        print(
            f"loop: {t['frames']} frames, {t['setpoints']} set-points; compute median "
            f"{t['compute_median_ms']:.3f} ms, p99 {t['compute_p99_ms']:.3f} ms; frame age median "
            f"{t.get('frame_age_median_ms', math.nan):.3f} ms"
        )


def _fmt(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return run(argv)
    except UsageError as exc:
        return report_usage(PROG, exc)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        return report_internal_error(PROG, exc)


if __name__ == "__main__":
    sys.exit(main())
