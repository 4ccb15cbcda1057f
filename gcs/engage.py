"""Handing the vehicle to the ground station: the autopilot-specific engage sequences.

PX4: set-points must already stream (> 2 Hz for about 1 s) before OFFBOARD is accepted,
so the sequence waits for `stream_before_mode_s` of streaming, requests OFFBOARD (again,
after `retry_delay_s`, while PX4 answers TEMPORARILY_REJECTED), then arms.
ArduPilot Copter: SET_ATTITUDE_TARGET's thrust is a climb rate unless GUID_OPTIONS bit 3 is
set, so the sequence reads GUID_OPTIONS, sets bit 3 if clear (keeping the other bits) and
waits for the vehicle to confirm, then GUIDED_NOGPS, then arms.

The control loop keeps streaming set-points and calls `step(now_s)` each frame (after
`MavLink.poll`); nothing here blocks.
"""

from __future__ import annotations

from enum import StrEnum
from typing import TYPE_CHECKING

from gcs.link import (
    GUID_OPTIONS_THRUST_BIT,
    MAV_RESULT_TEMPORARILY_REJECTED,
    PendingCommand,
    PendingParam,
)

if TYPE_CHECKING:
    from gcs.link import MavLink


class EngageState(StrEnum):
    WAIT_VEHICLE = "wait_vehicle"
    STREAMING = "streaming"  # PX4: waiting for enough set-point streaming
    READ_GUID_OPTIONS = "read_guid_options"  # ArduPilot
    SET_GUID_OPTIONS = "set_guid_options"  # ArduPilot
    SET_MODE = "set_mode"
    ARMING = "arming"
    ENGAGED = "engaged"
    FAILED = "failed"


