"""The SITL-truth mocap stream against a scripted firmware on loopback (no real firmware)."""

from __future__ import annotations

import math
import os
import socket
import time

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as apm

from gcs.core import frames
from motion_capture.sitl_truth import (
    EARTH_RADIUS_M,
    MSG_HIL_STATE_QUATERNION,
    MSG_SIM_STATE,
    LocalTangentPlane,
    PositionBlend,
    SitlTruthMocap,
    SitlTruthSource,
    sample_from_message,
)
from motion_capture.vicon_udp import decode

LAT0, LON0, ALT0 = -35.363261, 149.165230, 584.0


class ScriptedFirmware:
    """A vehicle moving east at `speed_m_s`, reporting its truth as the firmware would."""

    def __init__(self, port: int, autopilot: int, sysid: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.dest = ("127.0.0.1", port)
        self.mav = apm.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.autopilot = autopilot
        self.requests: list[tuple[int, int, int]] = []  # (target sysid, msg id, interval us)

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def truth(self, t_s: float, speed_m_s: float, roll_rad: float):
        east = speed_m_s * t_s
        lat, lon = LAT0, LON0 + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(LAT0))))
        q_ned = frames.quat_w_to_ned(frames.euler_to_quat(roll_rad, 0.0, 0.0))
        if self.autopilot == 12:
            return apm.MAVLink_hil_state_quaternion_message(
                int(t_s * 1e6), q_ned.tolist(), 0, 0, 0, round(lat * 1e7), round(lon * 1e7),
                int(ALT0 * 1e3), 0, round(speed_m_s * 100), 0, 0, 0, 0, 0, 0,
            )  # fmt: skip
        w, x, y, z = q_ned.tolist()
        return apm.MAVLink_sim_state_message(
            w, x, y, z, roll_rad, 0, 0, 0, 0, -9.8, 0, 0, 0, lat, lon, ALT0, 0, 0,
            0.0, speed_m_s, 0.0, round(lat * 1e7), round(lon * 1e7),
        )  # fmt: skip

    def read_requests(self) -> None:
        parser = apm.MAVLink(None)
        while True:
            try:
                data = self.sock.recv(2048)
            except BlockingIOError:
                return
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "COMMAND_LONG" and msg.command == 511:
                    self.requests.append((msg.target_system, int(msg.param1), int(msg.param2)))

    def close(self) -> None:
        self.sock.close()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    ("autopilot", "msg_id"), [(3, MSG_SIM_STATE), (12, MSG_HIL_STATE_QUATERNION)]
)
def test_truth_requested_from_the_heartbeats_system_and_smoothed(autopilot, msg_id):
    port = _free_port()
    source = SitlTruthSource(f"udpin:127.0.0.1:{port}")
    fw = ScriptedFirmware(port, autopilot, sysid=4)  # PX4 SITL instance 3 is system 4
    speed, roll = 0.1, math.radians(3.0)
    errors = []
    try:
        t0 = time.monotonic()
        fw.send(apm.MAVLink_heartbeat_message(2, autopilot, 0, 0, 3, 3))
        while time.monotonic() - t0 < 4.0:
            t = time.monotonic() - t0
            if fw.requests:  # like ArduPilot: nothing streamed until asked
                fw.send(fw.truth(t, speed, roll))
            if int(t * 10) % 5 == 0:
                fw.send(apm.MAVLink_heartbeat_message(2, autopilot, 0, 0, 3, 3))
            pose = source.poll(time.monotonic())
            if pose is not None and t > 3.0:
                # W: east is -y. The fix steps by 1e-7 degree (~9 mm east here).
                errors.append(pose.pos_m[1] - (-speed * (time.monotonic() - t0)))
            fw.read_requests()
            time.sleep(0.005)
    finally:
        fw.close()
        source.close()
    assert fw.requests and all(r[0] == 4 and r[1] == msg_id for r in fw.requests)
    assert pose is not None
    np.testing.assert_allclose(frames.quat_to_euler(np.array(pose.quat_wxyz))[0], roll, atol=1e-6)
    step_m = math.radians(1e-7) * EARTH_RADIUS_M * math.cos(math.radians(LAT0))
    assert step_m > 0.009
    # Smooth to well under the fix's step; what is left is the time stamps' jitter.
    assert np.std(errors) < 0.15 * step_m, np.std(errors)
    assert abs(np.mean(errors)) < 3e-3


def test_position_blend_is_drift_free_with_a_biased_velocity():
    blend = PositionBlend(tau_s=0.5)
    for i in range(2000):  # 10 s at 200 Hz, velocity 5 cm/s wrong, fix at the origin
        pos = blend.update(i * 0.005, np.zeros(3), np.array([0.05, 0.0, 0.0]))
    assert abs(pos[0]) < 0.05 * 0.5 * 1.1  # settles at bias * tau, does not grow


def test_plane_maps_north_east_down_to_world():
    plane = LocalTangentPlane()
    assert plane.to_w(LAT0, LON0, ALT0) == (0.0, 0.0, 0.0)
    x, y, z = plane.to_w(LAT0 + 1e-5, LON0, ALT0 + 1.0)
    assert x == pytest.approx(1.113, abs=2e-3) and y == 0.0 and z == pytest.approx(1.0)
    _, y, _ = plane.to_w(LAT0, LON0 + 1e-5, ALT0)
    assert y < -0.9  # east is -Y in W (Y left)


def test_non_truth_and_bad_messages_are_ignored():
    plane = LocalTangentPlane()
    assert sample_from_message(apm.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3), plane) is None
    bad = apm.MAVLink_sim_state_message(*([math.nan] * 4), *([0] * 19))
    assert sample_from_message(bad, plane) is None


def test_truth_mocap_sends_decodable_frames_at_its_rate():
    class StillSource:
        truth_messages = 0

        def poll(self, now_s):
            from motion_capture.sitl_truth import TruthPose

            return TruthPose(now_s, (0.1, -0.2, 0.8), (1.0, 0.0, 0.0, 0.0))

        def close(self):
            pass

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(1.0)
    stream = SitlTruthMocap(StillSource(), rx.getsockname(), object_name="quad", rate_hz=100.0)
    stream.start()
    try:
        got = [decode(rx.recv(4096)) for _ in range(50)]
    finally:
        stream.close()
        rx.close()
    numbers = [f.frame_number for f in got]
    assert numbers == sorted(numbers) and len(set(numbers)) == 50
    span = numbers[-1] - numbers[0]
    assert 49 <= span <= 60  # frame numbers count tracker time at 100 Hz
    np.testing.assert_allclose(got[-1].objects["quad"].pos_m, (0.1, -0.2, 0.8), atol=1e-6)
