"""What the link knows and tracks: the vehicle, its status, counters, commands in flight."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

MAV_RESULT_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
LANDED_STATE_NAMES = {0: "undefined", 1: "on_ground", 2: "in_air", 3: "takeoff", 4: "landing"}


@dataclass(frozen=True)
class VehicleInfo:
    """The vehicle found from its first heartbeat."""

    autopilot: str  # "px4" | "ardupilot" | "generic"
    system_id: int
    component_id: int
    mav_type: int
    autopilot_id: int


@dataclass
class VehicleStatus:
    """Latest state reported by the vehicle; times are the loop's `now_s` at reception."""

    armed: bool = False
    mode: str = "UNKNOWN"
    custom_mode: int = 0
    base_mode: int = 0
    system_status: int = 0
    landed_state: int = 0  # MAV_LANDED_STATE (EXTENDED_SYS_STATE); 0 = undefined
    # SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK bit: None until a SYS_STATUS reports it
    # (present), then whether the autopilot's own pre-arm checks pass (healthy).
    prearm_ok: bool | None = None
    last_heartbeat_s: float | None = None
    link_lost: bool = False  # a heartbeat was seen, then none for LINK_LOST_AFTER_S

    def heartbeat_age_s(self, now_s: float) -> float:
        if self.last_heartbeat_s is None:
            return math.inf
        return now_s - self.last_heartbeat_s

    @property
    def booted(self) -> bool:
        """HEARTBEAT says STANDBY or later: boot (and its INITIAL_MODE) has finished."""
        return self.system_status >= mavlink2.MAV_STATE_STANDBY

    @property
    def landed_state_name(self) -> str:
        return LANDED_STATE_NAMES.get(self.landed_state, f"state({self.landed_state})")


@dataclass
class LinkCounters:
    sent: int = 0
    received: int = 0  # well-framed messages (CRC and signature good), from anyone
    datagrams: int = 0  # UDP datagrams read (a stream link counts none)
    bad_data: int = 0  # malformed bytes and frames (CRC, length), signing rejects excluded
    truncated: int = 0  # datagrams that ended inside a frame: the partial frame dropped
    signing_rejects: int = 0  # unsigned / badly signed / replayed packets dropped
    unknown: int = 0  # well-framed messages of ids outside the dialect, not the vehicle's
    vehicle_dialect_extras: int = 0  # the vehicle's messages outside our dialect (PX4 sends some)
    foreign: int = 0  # messages from systems other than the vehicle, ignored
    other_systems: int = 0  # distinct (sysid, compid) heard besides the vehicle
    other_vehicle_heartbeats: int = 0  # autopilot heartbeats of systems not the vehicle
    other_components: int = 0  # messages of the vehicle's other components, ignored
    wrong_address: int = 0  # messages with the vehicle's ids from another address, dropped
    vehicle_relocks: int = 0  # the disarmed, silent vehicle found again at a new address
    other_senders: int = 0  # datagrams from addresses other than the vehicle's, once known
    other_senders_dropped: int = 0  # of those, dropped unread over the rate limit
    heartbeats_sent: int = 0
    setpoints_sent: int = 0
    invalid_setpoints: int = 0  # non-finite commands, dropped instead of sent
    invalid_odometry: int = 0  # non-finite poses, dropped instead of sent
    command_retries: int = 0
    command_timeouts: int = 0
    param_retries: int = 0
    param_timeouts: int = 0
    link_closed: int = 0  # TCP peer closed the connection


def result_name(result: int | None) -> str:
    if result is None:
        return "NO_ACK"
    entry = mavlink2.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry else f"RESULT_{result}"


@dataclass(eq=False)
class PendingCommand:
    """A COMMAND_LONG in flight. `done` once ACKed (any result) or timed out."""

    command: int
    params: tuple[float, ...]
    timeout_s: float
    retries: int
    attempts: int = 1
    deadline_s: float | None = None  # set by the first poll after sending
    done: bool = False
    result: int | None = None  # MAV_RESULT, None until ACKed
    progress: int = 0
    timed_out: bool = False

    @property
    def accepted(self) -> bool:
        return self.done and self.result == MAV_RESULT_ACCEPTED

    @property
    def result_name(self) -> str:
        return "TIMEOUT" if self.timed_out else result_name(self.result)


@dataclass(eq=False)
class PendingParam:
    """A PARAM_SET or PARAM_REQUEST_READ waiting for its PARAM_VALUE."""

    name: str
    requested: float | None  # the value asked for (None for a read)
    param_type: int
    timeout_s: float
    retries: int
    attempts: int = 1
    deadline_s: float | None = None
    done: bool = False
    value: float | None = None
    timed_out: bool = False

    @property
    def accepted(self) -> bool:
        """Read: a value arrived. Set: the vehicle confirmed the requested value."""
        if not self.done or self.value is None:
            return False
        if self.requested is None:
            return True
        return math.isclose(self.value, self.requested, rel_tol=1e-6, abs_tol=1e-6)
