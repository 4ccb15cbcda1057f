"""Soak: real-time flight through the ground station and the simulator over impaired links.

    python -m benchmarks.soak [--minutes 30] [--drop 0.01] [--jitter-ms 5] [--controller adrc]
                              [--sample-s 5] [--window-s 60] [--keep DIR] [--json]

`flypend-sim` and `flypend-gcs` run as separate processes on loopback with a
`benchmarks.netem` relay on each link (the MAVLink link both ways, the Vicon stream):
1 % of the datagrams dropped and a uniform 0-5 ms jitter by default, on top of the
simulator's own `paper` latency. The station flies the `hover` mission for `--minutes`.
Printed (and with `--json` as one JSON object):

- balanced throughout: the station finished its mission without failsafes and, from the
  start of balancing to the end of the mission, its measured pendulum tilt
  asin(|(r, s)|/L) stayed under 45°, the vehicle inside the geofence of
  docs/conventions.md (|x|, |y| <= 3 m, 0.1 <= z <= 3 m) and no gap between frames
  exceeded 1 s (the station's exit status and its own `balanced` metric are printed
  beside it);
- memory: RSS of both processes sampled every `--sample-s`, first and last sample after the
  mission started, and the least-squares slope (MB/min);
- loop timing per `--window-s` window of the mission: per-frame compute time (datagram in ->
  command written) and frame age at write (`frames.npz` of the station's run folder),
  median and p99, with the windows' spread;
- the relays' counters (datagrams received, dropped, forwarded per direction).

Not part of CI: it takes `--minutes` of wall time. Exit 0 when balanced throughout, else 1.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.netem import Impairment, UdpRelay
from gcs.core.geofence import LOWEST_FLIGHT_Z_M, Geofence

PENDULUM_LENGTH_M = 0.39
FALL_TILT_RAD = math.radians(45.0)
MAX_FRAME_GAP_S = 1.0
SIM_READY = "flypend-sim ready:"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float | None:
    """Resident set size of a process (MB), None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        return None
    return None


def slope_per_min(t_s: np.ndarray, values: np.ndarray) -> float | None:
    if len(t_s) < 3 or np.ptp(t_s) <= 0.0:
        return None
    return float(np.polyfit(t_s / 60.0, values, 1)[0])


@dataclass
class MemoryTrace:
    t_s: list[float] = field(default_factory=list)
    sim_mb: list[float] = field(default_factory=list)
    gcs_mb: list[float] = field(default_factory=list)

    def summary(self, from_s: float) -> dict[str, Any]:
        t = np.array(self.t_s)
        keep = t >= from_s
        out: dict[str, Any] = {"samples": int(np.count_nonzero(keep)), "from_s": from_s}
        for name, values in (("sim", self.sim_mb), ("gcs", self.gcs_mb)):
            v = np.array(values)[keep]
            if v.size == 0:
                continue
            out[name] = {
                "start_mb": float(v[0]),
                "end_mb": float(v[-1]),
                "max_mb": float(v.max()),
                "slope_mb_per_min": slope_per_min(t[keep], v),
            }
        return out


def mission_window(events_path: Path) -> tuple[float | None, float | None]:
    """Station times (s) at which the mission phase began and ended (events.log)."""
    start = end = None
    if not events_path.exists():
        return start, end
    for line in events_path.read_text(encoding="utf-8").splitlines():
        parts = line.split(None, 3)
        if len(parts) < 4:
            continue
        text = parts[3]
        if "-> mission:" in text and start is None:
            start = float(parts[0])
        if "mission ->" in text and end is None:
            end = float(parts[0])
    return start, end


def timing_windows(
    frames: dict[str, np.ndarray], t0: float, t1: float, window_s: float
) -> list[dict]:
    t = frames["t_s"]
    out = []
    edges = np.arange(t0, t1 + 1e-9, window_s)
    if len(edges) < 2 or edges[-1] < t1 - 0.5 * window_s:
        edges = np.append(edges, t1)
    for a, b in itertools.pairwise(edges):
        sel = (t >= a) & (t < b)
        if not np.any(sel):
            continue
        compute = 1e3 * frames["compute_s"][sel]
        sent = sel & (frames["sent"] > 0.5)
        age = 1e3 * frames["frame_age_s"][sent]
        rs = np.hypot(frames["r_m"][sel], frames["s_m"][sel])
        out.append(
            {
                "t0_s": float(a),
                "t1_s": float(b),
                "frames": int(np.count_nonzero(sel)),
                "setpoints": int(np.count_nonzero(sent)),
                "compute_p50_ms": float(np.median(compute)),
                "compute_p99_ms": float(np.percentile(compute, 99)),
                "frame_age_p50_ms": float(np.median(age)) if age.size else None,
                "frame_age_p99_ms": float(np.percentile(age, 99)) if age.size else None,
                "pendulum_max_mm": float(1e3 * np.nanmax(rs)),
            }
        )
    return out


