"""Fuzz campaign: hostile mocap datagrams during a real-time `flypend-gcs --sim` hover flight.

    python -m benchmarks.mocap_fuzz [--datagrams 100000] [--duration 60] [--seed 1] [--json]

The simulator streams its poses to a relay, which forwards them to the station from one
socket: that socket is the sender the station locks onto. The relay and the fuzzer run in
their own process, so that they take nothing from the station's interpreter. From the
same socket the fuzzer sends, spread over the flight and in random order, `--datagrams`
datagrams of these classes, each made from the newest genuine frame:

- `random`: random bytes (0-1500 of them) that do not decode;
- `truncated`: a genuine frame cut inside its items;
- `huge_length`: an item whose declared size runs past the end (up to 65535);
- `wrong_item_size`: an object item declared shorter than its 72 bytes;
- `non_finite`: a coordinate replaced by NaN or an infinity;
- `absurd`: well-formed, with the configured object names and a random frame number, but
  the vehicle at 1e308 mm, 1e6 mm or 1-2 m from where it is (4 in 5), or only the pendulum
  5 m from its pivot (1 in 5);

and from a second socket `second_sender`: the genuine frames again, both objects 5 cm off.
`absurd` frames carry random frame numbers, so the station refuses them for their number
before their contents (`mocap_gate.frame_number_jumps`). To reach the pose checks the
relay also corrupts genuine frames in transit (`corrupted`: about one frame in 12, never
two in a row, at most one per 20 fuzz datagrams), keeping their numbers, with the same
absurd contents.

Each malformed datagram is classified with the decoder before it is sent (the rule it
breaks), so the station's counters in the run's health.json can be compared with what was
sent: `malformed_<kind>` with the classes' kinds, `foreign` with the second sender,
`frame_number_jumps` with `absurd`, `implausible` and `pendulum_implausible` with
`corrupted` (fewer: the receiver hands the station only the newest frame of each poll,
so a frame that arrives with a newer one is counted as `superseded` and never judged).
The flight must stay balanced and exit 0. Prints the table (or with --json one JSON
object); exit 0 when the flight was balanced with exit status 0, else 1. Not part of CI
(tests/test_mocap_fuzz_flight.py runs 20,000 datagrams in one short flight).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import multiprocessing
import random
import select
import socket
import struct
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from motion_capture.vicon_udp import (
    MalformedDatagram,
    ViconFrame,
    ViconObject,
    decode,
    encode,
)

CLASSES = (
    "random",
    "truncated",
    "huge_length",
    "wrong_item_size",
    "non_finite",
    "absurd",
    "second_sender",
)
MALFORMED_CLASSES = CLASSES[:5]
_ITEM = 75  # 3-byte item header + 72-byte object payload
_NON_FINITE = (math.nan, math.inf, -math.inf)
# Genuine frames forwarded before the fuzzing starts: the station has locked onto the relay.
WARM_UP_FRAMES = 100
CORRUPT_PROBABILITY = 0.08


@dataclass
class FuzzTally:
    """What the fuzzer sent, by class, and the decoder's verdict on the malformed ones."""

    sent: Counter = field(default_factory=Counter)
    malformed_kinds: Counter = field(default_factory=Counter)
    forwarded: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "sent": dict(self.sent),
            "malformed_kinds": dict(self.malformed_kinds),
            "forwarded": self.forwarded,
        }


