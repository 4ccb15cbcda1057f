"""PX4's Simulator MAVLink API, the simulator's half: HIL_SENSOR, HIL_GPS and
HIL_STATE_QUATERNION from the physics' state (pure: no sockets, no clock).

- HIL_SENSOR (id 0, the primary IMU): specific force (m/s², FRD), body rates (rad/s),
  magnetic field (gauss, FRD), absolute pressure (hPa) and pressure altitude.
  `fields_updated` says which of them are new: accel 0b111, gyro 0b111000,
  mag 0b111000000, baro 0b1101000000000 (pressure, altitude, temperature). In lockstep
  its `time_usec` is PX4's clock.
- HIL_GPS: a 3D fix at the home position plus the physics' NED displacement.
- HIL_STATE_QUATERNION: the true state (PX4 logs it as ground truth).

The world is flat around a home position; the magnetic field is a constant vector close
to the world magnetic model's at that home (PX4's pre-flight checks compare the two).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import frames
from vehicle_sim.hil.physics import FirmwareState

FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111 << 3
FIELDS_MAG = 0b111 << 6
FIELDS_BARO = 0b1101 << 9
EARTH_RADIUS_M = 6_378_137.0
SEA_LEVEL_HPA = 1013.25


@dataclass(frozen=True)
class Home:
    """Where the flat world sits on the globe, and its magnetic field there."""

    # PX4's own simulation home (Zurich)
    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0
    # world magnetic model at that home, rounded: 0.48 G, inclination 63.5°, declination 3°
    mag_ned_gauss: tuple[float, float, float] = (0.2139, 0.0112, 0.4296)
    temperature_c: float = 20.0


def pressure_hpa(alt_m: float) -> float:
    """International standard atmosphere below 11 km."""
    return SEA_LEVEL_HPA * (1.0 - 2.25577e-5 * alt_m) ** 5.25588


class Px4SensorEncoder:
    """Packs the simulator's messages for one PX4 link (MAVLink 2)."""

    def __init__(self, home: Home | None = None, system: int = 1, component: int = 51) -> None:
        self.home = home or Home()
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True

    def _geodetic(self, pos_ned_m: np.ndarray) -> tuple[int, int, float]:
        h = self.home
        lat = h.lat_deg + math.degrees(pos_ned_m[0] / EARTH_RADIUS_M)
        lon = h.lon_deg + math.degrees(
            pos_ned_m[1] / (EARTH_RADIUS_M * math.cos(math.radians(h.lat_deg)))
        )
        return round(lat * 1e7), round(lon * 1e7), h.alt_m - float(pos_ned_m[2])

    def _mag_frd(self, state: FirmwareState) -> np.ndarray:
        # q rotates FRD into NED; the field is measured in FRD
        q_conj = frames.quat_conj(state.quat_ned_frd_wxyz)
        return frames.rotate(q_conj, np.asarray(self.home.mag_ned_gauss))

    def hil_sensor(
        self, time_usec: int, state: FirmwareState, *, with_mag: bool, with_baro: bool
    ) -> bytes:
        """IMU every call; magnetometer and barometer as asked (and flagged)."""
        a = state.accel_frd_m_s2
        g = state.gyro_frd_rad_s
        fields = FIELDS_ACCEL | FIELDS_GYRO
        mag = (0.0, 0.0, 0.0)
        p_hpa = alt = 0.0
        if with_mag:
            fields |= FIELDS_MAG
            mag = tuple(float(v) for v in self._mag_frd(state))
        if with_baro:
            fields |= FIELDS_BARO
            alt = self.home.alt_m - float(state.pos_ned_m[2])
            p_hpa = pressure_hpa(alt)
        msg = self.mav.hil_sensor_encode(
            time_usec,
            float(a[0]),
            float(a[1]),
            float(a[2]),
            float(g[0]),
            float(g[1]),
            float(g[2]),
            *mag,
            p_hpa,
            0.0,
            alt,
            self.home.temperature_c,
            fields,
            0,
        )
        return msg.pack(self.mav)

    def hil_gps(self, time_usec: int, state: FirmwareState) -> bytes:
        lat, lon, alt = self._geodetic(state.pos_ned_m)
        v = state.vel_ned_m_s
        ground = math.hypot(v[0], v[1])
        cog = (math.degrees(math.atan2(v[1], v[0])) % 360.0) if ground > 0.05 else 0.0
        msg = self.mav.hil_gps_encode(
            time_usec,
            3,
            lat,
            lon,
            round(alt * 1000.0),
            30,  # eph, cm
            40,  # epv, cm
            round(ground * 100.0),
            round(v[0] * 100.0),
            round(v[1] * 100.0),
            round(v[2] * 100.0),
            round(cog * 100.0) % 36000,
            16,
            0,
            0,
        )
        return msg.pack(self.mav)

    def hil_state_quaternion(self, time_usec: int, state: FirmwareState) -> bytes:
        lat, lon, alt = self._geodetic(state.pos_ned_m)
        v = state.vel_ned_m_s
        g = state.gyro_frd_rad_s
        # true acceleration (specific force minus gravity's reading), mG, FRD
        acc_mg = state.accel_frd_m_s2 / 9.80665 * 1000.0

        def i16(x: float) -> int:
            return max(-32768, min(32767, round(x)))

        speed = round(math.sqrt(float(v @ v)) * 100.0)
        msg = self.mav.hil_state_quaternion_encode(
            time_usec,
            [float(x) for x in state.quat_ned_frd_wxyz],
            float(g[0]),
            float(g[1]),
            float(g[2]),
            lat,
            lon,
            round(alt * 1000.0),
            i16(v[0] * 100.0),
            i16(v[1] * 100.0),
            i16(v[2] * 100.0),
            min(speed, 65535),
            min(speed, 65535),
            i16(acc_mg[0]),
            i16(acc_mg[1]),
            i16(acc_mg[2]),
        )
        return msg.pack(self.mav)