def balanced_check(frames: dict[str, np.ndarray], t0: float, t1: float) -> dict[str, Any]:
    t = frames["t_s"]
    sel = (t >= t0) & (t <= t1)
    rs = np.hypot(frames["r_m"][sel], frames["s_m"][sel])
    finite = rs[np.isfinite(rs)]
    tilt = np.arcsin(np.clip(finite / PENDULUM_LENGTH_M, 0.0, 1.0)) if finite.size else finite
    gaps = np.diff(t[sel]) if np.count_nonzero(sel) > 1 else np.array([0.0])
    fence = Geofence()
    x, y, z = frames["x_m"][sel], frames["y_m"][sel], frames["z_m"][sel]
    inside = fence.contains_rows(np.column_stack((x, y, z)), z_min_m=LOWEST_FLIGHT_Z_M)
    outside_t = t[sel][~inside]
    return {
        "min_z_m": float(np.min(z)) if z.size else None,
        "max_horizontal_m": float(np.max(np.hypot(x, y))) if x.size else None,
        "outside_geofence_s": [float(v) for v in outside_t[:20]],
        "geofence_ok": bool(inside.all()),
        "max_pendulum_tilt_deg": float(np.degrees(tilt.max())) if tilt.size else None,
        "max_frame_gap_s": float(gaps.max()),
        "tilt_ok": bool(tilt.size and tilt.max() < FALL_TILT_RAD),
        "gaps_ok": bool(gaps.max() <= MAX_FRAME_GAP_S),
    }


def run_soak(args: argparse.Namespace) -> dict[str, Any]:
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="flypend-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    runs_dir = work / "runs"
    config_path = work / "station.toml"
    station = f'[station]\nruns_dir = "{runs_dir}"\n'
    if args.heartbeat_timeout_s is not None:
        station += f"heartbeat_timeout_s = {args.heartbeat_timeout_s!r}\n"
    config_path.write_text(station, encoding="utf-8")
    imp = Impairment(args.drop, args.jitter_ms / 1e3)
    gcs_mav, gcs_mocap = _free_udp_port(), _free_udp_port()
    mav_relay = UdpRelay(("127.0.0.1", gcs_mav), imp, seed=args.seed).start()
    mocap_relay = UdpRelay(("127.0.0.1", gcs_mocap), imp, seed=args.seed + 1).start()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    duration_s = 60.0 * args.minutes
    sim_log = open(work / "sim.log", "w", encoding="utf-8")  # noqa: SIM115
    sim = subprocess.Popen(
        [
            sys.executable, "-m", "vehicle_sim.cli",
            "--mavlink", f"udpout:127.0.0.1:{mav_relay.port}",
            "--mocap-out", f"127.0.0.1:{mocap_relay.port}",
            "--start", "hover", "--latency", "paper", "--seed", str(args.seed),
        ],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        text=True, env=env, start_new_session=True,
    )  # fmt: skip
    gcs = None
    memory = MemoryTrace()
    t_start = time.monotonic()
    try:
        deadline = time.monotonic() + 30.0
        assert sim.stdout is not None
        while time.monotonic() < deadline:
            line = sim.stdout.readline()
            if not line:
                raise RuntimeError("flypend-sim exited before it was ready (see sim.log)")
            sim_log.write(line)
            if line.startswith(SIM_READY):
                break
        else:
            raise RuntimeError("flypend-sim did not report ready within 30 s")
        # keep draining the simulator's output so that it never blocks on a full pipe
        os.set_blocking(sim.stdout.fileno(), False)
        gcs_out = open(work / "gcs.out", "w", encoding="utf-8")  # noqa: SIM115
        gcs = subprocess.Popen(
            [
                sys.executable, "-m", "gcs.cli",
                "--link", f"udpin:127.0.0.1:{gcs_mav}",
                "--mocap", f"127.0.0.1:{gcs_mocap}",
                "--controller", args.controller,
                "--mission", "hover", "--duration", f"{duration_s:g}",
                "--rerun", "off", "--config", str(config_path),
            ],
            stdout=gcs_out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=env, start_new_session=True,
        )  # fmt: skip
        t_start = time.monotonic()
        next_sample = t_start
        next_report = t_start + 60.0
        limit = t_start + duration_s + 120.0
        while gcs.poll() is None:
            now = time.monotonic()
            if now > limit:
                gcs.send_signal(signal.SIGINT)
                gcs.wait(10.0)
                break
            if now >= next_sample:
                s_mb, g_mb = rss_mb(sim.pid), rss_mb(gcs.pid)
                if s_mb is not None and g_mb is not None:
                    memory.t_s.append(now - t_start)
                    memory.sim_mb.append(s_mb)
                    memory.gcs_mb.append(g_mb)
                next_sample += args.sample_s
            if now >= next_report and not args.json:
                print(
                    f"soak: {(now - t_start) / 60:.1f} min, RSS sim {memory.sim_mb[-1]:.1f} MB, "
                    f"gcs {memory.gcs_mb[-1]:.1f} MB",
                    file=sys.stderr, flush=True,
                )  # fmt: skip
                next_report += 60.0
            _drain(sim, sim_log)
            time.sleep(0.2)
        gcs_out.close()
    finally:
        if gcs is not None and gcs.poll() is None:
            gcs.kill()
            gcs.wait()
        if sim.poll() is None:
            sim.send_signal(signal.SIGINT)
            try:
                sim.wait(5.0)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait()
        _drain(sim, sim_log)
        sim_log.close()
        mav_relay.stop()
        mocap_relay.stop()
    return _summarise(args, work, runs_dir, gcs, memory, mav_relay, mocap_relay, imp)


