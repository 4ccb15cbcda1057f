"""How `flypend-mocap listen` shows a stream: a frame as text or one JSON line, the
receiver's counters, and the measured frame rate."""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass

from gcs.core import frames
from motion_capture.receiver import ReceivedFrame, ReceiverCounters

RATE_WINDOW_S = 1.0


def frame_json(received: ReceivedFrame) -> str:
    objects = {
        name: {"pos_m": obj.pos_m.tolist(), "quat_wxyz": obj.quat_wxyz.tolist()}
        for name, obj in received.frame.objects.items()
    }
    return json.dumps(
        {"frame": received.frame.frame_number, "t_recv": received.t_recv_s, "objects": objects}
    )


_ALWAYS_SHOWN = ("received", "decoded", "malformed", "filtered", "foreign", "lost", "restarts")


def counters_line(c: ReceiverCounters) -> str:
    """The main counters always, every other one (malformed by rule, ...) when non-zero."""
    values = c.as_dict()
    shown = [f"{k} {values[k]}" for k in _ALWAYS_SHOWN]
    shown += [f"{k} {v}" for k, v in values.items() if k not in _ALWAYS_SHOWN and v]
    return "  ".join(shown)


def frame_text(received: ReceivedFrame, rate_hz: float | None, c: ReceiverCounters) -> str:
    rate = f"{rate_hz:7.1f} Hz" if rate_hz is not None else "      - Hz"
    objs = received.frame.objects
    lines = [
        f"frame {received.frame.frame_number:>10}  t {received.t_recv_s:.6f} s  {rate}  "
        f"{len(objs)} objects  | lost {c.lost}  malformed {c.malformed}  filtered {c.filtered}"
        f"  restarts {c.restarts}"
    ]
    width = max((len(n) for n in objs), default=0)
    for name, obj in objs.items():
        x, y, z = obj.pos_m
        q = obj.quat_wxyz
        roll, pitch, yaw = (math.degrees(a) for a in frames.quat_to_euler(q))
        lines.append(
            f"  {name:<{width}}  pos_m ({x:+.4f}, {y:+.4f}, {z:+.4f})"
            f"  quat_wxyz ({q[0]:+.5f}, {q[1]:+.5f}, {q[2]:+.5f}, {q[3]:+.5f})"
            f"  rpy_deg ({roll:+.2f}, {pitch:+.2f}, {yaw:+.2f})"
        )
    return "\n".join(lines)


@dataclass
class RateMeter:
    """Frames per second over the last `window_s` of receive times."""

    window_s: float = RATE_WINDOW_S

    def __post_init__(self) -> None:
        self._times: deque[float] = deque()

    def add(self, t_s: float) -> float | None:
        times = self._times
        times.append(t_s)
        while times and times[0] < t_s - self.window_s:
            times.popleft()
        if len(times) < 2 or times[-1] <= times[0]:
            return None
        return (len(times) - 1) / (times[-1] - times[0])