class EngageSequence:
    """Mode switch and arming for the detected autopilot, advanced by `step(now_s)`."""

    def __init__(
        self,
        link: MavLink,
        *,
        stream_before_mode_s: float = 1.0,
        vehicle_timeout_s: float = 10.0,
        stream_timeout_s: float = 10.0,
        max_attempts: int = 5,
        retry_delay_s: float = 0.5,
        force_arm: bool = False,
    ) -> None:
        self.link = link
        self.stream_before_mode_s = stream_before_mode_s
        self.vehicle_timeout_s = vehicle_timeout_s
        self.stream_timeout_s = stream_timeout_s
        self.max_attempts = max_attempts
        self.retry_delay_s = retry_delay_s
        self.force_arm = force_arm
        self.state = EngageState.WAIT_VEHICLE
        self.reason = ""
        self.autopilot: str | None = None
        # (now_s, state, note) for every transition, for the event log and telemetry.
        self.history: list[tuple[float, EngageState, str]] = []
        self._state_since_s: float | None = None
        self._command: PendingCommand | None = None
        self._param: PendingParam | None = None
        self._attempts = 0
        self._retry_at_s: float | None = None
        self._waiting_since_s: float | None = None

    @property
    def done(self) -> bool:
        return self.state in (EngageState.ENGAGED, EngageState.FAILED)

    @property
    def engaged(self) -> bool:
        return self.state is EngageState.ENGAGED

    @property
    def failed(self) -> bool:
        return self.state is EngageState.FAILED

    def _to(self, now_s: float, state: EngageState, note: str = "") -> EngageState:
        self.state = state
        self._state_since_s = now_s
        self.history.append((now_s, state, note))
        return state

    def _fail(self, now_s: float, reason: str) -> EngageState:
        self.reason = reason
        return self._to(now_s, EngageState.FAILED, reason)

    def step(self, now_s: float) -> EngageState:
        if self.done:
            return self.state
        if self._state_since_s is None:
            self._to(now_s, EngageState.WAIT_VEHICLE, "waiting for the vehicle's heartbeat")
        if self.link.status.link_lost:
            return self._fail(now_s, "vehicle heartbeat lost")
        state = self.state
        if state is EngageState.WAIT_VEHICLE:
            return self._wait_vehicle(now_s)
        if state is EngageState.STREAMING:
            return self._px4_streaming(now_s)
        if state is EngageState.READ_GUID_OPTIONS:
            return self._ardupilot_read(now_s)
        if state is EngageState.SET_GUID_OPTIONS:
            return self._ardupilot_set(now_s)
        if state is EngageState.SET_MODE:
            return self._await_command(now_s, "mode", self._request_mode, self._after_mode)
        if state is EngageState.ARMING:
            return self._await_command(now_s, "arm", self._request_arm, self._after_arm)
        return self.state

    # -- shared -------------------------------------------------------------------------------

    def _wait_vehicle(self, now_s: float) -> EngageState:
        vehicle = self.link.vehicle
        if vehicle is None:
            if now_s - self._state_since_s > self.vehicle_timeout_s:
                return self._fail(
                    now_s, f"no vehicle heartbeat within {self.vehicle_timeout_s:g} s"
                )
            return self.state
        self.autopilot = vehicle.autopilot
        if vehicle.autopilot == "px4":
            return self._to(now_s, EngageState.STREAMING, "PX4: streaming set-points first")
        if vehicle.autopilot == "ardupilot":
            self._param = self.link.request_param("GUID_OPTIONS")
            return self._to(now_s, EngageState.READ_GUID_OPTIONS, "ArduPilot: reading GUID_OPTIONS")
        return self._fail(
            now_s,
            f"autopilot {vehicle.autopilot!r} (MAV_AUTOPILOT {vehicle.autopilot_id}) is neither "
            "PX4 nor ArduPilot: no engage sequence for it",
        )

    def _await_command(self, now_s, what, request, after) -> EngageState:
        if self._command is None:
            if self._retry_at_s is not None and now_s < self._retry_at_s:
                return self.state
            if not self._ready_to_request(now_s):
                if self._waiting_since_s is None:
                    self._waiting_since_s = now_s
                elif now_s - self._waiting_since_s > self.stream_timeout_s:
                    return self._fail(
                        now_s,
                        f"set-points stopped streaming for {self.stream_timeout_s:g} s "
                        "before OFFBOARD",
                    )
                return self.state
            self._waiting_since_s = None
            self._retry_at_s = None
            self._attempts += 1
            self._command = request()
            return self.state
        cmd = self._command
        if not cmd.done:
            return self.state
        self._command = None
        label = self._mode_label() if what == "mode" else "arm"
        if cmd.accepted:
            self._attempts = 0
            return after(now_s)
        if cmd.timed_out:
            return self._fail(now_s, f"{label}: no COMMAND_ACK after {cmd.attempts} attempts")
        if cmd.result == MAV_RESULT_TEMPORARILY_REJECTED and self._attempts < self.max_attempts:
            self._retry_at_s = now_s + self.retry_delay_s
            self.history.append((now_s, self.state, f"{label} TEMPORARILY_REJECTED, retrying"))
            return self.state
        return self._fail(now_s, f"{label} refused: {cmd.result_name} (attempt {self._attempts})")

    def _ready_to_request(self, now_s: float) -> bool:
        if self.autopilot == "px4" and self.state is EngageState.SET_MODE:
            # Never ask for OFFBOARD unless the stream is (still) long enough.
            return self.link.setpoint_stream_s(now_s) >= self.stream_before_mode_s
        return True

    def _mode_label(self) -> str:
        return "OFFBOARD" if self.autopilot == "px4" else "GUIDED_NOGPS"

    def _request_mode(self) -> PendingCommand:
        if self.autopilot == "px4":
            return self.link.set_mode_offboard()
        return self.link.set_mode_guided_nogps()

    def _request_arm(self) -> PendingCommand:
        return self.link.arm(force=self.force_arm)

    def _after_mode(self, now_s: float) -> EngageState:
        return self._to(now_s, EngageState.ARMING, f"{self._mode_label()} accepted, arming")

    def _after_arm(self, now_s: float) -> EngageState:
        return self._to(now_s, EngageState.ENGAGED, "armed")

    # -- PX4 --------------------------------------------------------------------------------

    def _px4_streaming(self, now_s: float) -> EngageState:
        if self.link.setpoint_stream_s(now_s) >= self.stream_before_mode_s:
            return self._to(
                now_s, EngageState.SET_MODE, "set-points streaming, requesting OFFBOARD"
            )
        if now_s - self._state_since_s > self.stream_timeout_s:
            return self._fail(
                now_s,
                f"set-points did not stream for {self.stream_before_mode_s:g} s within "
                f"{self.stream_timeout_s:g} s",
            )
        return self.state

    # -- ArduPilot --------------------------------------------------------------------------

    def _ardupilot_read(self, now_s: float) -> EngageState:
        op = self._param
        if op is None or not op.done:
            return self.state
        if op.value is None:
            return self._fail(now_s, f"GUID_OPTIONS: no PARAM_VALUE after {op.attempts} attempts")
        current = int(op.value)
        if current & GUID_OPTIONS_THRUST_BIT:
            return self._to(now_s, EngageState.SET_MODE, f"GUID_OPTIONS={current} has bit 3")
        wanted = current | GUID_OPTIONS_THRUST_BIT
        self._param = self.link.set_param("GUID_OPTIONS", wanted)
        return self._to(now_s, EngageState.SET_GUID_OPTIONS, f"GUID_OPTIONS {current} -> {wanted}")

    def _ardupilot_set(self, now_s: float) -> EngageState:
        op = self._param
        if op is None or not op.done:
            return self.state
        if op.value is None:
            return self._fail(
                now_s, f"GUID_OPTIONS: set not confirmed after {op.attempts} attempts"
            )
        if not op.accepted:
            return self._fail(
                now_s, f"vehicle kept GUID_OPTIONS={int(op.value)} (asked {int(op.requested)})"
            )
        return self._to(now_s, EngageState.SET_MODE, f"GUID_OPTIONS={int(op.value)} confirmed")
