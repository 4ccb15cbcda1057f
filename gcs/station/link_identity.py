"""Which system on the link is the vehicle, and where it speaks from.

The link locks onto one vehicle: the first autopilot heartbeat (of the configured system
id, when one is set) selects its system and component id and, on a UDP link, the
address it came from. From then on only that system, from that address, is the vehicle:

- messages of other systems are ignored and counted (`foreign`), and each other system
  is reported once (`other_systems`), an autopilot among them as another vehicle;
- messages carrying the vehicle's system id from another address are dropped and counted
  (`wrong_address`): a second sender cannot forge ACKs, parameters or telemetry;
- the lock never moves to another system. It moves to a new address only when the
  vehicle is disarmed and its heartbeat has been silent for `RELOCK_AFTER_S` (an
  autopilot restarted on a new port before take-off), never in flight.

With signing on, an unsigned heartbeat is rejected by the parser before it gets here,
so it can never select the vehicle.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs.mavlink.link_records import LinkCounters, VehicleInfo, VehicleStatus

# Heartbeats of these MAV_TYPEs never come from the vehicle we fly.
NOT_A_VEHICLE_TYPES = frozenset(
    {
        mavlink2.MAV_TYPE_GCS,
        mavlink2.MAV_TYPE_GIMBAL,
        mavlink2.MAV_TYPE_ADSB,
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_TYPE_CAMERA,
        mavlink2.MAV_TYPE_ANTENNA_TRACKER,
    }
)
AUTOPILOT_NAMES = {
    mavlink2.MAV_AUTOPILOT_PX4: "px4",
    mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot",
}
# The vehicle's silence (s) after which, disarmed, it may be found again at a new address.
RELOCK_AFTER_S = 3.0
# Other systems and addresses reported by name, at most (all are counted); a relock is
# always reported.
MAX_NOTICES = 10

Address = tuple[Any, ...]


def is_vehicle_heartbeat(msg: Any) -> bool:
    """An autopilot's heartbeat (not a GCS, gimbal, camera... nor system 0)."""
    if msg.get_srcSystem() == 0 or msg.get_srcComponent() != mavlink2.MAV_COMP_ID_AUTOPILOT1:
        return False
    if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
        return False
    return msg.type not in NOT_A_VEHICLE_TYPES


def check_vehicle_sysid(value: int | None) -> int | None:
    """A configured vehicle system id: None (any) or 1..255."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
        raise ValueError(f"vehicle_sysid must be an integer 1-255, got {value!r}")
    return value


def _where(address: Address | None) -> str:
    return "" if address is None else f" from {address[0]}:{address[1]}"


class VehicleIdentity:
    """The vehicle lock of one link; `admit` says whether a message is the vehicle's."""

    def __init__(
        self,
        counters: LinkCounters,
        *,
        required_sysid: int | None = None,
        notify: Callable[[float, str], None] | None = None,
    ) -> None:
        self.counters = counters
        self.required_sysid = check_vehicle_sysid(required_sysid)
        self.vehicle: VehicleInfo | None = None
        self.address: Address | None = None  # where the vehicle speaks from (UDP only)
        self._notify = notify
        self._others: set[tuple[int, int]] = set()
        # System ids of other autopilots heard: with no configured sysid, more than one
        # vehicle on the link means the first one heard may not be the one to fly.
        self.other_vehicle_sysids: set[int] = set()
        self._wrong_addresses: set[Address] = set()
        self._notices = 0

    def _notice(self, now_s: float, text: str, *, always: bool = False) -> None:
        if always:
            if self._notify is not None:
                self._notify(now_s, text)
            return
        self._notices += 1
        if self._notify is None or self._notices > MAX_NOTICES:
            return
        if self._notices == MAX_NOTICES:
            text += " (further ones are counted, not reported)"
        self._notify(now_s, text)

    def admit(
        self, msg: Any, mtype: str, address: Address | None, now_s: float, status: VehicleStatus
    ) -> bool:
        """True for a message from the vehicle (its first heartbeat selects it)."""
        sysid = msg.get_srcSystem()
        vehicle = self.vehicle
        if vehicle is None:
            if mtype != "HEARTBEAT":
                return False  # the vehicle's telemetry before its first heartbeat
            if self.required_sysid is not None and sysid != self.required_sysid:
                self._other_system(msg, mtype, address, now_s)
                return False
            if not is_vehicle_heartbeat(msg):
                self._other_system(msg, mtype, address, now_s)
                return False
            self._select(msg, address, now_s)
            return True
        if sysid != vehicle.system_id:
            self._other_system(msg, mtype, address, now_s)
            return False
        if address is not None and address != self.address:
            if mtype == "HEARTBEAT" and self._may_relock(msg, now_s, status):
                self._relock(address, now_s)
                return True
            self.counters.wrong_address += 1
            if address not in self._wrong_addresses and len(self._wrong_addresses) < 256:
                self._wrong_addresses.add(address)
                self._notice(
                    now_s,
                    f"messages as the vehicle (sysid {sysid}){_where(address)}, not its"
                    f" address {self.address[0]}:{self.address[1]}: dropped",
                )
            return False
        if msg.get_srcComponent() != vehicle.component_id and mtype != "STATUSTEXT":
            # A camera, gimbal or companion computer of the vehicle: not the autopilot.
            self.counters.other_components += 1
            return False
        return True

    def _select(self, msg: Any, address: Address | None, now_s: float) -> None:
        self.vehicle = VehicleInfo(
            autopilot=AUTOPILOT_NAMES.get(msg.autopilot, "generic"),
            system_id=msg.get_srcSystem(),
            component_id=msg.get_srcComponent(),
            mav_type=msg.type,
            autopilot_id=msg.autopilot,
        )
        self.address = address

    def _may_relock(self, msg: Any, now_s: float, status: VehicleStatus) -> bool:
        vehicle = self.vehicle
        assert vehicle is not None
        if msg.get_srcComponent() != vehicle.component_id or not is_vehicle_heartbeat(msg):
            return False
        if status.armed:
            return False  # in flight the vehicle never moves
        return status.heartbeat_age_s(now_s) > RELOCK_AFTER_S

    def _relock(self, address: Address, now_s: float) -> None:
        old = self.address
        self.address = address
        self.counters.vehicle_relocks += 1
        self._notice(
            now_s,
            f"vehicle (sysid {self.vehicle.system_id}) silent at"
            f" {old[0]}:{old[1]}, now heard{_where(address)} (disarmed): following it",
            always=True,
        )

    def _other_system(self, msg: Any, mtype: str, address: Address | None, now_s: float) -> None:
        self.counters.foreign += 1
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype == "HEARTBEAT" and is_vehicle_heartbeat(msg):
            self.counters.other_vehicle_heartbeats += 1
            if len(self.other_vehicle_sysids) < 256:
                self.other_vehicle_sysids.add(key[0])
        if key in self._others or len(self._others) >= 65536:
            return
        self._others.add(key)
        self.counters.other_systems += 1
        if mtype == "HEARTBEAT" and is_vehicle_heartbeat(msg):
            what = "another vehicle"
            if self.vehicle is not None:
                why = f"not the vehicle (sysid {self.vehicle.system_id})"
            elif self.required_sysid is not None:
                why = f"not vehicle_sysid {self.required_sysid}"
            else:
                why = "ignored"
        else:
            what, why = "another system", "ignored"
        self._notice(
            now_s,
            f"{what} on the link: sysid {key[0]} component {key[1]}{_where(address)}; {why}",
        )