class MocapFuzzer:
    """The relay between the simulator and the station, and the fuzzer that uses it."""

    def __init__(
        self,
        n_datagrams: int,
        spread_s: float,
        *,
        seed: int = 1,
        vehicle_object: str = "quad",
        pendulum_object: str = "pendulum",
    ) -> None:
        self.n_datagrams = n_datagrams
        self.spread_s = spread_s
        self.tally = FuzzTally()
        self._rnd = random.Random(seed)
        self._names = (vehicle_object, pendulum_object)
        self._relay = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._relay.bind(("127.0.0.1", 0))
        self._relay.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._second = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._second.bind(("127.0.0.1", 0))
        self._dest: tuple[str, int] | None = None
        self._latest: bytes | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._corrupt_rnd = random.Random(seed + 1)
        self._corrupted_last = False
        # In-place corruption replaces genuine frames: at most one in ~12, never two in a row.
        self.max_corrupted = n_datagrams // 20

    @property
    def relay_port(self) -> int:
        """Where the simulator must stream (`--mocap-out 127.0.0.1:PORT`)."""
        return self._relay.getsockname()[1]

    @property
    def relay_address(self) -> str:
        host, port = self._relay.getsockname()
        return f"{host}:{port}"

    def attach(self, station: Any, _sim: Any = None) -> None:
        """`FlightPlan.on_start`: forward to the station's mocap port from now on."""
        host, port = station.mocap.address[:2]
        self._dest = ("127.0.0.1" if host in ("0.0.0.0", "") else host, port)

    def start(self) -> MocapFuzzer:
        for target, name in ((self._forward, "mocap-relay"), (self._fuzz, "mocap-fuzz")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._relay.close()
        self._second.close()

    # ----------------------------------------------------------------- threads

    def _forward(self) -> None:
        relay = self._relay
        while not self._stop.is_set():
            ready, _, _ = select.select([relay], [], [], 0.05)
            if not ready:
                continue
            try:
                data, _ = relay.recvfrom(65535)
            except OSError:
                continue
            dest = self._dest
            if dest is None:
                continue
            genuine = data
            corrupt = (
                self.tally.forwarded >= WARM_UP_FRAMES
                and not self._corrupted_last
                and self.tally.sent["corrupted"] < self.max_corrupted
                and self._corrupt_rnd.random() < CORRUPT_PROBABILITY
            )
            if corrupt:
                with contextlib.suppress(MalformedDatagram):
                    frame = decode(data)
                    data = self._absurd(frame, frame.frame_number)
            with self._lock:
                relay.sendto(data, dest)
            self._corrupted_last = data is not genuine
            if self._corrupted_last:
                self.tally.sent["corrupted"] += 1
            self.tally.forwarded += 1
            self._latest = genuine

    def _fuzz(self) -> None:
        while self.tally.forwarded < WARM_UP_FRAMES and not self._stop.is_set():
            time.sleep(0.01)
        t0 = time.monotonic()
        period_s = self.spread_s / max(self.n_datagrams, 1)
        for i in range(self.n_datagrams):
            if self._stop.is_set():
                return
            delay = t0 + i * period_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            genuine, dest = self._latest, self._dest
            if genuine is None or dest is None:
                continue
            kind = self._rnd.choice(CLASSES)
            data = self._make(kind, genuine)
            sock = self._second if kind == "second_sender" else self._relay
            try:
                if sock is self._relay:
                    with self._lock:
                        sock.sendto(data, dest)
                else:
                    sock.sendto(data, dest)
            except OSError:
                continue
            self.tally.sent[kind] += 1
            if kind in MALFORMED_CLASSES:
                self.tally.malformed_kinds[_malformed_kind(data)] += 1

    # ------------------------------------------------------------- datagrams

    def _make(self, kind: str, genuine: bytes) -> bytes:
        rnd = self._rnd
        n_items = genuine[4]
        content_end = 5 + _ITEM * n_items
        if kind == "random":
            while True:
                data = rnd.randbytes(rnd.randrange(0, 1500))
                if _malformed_kind(data) is not None:
                    return data
        if kind == "truncated":
            return genuine[: rnd.randrange(0, content_end)]
        data = bytearray(genuine[:content_end])
        if kind == "huge_length":
            item = 5 + _ITEM * rnd.randrange(n_items)
            remaining = len(data) - (item + 3)
            struct.pack_into("<H", data, item + 1, rnd.randint(remaining + 1, 65535))
            return bytes(data)
        if kind == "wrong_item_size":
            struct.pack_into("<H", data, 6, rnd.randrange(0, 72))
            return bytes(data)
        if kind == "non_finite":
            item = 5 + _ITEM * rnd.randrange(n_items)
            struct.pack_into("<d", data, item + 27 + 8 * rnd.randrange(6), rnd.choice(_NON_FINITE))
            return bytes(data)
        frame = decode(genuine)
        objects = dict(frame.objects)
        if kind == "second_sender":
            for name, obj in objects.items():
                x, y, z = obj.trans_mm
                objects[name] = ViconObject(name, (x + 50.0, y, z), obj.rot_rad)
            return encode(ViconFrame(frame.frame_number, objects))
        return self._absurd(frame, rnd.getrandbits(32))

    def _absurd(self, frame: ViconFrame, number: int) -> bytes:
        """`frame` with the vehicle put somewhere it cannot be, or the pendulum 5 m off."""
        rnd = self._rnd
        vehicle, pendulum = self._names
        objects = dict(frame.objects)
        if pendulum in objects and rnd.random() < 0.2:
            obj = objects[pendulum]
            x, y, z = obj.trans_mm
            objects[pendulum] = ViconObject(pendulum, (x + 5000.0, y, z), obj.rot_rad)
        elif vehicle in objects:
            obj = objects[vehicle]
            x, y, z = obj.trans_mm
            choice = rnd.randrange(3)
            if choice == 0:
                # (uniform(-1e308, 1e308) would overflow to inf: b - a is not finite)
                pos = (rnd.choice((1e308, -1e308)), 1e308 * rnd.uniform(-1.0, 1.0), 1e308)
            elif choice == 1:
                pos = tuple(rnd.uniform(-1e6, 1e6) for _ in range(3))
            else:
                angle = rnd.uniform(0.0, 2.0 * math.pi)
                dist = rnd.uniform(1000.0, 2000.0)
                pos = (x + dist * math.cos(angle), y + dist * math.sin(angle), z)
            objects[vehicle] = ViconObject(vehicle, pos, obj.rot_rad)
        return encode(ViconFrame(number, objects))


class FuzzProcess:
    """A `MocapFuzzer` in its own process: its relay and its datagram generation must not
    share the station's interpreter (and its GIL) when the station flies in this one."""

    def __init__(self, n_datagrams: int, spread_s: float, *, seed: int = 1) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve, args=(child, n_datagrams, spread_s, seed), daemon=True
        )
        self._proc.start()
        if not self._conn.poll(30.0):
            raise RuntimeError("the fuzzer process did not start")
        self.relay_address: str = self._conn.recv()

    def attach(self, station: Any, _sim: Any = None) -> None:
        """`FlightPlan.on_start`: forward to the station's mocap port from now on."""
        host, port = station.mocap.address[:2]
        self._conn.send(("dest", ("127.0.0.1" if host in ("0.0.0.0", "") else host, port)))

    def stop(self) -> dict[str, Any]:
        """Stop relaying and fuzzing; what was sent (`FuzzTally.as_dict`)."""
        self._conn.send(("stop", None))
        tally = self._conn.recv() if self._conn.poll(10.0) else {}
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()
        return tally


