"""The lockstep evaluator and the realtime station fly one station core: the same frames in,
the same SET_ATTITUDE_TARGET bytes out.

A lockstep flight records every frame the station core received (decoded, with its arrival
time) and every set-point payload it put on the command link. The realtime shell
(`GroundStation.run`, its select/poll loop, its link calls) is then flown on a fake clock,
a fake mocap source replaying those frames at their arrival times and a fake link that
packs each set-point with the link clock's `time_boot_ms`; its payloads must be the
lockstep's, byte for byte.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import pytest

from gcs.core.reference import Hover
from gcs.core.scenarios import Knock, Scenario
from gcs.eval.runner import Lockstep
from gcs.mavlink.link_records import VehicleStatus
from gcs.mavlink.setpoint import AttitudeTarget, ThrustSemantics, decode
from gcs.station.core import StationCore
from gcs.station.flight import GroundStation, StationSettings

SCENARIO = Scenario("parity", 4.0, Hover((0.0, 0.0, 0.8)), knocks=(Knock(2.0, 0.003),))
TARGET_IDS = (1, 1)


def _fly_lockstep(
    controller: str, drop_prob: float
) -> tuple[Lockstep, list[tuple[Any, float]], list[bytes]]:
    run = Lockstep(SCENARIO, controller, "paper", seed=4, mocap_drop_prob=drop_prob)
    frames: list[tuple[Any, float]] = []
    payloads: list[bytes] = []
    step, send = run.core.step, run.link.send

    def record_step(frame: Any, t_recv_s: float, link: Any) -> Any:
        frames.append((frame, t_recv_s))
        return step(frame, t_recv_s, link)

    def record_send(at_step: int, payload: bytes) -> None:
        payloads.append(payload)
        send(at_step, payload)

    run.core.step = record_step  # type: ignore[method-assign]
    run.link.send = record_send  # type: ignore[method-assign]
    run.advance()
    return run, frames, payloads


class _Clock:
    def __init__(self) -> None:
        self.t_s = 0.0
        self.exhausted = False

    def __call__(self) -> float:
        if self.exhausted:  # after the last frame: the drain's timeout must pass
            self.t_s += 0.05
        return self.t_s


@dataclass
class _Received:
    frame: Any
    t_recv_s: float


class _ReplayMocap:
    """Hands out the recorded frames, each at its arrival time; then stops the station.

    Between frames it stands for `select`'s timeout: a station waiting to resend its last
    command (a lost frame) wakes at that time with no frame."""

    def __init__(self, frames: list[tuple[Any, float]], clock: _Clock) -> None:
        self.frames = list(frames)
        self.clock = clock
        self.station: GroundStation | None = None

    def poll(self) -> _Received | None:
        if not self.frames:
            if not self.clock.exhausted and self.station is not None:
                self.clock.exhausted = True
                self.station.request_stop()
                self.station.request_stop()
            return None
        due_s = self.station.core.resend_due_s() if self.station is not None else None
        if due_s is not None and self.clock.t_s < due_s < self.frames[0][1]:
            self.clock.t_s = due_s
            return None
        frame, t_recv_s = self.frames.pop(0)
        self.clock.t_s = t_recv_s
        return _Received(frame, t_recv_s)

    def close(self) -> None:
        pass


@dataclass
class _Pending:
    done: bool = True
    accepted: bool = True
    result_name: str = "ACCEPTED"


class _FakeLink:
    """Always up and armed; packs set-points as `MavLink` does, on the loop's clock."""

    thrust_semantics = ThrustSemantics.TILTED
    can_transmit = True
    vehicle = None
    counters = None

    def __init__(self, clock: _Clock) -> None:
        self.clock = clock
        self.status = VehicleStatus(armed=True, last_heartbeat_s=0.0)
        self.payloads: list[bytes] = []
        self.knocks = 0
        self.resent_after_end = 0

    def send_setpoint(self, target: AttitudeTarget) -> bool:
        if self.clock.exhausted:  # the stall resends after the last frame: not in lockstep
            self.resent_after_end += 1
            return True
        time_boot_ms = round(self.clock() * 1e3)
        self.payloads.append(target.payload(time_boot_ms, *TARGET_IDS))
        return True

    def poll(self, now_s: float) -> int:
        self.status.last_heartbeat_s = now_s
        return 0

    def command_long(self, command: int, params: Any, retries: int = 0) -> _Pending:
        self.knocks += 1
        return _Pending()

    def close(self) -> None:
        pass


def _fly_realtime(run: Lockstep, frames: list[tuple[Any, float]]) -> tuple[_FakeLink, _FakeLink]:
    clock = _Clock()
    link = _FakeLink(clock)
    knock_link = _FakeLink(clock)
    mocap = _ReplayMocap(frames, clock)
    config = run.core.config
    core = StationCore(config, SCENARIO, semantics=ThrustSemantics.TILTED, airborne=True)
    settings = StationSettings(config=config, mission=SCENARIO, echo=None)
    station = GroundStation(settings, link, mocap, clock=clock, core=core, knock_link=knock_link)
    mocap.station = station
    station.run()
    return link, knock_link


@pytest.mark.parametrize(("controller", "drop_prob"), [("adrc", 0.0), ("lqr", 0.0), ("adrc", 0.2)])
def test_lockstep_and_realtime_shell_emit_byte_identical_setpoints(controller, drop_prob):
    run, frames, lockstep_payloads = _fly_lockstep(controller, drop_prob)
    assert not run.sim.truth().fallen and not run.stopped
    captured = SCENARIO.duration_s * 100
    assert len(frames) >= (1.0 - drop_prob - 0.1) * captured
    assert len(set(lockstep_payloads)) == len(lockstep_payloads)  # every one a new encoding
    link, knock_link = _fly_realtime(run, frames)
    assert link.payloads == lockstep_payloads
    # the mission's knock went out on the link the shell was given for knocks
    assert knock_link.knocks >= 1 and link.knocks == 0 and not knock_link.payloads
    sent_on_frames = len(lockstep_payloads) - run.resends
    if drop_prob > 0.0:
        assert run.resends > 5  # lost frames: the last command went out again on time
    else:
        assert run.resends == 0 and sent_on_frames >= 190  # 100 Hz frames, a 50 Hz link
    # what the vehicle decodes is an attitude and thrust set-point
    msg = decode(lockstep_payloads[-1])
    assert msg.type_mask == 7 and 0.0 < msg.thrust < 1.0
