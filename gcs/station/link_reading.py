"""The link's read side: datagrams and byte streams in, messages dispatched by type, the
GCS heartbeat out, a cap on what other senders may cost a poll. `LinkReading` is mixed
into `gcs.station.link.MavLink`, whose `poll` drives it.
"""

from __future__ import annotations

import os
import time
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported, or signing breaks

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from gcs.mavlink import signing
from gcs.mavlink.status_text import StatusText

HEARTBEAT_PERIOD_S = 1.0
LINK_LOST_AFTER_S = 3.0
# A set-point stream with a gap longer than this counts as broken (PX4 wants > 2 Hz).
SETPOINT_STREAM_GAP_S = 0.5


# Datagrams from other addresses than the vehicle's are parsed at most at this rate (per
# second, all such senders together, in bursts of at most OTHER_SENDERS_BURST), enough to
# count and report who they are; the rest are counted and dropped unread. Parsing costs
# 5-80 us a datagram: the cap keeps a flood's share of a poll under ~2 ms.
OTHER_SENDERS_RATE_HZ = 200.0
OTHER_SENDERS_BURST = 20.0
# Datagrams read per poll, at most: a flood cannot stall the loop.
MAX_DATAGRAMS_PER_POLL = 256
UDP_MAX_DATAGRAM_BYTES = 65535


class LinkAttributes:
    """What the halves of `gcs.station.link.MavLink` share (set in its `__init__`)."""

    counters: Any
    status: Any
    identity: Any
    messages: dict[str, Any]
    statustexts: Any
    notices: Any
    on_notice: Any
    _mav: Any
    _conn: Any
    _udp: Any
    _datagrams: Any
    _tlog: Any
    _tlog_setpoints: list
    _listeners: dict
    _handlers: dict
    _clock: Any
    _t0_s: float
    _other_budget: float
    _other_budget_s: float | None
    _next_heartbeat_s: float | None
    _setpoints_since_poll: int
    _stream_start_s: float | None
    _stream_last_s: float | None
    signed: bool
    tlog_error: str | None


