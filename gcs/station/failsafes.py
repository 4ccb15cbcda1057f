"""The supervisor's failsafes, checked before each step's phase logic:

- a body missing from the stream longer than `estimate_timeout_s`: fly on the estimate;
  longer than `mocap_lost_land_s`: the vehicle -> `autopilot_land`, the pendulum -> land;
- pendulum fallen (leaning more than `fallen_lean_deg`): stop balancing, hover, land;
- geofence breach: land; vehicle heartbeat lost: `aborted`; disarmed or out of the
  station's control mode in the air: done; interrupt (Ctrl-C): land, then done.

`Failsafes` is mixed into `gcs.station.supervisor.Supervisor`.
"""

from __future__ import annotations

import math
from typing import Any

from gcs.station.supervisor_types import AIRBORNE, Action, LinkState, Phase


class Failsafes:
    """The failsafe half of the supervisor (mixed into `Supervisor`)."""

    config: Any
    phase: Phase
    require_pendulum: bool
    interrupted: bool
    fell: bool
    _vehicle: Any
    _pendulum: Any
    _pos_m: tuple[float, float, float] | None
    _lean_rad: float | None
    _link_seen: bool
    _interrupt_pending: bool
    _on_estimate: bool
    _balancing_off: bool
    _actions: list[Action]

    def _event(self, t_s: float, text: str, level: str = "info") -> None:
        raise NotImplementedError

    def _go(self, t_s: float, phase: Phase, reason: str, level: str = "info") -> None:
        raise NotImplementedError

    def _failsafe(self, t_s: float, phase: Phase, reason: str) -> None:
        raise NotImplementedError

    def _heartbeat_lost(self, link: LinkState) -> bool:
        if link.heartbeat_age_s is None:
            return False
        return link.heartbeat_age_s > self.config.heartbeat_timeout_s

    def _check_failsafes(self, t_s: float, link: LinkState) -> None:
        cfg = self.config
        if link.heartbeat_age_s is not None and not self._heartbeat_lost(link):
            if not self._link_seen:
                self._event(t_s, "vehicle heartbeat received")
            self._link_seen = True
        if self._link_seen and self._heartbeat_lost(link):
            self._failsafe(
                t_s, Phase.ABORTED, f"vehicle heartbeat lost for {link.heartbeat_age_s:.1f} s"
            )
            return
        if self._interrupt_pending:
            self._interrupt_pending = False
            if not self.interrupted:
                self.interrupted = True
                self._event(t_s, "interrupted by the user", "warn")
                if self.phase in AIRBORNE and self.phase is not Phase.LAND:
                    self._go(t_s, Phase.LAND, "interrupted")
                elif self.phase in (Phase.PREFLIGHT, Phase.ARMING):
                    if link.armed:
                        self._go(t_s, Phase.LAND, "interrupted while arming")
                    else:
                        self._go(t_s, Phase.DONE, "interrupted before take-off")
                        return

        flying = self.phase in AIRBORNE
        if flying and not link.armed:
            self._failsafe(t_s, Phase.DONE, "the vehicle was disarmed during the flight")
            return
        if flying and link.in_control is False:
            mode = f" ({link.mode})" if link.mode else ""
            self._failsafe(t_s, Phase.DONE, f"the vehicle left the station's control mode{mode}")
            return
        vehicle_age = self._vehicle.age_s(t_s)
        pendulum_age = self._pendulum.age_s(t_s) if self.require_pendulum else 0.0
        if flying or self.phase is Phase.ARMING:
            missing = max(vehicle_age, pendulum_age if self._balancing_wanted() else 0.0)
            if missing > cfg.estimate_timeout_s and not self._on_estimate:
                self._on_estimate = True
                body = "vehicle" if vehicle_age >= pendulum_age else "pendulum"
                self._event(t_s, f"{body} missing from mocap: flying on the estimate", "warn")
            elif missing <= cfg.estimate_timeout_s and self._on_estimate:
                self._on_estimate = False
                self._event(t_s, "mocap back")
        if self.phase is Phase.ARMING and vehicle_age > cfg.mocap_lost_land_s:
            if link.armed:
                self._failsafe(t_s, Phase.DISARM, "vehicle lost from mocap while arming")
            else:
                self._failsafe(t_s, Phase.ABORTED, "vehicle lost from mocap while arming")
            return
        if not flying:
            return
        if vehicle_age > cfg.mocap_lost_land_s:
            self._failsafe(
                t_s, Phase.AUTOPILOT_LAND, f"vehicle missing from mocap for {vehicle_age:.2f} s"
            )
            return
        if self._balancing_wanted() and pendulum_age > cfg.mocap_lost_land_s:
            self._balancing_off = True
            self._failsafe(t_s, Phase.LAND, f"pendulum missing from mocap for {pendulum_age:.2f} s")
            return
        fallen = self._lean_rad is not None and self._lean_rad > math.radians(cfg.fallen_lean_deg)
        if (
            fallen
            and self._balancing_wanted()
            and self.phase not in (Phase.TAKEOFF, Phase.WAIT_BALANCE, Phase.MISSION)
        ):
            self._balancing_off = True
            self._event(t_s, "pendulum fallen: balancing off", "warn")
        elif fallen and self._balancing_wanted():
            self.fell = True
            self._balancing_off = True
            self._failsafe(
                t_s, Phase.HOVER, f"pendulum fallen ({math.degrees(self._lean_rad):.0f} deg)"
            )
            return
        if (
            self._pos_m is not None
            and self.phase is not Phase.LAND
            and not cfg.geofence.contains(self._pos_m)
        ):
            x, y, z = self._pos_m
            self._failsafe(t_s, Phase.LAND, f"geofence breach at ({x:.2f}, {y:.2f}, {z:.2f}) m")

    def _balancing_wanted(self) -> bool:
        return self.require_pendulum and not self._balancing_off
