"""The station's dealings with the vehicle beyond the set-points: what it knows of the
vehicle (`LinkState`: heartbeat, armed, mode, landed, engaged), the engage sequence, the
hover thrust read while engaging, the supervisor's link actions (disarm, autopilot land)
and the knocks. `VehicleActions` is mixed into `gcs.station.shell.GroundStation`.
"""

from __future__ import annotations

from typing import Any

from gcs.station.engage import EngageSequence
from gcs.station.link_commands import ARDUCOPTER_MODE_GUIDED_NOGPS, PX4_MAIN_MODE_OFFBOARD
from gcs.station.mission import MAV_CMD_USER_1, knock_command_params
from gcs.station.supervisor import Action, LinkState

# Landed states of MAVLink's EXTENDED_SYS_STATE -> on the ground?
_LANDED = {1: True, 2: False, 3: False, 4: False}


class VehicleActions:
    """The vehicle half of the ground station (mixed into `GroundStation`)."""

    link: Any
    knock_link: Any
    core: Any
    config: Any
    engage: Any
    clock: Any
    _armed_by_ack: tuple[float, bool] | None
    _engaged_at_s: float | None
    _disarm_command: Any
    _knock_commands: list[Any]
    _engage_history_seen: int
    _hover_thrust_noted: bool
    _handed_to_land: bool

    def _station_time(self, now: float) -> float:
        raise NotImplementedError

    def _event(self, t_s: float, level: str, text: str, phase: Any = None) -> None:
        raise NotImplementedError

    # --------------------------------------------------------------- supervisor

    def _link_state(self, now: float) -> LinkState:
        status = self.link.status
        age = status.heartbeat_age_s(now) if status.last_heartbeat_s is not None else None
        engage = self.engage
        armed = status.armed
        if self._armed_by_ack is not None:
            # The heartbeat (1 Hz) lags the ACK: trust the ACK until a newer heartbeat.
            t_ack, value = self._armed_by_ack
            if status.last_heartbeat_s is None or status.last_heartbeat_s <= t_ack:
                armed = value
        in_control = None
        engaged_at = self._engaged_at_s
        heartbeat = status.last_heartbeat_s
        if engaged_at is not None and heartbeat is not None and heartbeat > engaged_at:
            in_control = self._in_control_mode()
        return LinkState(
            heartbeat_age_s=age,
            armed=armed,
            in_control=in_control,
            mode=status.mode,
            landed=_LANDED.get(status.landed_state),
            engaged=engage is not None and engage.engaged,
            engage_error=(engage.reason or "engage failed")
            if engage is not None and engage.failed
            else None,
        )

    def _in_control_mode(self) -> bool | None:
        vehicle = self.link.vehicle
        if vehicle is None:
            return None
        custom_mode = self.link.status.custom_mode
        if vehicle.autopilot == "px4":
            return (custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD
        if vehicle.autopilot == "ardupilot":
            return custom_mode == ARDUCOPTER_MODE_GUIDED_NOGPS
        return None

    def _poll_engage(self, now: float) -> None:
        engage = self.engage
        if engage is not None and not engage.done:
            engage.step(now)
            if engage.hover_thrust_note and not self._hover_thrust_noted:
                self._take_hover_thrust(engage.hover_thrust_norm, engage.hover_thrust_note)
            if engage.engaged:
                self._armed_by_ack = (now, True)
                self._engaged_at_s = now
        pending = self._disarm_command
        if pending is not None and pending.done:
            # Disarmed only when the vehicle's heartbeat says so: an accepted ACK is not enough.
            self._disarm_command = None
            if not pending.accepted:
                self._event(self._station_time(now), "warn", f"disarm: {pending.result_name}")
        if self._knock_commands and self._knock_commands[0][1].done:
            knock, pending = self._knock_commands.pop(0)
            if not pending.accepted:
                self._event(
                    self._station_time(now),
                    "warn",
                    f"knock at {knock.t_s:g} s not delivered: {pending.result_name}",
                )
        if engage is not None:
            history = engage.history
            while self._engage_history_seen < len(history):
                _, state, note = history[self._engage_history_seen]
                self._engage_history_seen += 1
                self._event(self._station_time(now), "info", f"engage {state}: {note}")

    def _take_hover_thrust(self, value: float | None, note: str) -> None:
        """The vehicle's hover thrust, read while engaging, replaces the configured one."""
        self._hover_thrust_noted = True
        t_s = self._station_time(self.clock())
        if value is None:
            hover = self.core.choice.hover_thrust_norm
            self._event(t_s, "warn", f"hover thrust {hover:g}: the default ({note})")
            return
        self.core.take_hover_thrust(value, note, t_s)
        self.config = self.core.config

    def _act(self, action: Action, t_s: float) -> None:
        link = self.link
        if action is Action.ENGAGE:
            self.engage = EngageSequence(
                link,
                arm_timeout_s=self.config.station.arm_timeout_s,
                read_hover_thrust=not self.core.hover_thrust_configured,
            )
            self.engage.step(self.clock())
        elif action is Action.DISARM:
            vehicle = link.vehicle
            if (
                vehicle is not None
                and vehicle.autopilot == "ardupilot"
                and not self._handed_to_land
            ):
                # ArduCopter's land detector never confirms a touch-down in GUIDED_NOGPS
                # (its throttle mix stays at maximum without a descent demand), and it
                # refuses a GCS disarm until it does; LAND mode confirms it and disarms.
                self._handed_to_land = True
                link.land()
                self._event(
                    t_s, "info", "ArduPilot: LAND mode on the ground, to confirm the touch-down"
                )
            if self._disarm_command is None:  # one in flight at a time
                self._disarm_command = link.disarm()
        elif action is Action.FORCE_DISARM:
            self._disarm_command = link.disarm(force=True)
        elif action is Action.AUTOPILOT_LAND:
            link.land()
            self._event(t_s, "warn", "asked the autopilot to land on its own estimate")

    def _send_knock(self, knock: Any, t_s: float) -> None:
        for params in knock_command_params(knock):
            pending = self.knock_link.command_long(MAV_CMD_USER_1, params, retries=0)
            self._knock_commands.append((knock, pending))
        self._event(
            t_s,
            "info",
            f"knock {knock.impulse_Ns:g} N·s along {tuple(round(a, 3) for a in knock.axis)}",
        )
