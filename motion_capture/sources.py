"""One way to open any supported motion-capture system as a `MocapSource`."""

from __future__ import annotations

from collections.abc import Mapping

from motion_capture.receiver import DEFAULT_BIND, MocapSource, ViconReceiver

VICON_UDP = "vicon-udp"


def open_source(
    system: str = VICON_UDP,
    *,
    bind: str = DEFAULT_BIND,
    source: str | None = None,
    hostname: str | None = None,
    options: Mapping[str, str] | None = None,
) -> MocapSource:
    """`vicon-udp` (Tracker's UDP object stream: `bind`, `source`), or any libmotioncapture
    system (`vicon` DataStream, `optitrack`, `qualisys`, `vrpn`, `mock`, ...: `hostname`,
    `options`). Raises ValueError / OSError / `libmocap.MocapBackendError` with a user-worded
    message."""
    if system == VICON_UDP:
        return ViconReceiver(bind, source=source)
    from motion_capture.libmocap import LibMotionCaptureSource

    return LibMotionCaptureSource(system, hostname, options)
