"""`flypend-sim --hil MODE`: open the firmware's interface, serve it, report, exit.

Exit codes: 0 stopped by SIGINT/SIGTERM, 2 cannot open the interface, 3 the firmware fell
silent (reported on stderr); `flypend-sim stopped: ...` is printed in every case.
"""

from __future__ import annotations

import os
import signal
import sys

from vehicle_sim.hil.options import HilOptions

EXIT_FIRMWARE_LOST = 3


def _log(line: str) -> None:
    print(line, flush=True)


def open_bridge(options: HilOptions):
    """The interface object for `options.mode` (sockets open, physics warmed up)."""
    from vehicle_sim.hil.motor_model import MotorLayout
    from vehicle_sim.mocap_out import MocapOut

    mocap = None
    if options.mocap_out is not None:
        mocap = MocapOut(
            options.mocap_out,
            latency_s=options.mocap_latency_s,
            noise=options.noise,
            seed=options.seed,
        )
    layout = MotorLayout(options.frame)
    mode = options.mode
    try:
        if mode.name == "ardupilot-json":
            from vehicle_sim.hil.ardupilot_json import ArduPilotJsonPhysics

            return ArduPilotJsonPhysics(
                mode.host,
                mode.port,
                layout=layout,
                mocap=mocap,
                knocks=options.knocks,
                silence_timeout_s=options.silence_timeout_s,
                log=_log,
                knock_urls=options.mavlink,
                max_speed=options.speed,
            )
        from vehicle_sim.hil.px4_mavlink import Px4HilPhysics

        return Px4HilPhysics(options, layout=layout, mocap=mocap, log=_log, max_speed=options.speed)
    except BaseException:
        if mocap is not None:
            mocap.close()
        raise


def startup_line(prog: str, options: HilOptions, bridge) -> str:
    mocap = options.mocap_out or "off"
    knocks = ",".join(f"{k.t_s:g}:{k.impulse_Ns:g}:{k.axis}" for k in options.knocks) or "none"
    where = getattr(bridge, "address", None)
    listen = f" listen={where[0]}:{where[1]}" if where else ""
    return (
        f"{prog} ready: hil={options.mode.name}{listen} frame={options.frame} "
        f"mocap={mocap} mocap_latency_ms={options.mocap_latency_s * 1e3:g} "
        f"knocks={knocks} seed={options.seed} speed={options.speed:g} pid={os.getpid()}"
    )


def run_hil(options: HilOptions, prog: str) -> int:
    stop = {"signal": None}

    def on_signal(signum: int, _frame: object) -> None:
        stop["signal"] = signum

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        bridge = open_bridge(options)
    except Exception as exc:
        for s, handler in previous.items():
            signal.signal(s, handler)
        print(f"{prog}: error: cannot open --hil {options.mode.text}: {exc}", file=sys.stderr)
        return 2
    code = 0
    try:
        print(startup_line(prog, options, bridge), flush=True)
        outcome = bridge.run(lambda: stop["signal"] is not None)
        if outcome == "firmware_lost":
            print(f"{prog}: the firmware stopped answering", file=sys.stderr)
            code = EXIT_FIRMWARE_LOST
    except Exception as exc:
        if os.environ.get("FLYPEND_DEBUG"):
            raise
        print(f"{prog}: internal error: {exc!r}".splitlines()[0], file=sys.stderr)
        code = 1
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        summary = bridge.summary()
        bridge.close()
        print(f"{prog} stopped: {summary}", flush=True)
    return code