def _serve(conn: Any, n_datagrams: int, spread_s: float, seed: int) -> None:
    fuzzer = MocapFuzzer(n_datagrams, spread_s, seed=seed)
    conn.send(fuzzer.relay_address)
    fuzzer.start()
    while True:
        kind, value = conn.recv()
        if kind == "dest":
            fuzzer._dest = value
        else:
            fuzzer.stop()
            conn.send(fuzzer.tally.as_dict())
            return


def _malformed_kind(data: bytes) -> str | None:
    try:
        decode(data)
    except MalformedDatagram as exc:
        return exc.kind
    return None


# --------------------------------------------------------------------- the flight


def run_campaign(
    n_datagrams: int,
    duration_s: float,
    *,
    seed: int = 1,
    runs_dir: Path | None = None,
    max_wall_s: float | None = None,
) -> dict[str, Any]:
    """Fly `hover` for `duration_s` under `n_datagrams` of fuzz; the figures as a dict."""
    from gcs.station.config import load_config, with_overrides
    from gcs.station.flight import FlightPlan, SimRequest, fly, open_run
    from vehicle_sim.params import SimParams

    tmp = None
    if runs_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="mocap-fuzz-")
        runs_dir = Path(tmp.name)
    config = with_overrides(
        load_config(None),
        station={
            "runs_dir": str(runs_dir),
            "rerun": "off",
            "hover_thrust_norm": SimParams().hover_thrust_norm,
        },
    )
    from gcs.station.mission import load_mission

    # The flight lasts the mission plus ~2 s before it and ~4 s after (hover, land).
    fuzzer = FuzzProcess(n_datagrams, duration_s + 4.0, seed=seed)
    plan = FlightPlan(
        config=config,
        mission=load_mission("hover", duration_s),
        run_files=open_run(config.station.runs_dir),
        sim=SimRequest(seed=seed, extra_args=("--mocap-out", fuzzer.relay_address)),
        echo=None,
        on_start=fuzzer.attach,
        max_wall_s=max_wall_s if max_wall_s is not None else duration_s + 90.0,
    )
    t0 = time.monotonic()
    try:
        result = fly(plan)
    finally:
        tally = fuzzer.stop()
    wall_s = time.monotonic() - t0
    folder = plan.run_files.folder
    health = json.loads((folder / "health.json").read_text())
    events = (folder / "events.log").read_text().splitlines()
    timing = json.loads((folder / "timing.json").read_text())
    out = {
        "datagrams_sent": sum(tally.get("sent", {}).values()),
        "fuzz": tally,
        "exit_code": result.exit_code,
        "balanced": bool(result.metrics and result.metrics.get("balanced")),
        "failsafes": list(result.failsafes),
        "metrics": result.metrics,
        "health": health,
        "timing": timing,
        "events_lines": len(events),
        "events_warnings": [line for line in events if " warn " in line][:40],
        "wall_s": wall_s,
        "run_folder": str(folder),
    }
    if tmp is not None:
        tmp.cleanup()
        out["run_folder"] = None
    return out


