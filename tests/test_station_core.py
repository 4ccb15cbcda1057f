"""The station core on its own: the set-point encoding, the rate gate, and the supervisor's
decision acting on the frame it was made on."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs.core import frames
from gcs.core.reference import Hover
from gcs.core.scenarios import Scenario
from gcs.core.types import AttitudeCommand
from gcs.mavlink.setpoint import ThrustSemantics, decode, encode, thrust_semantics_for
from gcs.station.config import FlypendConfig
from gcs.station.core import StationCore, StationError
from gcs.station.supervisor import LinkState, Phase
from motion_capture.emitter import MocapSampler, poses_from_truth
from vehicle_sim.setpoint import AttitudeSetpoint, decode_set_attitude_target
from vehicle_sim.vehicle import QuadPendulumSim

LINK_UP = LinkState(heartbeat_age_s=0.0, armed=True, engaged=True, in_control=True, landed=False)
HOVER_M = (0.0, 0.0, 0.8)
MISSION = Scenario("hold", 10.0, Hover(HOVER_M))


def _cmd(quat_wxyz, thrust_norm=0.62, thrust_norm_level=0.6) -> AttitudeCommand:
    q = np.asarray(quat_wxyz, dtype=float)
    roll, pitch, yaw = frames.quat_to_euler(q)
    return AttitudeCommand(0.0, q, roll, pitch, yaw, thrust_norm, thrust_norm_level)


def _vehicle_decodes(target) -> AttitudeSetpoint:
    setpoint = decode_set_attitude_target(decode(target.payload(1234, 1, 1)))
    assert isinstance(setpoint, AttitudeSetpoint), setpoint
    return setpoint


def test_encode_takes_the_autopilots_thrust_and_the_vehicle_decodes_the_attitude():
    q = frames.euler_to_quat(0.1, -0.05, 0.7)
    cmd = _cmd(q)
    px4 = encode(cmd, thrust_semantics_for("px4"))
    ardupilot = encode(cmd, thrust_semantics_for("ardupilot"))
    assert thrust_semantics_for(None) is ThrustSemantics.TILTED
    assert px4.thrust == 0.62 and ardupilot.thrust == 0.6
    assert px4.q_ned == pytest.approx((q[0], q[1], -q[2], -q[3]))
    decoded = _vehicle_decodes(px4)
    np.testing.assert_allclose(decoded.quat_wxyz, q, atol=1e-6)  # float32 on the wire
    assert decoded.thrust == pytest.approx(0.62, abs=1e-7)
    # the same rotation with w < 0 goes out with w >= 0; a thrust above 1 is clamped
    flipped = encode(_cmd(-q, thrust_norm=1.4), ThrustSemantics.TILTED)
    assert flipped.q_ned == pytest.approx(px4.q_ned) and flipped.thrust == 1.0
    # `decode` reads the fields a vehicle's parser reads from the whole frame
    parsed = mavlink2.MAVLink(None).parse_char(bytearray(px4.frame(7, 255, 190, 1234, 1, 1)))
    mine = decode(px4.payload(1234, 1, 1))
    for name in ("time_boot_ms", "q", "thrust", "type_mask", "target_system", "body_yaw_rate"):
        assert getattr(mine, name) == getattr(parsed, name), name
    assert encode(_cmd(q, thrust_norm=math.nan), ThrustSemantics.TILTED) is None
    assert encode(_cmd((0.0, 0.0, 0.0, 0.0)), ThrustSemantics.TILTED) is None


class _Frames:
    """Camera frames of a vehicle hovering 10 cm beside the mission's point (so the
    mission's reference and a hold where it is differ), the pendulum at (r, 0)."""

    def __init__(self) -> None:
        self.sim = QuadPendulumSim()
        self.sampler = MocapSampler(seed=0)

    def frame(self, r_m: float):
        self.sim.reset(pos_m=(0.1, 0.0, 0.8), r_m=r_m, s_m=0.0)
        return self.sampler.sample(poses_from_truth(self.sim.truth()))


def test_the_rate_gate_sends_on_every_other_frame_at_100_hz():
    core = StationCore(FlypendConfig(), MISSION, airborne=True)
    core.start(0.0, LINK_UP)
    source = _Frames()
    sent = []
    for k in range(60):
        out = core.step(source.frame(0.0), 0.01 * (k + 1), LINK_UP)
        if out.setpoint is not None:
            sent.append(k)
    # the gate lets nothing through while the plausibility gate confirms the track
    first = sent[0]
    assert first >= 5 and sent == list(range(first, 60, 2))


def test_the_frame_the_pendulum_is_seen_fallen_already_commands_the_hover():
    # The supervisor sees each frame before its command is chosen: on the frame whose
    # lean passes fallen_lean_deg it switches to HOVER, and that frame's reference is
    # already the hover hold, not the mission's.
    config = FlypendConfig()
    core = StationCore(config, MISSION, airborne=True)
    core.start(0.0, LINK_UP)
    source = _Frames()
    length_m = config.control.pendulum_length_m
    fallen_r_m = length_m * math.sin(math.radians(config.station.fallen_lean_deg))
    t_s, r_m = 0.0, 0.0
    for _ in range(10):  # upright while the gate confirms the track
        t_s += 0.01
        out = core.step(source.frame(0.0), t_s, LINK_UP)
    assert out.supervisor.phase is Phase.MISSION and out.mission_time_s is not None
    while r_m <= fallen_r_m:
        r_m += 0.02
        t_s += 0.01
        out = core.step(source.frame(r_m), t_s, LINK_UP)
        if r_m <= fallen_r_m:
            assert out.supervisor.phase is Phase.MISSION
    assert out.supervisor.phase is Phase.HOVER
    assert out.mission_time_s is None
    np.testing.assert_allclose(out.reference.pos_m, out.measurement.pos_m, atol=1e-9)
    assert out.reference.pos_m[0] == pytest.approx(0.1)  # not the mission's (0, 0, 0.8)
    assert not out.supervisor.balancing_allowed
    assert any("pendulum fallen" in e.text for e in out.events)


@pytest.mark.parametrize("sim_time", [False, True])
def test_a_slow_frame_stream_is_a_wrong_rate_unless_the_frames_count_sim_time(sim_time):
    core = StationCore(FlypendConfig(), MISSION, airborne=True, frames_count_sim_time=sim_time)
    core.start(0.0, LINK_UP)
    source = _Frames()
    texts = []

    def fly() -> None:
        for k in range(60):  # consecutive frame numbers, 12 ms apart: 83 Hz, not 100
            out = core.step(source.frame(0.0), 0.012 * (k + 1), LINK_UP)
            texts.extend(e.text for e in out.events)

    if not sim_time:
        with pytest.raises(StationError, match="arrive at 83 Hz"):
            fly()
        return
    fly()
    assert any("83 % of real time" in t for t in texts)
