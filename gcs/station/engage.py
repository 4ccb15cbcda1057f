"""Handing the vehicle to the ground station: the autopilot-specific engage sequences.

Real firmware is not ready when its first heartbeat arrives, and refuses to arm until its
estimators have converged (ArduPilot: tens of seconds). So the sequence first reads what
it needs (ArduPilot: GUID_OPTIONS; both: the hover thrust, unless configured), waits for
boot to finish (HEARTBEAT system_status STANDBY: a mode set earlier is overridden by
ArduPilot's INITIAL_MODE) and for the autopilot's own pre-arm checks to pass (SYS_STATUS's
pre-arm bit, where it reports one), and then asks for the mode and the arming. A refused
arming is retried until `arm_timeout_s` after the start, with the vehicle's own reasons
(its STATUSTEXT) in the history and in the final error.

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

import re
from enum import StrEnum
from typing import TYPE_CHECKING

from gcs.mavlink.link_records import PendingCommand, PendingParam
from gcs.station.link_commands import (
    ARDUCOPTER_MODE_GUIDED_NOGPS,
    GUID_OPTIONS_THRUST_BIT,
    MAV_RESULT_TEMPORARILY_REJECTED,
    PX4_MAIN_MODE_OFFBOARD,
)

if TYPE_CHECKING:
    from gcs.station.link import MavLink

# The parameter each autopilot keeps its hover thrust in (0..1, as SET_ATTITUDE_TARGET's
# thrust is read by it: PX4's thrust_norm, ArduPilot's level throttle).
HOVER_THRUST_PARAMS = {"px4": "MPC_THR_HOVER", "ardupilot": "MOT_THST_HOVER"}
HOVER_THRUST_RANGE = (0.05, 0.95)
# What ArduPilot needs streamed for readiness and landing (it streams nothing unasked).
_ARDUPILOT_STREAMS = ((1, 2.0), (245, 5.0))  # SYS_STATUS, EXTENDED_SYS_STATE (Hz)
# Vehicle messages that explain a refused arming.
_ARM_REASON = re.compile(r"arm|pre-?flight|prearm|not ready|denied|calibrat|ekf|gps", re.I)
MAX_REASONS = 4


class EngageState(StrEnum):
    WAIT_VEHICLE = "wait_vehicle"
    READ_GUID_OPTIONS = "read_guid_options"  # ArduPilot
    SET_GUID_OPTIONS = "set_guid_options"  # ArduPilot
    READ_HOVER_THRUST = "read_hover_thrust"
    WAIT_READY = "wait_ready"  # boot finished, the autopilot's pre-arm checks pass
    STREAMING = "streaming"  # PX4: waiting for enough set-point streaming
    SET_MODE = "set_mode"
    ARMING = "arming"
    ENGAGED = "engaged"
    FAILED = "failed"


class EngageSequence:
    """Mode switch and arming for the detected autopilot, advanced by `step(now_s)`.

    `arm_timeout_s` bounds the time from the first step to armed: boot, pre-arm checks and
    refused arming attempts all count. `read_hover_thrust` reads the autopilot's hover
    thrust parameter; the result is in `hover_thrust_norm` (None if it was not reported or
    out of range) and `hover_thrust_note` says which.
    """

    def __init__(
        self,
        link: MavLink,
        *,
        stream_before_mode_s: float = 1.0,
        vehicle_timeout_s: float = 10.0,
        stream_timeout_s: float = 10.0,
        max_attempts: int = 5,
        retry_delay_s: float = 0.5,
        arm_timeout_s: float = 60.0,
        arm_retry_s: float = 2.0,
        read_hover_thrust: bool = False,
        force_arm: bool = False,
    ) -> None:
        self.link = link
        self.stream_before_mode_s = stream_before_mode_s
        self.vehicle_timeout_s = vehicle_timeout_s
        self.stream_timeout_s = stream_timeout_s
        self.max_attempts = max_attempts
        self.retry_delay_s = retry_delay_s
        self.arm_timeout_s = arm_timeout_s
        self.arm_retry_s = arm_retry_s
        self.read_hover_thrust = read_hover_thrust
        self.force_arm = force_arm
        self.state = EngageState.WAIT_VEHICLE
        self.reason = ""
        self.autopilot: str | None = None
        self.hover_thrust_norm: float | None = None
        self.hover_thrust_note = ""
        # (now_s, state, note) for every transition, for the event log and telemetry.
        self.history: list[tuple[float, EngageState, str]] = []
        self._started_s: float | None = None
        self._state_since_s: float | None = None
        self._command: PendingCommand | None = None
        self._param: PendingParam | None = None
        self._attempts = 0
        self._retry_at_s: float | None = None
        self._waiting_since_s: float | None = None
        self._reasons: list[str] = []
        self._last_refusal = ""
        self._mode_accepted_s: float | None = None
        if hasattr(link, "add_listener"):
            link.add_listener("STATUSTEXT", self._on_statustext)

    @property
    def done(self) -> bool:
        return self.state in (EngageState.ENGAGED, EngageState.FAILED)

    @property
    def engaged(self) -> bool:
        return self.state is EngageState.ENGAGED

    @property
    def failed(self) -> bool:
        return self.state is EngageState.FAILED

    @property
    def reasons(self) -> list[str]:
        """The vehicle's latest distinct words on why it is not ready or refused to arm."""
        return list(self._reasons)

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
            self._started_s = now_s
            self._to(now_s, EngageState.WAIT_VEHICLE, "waiting for the vehicle's heartbeat")
        if self.link.status.link_lost:
            return self._fail(now_s, "vehicle heartbeat lost")
        state = self.state
        if state is EngageState.WAIT_VEHICLE:
            return self._wait_vehicle(now_s)
        if state is EngageState.READ_GUID_OPTIONS:
            return self._ardupilot_read(now_s)
        if state is EngageState.SET_GUID_OPTIONS:
            return self._ardupilot_set(now_s)
        if state is EngageState.READ_HOVER_THRUST:
            return self._hover_thrust_read(now_s)
        if self._past_arm_timeout(now_s):
            return self._fail(now_s, self._not_armable_reason())
        if state is EngageState.WAIT_READY:
            return self._wait_ready(now_s)
        if state is EngageState.STREAMING:
            return self._px4_streaming(now_s)
        if state is EngageState.SET_MODE:
            return self._await_command(now_s, "mode", self._request_mode, self._after_mode)
        if state is EngageState.ARMING:
            return self._arming(now_s)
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
        if vehicle.autopilot == "ardupilot":
            for msg_id, rate_hz in _ARDUPILOT_STREAMS:
                self.link.set_message_interval(msg_id, rate_hz)
            self._param = self.link.request_param("GUID_OPTIONS")
            return self._to(now_s, EngageState.READ_GUID_OPTIONS, "ArduPilot: reading GUID_OPTIONS")
        if vehicle.autopilot == "px4":
            return self._after_setup(now_s, "PX4")
        return self._fail(
            now_s,
            f"autopilot {vehicle.autopilot!r} (MAV_AUTOPILOT {vehicle.autopilot_id}) is neither "
            "PX4 nor ArduPilot: no engage sequence for it",
        )

    def _after_setup(self, now_s: float, note: str) -> EngageState:
        if self.read_hover_thrust:
            name = HOVER_THRUST_PARAMS[self.autopilot]
            self._param = self.link.request_param(name, timeout_s=0.5, retries=2)
            return self._to(now_s, EngageState.READ_HOVER_THRUST, f"{note}: reading {name}")
        return self._to(
            now_s, EngageState.WAIT_READY, f"{note}: waiting for the vehicle to be ready"
        )

    def _hover_thrust_read(self, now_s: float) -> EngageState:
        op = self._param
        if op is None or not op.done:
            return self.state
        name = HOVER_THRUST_PARAMS[self.autopilot]
        low, high = HOVER_THRUST_RANGE
        if op.value is None:
            self.hover_thrust_note = f"the vehicle did not report {name}"
        elif not low <= op.value <= high:
            self.hover_thrust_note = f"{name}={op.value:g} is outside {low:g}..{high:g}, not used"
        else:
            self.hover_thrust_norm = float(op.value)
            self.hover_thrust_note = f"from the vehicle's {name}"
        return self._to(
            now_s, EngageState.WAIT_READY, f"hover thrust: {self.hover_thrust_note}; waiting"
        )

    def _wait_ready(self, now_s: float) -> EngageState:
        ambiguous = self._other_autopilots()
        if ambiguous:
            return self._fail(now_s, ambiguous)
        status = self.link.status
        if not status.booted or status.prearm_ok is False:
            return self.state
        note = "booted" + (", pre-arm checks pass" if status.prearm_ok else "")
        if self.autopilot == "px4":
            return self._to(now_s, EngageState.STREAMING, f"{note}; streaming set-points first")
        return self._to(now_s, EngageState.SET_MODE, f"{note}; requesting GUIDED_NOGPS")

    def _other_autopilots(self) -> str:
        """Why not to arm when another autopilot is on the link and no system id is set.

        The vehicle is the first autopilot heard; a second one means the station cannot
        know it picked the right one (a forged heartbeat sent first would win).
        """
        identity = getattr(self.link, "identity", None)
        if identity is None or identity.required_sysid is not None:
            return ""
        others = sorted(identity.other_vehicle_sysids)
        if not others:
            return ""
        listed = ", ".join(str(n) for n in others)
        vehicle = self.link.vehicle
        mine = vehicle.system_id if vehicle is not None else "?"
        return (
            f"more than one autopilot on the link (system {mine}, and {listed}): set "
            "[station] vehicle_sysid (or --vehicle-sysid) to the one to fly"
        )

    def _past_arm_timeout(self, now_s: float) -> bool:
        return self._started_s is not None and now_s - self._started_s > self.arm_timeout_s

    def _not_armable_reason(self) -> str:
        if not self.link.status.booted:
            why = "it did not finish booting (HEARTBEAT system_status not STANDBY)"
        elif self.state is EngageState.WAIT_READY:
            why = "its pre-arm checks did not pass"
        elif self._last_refusal:
            why = f"arming {self._last_refusal}"
        else:
            why = f"stuck in {self.state}"
        said = "; ".join(self._reasons)
        return f"not armed within {self.arm_timeout_s:g} s: {why}" + (
            f"; vehicle says: {said}" if said else ""
        )

    def _on_statustext(self, msg) -> None:
        if self.done:
            return
        text = msg.text.decode("utf-8", "replace") if isinstance(msg.text, bytes) else msg.text
        text = text.rstrip("\x00").strip()
        if msg.severity <= 4 and _ARM_REASON.search(text) and text not in self._reasons:
            self._reasons.append(text)
            del self._reasons[:-MAX_REASONS]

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
        label = self._mode_label()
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

    def _arming(self, now_s: float) -> EngageState:
        """Arm; a refusal is retried every `arm_retry_s` until the arm timeout."""
        if self._command is None:
            if self._retry_at_s is not None and now_s < self._retry_at_s:
                return self.state
            if not self._in_mode():
                return self._to(
                    now_s,
                    EngageState.SET_MODE,
                    f"the vehicle left {self._mode_label()}, asking again",
                )
            self._retry_at_s = None
            self._attempts += 1
            self._command = self.link.arm(force=self.force_arm)
            return self.state
        cmd = self._command
        if not cmd.done:
            return self.state
        self._command = None
        if cmd.accepted:
            return self._to(now_s, EngageState.ENGAGED, "armed")
        if cmd.timed_out:
            return self._fail(now_s, f"arm: no COMMAND_ACK after {cmd.attempts} attempts")
        refusal = f"refused: {cmd.result_name} (attempt {self._attempts})"
        self._last_refusal = refusal
        said = "; ".join(self._reasons[-2:])
        self.history.append(
            (
                now_s,
                self.state,
                f"arm {refusal}, retrying" + (f"; vehicle says: {said}" if said else ""),
            )
        )
        self._retry_at_s = now_s + self.arm_retry_s
        return self.state

    def _in_mode(self) -> bool:
        """The last heartbeat shows the control mode (True until one came after the ACK)."""
        status = self.link.status
        accepted = self._mode_accepted_s
        if (
            accepted is None
            or status.last_heartbeat_s is None
            or status.last_heartbeat_s <= accepted
        ):
            return True
        if self.autopilot == "px4":
            return (status.custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD
        if self.autopilot == "ardupilot":
            return status.custom_mode == ARDUCOPTER_MODE_GUIDED_NOGPS
        return True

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

    def _after_mode(self, now_s: float) -> EngageState:
        self._mode_accepted_s = now_s
        return self._to(now_s, EngageState.ARMING, f"{self._mode_label()} accepted, arming")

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
            return self._after_setup(now_s, f"GUID_OPTIONS={current} has bit 3")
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
        return self._after_setup(now_s, f"GUID_OPTIONS={int(op.value)} confirmed")
