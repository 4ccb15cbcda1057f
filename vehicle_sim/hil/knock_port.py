"""Knocks from the ground station to the physics while a firmware is the vehicle.

The station knocks by sending COMMAND_LONG MAV_CMD_USER_1 (param1 the signed impulse in
N·s, param2 the world axis 0 x / 1 y / 2 z, param3 the target 0 pendulum / 1 vehicle), as it
does to the bundled simulator. A firmware ignores that command, so in `--hil` mode the
physics answers it itself:

- `ardupilot-json` and `px4-tcp`: each `--mavlink URL` is a `KnockPort`, an endpoint that
  heartbeats as the physics (system 1, component MAV_COMP_ID_USER1) and answers knocks
  only; the station reaches it through `[station] knock_link`.
- `px4-serial`: the board's forwarded link carries the knock; the bridge takes it out of
  the stream and acknowledges it in the board's name (`answer_knock`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from vehicle_sim.mavlink_datagram import DatagramEndpoint

MAV_CMD_USER_1 = mavlink.MAV_CMD_USER_1
PHYSICS_SYSTEM_ID = 1
PHYSICS_COMPONENT_ID = mavlink.MAV_COMP_ID_USER1
HEARTBEAT_PERIOD_S = 1.0
# datagrams read per poll, at most: a flood on the port cannot stall the lockstep
MAX_DATAGRAMS_PER_POLL = 64
_AXES = ("x", "y", "z")
_TARGETS = ("pendulum", "vehicle")

KnockFn = Callable[[float, str, str], "str | None"]


def decode_knock(params: tuple[float, ...]) -> tuple[float, str, str] | str:
    """(impulse_Ns, axis, target) from MAV_CMD_USER_1's params, or a one-line refusal."""
    impulse_Ns, axis_code, target_code = params[0], params[1], params[2]
    if not math.isfinite(impulse_Ns) or impulse_Ns == 0.0:
        return "knock refused: param1 (impulse N·s) must be finite and non-zero"
    axis = round(axis_code) if math.isfinite(axis_code) else -1
    if axis not in (0, 1, 2):
        return f"knock refused: param2 axis {axis_code!r} is not 0, 1 or 2"
    target = round(target_code) if math.isfinite(target_code) else -1
    if target not in (0, 1):
        return f"knock refused: param3 target {target_code!r} is not 0 or 1"
    return float(impulse_Ns), _AXES[axis], _TARGETS[target]


def command_params(msg: Any) -> tuple[float, ...]:
    return (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)


def answer_knock(msg: Any, knock: KnockFn, log: Callable[[str], None]) -> int:
    """Apply a MAV_CMD_USER_1 COMMAND_LONG; its MAV_RESULT."""
    decoded = decode_knock(command_params(msg))
    refusal = decoded if isinstance(decoded, str) else knock(*decoded)
    if refusal is None:
        return mavlink.MAV_RESULT_ACCEPTED
    log(f"sim: {refusal}")
    return mavlink.MAV_RESULT_DENIED


def ack_bytes(msg: Any, result: int, src_system: int, src_component: int) -> bytes:
    """COMMAND_ACK for `msg`, packed as if sent by (src_system, src_component)."""
    mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    ack = mav.command_ack_encode(
        msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
    )
    return ack.pack(mav)


def is_knock(msg: Any) -> bool:
    return msg.get_type() == "COMMAND_LONG" and msg.command == MAV_CMD_USER_1


class KnockPort:
    """One `--mavlink` endpoint on which the physics answers knocks and nothing else."""

    def __init__(self, url: str, knock: KnockFn, log: Callable[[str], None] = print) -> None:
        self.url = url
        self._knock = knock
        self._log = log
        self.endpoint = DatagramEndpoint(url, PHYSICS_SYSTEM_ID, PHYSICS_COMPONENT_ID)
        self._next_heartbeat_s = 0.0
        self.counters = {"knocks_accepted": 0, "knocks_refused": 0, "ignored": 0, "bad_data": 0}

    def fileno(self) -> int:
        return self.endpoint.fileno()

    def poll(self, now_s: float | None = None) -> None:
        """Answer what has arrived; heartbeat once a second so the station learns where we are."""
        now_s = time.monotonic() if now_s is None else now_s
        endpoint = self.endpoint
        if now_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = now_s + HEARTBEAT_PERIOD_S
            endpoint.send(
                endpoint.mav.heartbeat_encode(
                    mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                )
            )
        for msg in endpoint.receive(MAX_DATAGRAMS_PER_POLL):
            if not is_knock(msg):
                self.counters["ignored"] += 1
                continue
            result = answer_knock(msg, self._knock, self._log)
            ok = result == mavlink.MAV_RESULT_ACCEPTED
            self.counters["knocks_accepted" if ok else "knocks_refused"] += 1
            endpoint.send_bytes(ack_bytes(msg, result, PHYSICS_SYSTEM_ID, PHYSICS_COMPONENT_ID))
        self.counters["bad_data"] = endpoint.bad_data

    def close(self) -> None:
        self.endpoint.close()


def knock_port_counters(ports: list[KnockPort]) -> dict[str, int]:
    """The ports' counters summed, for the bridge's stop line (empty without ports)."""
    if not ports:
        return {}
    keys = ("knocks_refused", "ignored", "bad_data")
    return {f"knock_port_{k}": sum(p.counters[k] for p in ports) for k in keys}
