"""`flypend-mocap`: look at a Vicon UDP object stream, like tcpdump for the lab set-up.

    flypend-mocap listen [--bind HOST:PORT] [--source IP[:PORT]] [--count N] [--json]
    flypend-mocap emit [--dest HOST:PORT] [--rate HZ] [--count N] [--noise paper|off] ...
    flypend-mocap sitl-truth --mavlink CONN [--dest HOST:PORT] [--rate HZ] [--object NAME]

`emit` without --dest sends to the ground station's default port (127.0.0.1:51001) and
says so on stderr; it also warns when a local listener (a running station) holds the
destination port. A station that already streams from its tracker ignores the emitter
(one sender per flight, `motion_capture.receiver`) and counts its frames as foreign.

`listen` locks onto the first sender it hears (IP and port, `motion_capture.receiver`;
`--source IP[:PORT]` picks one) and counts the others as foreign. It prints each frame's
objects, the measured rate and the receiver's counters, and
a counters summary when it stops (Ctrl-C, or after N frames). With --json, stdout has one
JSON object per frame and line, `{"frame": N, "t_recv": s, "objects": {NAME: {"pos_m":
[x, y, z], "quat_wxyz": [w, x, y, z]}}}` (t_recv on the monotonic clock), and the summary
goes to stderr. `emit` streams a test signal (a vehicle on a slow circle with a leaning
pendulum) so the listener, or a ground station, can be tried without the simulator.
`sitl-truth` streams the pose of a SITL autopilot's simulated vehicle (ArduPilot's
SIM_STATE, PX4 SIH's HIL_STATE_QUATERNION, read from a MAVLink link of the firmware the
station does not use), so the station can fly real firmware without a lab.
"""

from __future__ import annotations

import argparse
import math
import os
import select
import sys
import time
from collections.abc import Sequence
from typing import TextIO

from gcs.core.cli_toolkit import (
    EXIT_INTERRUPTED,
    CliParser,
    UsageError,
    count,
    fraction,
    key_value,
    non_negative,
    positive,
    report_usage,
)
from gcs.mavlink.endpoint import parse_host_port
from motion_capture.emitter import MocapNoise, MocapSampler, MocapStream, ViconEmitter
from motion_capture.libmocap import KNOWN_SYSTEMS, LibMotionCaptureSource, MocapBackendError
from motion_capture.listen_view import RateMeter, counters_line, frame_json, frame_text
from motion_capture.receiver import (
    DEFAULT_BIND,
    MocapSource,
    ViconReceiver,
)
from motion_capture.sample_signal import DEFAULT_DEST, dest_warning, test_signal
from motion_capture.sources import VICON_UDP
from motion_capture.vicon_udp import BLOCK_SIZES, DEFAULT_PORT

PROG = "flypend-mocap"
NOISE_CHOICES = {"off": MocapNoise(0.0, 0.0), "paper": MocapNoise(0.0005, math.radians(0.2))}


