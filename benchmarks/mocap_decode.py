"""Vicon stream benchmark: decode throughput and emitter-to-receiver latency on loopback.

    python -m benchmarks.mocap_decode [--json] [--frames N] [--rate HZ] [--realtime]

- decode: two-object datagrams (256-byte blocks, as Tracker pads them) decoded per
  second, alone and with the conversion to metres and quaternions that a consumer reads;
  and through the receiver's `StreamTracker` (filter, decode, frame-number accounting).
  Target >= 100,000 per second, three orders of magnitude above the 100 Hz stream.
- latency: a separate process runs a `ViconEmitter` at --rate; this process waits in
  select() on a `ViconReceiver` like the ground station does. Reported: from just before
  the emitter encodes and sends to the frame in hand after `poll()` ("frame in hand"), and
  to the receiver's monotonic stamp ("stamp"). Target p99 < 1 ms. Both processes read the
  same CLOCK_MONOTONIC. On a loaded machine the tail is the scheduler's wake-up delay;
  --realtime runs both ends under SCHED_FIFO (as a lab station could, e.g. `chrt -f 10`)
  to show that. The 1-minute load average is reported with the figures.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import select
import statistics
import sys
import time

import numpy as np

from gcs.core import frames
from motion_capture.emitter import MocapStream, ViconEmitter
from motion_capture.receiver import StreamTracker, ViconReceiver
from motion_capture.vicon_udp import ViconFrame, decode, encode, object_from_pose

STREAM_RATE_HZ = 100.0
TARGET_DECODE_PER_S = 100_000
TARGET_P99_MS = 1.0


def two_object_datagram() -> bytes:
    q_b = frames.euler_to_quat(0.05, -0.03, 0.4)
    q_p = frames.euler_to_quat(0.02, 0.03, 0.0)
    objects = {
        "quad": object_from_pose("quad", (0.12, -0.34, 0.8), q_b),
        "pendulum": object_from_pose("pendulum", (0.14, -0.355, 1.26), q_p),
    }
    return encode(ViconFrame(123456, objects), 256)


def rate_per_s(fn, n: int, repeats: int = 5) -> float:
    """Best of `repeats` runs of n calls (the least disturbed by the shared machine)."""
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(n)
        best = max(best, n / (time.perf_counter() - t0))
    return best


def bench_decode(n: int) -> dict:
    data = two_object_datagram()

    def plain(k: int) -> None:
        for _ in range(k):
            decode(data)

    def with_si(k: int) -> None:
        for _ in range(k):
            for obj in decode(data).objects.values():
                obj.pos_m  # noqa: B018 - the conversion is what is measured
                obj.quat_wxyz  # noqa: B018

    tracker = StreamTracker(source="127.0.0.1")

    def through_tracker(k: int) -> None:
        accept = tracker.accept
        for i in range(k):
            accept(data, "127.0.0.1", float(i))

    return {
        "decode_per_s": rate_per_s(plain, n),
        "decode_si_per_s": rate_per_s(with_si, n // 2),
        "tracker_per_s": rate_per_s(through_tracker, n),
        "datagram_bytes": len(data),
    }


def set_fifo(enabled: bool) -> bool:
    """SCHED_FIFO (priority 10) for this process, or back to normal; False if refused."""
    try:
        if enabled:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        else:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        return False
    return True


def _sender(port: int, n_frames: int, rate_hz: float, start_at: float, realtime: bool, out) -> None:
    """Child process: stream n_frames at rate_hz; report when each was handed to the socket."""
    if realtime:
        set_fifo(True)
    poses = {
        "quad": (np.array([0.1, 0.2, 0.8]), frames.euler_to_quat(0.05, 0.0, 0.3)),
        "pendulum": (np.array([0.12, 0.185, 1.26]), frames.euler_to_quat(0.0, 0.05, 0.0)),
    }
    stream = MocapStream(rate_hz=rate_hz)
    t_send = {}
    with ViconEmitter(f"127.0.0.1:{port}", stream) as tx:
        while time.monotonic() < start_at:
            time.sleep(0.001)
        while stream.sampler.frames_sampled < n_frames:
            now = time.monotonic()
            if stream.due(now):
                frame = stream.capture(now, poses)
                for f in stream.release(now):
                    t_send[f.frame_number] = time.monotonic()
                    tx.send_frame(f)
                del frame
            nxt = stream.next_capture_s()
            time.sleep(max(0.0, nxt - time.monotonic()))
    out.send(t_send)
    out.close()


def bench_latency(n_frames: int, rate_hz: float, realtime: bool = False) -> dict:
    ctx = mp.get_context("spawn")
    load_1min = os.getloadavg()[0]
    fifo = set_fifo(True) if realtime else False
    try:
        result = _time_frames(ctx, n_frames, rate_hz, fifo)
    finally:
        if fifo:
            set_fifo(False)
    result["scheduling"] = "fifo" if fifo else ("normal (fifo refused)" if realtime else "normal")
    result["load_avg_1min"] = load_1min
    return result


def _time_frames(ctx, n_frames: int, rate_hz: float, realtime: bool) -> dict:
    with ViconReceiver("127.0.0.1:0") as rx:
        parent_end, child_end = ctx.Pipe(duplex=False)
        start_at = time.monotonic() + 1.0  # after the child's imports
        child = ctx.Process(
            target=_sender,
            args=(rx.address[1], n_frames, rate_hz, start_at, realtime, child_end),
        )
        child.start()
        t_recv, t_hand = {}, {}
        deadline = start_at + n_frames / rate_hz + 10.0
        # a frame superseded by a newer one before poll() drains is counted, not timed
        while rx.counters.received < n_frames and time.monotonic() < deadline:
            readable, _, _ = select.select([rx], [], [], 0.5)
            if not readable:
                if not child.is_alive():
                    break
                continue
            got = rx.poll()
            if got is not None:
                t_hand[got.frame.frame_number] = time.monotonic()
                t_recv[got.frame.frame_number] = got.t_recv_s
        t_send = parent_end.recv() if parent_end.poll(10.0) else {}
        child.join(timeout=10.0)
        counters = rx.counters.as_dict()
    common = sorted(set(t_send) & set(t_hand))
    hand_ms = np.array([(t_hand[k] - t_send[k]) * 1e3 for k in common])
    stamp_ms = np.array([(t_recv[k] - t_send[k]) * 1e3 for k in common])

    def summary(values: np.ndarray) -> dict:
        if len(values) == 0:
            return {"median": None, "p99": None, "max": None}
        return {
            "median": float(statistics.median(values)),
            "p99": float(np.percentile(values, 99)),
            "max": float(values.max()),
        }

    return {
        "frames_sent": len(t_send),
        "frames_timed": len(common),
        "rate_hz": rate_hz,
        "latency_ms": summary(hand_ms),
        "stamp_latency_ms": summary(stamp_ms),
        "receiver_counters": counters,
    }


def run(n_decode: int, n_frames: int, rate_hz: float, realtime: bool = False) -> dict:
    result = bench_decode(n_decode)
    result["stream_rate_hz"] = STREAM_RATE_HZ
    result["decode_ratio_to_stream"] = result["decode_per_s"] / STREAM_RATE_HZ
    result.update(bench_latency(n_frames, rate_hz, realtime))
    p99 = result["latency_ms"]["p99"]
    result["targets"] = {"decode_per_s": TARGET_DECODE_PER_S, "latency_p99_ms": TARGET_P99_MS}
    result["meets_targets"] = {
        "decode_per_s": result["decode_per_s"] >= TARGET_DECODE_PER_S,
        "latency_p99_ms": p99 is not None and p99 < TARGET_P99_MS,
    }
    return result


def print_table(r: dict) -> None:
    lat, stamp = r["latency_ms"], r["stamp_latency_ms"]

    def ms(v):
        return "-" if v is None else f"{v:.3f}"

    rows = [
        ("decode, 2 objects (/s)", f"{r['decode_per_s']:,.0f}", f">= {TARGET_DECODE_PER_S:,}"),
        ("  ratio to the 100 Hz stream", f"{r['decode_ratio_to_stream']:,.0f}x", ">= 1,000x"),
        ("decode + metres/quaternion (/s)", f"{r['decode_si_per_s']:,.0f}", ""),
        ("receiver tracker (/s)", f"{r['tracker_per_s']:,.0f}", ""),
        (f"latency, frame in hand, median (ms) @ {r['rate_hz']:g} Hz", ms(lat["median"]), ""),
        ("latency, frame in hand, p99 (ms)", ms(lat["p99"]), f"< {TARGET_P99_MS:g}"),
        ("latency, frame in hand, max (ms)", ms(lat["max"]), ""),
        ("latency, receive stamp, median / p99 (ms)",
         f"{ms(stamp['median'])} / {ms(stamp['p99'])}", ""),
        ("frames timed / sent (untimed: superseded before a poll)",
         f"{r['frames_timed']} / {r['frames_sent']}", ""),
        ("scheduling; 1-min load average", f"{r['scheduling']}; {r['load_avg_1min']:.2f}", ""),
    ]  # fmt: skip
    width = max(len(a) for a, _, _ in rows)
    print(f"{'measure':<{width}}  {'value':>16}  target")
    for name, value, target in rows:
        print(f"{name:<{width}}  {value:>16}  {target}")
    met = r["meets_targets"]
    print(f"targets met: decode {'yes' if met['decode_per_s'] else 'NO'}, "
          f"latency p99 {'yes' if met['latency_p99_ms'] else 'NO'}")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.mocap_decode")
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object")
    parser.add_argument("--decodes", type=int, default=200_000, help="datagrams per decode run")
    parser.add_argument("--frames", type=int, default=2000, help="frames timed for latency")
    parser.add_argument("--rate", type=float, default=200.0, help="emitter rate for latency (Hz)")
    parser.add_argument(
        "--realtime", action="store_true", help="time latency under SCHED_FIFO (needs privilege)"
    )
    args = parser.parse_args(argv)
    if args.decodes < 1 or args.frames < 1 or not args.rate > 0:
        parser.error("--decodes, --frames and --rate must be positive")
    result = run(args.decodes, args.frames, args.rate, args.realtime)
    if args.json:
        print(json.dumps(result))
    else:
        print_table(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