def _drain(proc: subprocess.Popen, log: Any) -> None:
    if proc.stdout is None:
        return
    try:
        while True:
            chunk = proc.stdout.read()
            if not chunk:
                break
            log.write(chunk)
    except (OSError, ValueError, TypeError):
        pass


def _summarise(
    args: argparse.Namespace,
    work: Path,
    runs_dir: Path,
    gcs: subprocess.Popen | None,
    memory: MemoryTrace,
    mav_relay: UdpRelay,
    mocap_relay: UdpRelay,
    imp: Impairment,
) -> dict[str, Any]:
    folders = sorted(p for p in runs_dir.glob("*") if p.is_dir())
    if not folders:
        raise RuntimeError(f"the station wrote no run folder (see {work / 'gcs.out'})")
    run = folders[-1]
    gcs_text = (work / "gcs.out").read_text(encoding="utf-8", errors="replace")
    finished = next((ln for ln in gcs_text.splitlines() if "finished in" in ln), "")
    frames_npz = np.load(run / "frames.npz")
    frames = {k: frames_npz[k] for k in frames_npz.files}
    t0, t1 = mission_window(run / "events.log")
    if t0 is None:
        raise RuntimeError(f"the station never started balancing (see {run / 'events.log'})")
    t1 = t1 if t1 is not None else float(frames["t_s"][-1])
    check = balanced_check(frames, t0, t1)
    metrics = (
        json.loads((run / "metrics.json").read_text()) if (run / "metrics.json").exists() else {}
    )
    no_failsafe = "failsafes: none" in finished
    windows = timing_windows(frames, t0, t1, args.window_s)
    sim_stats = _sim_stats((work / "sim.log").read_text(encoding="utf-8", errors="replace"))
    warnings = sum(1 for ln in (run / "events.log").read_text().splitlines() if " warn " in ln)

    def spread(key: str) -> dict[str, float | None]:
        values = [w[key] for w in windows if w[key] is not None]
        if not values:
            return {"min": None, "max": None}
        return {"min": float(min(values)), "max": float(max(values))}

    return {
        "minutes": args.minutes,
        "mission_s": t1 - t0,
        "controller": args.controller,
        "impairment": {"drop_prob": imp.drop_prob, "jitter_ms": 1e3 * imp.jitter_s},
        "heartbeat_timeout_s": args.heartbeat_timeout_s,
        "balanced_throughout": bool(
            no_failsafe and check["tilt_ok"] and check["gaps_ok"] and check["geofence_ok"]
        ),
        "station_exit": None if gcs is None else gcs.returncode,
        "station_summary": finished.strip(),
        "station_warnings": warnings,
        "checks": check,
        "metrics": {k: metrics.get(k) for k in ("balanced", "x_mae_mm", "r_mae_mm", "s_mae_mm")},
        "memory": memory.summary(from_s=t0),
        "timing_windows": windows,
        "timing_spread": {
            k: spread(k)
            for k in ("compute_p50_ms", "compute_p99_ms", "frame_age_p50_ms", "frame_age_p99_ms")
        },
        "links": {"mavlink": mav_relay.counters(), "mocap": mocap_relay.counters()},
        "simulator": sim_stats,
        "load_average": list(os.getloadavg()),
        "run_folder": str(run),
    }