def build_parser() -> argparse.ArgumentParser:
    parser = CliParser(prog=PROG, description="Look at (or emit) a Vicon UDP object stream.")
    sub = parser.add_subparsers(
        dest="command", metavar="{listen,emit,sitl-truth}", parser_class=CliParser
    )
    sub.required = True

    listen = sub.add_parser("listen", help="print the frames of a stream and its counters")
    listen.add_argument(
        "--bind", default=DEFAULT_BIND, metavar="HOST:PORT",
        help=f"where to listen (default {DEFAULT_BIND}; IPv6 as [::1]:{DEFAULT_PORT})",
    )  # fmt: skip
    listen.add_argument(
        "--source",
        metavar="IP[:PORT]",
        help="accept datagrams only from this sender (others counted)",
    )
    listen.add_argument(
        "--count", type=count, metavar="N", help="stop after N frames (default: Ctrl-C)"
    )
    listen.add_argument("--json", action="store_true", help="one JSON object per frame and line")
    listen.add_argument(
        "--system", default=VICON_UDP, metavar="NAME",
        help=f"{VICON_UDP} (default: Tracker's UDP stream), or a libmotioncapture system: "
        f"{', '.join(KNOWN_SYSTEMS)} (needs flypend[mocap])",
    )  # fmt: skip
    listen.add_argument(
        "--host", metavar="HOST", help="the mocap server, for --system other than vicon-udp"
    )
    listen.add_argument(
        "--option", action="append", default=[], metavar="KEY=VALUE", type=key_value,
        help="a libmotioncapture option (repeatable), e.g. rigid_bodies=... for mock",
    )  # fmt: skip

    emit = sub.add_parser("emit", help="stream a test signal: a vehicle with its pendulum")
    emit.add_argument(
        "--dest", metavar="HOST:PORT",
        help=f"where to send (default 127.0.0.1:{DEFAULT_PORT}, the ground station's mocap "
        "port: a warning says so; IPv6 as [::1]:PORT)",
    )  # fmt: skip
    emit.add_argument("--bind", metavar="HOST:PORT", help="send from this address")
    emit.add_argument("--rate", type=positive, default=100.0, metavar="HZ", help="default 100")
    emit.add_argument("--count", type=count, metavar="N", help="stop after N frames")
    emit.add_argument(
        "--noise", choices=sorted(NOISE_CHOICES), default="off",
        help="off, or paper (0.5 mm, 0.2 deg per axis)",
    )  # fmt: skip
    emit.add_argument("--latency-ms", type=non_negative, default=0.0, metavar="MS")
    emit.add_argument("--drop", type=fraction, default=0.0, metavar="P", help="frame drop prob.")
    emit.add_argument(
        "--occlusion", type=fraction, default=0.0, metavar="P", help="per-object occlusion prob."
    )
    emit.add_argument("--seed", type=int, default=0)
    emit.add_argument(
        "--block-size", type=int, choices=BLOCK_SIZES, default=256, help="datagram padding"
    )
    emit.add_argument("--vehicle-object", default="quad", metavar="NAME")
    emit.add_argument("--pendulum-object", default="pendulum", metavar="NAME")

    truth = sub.add_parser(
        "sitl-truth", help="stream a SITL autopilot's simulated pose as a Vicon stream"
    )
    truth.add_argument(
        "--mavlink", required=True, metavar="CONN",
        help="pymavlink connection to a spare link of the firmware: ArduPilot "
        "udpin:127.0.0.1:PORT (its --serial1 udpclient:127.0.0.1:PORT), PX4 "
        "udpout:127.0.0.1:18570+instance (its GCS link)",
    )  # fmt: skip
    truth.add_argument(
        "--dest", default=f"127.0.0.1:{DEFAULT_PORT}", metavar="HOST:PORT",
        help=f"where to send (default 127.0.0.1:{DEFAULT_PORT}, the station's default)",
    )  # fmt: skip
    truth.add_argument("--rate", type=positive, default=100.0, metavar="HZ", help="default 100")
    truth.add_argument("--object", default="quad", metavar="NAME", help="default quad")
    truth.add_argument(
        "--duration", type=positive, metavar="S", help="stop after S seconds (default: Ctrl-C)"
    )
    return parser


# --- listen ------------------------------------------------------------------------------


def open_listener(args: argparse.Namespace, err: TextIO) -> MocapSource:
    """The source `listen` reads; tells on stderr where it listens."""
    if args.system == VICON_UDP:
        if args.host is not None or args.option:
            raise UsageError("--host and --option are for --system other than vicon-udp")
        try:
            receiver = ViconReceiver(args.bind, source=args.source)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        except OSError as exc:
            raise UsageError(f"cannot listen on {args.bind}: {exc.strerror or exc}") from None
        host, port = receiver.address[:2]
        where = f"listening on {host}:{port}" + (f", source {args.source}" if args.source else "")
    else:
        if args.source is not None:
            raise UsageError("--source filters the vicon-udp stream only")
        try:
            receiver = LibMotionCaptureSource(args.system, args.host, dict(args.option))
        except MocapBackendError as exc:
            raise UsageError(str(exc)) from None
        where = f"listening to {args.system}" + (f" at {args.host}" if args.host else "")
    print(where, file=err, flush=True)
    return receiver