def _print_table(fig: dict[str, Any]) -> None:
    sent = fig["fuzz"]["sent"]
    kinds = fig["fuzz"]["malformed_kinds"]
    rx = fig["health"]["mocap_receiver"]
    gate = fig["health"]["mocap_gate"]
    print(f"fuzz: {fig['datagrams_sent']} datagrams during a {fig['wall_s']:.0f} s flight")
    print(f"{'class':<16} {'sent':>7}")
    for name in (*CLASSES, "corrupted"):
        print(f"{name:<16} {sent.get(name, 0):>7}")
    print(f"{'station counter':<28} {'counted':>8} {'expected':>9}")
    for kind, n in sorted(kinds.items()):
        print(f"{'malformed_' + kind:<28} {rx.get('malformed_' + kind, 0):>8} {n:>9}")
    print(f"{'foreign':<28} {rx['foreign']:>8} {sent.get('second_sender', 0):>9}")
    print(
        f"{'gate frame_number_jumps':<28} {gate['frame_number_jumps']:>8}"
        f" {sent.get('absurd', 0):>9} (at most)"
    )
    judged = gate["implausible"] + gate["pendulum_implausible"]
    print(f"{'gate implausible+pendulum':<28} {judged:>8} {sent.get('corrupted', 0):>9} (at most)")
    print(f"{'superseded (any frame)':<28} {rx['superseded']:>8}")
    t = fig["timing"]
    print(
        f"loop: {t.get('frames')} frames, compute median {t.get('compute_median_ms', 0):.3f} ms,"
        f" p99 {t.get('compute_p99_ms', 0):.3f} ms, max {t.get('compute_max_ms', 0):.1f} ms"
    )
    m = fig["metrics"] or {}
    print(
        f"exit {fig['exit_code']}, balanced {fig['balanced']}, failsafes "
        f"{'; '.join(fig['failsafes']) or 'none'}, r_rms {m.get('r_rms_mm')} mm,"
        f" x_rms {m.get('x_rms_mm')} mm"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.mocap_fuzz", description=__doc__)
    p.add_argument("--datagrams", type=int, default=100_000)
    p.add_argument("--duration", type=float, default=60.0, help="hover mission seconds")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--keep", metavar="DIR", help="keep the run folder under DIR")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    fig = run_campaign(
        args.datagrams,
        args.duration,
        seed=args.seed,
        runs_dir=Path(args.keep) if args.keep else None,
    )
    if args.json:
        print(json.dumps(fig, indent=2, default=str))
    else:
        _print_table(fig)
    return 0 if fig["exit_code"] == 0 and fig["balanced"] else 1


if __name__ == "__main__":
    sys.exit(main())
