"""Other motion-capture systems behind the `MocapSource` interface, via libmotioncapture.

The PyPI package `motioncapture` (optional extra `flypend[mocap]`) wraps the Vicon
DataStream SDK, OptiTrack NatNet, Qualisys, VRPN and others, and has a `mock` system
whose rigid bodies come from a configuration string. Its `waitForNextFrame()` blocks, so
a daemon thread waits on it and keeps the newest frame; `poll()` returns that frame once,
without blocking, like the Vicon receiver.

Positions arrive in metres and attitudes as quaternions in the system's own axes (map
them with `MocapConfig.axes`, e.g. "y-up" for OptiTrack's default). Each frame becomes a
`ViconFrame` numbered by this source (the library gives no frame numbers), so the rest of
the station handles every system alike. A rigid body with a non-finite or zero pose is
left out of its frame, as Tracker leaves out an object it lost.
"""

from __future__ import annotations

import contextlib
import math
import socket
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from motion_capture.receiver import ReceivedFrame, ReceiverCounters
from motion_capture.vicon_udp import ViconFrame, ViconObject, object_from_pose

INSTALL_HINT = "pip install 'flypend[mocap]' (or: pip install motioncapture)"
KNOWN_SYSTEMS = ("vicon", "optitrack", "optitrack_closed_source", "qualisys", "vrpn", "mock")


class MocapBackendError(RuntimeError):
    """The motioncapture library is missing, or could not connect to the system."""


def load_library() -> Any:
    """The `motioncapture` module, or MocapBackendError naming how to install it."""
    try:
        import motioncapture
    except ImportError as exc:
        raise MocapBackendError(
            f"the motioncapture package is not available ({exc}); {INSTALL_HINT}"
        ) from None
    return motioncapture


def mock_rigid_bodies(bodies: Mapping[str, tuple]) -> str:
    """The mock system's `rigid_bodies` option: 'name(x,y,z,qw,qx,qy,qz);...'."""
    parts = []
    for name, (pos_m, quat_wxyz) in bodies.items():
        values = ",".join(repr(float(v)) for v in (*pos_m, *quat_wxyz))
        parts.append(f"{name}({values})")
    return ";".join(parts)


def frame_from_rigid_bodies(number: int, bodies: Mapping[str, Any]) -> ViconFrame:
    """A frame of the library's rigid bodies (`.position` metres, `.rotation` w/x/y/z)."""
    objects: dict[str, ViconObject] = {}
    for name, body in bodies.items():
        pos = [float(v) for v in body.position]
        rot = body.rotation
        quat = (float(rot.w), float(rot.x), float(rot.y), float(rot.z))
        if not all(math.isfinite(v) for v in (*pos, *quat)) or not any(quat):
            continue
        objects[str(name)] = object_from_pose(str(name), pos, quat)
    return ViconFrame(number & 0xFFFFFFFF, objects)


class LibMotionCaptureSource:
    """A `MocapSource` over libmotioncapture: `LibMotionCaptureSource("optitrack", "10.0.0.2")`.

    `options` are passed to the library as strings (e.g. {"rigid_bodies": ...} for the
    mock system). Raises MocapBackendError when the library is missing or cannot connect.
    """

    def __init__(
        self,
        system: str,
        hostname: str | None = None,
        options: Mapping[str, str] | None = None,
        *,
        library: Any = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        lib = library if library is not None else load_library()
        cfg = {str(k): str(v) for k, v in (options or {}).items()}
        if hostname is not None:
            cfg["hostname"] = hostname
        try:
            self._mocap = lib.connect(system, cfg)
        except Exception as exc:  # the library raises RuntimeError with its own wording
            raise MocapBackendError(f"cannot connect to {system!r} mocap: {exc}") from None
        self.system = system
        self._clock = clock
        self._counters = ReceiverCounters()
        self._lock = threading.Lock()
        self._newest: ReceivedFrame | None = None
        self._error: str | None = None
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._thread = threading.Thread(target=self._run, name=f"mocap-{system}", daemon=True)
        self._thread.start()

    @property
    def counters(self) -> ReceiverCounters:
        return self._counters

    @property
    def error(self) -> str | None:
        """Why the reading thread stopped, if it did."""
        return self._error

    def fileno(self) -> int:
        """Readable when a new frame is waiting (for select loops)."""
        return self._wake_r.fileno()

    def _run(self) -> None:
        number = 0
        while not self._stop.is_set():
            try:
                self._mocap.waitForNextFrame()
                bodies = self._mocap.rigidBodies
                t_s = self._clock()
            except Exception as exc:  # a lost connection ends the stream, not the station
                with self._lock:
                    self._counters.socket_errors += 1
                    self._error = str(exc) or type(exc).__name__
                return
            with self._lock:
                self._counters.received += 1
                try:
                    frame = frame_from_rigid_bodies(number, bodies)
                except Exception:
                    self._counters.malformed += 1
                    continue
                self._counters.decoded += 1
                self._newest = ReceivedFrame(frame, t_s)
            number += 1
            with contextlib.suppress(OSError):  # a full wake-up pipe already says "ready"
                self._wake_w.send(b"\0")

    def poll(self) -> ReceivedFrame | None:
        with contextlib.suppress(OSError):
            while self._wake_r.recv(4096):
                pass
        with self._lock:
            newest, self._newest = self._newest, None
        return newest

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._wake_r.close()
        self._wake_w.close()

    def __enter__(self) -> LibMotionCaptureSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
