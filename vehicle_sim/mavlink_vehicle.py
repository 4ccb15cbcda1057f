"""The simulated vehicle's MAVLink side: links, telemetry streams, commands, parameters.

`MavlinkVehicle` speaks MAVLink 2 as system 1, component 1 over any number of pymavlink
connections. It is driven from the simulation loop and never blocks:

- `receive(t_s)` drains every link (non-blocking, `vehicle_sim.vehicle_link`) into a
  delay line (the command-link latency: everything the vehicle receives arrives
  `link_latency_s` later, in order);
- `process(t_s, truth)` handles what has arrived by then, dispatching by type;
- `send_telemetry(t_s, truth)` sends the streams that are due, per link
  (`vehicle_sim.telemetry_streams` packs each message).

What the vehicle *does* (modes, arming, set-points, failsafes) is the `FlightStack`'s;
this module turns it into and out of messages. W <-> NED/FRD only through
`gcs.core.frames`.

Who may command it: a `udpout` link is bound to the route's source address and connected
to its station (`vehicle_sim.link_binding`), so only the station's datagrams reach it; a
listening UDP link talks to the first sender of a valid frame only. With `station_sysid`,
messages of any other system id are ignored (counted as `not_from_station`).
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Callable
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

if getattr(mavutil.mavlink, "WIRE_PROTOCOL_VERSION", "2.0") != "2.0":  # imported before us
    mavutil.set_dialect(mavutil.current_dialect)

from gcs.mavlink.status_text import StatusText
from motion_capture.emitter import LatencyQueue
from vehicle_sim.flight_stack import (
    FORCE_MAGIC,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    MAV_SEVERITY_WARNING,
    FlightStack,
    VehicleState,
)
from vehicle_sim.setpoint import Rejection, addressed_to, decode_set_attitude_target
from vehicle_sim.signing import SigningCounters, enable_signing
from vehicle_sim.sim_params import ParamTable
from vehicle_sim.telemetry_streams import (
    DEFAULT_STREAMS_HZ,
    MIN_INTERVAL_S,
    STREAMABLE,
    send_autopilot_version,
    send_stream_message,
)
from vehicle_sim.vehicle_link import Link, ReceivedMessage

mavlink = mavutil.mavlink

SYSTEM_ID = 1
COMPONENT_ID = 1

MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_GET_MESSAGE_INTERVAL = 510
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAV_CMD_USER_1 = 31010
MSG_SET_MODE = 11


class MavlinkVehicle:
    """The vehicle's MAVLink endpoints around a `FlightStack`."""

    def __init__(
        self,
        endpoints: list[str],
        stack: FlightStack,
        params: ParamTable,
        *,
        signing_key: bytes | None = None,
        link_latency_s: float = 0.0,
        knock: Callable[[float, int, int], str | None] | None = None,
        connect: Callable[..., Any] = mavutil.mavlink_connection,
        station_sysid: int | None = None,
    ) -> None:
        self.stack = stack
        self.station_sysid = station_sysid
        self.params = params
        self._knock = knock
        self.signing_counters = SigningCounters()
        self.links: list[Link] = []
        self._queue: LatencyQueue[ReceivedMessage] = LatencyQueue(link_latency_s)
        self.counters: Counter[str] = Counter()
        try:
            for i, url in enumerate(endpoints):
                ids = {"source_system": SYSTEM_ID, "source_component": COMPONENT_ID}
                conn = connect(url, autoreconnect=True, **ids)
                if signing_key is not None:
                    enable_signing(conn, signing_key, self.signing_counters, link_id=i)
                link = Link.around(url, conn)
                for msg_id, rate_hz in DEFAULT_STREAMS_HZ.items():
                    link.set_interval(msg_id, 1.0 / rate_hz, 0.0)
                self.links.append(link)
        except Exception:
            self.close()
            raise

    # --- link latency ---------------------------------------------------------------

    @property
    def link_latency_s(self) -> float:
        return self._queue.latency_s

    @link_latency_s.setter
    def link_latency_s(self, value: float) -> None:
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"link latency must be >= 0, got {value!r}")
        self._queue.latency_s = float(value)

    def next_arrival_s(self) -> float | None:
        return self._queue.next_release_s()

    # --- receiving ------------------------------------------------------------------

    def receive(self, t_s: float) -> int:
        """Drain every link without blocking; returns the number of messages read."""
        count = 0
        for link in self.links:
            for msg in link.read(self.counters):
                self._queue.push(t_s, ReceivedMessage(link, msg))
                count += 1
        return count

    def process(self, t_s: float, truth: Callable[[], VehicleState]) -> int:
        """Handle every message that has arrived by t_s (after the link latency)."""
        arrivals = self._queue.pop_ready(t_s)
        for arrival in arrivals:
            try:
                self._dispatch(arrival.link, arrival.msg, t_s, truth)
            except Exception as exc:  # a hostile message must not stop the vehicle
                self.counters["handler_errors"] += 1
                self._text(MAV_SEVERITY_WARNING, f"dropped {arrival.msg.get_type()}: {exc}")
        self._flush_texts()
        return len(arrivals)

    def _dispatch(
        self, link: Link, msg: Any, t_s: float, truth: Callable[[], VehicleState]
    ) -> None:
        kind = msg.get_type()
        if self.station_sysid is not None and msg.get_srcSystem() != self.station_sysid:
            self.counters["not_from_station"] += 1
            return
        self.counters[f"rx_{kind}"] += 1
        if kind == "SET_ATTITUDE_TARGET":
            self._on_set_attitude_target(msg, t_s)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(link, msg, t_s, truth)
        elif kind == "SET_MODE":
            if msg.target_system in (0, SYSTEM_ID):
                result = self.stack.set_mode_from_custom(int(msg.custom_mode), t_s, truth())
                self._ack(link, msg, MSG_SET_MODE, result)
        elif kind == "PARAM_REQUEST_LIST":
            if addressed_to(msg, SYSTEM_ID, COMPONENT_ID):
                for index in range(len(self.params)):
                    self._send_param(link, index)
        elif kind == "PARAM_REQUEST_READ":
            if addressed_to(msg, SYSTEM_ID, COMPONENT_ID):
                self._on_param_read(link, msg)
        elif kind == "PARAM_SET":
            if addressed_to(msg, SYSTEM_ID, COMPONENT_ID):
                self._on_param_set(link, msg)
        elif kind == "MISSION_REQUEST_LIST":
            if addressed_to(msg, SYSTEM_ID, COMPONENT_ID):
                link.conn.mav.mission_count_send(
                    msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
                )
        elif kind == "MISSION_CLEAR_ALL":
            if addressed_to(msg, SYSTEM_ID, COMPONENT_ID):
                link.conn.mav.mission_ack_send(
                    msg.get_srcSystem(),
                    msg.get_srcComponent(),
                    mavlink.MAV_MISSION_ACCEPTED,
                    getattr(msg, "mission_type", 0),
                )
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            link.conn.mav.timesync_send(round(t_s * 1e9), msg.ts1)

    # --- set-points -----------------------------------------------------------------

    def _on_set_attitude_target(self, msg: Any, t_s: float) -> None:
        if not addressed_to(msg, SYSTEM_ID, COMPONENT_ID):
            self.counters["setpoints_not_for_us"] += 1
            return
        decoded = decode_set_attitude_target(msg)
        if isinstance(decoded, Rejection):
            self.stack.on_rejected_setpoint(decoded.reason, t_s)
        else:
            self.stack.on_setpoint(decoded, t_s)

    # --- commands -------------------------------------------------------------------

    def _on_command(
        self, link: Link, msg: Any, t_s: float, truth: Callable[[], VehicleState]
    ) -> None:
        if not addressed_to(msg, SYSTEM_ID, COMPONENT_ID):
            self.counters["commands_not_for_us"] += 1
            return
        self.counters["commands"] += 1
        cmd = int(msg.command)
        if msg.get_type() == "COMMAND_INT":
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
        else:
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        after: Callable[[], None] | None = None
        if cmd == MAV_CMD_DO_SET_MODE:
            result = self.stack.set_mode(
                int(p[0]) if math.isfinite(p[0]) else 0, p[1], p[2], t_s, truth()
            )
        elif cmd == MAV_CMD_COMPONENT_ARM_DISARM:
            force = round(p[1]) == FORCE_MAGIC if math.isfinite(p[1]) else False
            if p[0] == 1.0:
                result = self.stack.arm(t_s, truth(), force)
            elif p[0] == 0.0:
                result = self.stack.disarm(t_s, truth(), force)
            else:
                result = MAV_RESULT_DENIED
        elif cmd == MAV_CMD_NAV_LAND:
            result = self.stack.land(t_s, truth())
        elif cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, p[0], p[1], t_s)
        elif cmd == MAV_CMD_GET_MESSAGE_INTERVAL:
            result, after = self._get_interval(link, p[0])
        elif cmd == MAV_CMD_REQUEST_MESSAGE:
            result, after = self._request_message(link, p[0], t_s, truth)
        elif cmd == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, after = (
                MAV_RESULT_ACCEPTED,
                lambda: send_autopilot_version(link.conn.mav, self.stack),
            )
        elif cmd == MAV_CMD_USER_1 and self._knock is not None:
            axis = int(p[1]) if math.isfinite(p[1]) else -1
            target = int(p[2]) if math.isfinite(p[2]) else 0
            refusal = self._knock(p[0], axis, target)
            if refusal is None:
                result = MAV_RESULT_ACCEPTED
            else:
                result = MAV_RESULT_DENIED
                self._text(MAV_SEVERITY_WARNING, refusal)
        else:
            result = MAV_RESULT_UNSUPPORTED
            self.counters["commands_unsupported"] += 1
        self._ack(link, msg, cmd, result)
        if after is not None:
            after()

    def _ack(self, link: Link, msg: Any, command: int, result: int) -> None:
        link.conn.mav.command_ack_send(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        if result != MAV_RESULT_ACCEPTED:
            self.counters["commands_refused"] += 1

    def _set_interval(self, link: Link, msg_id_f: float, interval_us: float, t_s: float) -> int:
        if not (math.isfinite(msg_id_f) and math.isfinite(interval_us)):
            return MAV_RESULT_DENIED
        msg_id = int(msg_id_f)
        if msg_id not in STREAMABLE:
            return MAV_RESULT_DENIED
        if interval_us < 0:
            link.set_interval(msg_id, None, t_s)
        elif interval_us == 0:
            rate = DEFAULT_STREAMS_HZ.get(msg_id)
            link.set_interval(msg_id, None if rate is None else 1.0 / rate, t_s)
        else:
            link.set_interval(msg_id, max(MIN_INTERVAL_S, interval_us * 1e-6), t_s)
        return MAV_RESULT_ACCEPTED

    def _get_interval(self, link: Link, msg_id_f: float) -> tuple[int, Callable[[], None] | None]:
        if not math.isfinite(msg_id_f) or int(msg_id_f) not in STREAMABLE:
            return MAV_RESULT_DENIED, None
        msg_id = int(msg_id_f)
        interval = link.intervals_s.get(msg_id)
        interval_us = -1 if interval is None else round(interval * 1e6)
        return MAV_RESULT_ACCEPTED, lambda: link.conn.mav.message_interval_send(msg_id, interval_us)

    def _request_message(
        self, link: Link, msg_id_f: float, t_s: float, truth: Callable[[], VehicleState]
    ) -> tuple[int, Callable[[], None] | None]:
        if not math.isfinite(msg_id_f) or int(msg_id_f) not in STREAMABLE:
            return MAV_RESULT_DENIED, None
        msg_id = int(msg_id_f)
        return MAV_RESULT_ACCEPTED, lambda: self._send_one(link, msg_id, t_s, truth())

    # --- parameters -----------------------------------------------------------------

    def _send_param(self, link: Link | None, index: int) -> None:
        param = self.params.by_index(index)
        if param is None:
            return
        targets = self.links if link is None else [link]
        value = self.params.encode_value(param)
        for target in targets:
            target.conn.mav.param_value_send(
                param.name.encode("ascii"), value, param.param_type, len(self.params), index
            )

    @staticmethod
    def _param_name(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", errors="replace")
        return str(raw).split("\x00", 1)[0]

    def _on_param_read(self, link: Link, msg: Any) -> None:
        index = int(msg.param_index)
        if index < 0:
            name = self._param_name(msg.param_id)
            if name not in self.params:
                self.counters["param_unknown"] += 1
                return
            index = self.params.index_of(name)
        self._send_param(link, index)

    def _on_param_set(self, link: Link, msg: Any) -> None:
        name = self._param_name(msg.param_id)
        param = self.params.get(name)
        if param is None:
            self.counters["param_unknown"] += 1
            self._text(MAV_SEVERITY_WARNING, f"unknown parameter {name}")
            return
        value = self.params.decode_value(param, float(msg.param_value), int(msg.param_type))
        if not self.params.set(name, value):
            self.counters["param_refused"] += 1
            self._text(MAV_SEVERITY_WARNING, f"{name}: {value:g} refused")
            self._send_param(link, self.params.index_of(name))
            return
        self.counters["param_set"] += 1
        self._send_param(None, self.params.index_of(name))

    # --- sending --------------------------------------------------------------------

    def _text(self, severity: int, text: str) -> None:
        payload = StatusText.said(severity, text).payload()
        for link in self.links:
            link.conn.mav.statustext_send(severity, payload)

    def _flush_texts(self) -> None:
        for text in self.stack.take_texts():
            self._text(text.severity, text.text)

    def next_telemetry_s(self) -> float | None:
        """When the next stream message is due on any link (None: no streams)."""
        return min((t for link in self.links for t in link.next_due_s.values()), default=None)

    def send_telemetry(self, t_s: float, truth: Callable[[], VehicleState]) -> int:
        """Send every stream message that is due on every link."""
        self._flush_texts()
        sent = 0
        state: VehicleState | None = None
        for link in self.links:
            for msg_id, due_s in link.next_due_s.items():
                if t_s + 1e-9 < due_s:
                    continue
                interval = link.intervals_s.get(msg_id)
                if interval is None:
                    continue
                if state is None:
                    state = truth()
                self._send_one(link, msg_id, t_s, state)
                # Keep the phase; skip missed slots rather than bursting to catch up.
                nxt = due_s + interval
                link.next_due_s[msg_id] = nxt if nxt > t_s else t_s + interval
                sent += 1
        return sent

    def _send_one(self, link: Link, msg_id: int, t_s: float, truth: VehicleState) -> None:
        send_stream_message(link.conn.mav, msg_id, t_s, self.stack, truth)

    def close(self) -> None:
        for link in self.links:
            try:
                link.conn.close()
            except Exception:
                self.counters["close_errors"] += 1
        self.links = []
