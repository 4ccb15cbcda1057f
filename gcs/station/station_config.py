"""The ground station's own settings: the `[station]` table of the config file.

Link and mocap endpoints, the supervisor's thresholds and failsafe timeouts, the
geofence, take-off and landing, the command rate and telemetry. Everything the control
law needs lives in `[control]`; how to read the pendulum from the mocap bodies lives in
`[mocap]`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gcs.core.geofence import Geofence
from gcs.mavlink.endpoint import parse_host_port
from motion_capture.addresses import SourceFilter

RERUN_MODES = ("auto", "spawn", "connect", "serve", "save", "off")
MOCAP_TIME_BASES = ("frame", "arrival")


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")


KNOCK_LINK_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")


@dataclass(frozen=True)
class StationConfig:
    """Settings of `flypend-gcs` (the `[station]` table); CLI flags override some of them."""

    # Endpoints.
    link: str = "udpin:0.0.0.0:14540"
    # Only a heartbeat of this MAVLink system id (1-255) selects the vehicle; None: the
    # first autopilot heard. Set it when anything else may speak on the link.
    vehicle_sysid: int | None = None
    mocap_bind: str = "0.0.0.0:51001"
    # Only accept mocap datagrams from this sender: IP or IP:PORT ("" = the first sender of
    # the configured objects, locked onto for the flight).
    mocap_source: str = ""
    # Commands (SET_ATTITUDE_TARGET) per second.
    link_rate_hz: float = 50.0
    # Where the mission's knocks are sent ("" = to the vehicle): the physics' knock port
    # when firmware is the vehicle, e.g. "udpin:127.0.0.1:14600" for `flypend-sim --hil ...
    # --mavlink udpout:127.0.0.1:14600`.
    knock_link: str = ""
    # Forward the mocap pose to the autopilot as ODOMETRY at this rate (0 = off).
    odometry_rate_hz: float = 0.0
    # Collective thrust at hover / maximum (0..1) of the vehicle, used to normalise thrust.
    # None = the `[control]` value (the bundled simulator's vehicle by default).
    hover_thrust_norm: float | None = None

    # The tracker's frame rate, and what stamps a frame: "frame" (its frame number, on
    # the tracker's clock: immune to network jitter and bursts) or "arrival".
    mocap_rate_hz: float = 100.0
    mocap_time_base: str = "frame"

    # Preflight.
    preflight_rate_fraction: float = 0.9
    preflight_window_s: float = 1.0
    preflight_max_lean_deg: float = 15.0
    # How long preflight may wait for the link, the bodies and the pendulum.
    preflight_timeout_s: float = 30.0
    # How long the engage sequence may take, from the preflight checks to armed: real
    # firmware refuses to arm until its estimators have converged (ArduPilot: ~25 s).
    arm_timeout_s: float = 60.0

    # Failsafes.
    estimate_timeout_s: float = 0.1
    mocap_lost_land_s: float = 0.5
    # 1 Hz heartbeats: 2.5 s rides out one lost heartbeat on a lossy link and still notices
    # a dead vehicle within 3 s of its last one.
    heartbeat_timeout_s: float = 2.5
    fallen_lean_deg: float = 30.0
    # After a fall: hover this long with balancing off, then land.
    fall_hover_s: float = 1.0
    # Mocap lost: how long the autopilot may take to land and disarm on its own.
    autopilot_land_timeout_s: float = 30.0
    geofence: Geofence = field(default_factory=Geofence)

    # Take-off, balancing, landing.
    takeoff_height_m: float = 0.8
    takeoff_speed_m_s: float = 0.3
    # Height above the arming height below which the vehicle counts as landed.
    landed_height_m: float = 0.15
    # On the floor at take-off the thrust is a ramp, not the altitude loop (which would wind
    # up against the floor): from the hover thrust, rising by this fraction of it per second,
    # to at most takeoff_thrust_max_ratio times it. A firmware that spins its motors up late
    # (ArduCopter: about 2.5 s after arming) then lifts off gently, not at full thrust.
    takeoff_thrust_rise_per_s: float = 0.05
    takeoff_thrust_max_ratio: float = 1.3
    land_descent_rate_m_s: float = 0.3
    # After touching down, thrust stays at minimum this long before disarming.
    disarm_delay_s: float = 0.5
    # A refused disarm (the land detector has not confirmed yet) is asked again this often,
    # for at most disarm_timeout_s; then the station fails loudly with the vehicle armed.
    disarm_retry_s: float = 1.0
    disarm_timeout_s: float = 15.0
    # An autopilot's land detector can stay unconvinced long after a crash (ArduCopter in
    # LAND mode refused for more than 15 s with the vehicle at rest on the floor). A disarm
    # still refused this long, with the mocap showing the vehicle on the floor and within
    # 2 cm of one place for the last second, is forced (MAV_CMD_COMPONENT_ARM_DISARM
    # param2 21196). Above disarm_timeout_s: never forced.
    force_disarm_after_s: float = 3.0
    # How long to wait for the 3 cm switch-on rule before giving up and landing.
    balance_wait_s: float = 10.0
    # Hold the last reference this long after the mission ends before landing.
    post_mission_hover_s: float = 1.0

    # SCHED_FIFO priority of the control thread (1-99; 0 = the normal scheduler). Needs
    # CAP_SYS_NICE or an rtprio limit; refused, the station says so and flies on.
    realtime_priority: int = 0
    # Poll the sockets without sleeping for this long before each expected mocap frame
    # (and at most as long again after it), so the frame finds its core awake (0 = off).
    busy_poll_ms: float = 0.0

    # Tilt trim (gcs/control/tilt_trim.py): learn the autopilot's attitude-estimate error
    # from the mocap with this time constant, s, and take it out of the command (0 = off).
    tilt_trim_s: float = 0.0

    # Telemetry and logs.
    rerun: str = "auto"
    runs_dir: str = "runs"

    def __post_init__(self) -> None:
        if not self.link.strip():
            raise ValueError("link must be a pymavlink connection string")
        if self.vehicle_sysid is not None and (
            isinstance(self.vehicle_sysid, bool)
            or not isinstance(self.vehicle_sysid, int)
            or not 1 <= self.vehicle_sysid <= 255
        ):
            raise ValueError(f"vehicle_sysid must be an integer 1-255, got {self.vehicle_sysid!r}")
        scheme = self.knock_link.partition(":")[0]
        if self.knock_link and scheme not in KNOCK_LINK_SCHEMES:
            raise ValueError(
                f"knock_link must be a pymavlink connection string "
                f"({', '.join(KNOCK_LINK_SCHEMES)}:HOST:PORT), got {self.knock_link!r}"
            )
        parse_host_port(self.mocap_bind)
        if self.mocap_source:
            try:
                SourceFilter(self.mocap_source)
            except ValueError as exc:
                raise ValueError(f"mocap_source: {exc}") from None
        for name in (
            "link_rate_hz",
            "mocap_rate_hz",
            "preflight_window_s",
            "preflight_max_lean_deg",
            "preflight_timeout_s",
            "arm_timeout_s",
            "estimate_timeout_s",
            "mocap_lost_land_s",
            "heartbeat_timeout_s",
            "fallen_lean_deg",
            "takeoff_height_m",
            "takeoff_speed_m_s",
            "landed_height_m",
            "land_descent_rate_m_s",
            "balance_wait_s",
            "autopilot_land_timeout_s",
            "disarm_retry_s",
            "disarm_timeout_s",
            "force_disarm_after_s",
            "takeoff_thrust_rise_per_s",
        ):
            _positive(name, getattr(self, name))
        for name in (
            "odometry_rate_hz",
            "tilt_trim_s",
            "disarm_delay_s",
            "post_mission_hover_s",
            "fall_hover_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if not (
            math.isfinite(self.takeoff_thrust_max_ratio) and self.takeoff_thrust_max_ratio >= 1.0
        ):
            raise ValueError(
                f"takeoff_thrust_max_ratio must be >= 1, got {self.takeoff_thrust_max_ratio!r}"
            )
        if not 0.0 < self.preflight_rate_fraction <= 1.0:
            raise ValueError(
                f"preflight_rate_fraction must be in (0, 1], got {self.preflight_rate_fraction!r}"
            )
        if (
            isinstance(self.realtime_priority, bool)
            or not isinstance(self.realtime_priority, int)
            or not 0 <= self.realtime_priority <= 99
        ):
            raise ValueError(
                f"realtime_priority must be an integer 0-99, got {self.realtime_priority!r}"
            )
        frame_ms = 1000.0 / self.mocap_rate_hz
        if not (math.isfinite(self.busy_poll_ms) and 0.0 <= self.busy_poll_ms < frame_ms):
            raise ValueError(
                f"busy_poll_ms must be >= 0 and shorter than the mocap frame period"
                f" ({frame_ms:g} ms), got {self.busy_poll_ms!r}"
            )
        if self.mocap_lost_land_s <= self.estimate_timeout_s:
            raise ValueError("mocap_lost_land_s must be longer than estimate_timeout_s")
        if self.hover_thrust_norm is not None and not 0.0 < self.hover_thrust_norm < 1.0:
            raise ValueError(f"hover_thrust_norm must be in (0, 1), got {self.hover_thrust_norm!r}")
        if self.mocap_time_base not in MOCAP_TIME_BASES:
            raise ValueError(
                f"mocap_time_base {self.mocap_time_base!r}: expected one of"
                f" {', '.join(MOCAP_TIME_BASES)}"
            )
        mode = self.rerun.split("=", 1)[0]
        if mode not in RERUN_MODES:
            raise ValueError(f"rerun {self.rerun!r}: expected one of {', '.join(RERUN_MODES)}")
        if not self.runs_dir:
            raise ValueError("runs_dir must be a directory name")

    @property
    def link_period_s(self) -> float:
        return 1.0 / self.link_rate_hz
