"""MAVLink fuzz campaign: malformed and hostile datagrams at the station during a flight.

    python -m benchmarks.mavlink_fuzz [--flights 3] [--count 100000] [--duration 60]
                                      [--rate HZ] [--classes A,B] [--seed N] [--keep DIR]
                                      [--json]

Each flight is `flypend-gcs --sim` (in this process, as the CLI runs it) flying the
`hover` mission for `--duration` seconds, with the pendulum. Before the simulator starts,
`PRE_HEARTBEATS` heartbeats of another autopilot (system 42) reach the station's link
port: they come first, so they would have been taken for the vehicle. Once balancing has
begun, a separate process sends `--count` datagrams to the same port from its own
address, evenly over the mission, in six classes (`CLASSES`):

- `random`: 1-300 random bytes;
- `truncated`: a valid frame cut short;
- `bit_flipped`: a valid frame with 1-3 bits flipped;
- `fragment`: two bytes, 0xFD and one more (what made the station deaf);
- `foreign_heartbeat`: a valid heartbeat of the autopilot of system 42;
- `forged_vehicle`: valid frames carrying the vehicle's own ids (1/1): a disarmed
  heartbeat, "on ground", an accepted ACK, a wild attitude.

Printed per flight (and with `--json` as one JSON object): the exit status, `balanced`
and the pendulum's RMS, the datagrams sent per class, and the link's counters
(`gcs.mavlink.link_records.LinkCounters`). Exit 0 when every flight exited 0 balanced.

`tests/test_mavlink_fuzz_flight.py` runs one 20,000-datagram flight in CI; this is the
longer version (not part of CI).

    python -m benchmarks.mavlink_fuzz sim-burst [--tries 4] [--count 5000] [--json]

The simulator's side: `flypend-sim` linked to a socket of this process; `--count`
datagrams of the campaign's malformed classes sent from that socket as fast as it goes
(the only address the simulator's connected link accepts), then a COMMAND_LONG
(REQUEST_MESSAGE), resent every 0.5 s as a station does, until its COMMAND_ACK. Printed:
the burst's length and the time from its end to the answer, per try.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink2

CLASSES = (
    "random",
    "truncated",
    "bit_flipped",
    "fragment",
    "foreign_heartbeat",
    "forged_vehicle",
)
FOREIGN_SYSID = 42
VEHICLE_SYSID = 1
PRE_HEARTBEATS = 50
# The fuzz starts this long after the station's clock starts (balancing begins ~2.1 s in).
START_DELAY_S = 3.0
SEND_BATCH_S = 0.005


def _pack(msg: Any, sysid: int, compid: int = 1, seq: int = 0) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq & 0xFF
    return bytes(msg.pack(mav))


def foreign_heartbeat(seq: int = 0) -> bytes:
    msg = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR,
        mavlink2.MAV_AUTOPILOT_PX4,
        mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED,
        6 << 16,
        mavlink2.MAV_STATE_ACTIVE,
        3,
    )
    return _pack(msg, FOREIGN_SYSID, seq=seq)


def _forged_vehicle_frames() -> list[bytes]:
    return [
        _pack(
            mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_QUADROTOR,
                mavlink2.MAV_AUTOPILOT_PX4,
                mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                3 << 16,
                mavlink2.MAV_STATE_STANDBY,
                3,
            ),
            VEHICLE_SYSID,
        ),
        _pack(mavlink2.MAVLink_extended_sys_state_message(0, 1), VEHICLE_SYSID),
        _pack(
            mavlink2.MAVLink_command_ack_message(
                mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_RESULT_ACCEPTED, 0, 0, 255, 190
            ),
            VEHICLE_SYSID,
        ),
        _pack(mavlink2.MAVLink_attitude_message(0, 1.2, -1.2, 3.0, 9.0, 9.0, 9.0), VEHICLE_SYSID),
    ]


def _valid_frames() -> list[bytes]:
    return [
        foreign_heartbeat(),
        *_forged_vehicle_frames(),
        _pack(mavlink2.MAVLink_local_position_ned_message(0, 0.1, 0.2, -0.8, 0, 0, 0), 1),
        _pack(mavlink2.MAVLink_statustext_message(4, b"fuzz"), 1),
    ]


def campaign(
    count: int, seed: int, classes: tuple[str, ...] = CLASSES
) -> Iterator[tuple[str, bytes]]:
    """`count` (class, datagram) pairs, the classes in turn."""
    rng = random.Random(seed)
    valid = _valid_frames()
    forged = _forged_vehicle_frames()
    for i in range(count):
        kind = classes[i % len(classes)]
        if kind == "random":
            data = rng.randbytes(rng.randint(1, 300))
        elif kind == "truncated":
            frame = rng.choice(valid)
            data = frame[: rng.randint(1, len(frame) - 1)]
        elif kind == "bit_flipped":
            frame = bytearray(rng.choice(valid))
            for _ in range(rng.randint(1, 3)):
                frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            data = bytes(frame)
        elif kind == "fragment":
            data = bytes((0xFD, rng.randrange(256)))
        elif kind == "foreign_heartbeat":
            data = foreign_heartbeat(seq=i)
        else:
            data = forged[i % len(forged)]
        yield kind, data


def send(
    port: int,
    count: int,
    rate_hz: float,
    seed: int,
    delay_s: float,
    classes: tuple[str, ...] = CLASSES,
) -> dict[str, int]:
    """Send the campaign to 127.0.0.1:port at rate_hz after delay_s; datagrams per class."""
    sent: Counter[str] = Counter()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        time.sleep(delay_s)
        t0 = time.monotonic()
        for i, (kind, data) in enumerate(campaign(count, seed, classes)):
            due = t0 + i / rate_hz
            lag = due - time.monotonic()
            if lag > SEND_BATCH_S:
                time.sleep(lag)
            try:
                sock.sendto(data, ("127.0.0.1", port))
            except OSError:
                sent["send_errors"] += 1
                continue
            sent[kind] += 1
    return dict(sent)


# --- a flight under fire ----------------------------------------------------------------------


@dataclass
class FuzzFlight:
    """What one fuzzed flight gave."""

    exit_code: int
    balanced: bool
    mission_completed: bool
    failsafes: list[str]
    metrics: dict[str, Any] | None
    link: dict[str, int]
    sent: dict[str, int]
    pre_heartbeats: int
    events: list[str]
    timing: dict[str, Any] = field(default_factory=dict)  # the loop's (timing.json)
    sim_sockets: list[tuple[str, int]] = field(default_factory=list)  # the child's laddrs
    run_folder: Path | None = None


def _sim_sockets(pid: int) -> list[tuple[str, int]]:
    import psutil

    conns = psutil.Process(pid).net_connections(kind="inet")
    return [(c.laddr.ip, c.laddr.port) for c in conns]


@contextlib.contextmanager
def _heartbeats_before_the_vehicle(n: int) -> Iterator[list[int]]:
    """Make `fly` send n foreign heartbeats to the link port just before the simulator."""
    from gcs.station import sim_launcher

    original = sim_launcher.start_sim
    sent = [0]

    def start_after_foreign_heartbeats(cmd, log_path):
        url = cmd[cmd.index("--mavlink") + 1]
        port = int(url.rsplit(":", 1)[1])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", 0))
            for i in range(n):
                sock.sendto(foreign_heartbeat(seq=i), ("127.0.0.1", port))
                sent[0] += 1
        return original(cmd, log_path)

    sim_launcher.start_sim = start_after_foreign_heartbeats
    try:
        yield sent
    finally:
        sim_launcher.start_sim = original


def fly_fuzzed(
    runs_dir: Path,
    *,
    count: int,
    duration_s: float,
    seed: int = 0,
    rate_hz: float | None = None,
    classes: tuple[str, ...] = CLASSES,
    echo: Callable[[str], None] | None = None,
) -> FuzzFlight:
    """One `--sim` hover flight with the campaign sent by a separate process."""
    from gcs.station.config import FlypendConfig, with_overrides
    from gcs.station.flight import FlightPlan, SimRequest, StationError, fly, open_run
    from gcs.station.flight_log import read_events
    from gcs.station.mission import load_mission
    from vehicle_sim.params import SimParams

    # Spread over the mission (it starts ~2.1 s in) and end a second before it does.
    rate = rate_hz or count / max(1.0, duration_s + 2.1 - START_DELAY_S - 1.0)
    config = with_overrides(
        FlypendConfig(),
        station={
            "runs_dir": str(runs_dir),
            "rerun": "off",
            "hover_thrust_norm": SimParams().hover_thrust_norm,
        },
    )
    sender: dict[str, Any] = {}
    sim_sockets: list[tuple[str, int]] = []

    def on_start(station: Any, sim: Any) -> None:
        port = station.link.local_address[1]
        sim_sockets.extend(_sim_sockets(sim.proc.pid))
        sender["proc"] = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "benchmarks.mavlink_fuzz",
                "send",
                "--port",
                str(port),
                "--count",
                str(count),
                "--rate",
                f"{rate:.3f}",
                "--seed",
                str(seed),
                "--delay",
                f"{START_DELAY_S:g}",
                "--classes",
                ",".join(classes),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )

    plan = FlightPlan(
        config=config,
        mission=load_mission("hover", duration_s),
        run_files=open_run(runs_dir),
        sim=SimRequest(seed=seed),
        echo=None,
        on_start=on_start,
        max_wall_s=duration_s + 60.0,
    )
    error = None
    result = None
    try:
        with _heartbeats_before_the_vehicle(PRE_HEARTBEATS) as pre:
            result = fly(plan)
    except StationError as exc:  # e.g. a loaded host's mocap rate refused at start-up
        error = str(exc)
    proc = sender.get("proc")
    sent: dict[str, int] = {}
    if proc is not None:
        if result is None:
            proc.kill()
        out, _ = proc.communicate(timeout=60.0)
        sent = json.loads(out) if proc.returncode == 0 and out.strip() else {}
    events = (
        [text for _, _, _, text in read_events(plan.run_files.events)]
        if plan.run_files.events.exists()
        else []
    )
    metrics = result.metrics if result is not None else None
    flight = FuzzFlight(
        exit_code=result.exit_code if result is not None else 2,
        balanced=bool(metrics and metrics.get("balanced")),
        mission_completed=result is not None and result.mission_completed,
        failsafes=list(result.failsafes) if result is not None else [f"station error: {error}"],
        metrics=metrics,
        link=dict(result.timing.get("link", {})) if result is not None else {},
        sent=sent,
        pre_heartbeats=pre[0],
        events=events,
        timing={
            k: v for k, v in (result.timing.items() if result else ()) if not isinstance(v, dict)
        },
        sim_sockets=sim_sockets,
        run_folder=plan.run_files.folder,
    )
    if echo is not None:
        echo(summary_line(flight))
    return flight


def summary_line(f: FuzzFlight) -> str:
    c = f.link
    r_rms = (f.metrics or {}).get("r_rms_mm")
    if not c:
        return f"exit {f.exit_code}: {'; '.join(f.failsafes)}"
    return (
        f"exit {f.exit_code} balanced={f.balanced} r_rms_mm={r_rms} sent={sum(f.sent.values())}"
        f" other_senders={c.get('other_senders')} parsed="
        f"{c.get('other_senders', 0) - c.get('other_senders_dropped', 0)}"
        f" bad_data={c.get('bad_data')} truncated={c.get('truncated')}"
        f" foreign={c.get('foreign')} other_vehicle_heartbeats={c.get('other_vehicle_heartbeats')}"
        f" wrong_address={c.get('wrong_address')}"
        f" compute_p99_ms={f.timing.get('compute_p99_ms', float('nan')):.3f}"
    )


SIM_BURST_CLASSES = ("random", "truncated", "bit_flipped", "fragment")
MAV_CMD_REQUEST_MESSAGE = 512
RESEND_S = 0.5


def sim_burst(count: int, seed: int, timeout_s: float = 30.0) -> dict[str, Any]:
    """One try: a burst at a fresh flypend-sim, then how long until it answers a command."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as station:
        station.bind(("127.0.0.1", 0))
        port = station.getsockname()[1]
        cmd = [sys.executable, "-m", "vehicle_sim.cli", "--mavlink", f"udpout:127.0.0.1:{port}"]
        cmd += ["--mocap-out", "off"]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            line = proc.stdout.readline()
            if "ready" not in line:
                raise RuntimeError(f"flypend-sim did not start: {line.strip()}")
            station.settimeout(10.0)
            _, sim_address = station.recvfrom(4096)
            mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
            t0 = time.monotonic()
            for _, data in campaign(count, seed, SIM_BURST_CLASSES):
                station.sendto(data, sim_address)
            t_end = time.monotonic()
            command = bytes(
                mavlink2.MAVLink_command_long_message(
                    1, 1, MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0
                ).pack(mav)
            )
            parser = mavlink2.MAVLink(None)
            parser.robust_parsing = True
            sends, next_send = 0, t_end
            station.settimeout(0.02)
            while time.monotonic() - t_end < timeout_s:
                if time.monotonic() >= next_send:
                    station.sendto(command, sim_address)
                    sends += 1
                    next_send += RESEND_S
                try:
                    data, _ = station.recvfrom(65535)
                except TimeoutError:
                    continue
                for msg in parser.parse_buffer(data) or []:
                    if msg.get_type() == "COMMAND_ACK" and msg.command == MAV_CMD_REQUEST_MESSAGE:
                        return {
                            "burst_s": t_end - t0,
                            "answer_s": time.monotonic() - t_end,
                            "sends": sends,
                        }
            return {"burst_s": t_end - t0, "answer_s": None, "sends": sends}
        finally:
            proc.terminate()
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _classes(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in CLASSES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"classes are {', '.join(CLASSES)}; got {text!r}")
    return names


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["sim-burst"]:
        p = argparse.ArgumentParser(prog="python -m benchmarks.mavlink_fuzz sim-burst")
        p.add_argument("--tries", type=int, default=4)
        p.add_argument("--count", type=int, default=5000)
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--json", action="store_true")
        a = p.parse_args(argv[1:])
        tries = [sim_burst(a.count, a.seed + i) for i in range(a.tries)]
        if a.json:
            print(json.dumps({"count": a.count, "tries": tries}, indent=2))
        else:
            for i, t in enumerate(tries):
                answer = "never" if t["answer_s"] is None else f"{t['answer_s']:.3f} s"
                print(
                    f"try {i}: {a.count} datagrams in {t['burst_s']:.3f} s; command answered"
                    f" {answer} after the burst ({t['sends']} sent)"
                )
        return 0 if all(t["answer_s"] is not None for t in tries) else 1
    if argv[:1] == ["send"]:
        p = argparse.ArgumentParser(prog="python -m benchmarks.mavlink_fuzz send")
        p.add_argument("--port", type=int, required=True)
        p.add_argument("--count", type=int, required=True)
        p.add_argument("--rate", type=float, required=True)
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--delay", type=float, default=0.0)
        p.add_argument("--classes", type=_classes, default=CLASSES)
        a = p.parse_args(argv[1:])
        print(json.dumps(send(a.port, a.count, a.rate, a.seed, a.delay, a.classes)))
        return 0
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.mavlink_fuzz", description=__doc__.split("\n")[0]
    )
    p.add_argument("--flights", type=int, default=3)
    p.add_argument("--count", type=int, default=100_000, help="datagrams per flight")
    p.add_argument("--duration", type=float, default=60.0, help="hover seconds per flight")
    p.add_argument("--rate", type=float, default=None, help="datagrams/s (default: spread)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--classes", type=_classes, default=CLASSES, help=f"comma list of {', '.join(CLASSES)}"
    )
    p.add_argument("--keep", metavar="DIR", help="keep the run folders here")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    flights = []
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(a.keep) if a.keep else Path(tmp)
        for i in range(a.flights):
            flight = fly_fuzzed(
                runs,
                count=a.count,
                duration_s=a.duration,
                seed=a.seed + i,
                rate_hz=a.rate,
                classes=a.classes,
                echo=None if a.json else (lambda line, i=i: print(f"flight {i}: {line}")),
            )
            flights.append(flight)
    ok = all(f.exit_code == 0 and f.balanced for f in flights)
    if a.json:
        print(
            json.dumps(
                {
                    "flights": [
                        {
                            "exit_code": f.exit_code,
                            "balanced": f.balanced,
                            "failsafes": f.failsafes,
                            "r_rms_mm": (f.metrics or {}).get("r_rms_mm"),
                            "s_rms_mm": (f.metrics or {}).get("s_rms_mm"),
                            "compute_median_ms": f.timing.get("compute_median_ms"),
                            "compute_p99_ms": f.timing.get("compute_p99_ms"),
                            "sent": f.sent,
                            "pre_heartbeats": f.pre_heartbeats,
                            "link": f.link,
                        }
                        for f in flights
                    ],
                    "all_balanced": ok,
                },
                indent=2,
            )
        )
    else:
        print(f"{sum(f.balanced and f.exit_code == 0 for f in flights)}/{len(flights)} balanced")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
