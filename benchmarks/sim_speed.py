"""How fast the vehicle model runs: `python -m benchmarks.sim_speed [--json]`.

Flies hover with the full model (coupled vehicle + pendulum, rotor lag, 1 kHz attitude
loop, RK4 at 1 kHz) and reports

- `realtime_factor`: simulated seconds per wall second for one `QuadPendulumSim`, driven
  the way the evaluator drives it (a new attitude set-point and a `truth()` read every
  10 ms, i.e. a 100 Hz controller), and `realtime_factor_kernel` (one `step(n)` call);
- `batch_vehicle_seconds_per_s`: vehicle-seconds per wall second of `BatchSim` with
  `batch_n` vehicles, again with 100 Hz set-point updates;
- the same per CPU-second of this process (`*_per_cpu_s`: what an unloaded core gives;
  wall-clock figures drop when other jobs share the cores);
- RotorPy 3's hover at 1 kHz (its `Multirotor` + `SE3Control`, default RK45 integrator)
  if it is installed, and the ratio; otherwise why not.

The pendulum starts exactly upright (r = s = 0), where it stays without a balancing
controller; the kernel's cost does not depend on the state.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

from vehicle_sim.batch import BatchSim
from vehicle_sim.params import SimParams
from vehicle_sim.vehicle import QuadPendulumSim

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
CONTROL_STEPS = 10  # physics steps per set-point update (100 Hz)


def bench_single(seconds: float) -> dict:
    p = SimParams()
    sim = QuadPendulumSim(p)
    t0 = time.perf_counter()
    sim.step(1)  # loads (or compiles) the kernel
    warmup_s = time.perf_counter() - t0

    sim.reset(r_m=0.0, s_m=0.0)
    n_calls = round(seconds / (CONTROL_STEPS * p.dt_s))
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n_calls):
        sim.set_attitude_target(LEVEL, p.hover_thrust_norm)
        sim.step(CONTROL_STEPS)
        truth = sim.truth()
    loop_wall_s = time.perf_counter() - t0
    loop_cpu_s = time.process_time() - c0
    drift_m = float(np.max(np.abs(truth.pos_m - np.array([0.0, 0.0, 0.8]))))

    sim.reset(r_m=0.0, s_m=0.0)
    t0, c0 = time.perf_counter(), time.process_time()
    sim.step(round(seconds / p.dt_s))
    kernel_wall_s = time.perf_counter() - t0
    kernel_cpu_s = time.process_time() - c0
    return {
        "sim_seconds": seconds,
        "jit_warmup_s": warmup_s,
        "realtime_factor": seconds / loop_wall_s,
        "realtime_factor_kernel": seconds / kernel_wall_s,
        "realtime_factor_per_cpu_s": seconds / loop_cpu_s,
        "realtime_factor_kernel_per_cpu_s": seconds / kernel_cpu_s,
        "hover_drift_m": drift_m,
    }


def bench_batch(seconds: float, n: int, threads: int) -> dict:
    p = SimParams()
    batch = BatchSim(n, p, threads=threads)
    batch.step(1)  # loads (or compiles) the kernel
    batch.reset(r_m=np.zeros(n), s_m=np.zeros(n))
    quats = np.tile(LEVEL, (n, 1))
    thrust = np.full(n, p.hover_thrust_norm)
    n_calls = round(seconds / (CONTROL_STEPS * p.dt_s))
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n_calls):
        batch.set_attitude_targets(quats, thrust)
        batch.step(CONTROL_STEPS)
    wall_s = time.perf_counter() - t0
    cpu_s = time.process_time() - c0
    drift_m = float(np.max(np.abs(batch.pos_m - np.array([0.0, 0.0, 0.8]))))
    batch.close()
    return {
        "batch_n": n,
        "batch_threads": threads,
        "batch_sim_seconds": seconds,
        "batch_vehicle_seconds_per_s": n * seconds / wall_s,
        "batch_vehicle_seconds_per_cpu_s": n * seconds / cpu_s,
        "batch_hover_drift_m": drift_m,
    }


def bench_rotorpy(seconds: float) -> dict:
    try:
        import importlib.metadata

        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.trajectories.hover_traj import HoverTraj
        from rotorpy.vehicles.hummingbird_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor

        version = importlib.metadata.version("rotorpy")
    except Exception as exc:  # any import failure is reported, not raised
        return {"rotorpy": None, "rotorpy_error": f"{type(exc).__name__}: {exc}"}
    hover_speed = float(np.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"])))
    state = {
        "x": np.zeros(3),
        "v": np.zeros(3),
        "q": np.array([0.0, 0.0, 0.0, 1.0]),
        "w": np.zeros(3),
        "wind": np.zeros(3),
        "rotor_speeds": np.full(4, hover_speed),
    }
    vehicle = Multirotor(quad_params, initial_state=state)
    controller = SE3Control(quad_params)
    trajectory = HoverTraj()
    dt = 0.001
    n_steps = round(seconds / dt)
    t0 = time.perf_counter()
    for k in range(n_steps):
        t = k * dt
        control = controller.update(t, state, trajectory.update(t))
        state = vehicle.step(state, control, dt)
    wall_s = time.perf_counter() - t0
    return {
        "rotorpy": version,
        "rotorpy_sim_seconds": seconds,
        "rotorpy_realtime_factor": seconds / wall_s,
        "rotorpy_hover_drift_m": float(np.max(np.abs(state["x"]))),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.sim_speed", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    parser.add_argument("--seconds", type=float, default=30.0, help="simulated hover (s)")
    parser.add_argument("--batch-n", type=int, default=1024, help="vehicles in the batch")
    parser.add_argument("--threads", type=int, default=1, help="worker threads of the batch")
    parser.add_argument(
        "--rotorpy-seconds", type=float, default=3.0, help="RotorPy hover length (s), 0: skip"
    )
    args = parser.parse_args(argv)
    if not (
        args.seconds > 0.0 and args.batch_n >= 1 and args.threads >= 1 and args.rotorpy_seconds >= 0
    ):
        print(
            "sim_speed: --seconds must be > 0, --batch-n and --threads >= 1, "
            "--rotorpy-seconds >= 0",
            file=sys.stderr,
        )
        return 2

    result: dict = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }
    result.update(bench_single(args.seconds))
    result.update(bench_batch(args.seconds, args.batch_n, args.threads))
    if args.rotorpy_seconds > 0.0:
        result.update(bench_rotorpy(args.rotorpy_seconds))
    else:
        result.update({"rotorpy": None, "rotorpy_error": "skipped (--rotorpy-seconds 0)"})
    if result.get("rotorpy_realtime_factor"):
        result["speedup_vs_rotorpy"] = result["realtime_factor"] / result["rotorpy_realtime_factor"]

    if args.json:
        print(json.dumps(result))
        return 0
    rows = [
        (
            "single vehicle, 100 Hz set-points",
            f"{result['realtime_factor']:,.0f} x real time "
            f"({result['realtime_factor_per_cpu_s']:,.0f} per CPU-second)",
        ),
        (
            "single vehicle, one step(n) call",
            f"{result['realtime_factor_kernel']:,.0f} x real time "
            f"({result['realtime_factor_kernel_per_cpu_s']:,.0f} per CPU-second)",
        ),
        (
            f"batch of {result['batch_n']} vehicles, {result['batch_threads']} thread(s)",
            f"{result['batch_vehicle_seconds_per_s']:,.0f} vehicle-s/s "
            f"({result['batch_vehicle_seconds_per_cpu_s']:,.0f} per CPU-second)",
        ),
        ("kernel load / JIT warm-up", f"{result['jit_warmup_s']:.2f} s"),
        (
            "hover drift (single, batch)",
            f"{result['hover_drift_m']:.1e} m, {result['batch_hover_drift_m']:.1e} m",
        ),
    ]
    if result.get("rotorpy"):
        rows.append(
            (
                f"RotorPy {result['rotorpy']} hover, 1 kHz",
                f"{result['rotorpy_realtime_factor']:.2f} x real time",
            )
        )
        rows.append(("flypend / RotorPy", f"{result['speedup_vs_rotorpy']:,.0f} x"))
    else:
        rows.append(("RotorPy", f"not measured: {result['rotorpy_error']}"))
    width = max(len(name) for name, _ in rows)
    print(
        f"flypend vehicle_sim speed ({args.seconds:g} s of hover at 1 kHz, "
        f"{result['cpu_count']} CPUs, load {result['load_average_1min']})"
    )
    for name, value in rows:
        print(f"  {name:<{width}}  {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
