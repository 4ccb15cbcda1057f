"""The onboard attitude loop's step response and bandwidth: `python -m benchmarks.attitude_loop`.

Hovering vehicle (full model, 20 ms rotor lag, default `AutopilotParams`), pendulum on its
stand so that it does not fall during the long sine runs.

- 10° steps in roll, pitch and yaw: time to 90 %, overshoot;
- closed-loop frequency response of roll and pitch to a 0.5° sine set-point (lock-in over
  whole periods after the transient): the -3 dB bandwidth and the -90° phase frequency.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from gcs.core.frames import euler_to_quat, quat_to_euler
from vehicle_sim.params import SimParams
from vehicle_sim.vehicle import QuadPendulumSim

AXES = ("roll", "pitch", "yaw")


def hovering_sim(p: SimParams) -> QuadPendulumSim:
    sim = QuadPendulumSim(p)
    sim.reset(r_m=0.0, s_m=0.0)
    sim.hold_pendulum(True)
    return sim


def step_response(p: SimParams, axis: int, step_rad: float = math.radians(10.0)) -> dict:
    sim = hovering_sim(p)
    target = [0.0, 0.0, 0.0]
    target[axis] = step_rad
    sim.set_attitude_target(euler_to_quat(*target), p.hover_thrust_norm)
    n = 1000
    y = np.empty(n)
    for k in range(n):
        sim.step()
        y[k] = quat_to_euler(sim.truth().quat_wxyz)[axis] / step_rad
    return {
        "t90_s": float((np.argmax(y >= 0.9) + 1) * p.dt_s) if y.max() >= 0.9 else None,
        "overshoot": float(max(0.0, y.max() - 1.0)),
    }


def frequency_response(p: SimParams, axis: int, f_hz: float, amp_rad: float) -> complex:
    sim = hovering_sim(p)
    dt = p.dt_s
    settle_periods, measure_periods = 3, 5
    steps_per_period = max(1, round(1.0 / (f_hz * dt)))
    f_true = 1.0 / (steps_per_period * dt)
    n_settle = settle_periods * steps_per_period
    n_meas = measure_periods * steps_per_period
    acc = 0j
    for k in range(n_settle + n_meas):
        t = k * dt
        target = [0.0, 0.0, 0.0]
        target[axis] = amp_rad * math.sin(2 * math.pi * f_true * t)
        sim.set_attitude_target(euler_to_quat(*target), p.hover_thrust_norm)
        sim.step()
        if k >= n_settle:
            y = quat_to_euler(sim.truth().quat_wxyz)[axis]
            acc += y * np.exp(-2j * math.pi * f_true * (t + dt))
    return complex(2.0 * acc / n_meas / (amp_rad * -1j))  # divide by the input phasor


def bandwidth(p: SimParams, axis: int, amp_rad: float = math.radians(0.5)) -> dict:
    freqs = np.geomspace(0.5, 40.0, 25)
    resp = [frequency_response(p, axis, f, amp_rad) for f in freqs]
    gain_db = 20 * np.log10(np.abs(resp))
    phase_deg = np.degrees(np.unwrap(np.angle(resp)))

    def crossing(values, level):
        below = np.nonzero(values < level)[0]
        if len(below) == 0 or below[0] == 0:
            return None
        i = below[0]
        frac = (values[i - 1] - level) / (values[i - 1] - values[i])
        return float(np.exp(np.log(freqs[i - 1]) + frac * np.log(freqs[i] / freqs[i - 1])))

    return {
        "bandwidth_3db_hz": crossing(gain_db, -3.0),
        "phase_90_hz": crossing(phase_deg, -90.0),
        "peak_gain_db": float(gain_db.max()),
        "table": [
            {"f_hz": float(f), "gain_db": float(g), "phase_deg": float(ph)}
            for f, g, ph in zip(freqs, gain_db, phase_deg, strict=True)
        ],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.attitude_loop", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    args = parser.parse_args(argv)
    p = SimParams()
    result: dict = {
        "autopilot": {
            "attitude_gain_1_s": p.autopilot.attitude_gain_1_s,
            "rate_gain_1_s": p.autopilot.rate_gain_1_s,
            "motor_tau_s": p.vehicle.motor_tau_s,
        }
    }
    for axis, name in enumerate(AXES):
        result[f"{name}_step"] = step_response(p, axis)
    for axis, name in enumerate(AXES[:2]):
        result[f"{name}_frequency"] = bandwidth(p, axis)
    if args.json:
        print(json.dumps(result))
        return 0
    print("onboard attitude loop (10° steps; 0.5° sine set-points), pendulum on its stand")
    for name in AXES:
        s = result[f"{name}_step"]
        t90 = f"{1000 * s['t90_s']:.0f} ms" if s["t90_s"] is not None else "never"
        print(f"  {name:<5} step: 90 % after {t90}, overshoot {100 * s['overshoot']:.1f} %")
    for name in AXES[:2]:
        fr = result[f"{name}_frequency"]
        print(
            f"  {name:<5} -3 dB bandwidth {fr['bandwidth_3db_hz']:.1f} Hz "
            f"({2 * math.pi * fr['bandwidth_3db_hz']:.0f} rad/s), -90° at "
            f"{fr['phase_90_hz']:.1f} Hz, peak {fr['peak_gain_db']:+.1f} dB"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