def _sim_stats(log_text: str) -> dict[str, float]:
    """key=value numbers of the simulator's `flypend-sim stopped:` line (overruns, lag)."""
    line = next((ln for ln in log_text.splitlines() if ln.startswith("flypend-sim stopped:")), "")
    out: dict[str, float] = {}
    for item in line.split()[2:]:
        key, _, value = item.partition("=")
        try:
            out[key] = float(value)
        except ValueError:
            continue
    return out


def format_report(r: dict[str, Any]) -> str:
    m = r["memory"]
    lines = [
        f"soak: {r['mission_s'] / 60:.1f} min balancing ({r['controller']}), "
        f"{100 * r['impairment']['drop_prob']:g} % dropped, 0-{r['impairment']['jitter_ms']:g} ms "
        f"jitter on both links",
        f"balanced throughout: {'yes' if r['balanced_throughout'] else 'NO'} "
        f"(max pendulum tilt {r['checks']['max_pendulum_tilt_deg']:.2f}°, largest frame gap "
        f"{1e3 * r['checks']['max_frame_gap_s']:.0f} ms, lowest altitude "
        f"{r['checks']['min_z_m']:.3f} m, outside the geofence at "
        f"{r['checks']['outside_geofence_s'][:1] or 'no time'}; station: {r['station_summary']}; "
        f"its metrics.json balanced={r['metrics'].get('balanced')}; "
        f"{r['station_warnings']} warnings in events.log)",
    ]
    for name in ("sim", "gcs"):
        if name in m:
            d = m[name]
            slope = d["slope_mb_per_min"]
            slope_text = "-" if slope is None else f"{slope:+.3f}"
            lines.append(
                f"RSS {name}: {d['start_mb']:.1f} -> {d['end_mb']:.1f} MB (max {d['max_mb']:.1f}), "
                f"slope {slope_text} MB/min over {m['samples']} samples"
            )
    lines.append("window       frames  compute p50/p99 ms  frame age p50/p99 ms  |r,s| max mm")
    for w in r["timing_windows"]:
        age50 = "-" if w["frame_age_p50_ms"] is None else f"{w['frame_age_p50_ms']:.2f}"
        age99 = "-" if w["frame_age_p99_ms"] is None else f"{w['frame_age_p99_ms']:.2f}"
        lines.append(
            f"{w['t0_s']:5.0f}-{w['t1_s']:<5.0f} {w['frames']:>7}  "
            f"{w['compute_p50_ms']:8.3f} / {w['compute_p99_ms']:6.3f}  "
            f"{age50:>9} / {age99:>6}       {w['pendulum_max_mm']:6.1f}"
        )
    for link, c in r["links"].items():
        a, b = c["to_server"], c["to_client"]
        lines.append(
            f"{link}: to station {a['received']} in, {a['dropped']} dropped "
            f"({100 * a['drop_rate']:.2f} %); to vehicle {b['received']} in, {b['dropped']} dropped"
        )
    sim = r.get("simulator", {})
    if sim:
        lines.append(
            f"simulator pacing: {sim.get('overruns', 0):.0f} overrun steps of "
            f"{sim.get('steps', 0):.0f}, max lag {sim.get('max_lag_ms', 0):.1f} ms; load average "
            + " ".join(f"{v:.2f}" for v in r["load_average"])
        )
    lines.append(f"run folder: {r['run_folder']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.soak", description=__doc__.split("\n")[0]
    )
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--drop", type=float, default=0.01, help="drop probability per datagram")
    p.add_argument("--jitter-ms", type=float, default=5.0, help="uniform 0..J ms extra delay")
    p.add_argument("--controller", choices=("adrc", "lqr"), default="adrc")
    p.add_argument(
        "--heartbeat-timeout-s",
        type=float,
        default=None,
        help="the station's heartbeat failsafe (default: its own, 2.5 s, which tolerates "
        "one lost 1 Hz heartbeat; 4.5 tolerates two in a row)",
    )
    p.add_argument("--sample-s", type=float, default=5.0, help="RSS sampling period")
    p.add_argument("--window-s", type=float, default=60.0, help="timing window")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--keep", metavar="DIR", help="work folder (default: a temporary one)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    if not (args.minutes > 0 and args.sample_s > 0 and args.window_s > 0):
        print("soak: error: --minutes, --sample-s and --window-s must be positive", file=sys.stderr)
        return 2
    try:
        result = run_soak(args)
    except (RuntimeError, ValueError, OSError) as exc:
        print(f"soak: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("soak: interrupted", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_report(result))
    return 0 if result["balanced_throughout"] else 1


if __name__ == "__main__":
    sys.exit(main())
