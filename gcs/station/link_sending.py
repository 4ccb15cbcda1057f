"""The link's send side: the SET_ATTITUDE_TARGET set-points (encoded by
`gcs.mavlink.setpoint`), ODOMETRY, and the tlog of everything sent. `LinkSending` is mixed
into `gcs.station.link.MavLink`.
"""

from __future__ import annotations

import contextlib
import math
import os
import struct
import time
from collections.abc import Sequence
from typing import Any, Protocol

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported, or signing breaks

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from gcs.core import frames
from gcs.mavlink.setpoint import (
    AttitudeTarget,
    ThrustSemantics,
    thrust_semantics_for,
)
from gcs.mavlink.setpoint import encode as encode_setpoint
from gcs.station.link_reading import SETPOINT_STREAM_GAP_S, LinkAttributes

_NAN21 = [math.nan] + [0.0] * 20


class AttitudeCommandLike(Protocol):
    """What `send_attitude_target` reads from `gcs.core.types.AttitudeCommand`."""

    t_s: float
    quat_wxyz: Any
    thrust_norm: float
    thrust_norm_level: float


class LinkSending(LinkAttributes):
    """The send half of `gcs.station.link.MavLink`."""

    # -- sending ----------------------------------------------------------------------------

    def _on_sent(self, msg: Any) -> None:
        self.counters.sent += 1
        if self._tlog is not None:
            self._write_tlog(msg.get_msgbuf())

    def _write_tlog(self, frame: bytes | bytearray) -> None:
        if self._tlog_setpoints:
            self._flush_setpoint_tlog()
        usec = int(time.time() * 1.0e6) & ~3
        try:
            self._tlog.write(struct.pack(">Q", usec) + bytes(frame))  # type: ignore[union-attr]
        except (OSError, AttributeError) as exc:  # AttributeError: it failed just before
            self._tlog_failed(exc)

    def _flush_setpoint_tlog(self) -> None:
        """Write the set-points sent since the last tlog write (stamped when sent)."""
        pending, self._tlog_setpoints = self._tlog_setpoints, []
        try:
            write = self._tlog.write  # type: ignore[union-attr]
            for sent_s, frame in pending:
                write(struct.pack(">Q", int(sent_s * 1.0e6) & ~3) + frame)
        except (OSError, AttributeError) as exc:
            self._tlog_failed(exc)

    def _tlog_failed(self, exc: Exception) -> None:
        """A tlog write failed (a full disk): the tlog stops there, the link goes on.
        `tlog_error` tells the station, which warns and reports the file incomplete."""
        if isinstance(exc, OSError) and self.tlog_error is None:
            self.tlog_error = f"{self.tlog_path}: {exc.strerror or exc}"
        tlog, self._tlog = self._tlog, None
        self._tlog_setpoints = []
        if tlog is not None:
            with contextlib.suppress(OSError):
                tlog.close()

    def _target(self) -> tuple[int, int]:
        if self.vehicle is None:
            return 1, 1  # PX4's and ArduPilot's default ids
        return self.vehicle.system_id, self.vehicle.component_id

    @property
    def thrust_semantics(self) -> ThrustSemantics:
        """How the vehicle reads SET_ATTITUDE_TARGET's thrust (PX4's until it is known)."""
        vehicle = self.vehicle
        return thrust_semantics_for(vehicle.autopilot if vehicle is not None else None)

    def send_attitude_target(self, cmd: AttitudeCommandLike) -> bool:
        """`cmd` encoded in the vehicle's thrust semantics, sent (`send_setpoint`).

        Returns False (and counts `invalid_setpoints`) for a non-finite command, which is
        dropped rather than sent.
        """
        target = encode_setpoint(cmd, self.thrust_semantics)
        if target is None:
            self.counters.invalid_setpoints += 1
            return False
        return self.send_setpoint(target)

    def send_setpoint(self, target: AttitudeTarget) -> bool:
        """SET_ATTITUDE_TARGET (mask 7) as encoded by `gcs.mavlink.setpoint`."""
        ts, tc = self._target()
        mav = self._mav
        if self.signed:
            mav.set_attitude_target_send(
                self.time_boot_ms(), ts, tc, target.type_mask, target.q_ned, 0.0, 0.0, 0.0,
                target.thrust,
            )  # fmt: skip
        else:  # the same bytes without pymavlink's per-message objects (`attitude_target.py`)
            frame = target.frame(
                mav.seq, mav.srcSystem, mav.srcComponent, self.time_boot_ms(), ts, tc
            )
            self._conn.write(frame)
            mav.seq = (mav.seq + 1) % 256
            mav.total_packets_sent += 1
            mav.total_bytes_sent += len(frame)
            self.counters.sent += 1
            if self._tlog is not None:  # written at the next poll, off the command path
                self._tlog_setpoints.append((time.time(), frame))
        self.counters.setpoints_sent += 1
        self._setpoints_since_poll += 1
        return True

    def setpoint_stream_s(self, now_s: float) -> float:
        """How long set-points have been streaming without a gap (0 if not streaming)."""
        if self._stream_start_s is None or self._stream_last_s is None:
            return 0.0
        if now_s - self._stream_last_s > SETPOINT_STREAM_GAP_S:
            return 0.0
        return now_s - self._stream_start_s

    def send_odometry(
        self,
        pos_m: Sequence[float],
        quat_wxyz: Sequence[float],
        vel_m_s: Sequence[float] | None = None,
    ) -> bool:
        """Forward a mocap pose (W/B) as ODOMETRY for the vehicle's estimator.

        Pose frame LOCAL_FRD: W has an arbitrary heading, so after the NED flip it is an
        earth-fixed FRD frame. Velocity frame BODY_FRD, the one both PX4 (all versions)
        and ArduPilot accept: the world velocity, if given, is rotated into the body;
        otherwise NaN (unknown). A non-finite pose is dropped (False, counted in
        `invalid_odometry`).
        """
        p = frames.w_to_ned(pos_m)
        q_w = np.asarray(quat_wxyz, dtype=float)
        norm2 = float(q_w @ q_w)
        if not (np.isfinite(p).all() and math.isfinite(norm2) and norm2 > 0.0):
            self.counters.invalid_odometry += 1
            return False
        q_w = frames.quat_normalize(q_w)
        q = frames.quat_w_to_ned(q_w)
        if vel_m_s is None:
            v = np.full(3, math.nan)
        else:  # v_B = R(q)^T v_W, then B -> FRD
            v = frames.w_to_ned(frames.rotate(frames.quat_conj(q_w), vel_m_s))
        usec = int((self._clock() - self._t0_s) * 1.0e6)
        self._mav.odometry_send(
            usec,
            mavlink2.MAV_FRAME_LOCAL_FRD,
            mavlink2.MAV_FRAME_BODY_FRD,
            float(p[0]),
            float(p[1]),
            float(p[2]),
            [float(x) for x in q],
            float(v[0]),
            float(v[1]),
            float(v[2]),
            math.nan,
            math.nan,
            math.nan,
            _NAN21,
            _NAN21,
            0,
            mavlink2.MAV_ESTIMATOR_TYPE_VISION,
        )
        return True
