"""A motion-capture stream made of a SITL autopilot's simulated truth.

Software-in-the-loop firmware flies a simulated vehicle; the station needs that vehicle's
pose as a lab's tracker would send it. `SitlTruthSource` reads the firmware's own
ground truth over MAVLink (ArduPilot: SIM_STATE, PX4 SIH: HIL_STATE_QUATERNION), turns it
into world W (Z up, X north, Y west, origin on the floor under the vehicle at boot) and
`SitlTruthMocap` resamples it at a tracker's fixed rate into Vicon datagrams, through the
project's codec. It models no tracker noise or latency: it is the truth, on time.

Both messages give the position as integer latitude and longitude (1e-7 degree: 11 mm
north, less east), a step a tracker does not have and a position loop would chase. So the
position is the truth's velocity integrated, pulled to the fixes with a time constant of
`POSITION_BLEND_S`: drift-free, and smooth to well under a millimetre.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from dataclasses import dataclass

os.environ["MAVLINK20"] = "1"

import numpy as np
from pymavlink import mavutil

from gcs.core import frames
from motion_capture.vicon_udp import ViconFrame, encode, object_from_pose

EARTH_RADIUS_M = 6_378_137.0
MSG_SIM_STATE = 108
MSG_HIL_STATE_QUATERNION = 115
MAV_CMD_SET_MESSAGE_INTERVAL = 511
TRUTH_RATE_HZ = 200.0
POSITION_BLEND_S = 0.5


@dataclass(frozen=True)
class TruthPose:
    t_s: float  # monotonic time of arrival
    pos_m: tuple[float, float, float]  # W
    quat_wxyz: tuple[float, float, float, float]  # body -> W


class LocalTangentPlane:
    """Geodetic -> local W about the first fix (flat Earth: metres over a room)."""

    def __init__(self) -> None:
        self._origin: tuple[float, float, float] | None = None

    def to_w(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        if self._origin is None:
            self._origin = (lat_deg, lon_deg, alt_m)
        lat0, lon0, alt0 = self._origin
        north = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
        east = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        x, y, z = frames.ned_to_w(np.array([north, east, -(alt_m - alt0)])).tolist()
        return x, y, z


@dataclass(frozen=True)
class TruthSample:
    """One truth message in W: the quantised fix, the velocity and the attitude."""

    pos_m: np.ndarray
    vel_m_s: np.ndarray
    quat_wxyz: np.ndarray


def sample_from_message(msg, plane: LocalTangentPlane) -> TruthSample | None:
    """The W state in a SIM_STATE or HIL_STATE_QUATERNION message, None for others."""
    mtype = msg.get_type()
    if mtype == "SIM_STATE":
        lat = msg.lat_int * 1e-7 if msg.lat_int else msg.lat
        lon = msg.lon_int * 1e-7 if msg.lon_int else msg.lon
        q_ned = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=float)
        alt = float(msg.alt)
        vel_ned = np.array([msg.vn, msg.ve, msg.vd], dtype=float)
    elif mtype == "HIL_STATE_QUATERNION":
        lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
        q_ned = np.asarray(msg.attitude_quaternion, dtype=float)
        vel_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=float) * 1e-2
    else:
        return None
    if not (np.all(np.isfinite(q_ned)) and np.all(np.isfinite(vel_ned))):
        return None
    if np.linalg.norm(q_ned) < 0.5:
        return None
    q_w = frames.quat_normalize(frames.quat_ned_to_w(q_ned))
    pos = np.array(plane.to_w(lat, lon, alt))
    return TruthSample(pos, frames.ned_to_w(vel_ned), q_w)


class PositionBlend:
    """Velocity integrated between fixes, pulled to each fix with time constant tau_s."""

    def __init__(self, tau_s: float = POSITION_BLEND_S) -> None:
        self.tau_s = tau_s
        self._pos: np.ndarray | None = None
        self._vel = np.zeros(3)
        self._t_s = 0.0

    def update(self, t_s: float, fix_m: np.ndarray, vel_m_s: np.ndarray) -> np.ndarray:
        if self._pos is None:
            self._pos = np.array(fix_m, dtype=float)
        else:
            dt = min(max(t_s - self._t_s, 0.0), 0.1)
            predicted = self._pos + 0.5 * (self._vel + vel_m_s) * dt
            self._pos = predicted + min(dt / self.tau_s, 1.0) * (fix_m - predicted)
        self._vel = np.array(vel_m_s, dtype=float)
        self._t_s = t_s
        return self._pos


def _message_time_s(msg, arrival_s: float) -> float:
    """PX4 stamps HIL_STATE_QUATERNION with its clock; SIM_STATE has only its arrival."""
    usec = getattr(msg, "time_usec", None)
    return usec * 1e-6 if usec else arrival_s


class SitlTruthSource:
    """The firmware's truth over a MAVLink connection, newest pose kept.

    `conn` is a pymavlink connection string to a link of the firmware that the station
    does not use (ArduPilot: a second SERIALn; PX4: `udpout:` to its GCS link's local port).
    """

    def __init__(self, conn: str, rate_hz: float = TRUTH_RATE_HZ) -> None:
        self._mav = mavutil.mavlink_connection(
            conn, dialect="ardupilotmega", source_system=254, source_component=191
        )
        self._rate_hz = rate_hz
        self._plane = LocalTangentPlane()
        self._blend = PositionBlend()
        self._requested_at_s = -math.inf
        self.pose: TruthPose | None = None
        self.truth_messages = 0
        self.autopilot: int | None = None
        self._target: tuple[int, int] | None = None

    def _request(self, now_s: float, stale: bool) -> None:
        self._requested_at_s = now_s
        mav = self._mav.mav
        mav.heartbeat_send(6, 8, 0, 0, 4)  # a GCS: udpout links learn our address from it
        if not stale or self._target is None:
            return  # PX4 SITL's system id is 1 + its instance: ask only once it is known
        msg_id = MSG_HIL_STATE_QUATERNION if self.autopilot == 12 else MSG_SIM_STATE
        interval_us = 1e6 / self._rate_hz
        mav.command_long_send(
            *self._target, MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us, 0, 0, 0, 0, 0
        )

    def poll(self, now_s: float) -> TruthPose | None:
        while True:
            try:
                msg = self._mav.recv_msg()
            except (OSError, ValueError):
                break
            if msg is None:
                break
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.autopilot = msg.autopilot
                self._target = (msg.get_srcSystem(), 1)
            sample = sample_from_message(msg, self._plane)
            if sample is not None:
                pos = self._blend.update(_message_time_s(msg, now_s), sample.pos_m, sample.vel_m_s)
                self.pose = TruthPose(now_s, tuple(pos.tolist()), tuple(sample.quat_wxyz.tolist()))
                self.truth_messages += 1
        if now_s - self._requested_at_s > 1.0:
            self._request(now_s, stale=self.pose is None or now_s - self.pose.t_s > 0.5)
        return self.pose

    def fileno(self) -> int:
        return self._mav.fd

    def close(self) -> None:
        self._mav.close()


class SitlTruthMocap:
    """Vicon datagrams of the truth at `rate_hz`, to `dest` (host, port), in a thread."""

    def __init__(
        self,
        source: SitlTruthSource,
        dest: tuple[str, int],
        *,
        object_name: str = "quad",
        rate_hz: float = 100.0,
    ) -> None:
        self.source = source
        self.dest = dest
        self.object_name = object_name
        self.period_s = 1.0 / rate_hz
        self.frames_sent = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._stop = threading.Event()
        self._paused = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sitl-truth-mocap", daemon=True)

    def start(self) -> SitlTruthMocap:
        self._thread.start()
        return self

    def pause(self, paused: bool = True) -> None:
        """Stop sending frames (tracking lost), or send again."""
        if paused:
            self._paused.set()
        else:
            self._paused.clear()

    def _run(self) -> None:
        t0_s = time.monotonic()
        frame_number = 0
        while not self._stop.is_set():
            now = time.monotonic()
            pose = self.source.poll(now)
            due = int((now - t0_s) / self.period_s)  # frame numbers count tracker time
            if due > frame_number:
                frame_number = due
                if pose is not None and not self._paused.is_set():
                    obj = object_from_pose(self.object_name, pose.pos_m, pose.quat_wxyz)
                    frame = ViconFrame(frame_number, {self.object_name: obj})
                    try:
                        self._sock.sendto(encode(frame), self.dest)
                        self.frames_sent += 1
                    except OSError:
                        pass
            next_s = t0_s + (frame_number + 1) * self.period_s
            time.sleep(max(0.0, min(next_s - time.monotonic(), 0.002)))

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self._sock.close()
        self.source.close()