def listen(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    receiver = open_listener(args, err)
    meter = RateMeter()
    shown = 0
    status = 0
    summary_out = err if args.json else out
    try:
        while args.count is None or shown < args.count:
            readable, _, _ = select.select([receiver], [], [], 0.5)
            if not readable:
                stopped = getattr(receiver, "error", None)
                if stopped:
                    print(f"{PROG}: the {args.system} stream stopped: {stopped}", file=err)
                    status = 1
                    break
                continue
            received = receiver.poll()
            if received is None:
                continue
            rate = meter.add(received.t_recv_s)
            if args.json:
                print(frame_json(received), file=out, flush=True)
            else:
                print(frame_text(received, rate, receiver.counters), file=out, flush=True)
            shown += 1
    except KeyboardInterrupt:
        pass
    finally:
        counters = receiver.counters
        receiver.close()
    print(f"{shown} frames shown; {counters_line(counters)}", file=summary_out, flush=True)
    return status


# --- emit --------------------------------------------------------------------------------


def emit(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    explicit = args.dest is not None
    args.dest = args.dest if explicit else DEFAULT_DEST
    warning = dest_warning(args.dest, explicit)
    if warning is not None:
        print(f"{PROG}: {warning}", file=err, flush=True)
    sampler = MocapSampler(NOISE_CHOICES[args.noise], args.drop, args.occlusion, args.seed)
    stream = MocapStream(sampler, rate_hz=args.rate, latency_s=args.latency_ms / 1000.0)
    try:
        emitter = ViconEmitter(args.dest, stream, block_size=args.block_size, bind=args.bind)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"cannot send to {args.dest}: {exc.strerror or exc}") from None
    print(f"emitting to {args.dest} at {args.rate:g} Hz", file=err, flush=True)
    vehicle, pendulum = args.vehicle_object, args.pendulum_object
    t0 = time.monotonic()
    try:
        while args.count is None or sampler.frames_sampled < args.count or len(stream.queue):
            now = time.monotonic()
            if args.count is None or sampler.frames_sampled < args.count:
                emitter.tick(lambda t=now - t0: test_signal(t, vehicle, pendulum), now)
            else:
                emitter.flush(now)
            nxt = stream.next_event_s()
            if nxt is not None:
                time.sleep(max(0.0, min(nxt - time.monotonic(), 0.1)))
    except KeyboardInterrupt:
        pass
    finally:
        emitter.close()
    print(
        f"{sampler.frames_sampled} frames, {emitter.sent} sent, {sampler.frames_dropped} dropped, "
        f"{sampler.objects_occluded} objects occluded, {emitter.send_errors} send errors",
        file=out, flush=True,
    )  # fmt: skip
    return 0


def sitl_truth(args: argparse.Namespace, err: TextIO) -> int:
    from motion_capture.sitl_truth import SitlTruthMocap, SitlTruthSource

    try:
        host, port = parse_host_port(args.dest)
    except ValueError as exc:
        raise UsageError(f"--dest: {exc}") from None
    try:
        source = SitlTruthSource(args.mavlink)
    except (OSError, ValueError) as exc:
        raise UsageError(f"--mavlink {args.mavlink}: {exc}") from None
    stream = SitlTruthMocap(source, (host, port), object_name=args.object, rate_hz=args.rate)
    print(f"{PROG}: truth of {args.mavlink} -> {host}:{port} as {args.object!r}", file=err)
    stream.start()
    t0 = time.monotonic()
    try:
        while args.duration is None or time.monotonic() - t0 < args.duration:
            time.sleep(0.5)
    finally:
        stream.close()
        print(
            f"{PROG}: {stream.frames_sent} frames sent, {source.truth_messages} truth messages",
            file=err,
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    out, err = sys.stdout, sys.stderr
    try:
        args = build_parser().parse_args(argv)
        if args.command == "listen":
            return listen(args, out, err)
        if args.command == "sitl-truth":
            return sitl_truth(args, err)
        return emit(args, out, err)
    except UsageError as exc:
        return report_usage(PROG, exc, err)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # the reader went away (e.g. piped into head): stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