class LinkReading(LinkAttributes):
    """The read half of `gcs.station.link.MavLink`."""

    def _read_stream(self, now_s: float) -> int:
        """A byte stream (serial, TCP): frames may span reads, pymavlink keeps the buffer."""
        n_read = 0
        recv = self._conn.recv
        parse = self._mav.parse_buffer
        for _ in range(256):  # bounded: a flood cannot stall the loop
            try:
                data = recv(4096) if self._stream else recv()
            except OSError:
                data = b""
            if not data:
                break
            try:
                msgs = parse(data)
            except Exception:  # robust parsing returns BAD_DATA; anything else is still bad
                self._datagrams.reset()
                self.counters.bad_data += 1
                continue
            if msgs:
                for msg in msgs:
                    self._dispatch(msg, now_s, None)
                n_read += len(msgs)
        return n_read

    def _read_datagrams(self, now_s: float) -> int:
        """UDP: each datagram parsed on its own (`vehicle_sim.mavlink_datagram`), by sender.

        Once the vehicle's address is known, datagrams from other addresses are read at
        most at OTHER_SENDERS_RATE_HZ (to count and report who they are) and otherwise
        dropped unread, so a flood costs a recvfrom each and never reaches the parser.
        """
        udp = self._udp
        sock = udp.port
        counters = self.counters
        parse = self._datagrams.parse
        n_read = 0
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, address = sock.recvfrom(UDP_MAX_DATAGRAM_BYTES)
            except OSError:  # EAGAIN: nothing pending; ECONNREFUSED: no peer listening yet
                break
            counters.datagrams += 1
            vehicle_address = self.identity.address
            if vehicle_address is not None and address != vehicle_address:
                counters.other_senders += 1
                if not self._take_other_budget(now_s):
                    counters.other_senders_dropped += 1
                    continue
            result = parse(data)
            if result.truncated:
                counters.truncated += 1
            counters.bad_data += result.parse_errors
            valid = False
            for msg in result.messages:
                if self._dispatch(msg, now_s, address):
                    valid = True
            n_read += len(result.messages)
            if valid and udp.udp_server and self.identity.address is None:
                udp.clients.add(address)  # replies go to whoever speaks MAVLink, until locked
                udp.clients_last_alive[address] = time.time()
        return n_read

    def _take_other_budget(self, now_s: float) -> bool:
        last = self._other_budget_s
        self._other_budget_s = now_s
        if last is not None and now_s > last:
            self._other_budget = min(
                OTHER_SENDERS_BURST, self._other_budget + (now_s - last) * OTHER_SENDERS_RATE_HZ
            )
        if self._other_budget >= 1.0:
            self._other_budget -= 1.0
            return True
        return False

    def _on_vehicle_address(self, address: tuple[Any, ...] | None) -> None:
        """Send only to the vehicle from now on (pymavlink sends to every sender)."""
        udp = self._udp
        if udp is None or address is None:
            return
        if udp.udp_server:
            udp.clients.clear()
            udp.clients.add(address)
            udp.clients_last_alive = {address: time.time()}
        elif udp.broadcast:
            udp.last_address = address

    def _notice(self, now_s: float, text: str) -> None:
        self.notices.append(StatusText(now_s, mavlink2.MAV_SEVERITY_WARNING, text))
        if self.on_notice is not None:
            self.on_notice(now_s, text)

    def _heartbeat_tick(self, now_s: float) -> None:
        self._next_heartbeat_s = (
            now_s + HEARTBEAT_PERIOD_S
            if self._next_heartbeat_s is None or now_s - self._next_heartbeat_s > HEARTBEAT_PERIOD_S
            else self._next_heartbeat_s + HEARTBEAT_PERIOD_S
        )
        if self.signed:
            # Keep the signing clock near wall time (it otherwise advances one tick a packet).
            sign = self._mav.signing
            sign.timestamp = max(sign.timestamp, signing.wall_timestamp_10us())
        self._mav.heartbeat_send(
            mavlink2.MAV_TYPE_GCS,
            mavlink2.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink2.MAV_STATE_ACTIVE,
        )
        self.counters.heartbeats_sent += 1
        if self._tlog is not None:
            try:
                self._tlog.flush()
            except OSError as exc:
                self._tlog_failed(exc)

    def _dispatch(self, msg: Any, now_s: float, address: tuple[Any, ...] | None) -> bool:
        """Handle one parsed item; True if it was a well-formed message (from anyone)."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if msg.reason == "Invalid signature":
                self.counters.signing_rejects += 1
            else:
                self.counters.bad_data += 1
            return False
        self.counters.received += 1
        if self._tlog is not None:
            self._write_tlog(msg.get_msgbuf())
        identity = self.identity
        if msg.get_msgId() < 0:  # MAVLink_unknown
            vehicle = identity.vehicle
            if vehicle is not None and _source_system(msg.get_msgbuf()) == vehicle.system_id:
                self.counters.vehicle_dialect_extras += 1
            else:
                self.counters.unknown += 1
            return True
        if mtype == "RADIO_STATUS":  # from the radio (its own ids), not the vehicle
            if address is None or identity.address in (None, address):
                self.messages[mtype] = msg
            return True
        old_address = identity.address
        if not identity.admit(msg, mtype, address, now_s, self.status):
            return True
        if identity.address != old_address:
            self._on_vehicle_address(identity.address)
        handler = self._handlers.get(mtype)
        if handler is not None:
            handler(msg, now_s)
        self.messages[mtype] = msg
        listeners = self._listeners.get(mtype)
        if listeners:
            for callback in listeners:
                callback(msg)
        return True

    def _on_heartbeat(self, msg: Any, now_s: float) -> None:
        st = self.status
        st.last_heartbeat_s = now_s
        st.link_lost = False
        st.base_mode = msg.base_mode
        st.custom_mode = msg.custom_mode
        st.system_status = msg.system_status
        st.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        st.mode = mavutil.mode_string_v10(msg)

    def _on_sys_status(self, msg: Any, now_s: float) -> None:
        bit = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
        if msg.onboard_control_sensors_present & bit:
            self.status.prearm_ok = bool(msg.onboard_control_sensors_health & bit)

    def _on_extended_sys_state(self, msg: Any, now_s: float) -> None:
        self.status.landed_state = msg.landed_state

    def _on_statustext(self, msg: Any, now_s: float) -> None:
        self.statustexts.append(StatusText.heard(now_s, msg.severity, msg.text))


def _source_system(frame: bytes) -> int | None:
    """The sender's system id from a raw frame's header (pymavlink sets none on an unknown id)."""
    if len(frame) >= 6 and frame[0] == 0xFD:
        return frame[5]
    if len(frame) >= 4 and frame[0] == 0xFE:
        return frame[3]
    return None
