"""`flypend-sim`: the bundled quadrotor-pendulum simulator as a MAVLink vehicle.

    flypend-sim [--mavlink STR]... [--mocap-out HOST:PORT] [--start hover|ground]
                [--autopilot px4|ardupilot] [--latency PROFILE|MS] [--noise-mm X]
                [--seed N] [--knock T:J[:AXIS]]... [--signing-key KEY] [--speed X]
                [--max-catchup-ms MS] [--station-sysid N] [--config FILE]
    flypend-sim --hil ardupilot-json[:HOST:PORT] | px4-tcp[:PORT] | px4-serial:DEVICE[:BAUD]
                [--frame plus|x] [--hil-timeout-s S] [--mocap-out HOST:PORT]
                [--latency ...] [--noise-mm X] [--seed N] [--knock T:J[:AXIS]]...
                [--speed X<=1] [--mavlink STR]... (px4-serial: the board's other traffic;
                otherwise: knocks)

Prints one `flypend-sim ready: ...` line once its sockets are open, runs until SIGINT
or SIGTERM, then prints one `flypend-sim stopped: ...` line of counters and exits 0.
Bad flags or configuration: one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from collections.abc import Sequence
from typing import Any

from gcs.core.cli_toolkit import CliParser, UsageError, report_internal_error, report_usage
from gcs.core.knock import parse_knock
from gcs.core.profiles import parse_latency
from gcs.mavlink.endpoint import LISTENING_KINDS, NET_KINDS
from gcs.mavlink.signing_key import SigningKeyError, key_fingerprint, parse_signing_key
from vehicle_sim.options_file import as_list, picker, read_options_file

PROG = "flypend-sim"
# What the bundled autopilot model needs and real firmware brings itself.
NOT_WITH_HIL = ("autopilot", "signing_key", "max_catchup_ms", "station_sysid")


def build_parser() -> argparse.ArgumentParser:
    p = CliParser(
        prog=PROG,
        description="Quadrotor with an inverted pendulum that speaks MAVLink like a PX4 "
        "(or ArduPilot) vehicle and streams Vicon-format poses of itself.",
    )
    p.add_argument(
        "--mavlink",
        action="append",
        metavar="STR",
        help="pymavlink connection string, repeatable (default udpout:127.0.0.1:14540 and "
        "udpout:127.0.0.1:14550); 'off' for none",
    )
    p.add_argument(
        "--mocap-out",
        metavar="HOST:PORT",
        help="Vicon stream destination (default 127.0.0.1:51001); 'off' for none",
    )
    p.add_argument("--start", choices=("hover", "ground"), help="start state (default hover)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), help="semantics (default px4)")
    p.add_argument(
        "--latency",
        metavar="PROFILE|MS",
        help="paper (default: 10 ms mocap + 30 ms link), ideal, or total ms",
    )
    p.add_argument(
        "--noise-mm",
        type=float,
        metavar="X",
        help="mocap position noise sigma in mm (default 0.5; rotation noise "
        "scales with it, 0.2 deg at 0.5 mm)",
    )
    p.add_argument("--seed", type=int, metavar="N", help="noise seed (default 0)")
    p.add_argument(
        "--knock",
        action="append",
        metavar="T:J[:AXIS]",
        help="knock the pendulum with J N*s along x|y|z (default x) T s after "
        "balancing can start; repeatable",
    )
    p.add_argument(
        "--signing-key", metavar="KEY", help="MAVLink 2 signing key: 64 hex digits or @FILE"
    )
    p.add_argument("--speed", type=float, metavar="X", help="simulated/wall time (default 1)")
    p.add_argument(
        "--max-catchup-ms",
        type=float,
        metavar="MS",
        help="after a host pause, run at most this much missed physics and slip the rest: "
        "the simulated world stops while its process is paused (default 1000)",
    )
    p.add_argument(
        "--station-sysid",
        type=int,
        metavar="N",
        help="take commands, parameters and set-points only from MAVLink system N, its "
        "station (default: from any system)",
    )
    p.add_argument(
        "--hil",
        metavar="MODE",
        help="firmware in the loop: ardupilot-json[:HOST:PORT] (ArduPilot SITL's JSON "
        "backend, default 127.0.0.1:9002), px4-tcp[:PORT] (PX4 SITL, default 4560) or "
        "px4-serial:DEVICE[:BAUD] (a PX4 board in HITL); the firmware flies the physics",
    )
    p.add_argument(
        "--frame",
        choices=("plus", "x"),
        help="--hil: the firmware's quad frame (ArduPilot FRAME_TYPE 0 = plus, 1 = x; "
        "default plus for ardupilot-json, x for PX4)",
    )
    p.add_argument(
        "--hil-timeout-s",
        type=float,
        metavar="S",
        help="--hil: stop when the firmware has been silent this long (default 5)",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        help="TOML file with the same keys "
        "(mavlink, mocap_out, start, autopilot, latency, noise_mm, seed, knock, "
        "signing_key, speed, max_catchup_ms, station_sysid); flags override it",
    )
    return p


def _check_mavlink_url(url: str) -> None:
    """A network endpoint's port must be one a socket can use (pymavlink would fail later,
    after the ready line, on the first send)."""
    scheme, sep, rest = url.strip().partition(":")
    if not sep or scheme.lower() not in NET_KINDS:
        return  # a serial device or a pymavlink form checked when it is opened
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise UsageError(f"--mavlink {url!r}: expected {scheme}:HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise UsageError(f"--mavlink {url!r}: port {port_text!r} is not a number") from None
    lowest = 0 if scheme.lower() in LISTENING_KINDS else 1
    if not lowest <= port <= 65535:
        raise UsageError(f"--mavlink {url!r}: port {port} is not in {lowest}..65535")


def _stream_options(args: argparse.Namespace, cfg: dict[str, Any], pick, default_mocap_out):
    """What the bundled model and --hil share: the mocap destination, latency and knocks."""
    mocap_out = pick("mocap_out", str, default_mocap_out)
    if mocap_out == "off":
        mocap_out = None
    elif mocap_out is not None:
        from gcs.mavlink.endpoint import parse_host_port

        try:
            parse_host_port(mocap_out)
        except ValueError as exc:
            raise UsageError(f"--mocap-out: {exc}") from None
    latency_value = args.latency if args.latency is not None else cfg.get("latency", "paper")
    if isinstance(latency_value, bool) or not isinstance(latency_value, str | int | float):
        raise UsageError("config key 'latency' must be a profile name or milliseconds")
    try:
        latency = parse_latency(str(latency_value))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    knock_texts = args.knock or (as_list(cfg["knock"], "knock") if "knock" in cfg else [])
    try:
        knocks = tuple(parse_knock(k) for k in knock_texts)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return mocap_out, latency, knocks


def options_from_args(argv: Sequence[str] | None):
    """Parse flags (and `--config`) into `SimOptions`; UsageError for anything bad."""
    from vehicle_sim.sim_options import DEFAULT_MAVLINK, DEFAULT_MOCAP_OUT, SimOptions

    args = build_parser().parse_args(argv)
    cfg = read_options_file(args.config) if args.config else {}
    if args.hil is not None or "hil" in cfg:
        return _hil_options(args, cfg)
    for name in ("frame", "hil_timeout_s"):
        if getattr(args, name) is not None or name in cfg:
            raise UsageError(f"--{name.replace('_', '-')} needs --hil")

    pick = picker(args, cfg)

    mavlink = args.mavlink or (
        as_list(cfg["mavlink"], "mavlink") if "mavlink" in cfg else list(DEFAULT_MAVLINK)
    )
    if "off" in mavlink:
        if len(mavlink) > 1:
            raise UsageError("--mavlink off cannot be combined with endpoints")
        mavlink = []
    for url in mavlink:
        if not url.strip():
            raise UsageError("--mavlink needs a connection string such as udpout:HOST:PORT")
        _check_mavlink_url(url)
    mocap_out, latency, knocks = _stream_options(args, cfg, pick, DEFAULT_MOCAP_OUT)
    key_text = pick("signing_key", str, None)
    try:
        key = parse_signing_key(key_text) if key_text is not None else None
    except SigningKeyError as exc:
        raise UsageError(str(exc)) from None
    noise_mm = pick("noise_mm", float, 0.5)
    speed = pick("speed", float, 1.0)
    max_catchup_ms = pick("max_catchup_ms", float, 1000.0)
    seed = pick("seed", int, 0)
    station_sysid = pick("station_sysid", int, None)
    for name, value in (
        ("--noise-mm", noise_mm),
        ("--speed", speed),
        ("--max-catchup-ms", max_catchup_ms),
    ):
        if not math.isfinite(value):
            raise UsageError(f"{name} must be a finite number")
    try:
        return SimOptions(
            mavlink=tuple(mavlink),
            mocap_out=mocap_out,
            start=pick("start", str, "hover"),
            autopilot=pick("autopilot", str, "px4"),
            latency=latency,
            noise_mm=noise_mm,
            seed=seed,
            knocks=knocks,
            signing_key=key,
            speed=speed,
            max_catchup_ms=max_catchup_ms,
            station_sysid=station_sysid,
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _hil_options(args: argparse.Namespace, cfg: dict[str, Any]):
    from vehicle_sim.hil.options import HilOptions, parse_hil_mode
    from vehicle_sim.sim_options import DEFAULT_MOCAP_OUT, PAPER_NOISE, PAPER_NOISE_MM

    for name in NOT_WITH_HIL:
        if getattr(args, name) is not None or name in cfg:
            flag = "--" + name.replace("_", "-")
            raise UsageError(f"{flag} is for the bundled autopilot model, not for --hil")
    start = args.start if args.start is not None else cfg.get("start", "ground")
    if start != "ground":
        raise UsageError("--hil starts on the ground (the firmware arms and takes off)")

    pick = picker(args, cfg)

    try:
        mode = parse_hil_mode(pick("hil", str, ""))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    mavlink = args.mavlink or (as_list(cfg["mavlink"], "mavlink") if "mavlink" in cfg else [])
    if mavlink == ["off"]:
        mavlink = []
    for url in mavlink:
        _check_mavlink_url(url)
    mocap_out, latency, knocks = _stream_options(args, cfg, pick, DEFAULT_MOCAP_OUT)
    noise_mm = pick("noise_mm", float, PAPER_NOISE_MM)
    if not (math.isfinite(noise_mm) and 0.0 <= noise_mm <= 100.0):
        raise UsageError(f"--noise-mm must be 0..100, got {noise_mm!r}")
    scale = noise_mm / PAPER_NOISE_MM
    from gcs.core.profiles import NoiseProfile

    default_frame = "plus" if mode.name == "ardupilot-json" else "x"
    try:
        return HilOptions(
            mode=mode,
            frame=pick("frame", str, default_frame),
            mocap_out=mocap_out,
            mocap_latency_s=latency.mocap_s,
            noise=NoiseProfile(PAPER_NOISE.pos_sigma_m * scale, PAPER_NOISE.rot_sigma_rad * scale),
            seed=pick("seed", int, 0),
            knocks=knocks,
            mavlink=tuple(mavlink),
            silence_timeout_s=pick("hil_timeout_s", float, 5.0),
            speed=pick("speed", float, 1.0),
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def startup_line(options) -> str:
    lat = options.latency
    mocap = "off" if options.mocap_out is None else options.mocap_out
    signing = (
        "off" if options.signing_key is None else f"on(key {key_fingerprint(options.signing_key)})"
    )
    knocks = ",".join(f"{k.t_s:g}:{k.impulse_Ns:g}:{k.axis_name}" for k in options.knocks) or "none"
    station = "any" if options.station_sysid is None else options.station_sysid
    return (
        f"{PROG} ready: autopilot={options.autopilot} sysid=1 compid=1 "
        f"mavlink={','.join(options.mavlink) or 'off'} mocap={mocap} "
        f"start={options.start} latency={lat.name}(mocap {lat.mocap_s * 1e3:g} ms, "
        f"link {lat.link_s * 1e3:g} ms) noise_mm={options.noise_mm:g} seed={options.seed} "
        f"knocks={knocks} signing={signing} speed={options.speed:g} "
        f"max_catchup_ms={options.max_catchup_ms:g} station_sysid={station} pid={os.getpid()}"
    )


def main(argv: Sequence[str] | None = None) -> int:
    try:
        options = options_from_args(argv)
    except UsageError as exc:
        return report_usage(PROG, exc)

    from vehicle_sim.hil.options import HilOptions

    if isinstance(options, HilOptions):
        from vehicle_sim.hil.runner import run_hil

        return run_hil(options, PROG)

    from vehicle_sim.realtime import RealtimeSimulator

    stop = {"signal": None}

    def on_signal(signum: int, _frame: object) -> None:
        stop["signal"] = signum

    # Installed first: a Ctrl-C while the physics kernels load must not print a traceback.
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        sim = RealtimeSimulator(options)
    except Exception as exc:  # bad connection strings, ports in use, unresolvable hosts
        for s, handler in previous.items():
            signal.signal(s, handler)
        return report_usage(PROG, f"cannot open endpoints: {exc}")
    try:
        print(startup_line(options), flush=True)
        sim.run(lambda: stop["signal"] is not None)
    except Exception as exc:
        return report_internal_error(PROG, exc)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        summary = sim.summary()
        sim.close()
        print(f"{PROG} stopped: {summary}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
