"""The counters of a flight, as the user gets them: live events, health.json, the summary.

Every counter dataclass (the mocap receiver's, the plausibility gate's, the link's) is
dumped whole (`counters_of`), so a counter added to one of them reaches the user with no
other edit. Counters of normal traffic (`NORMAL_COUNTERS`: datagrams received, messages
sent...) are reported but never warned about; any other counter that is non-zero is an
anomaly: a warning in events.log while it grows (`CounterWatch`, at most once a second)
and a line at the end of the run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

NORMAL_COUNTERS = frozenset(
    {
        "received",
        "datagrams",  # UDP datagrams read by the link, every one of them
        "decoded",
        "sent",
        "heartbeats_sent",
        "setpoints_sent",
        "accepted",
        "acquiring",
        "superseded",  # frames that came in bursts: the station used the newest
        "vehicle_dialect_extras",  # a firmware speaks a larger dialect than ours
    }
)


def counters_of(obj: Any) -> dict[str, int]:
    """Every field of a counters object (`as_dict()` or a dataclass), {} for None."""
    if obj is None:
        return {}
    if hasattr(obj, "as_dict"):
        return dict(obj.as_dict())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    return {}


def anomalies(counters: Mapping[str, Any]) -> dict[str, Any]:
    """The non-zero counters that are not normal traffic."""
    return {
        k: v
        for k, v in counters.items()
        if k not in NORMAL_COUNTERS and isinstance(v, int | float) and v
    }


def describe(counters: Mapping[str, Any]) -> str:
    """`received 3012, malformed 20, ...`: the non-zero counters, in their order."""
    parts = [f"{k} {v}" for k, v in counters.items() if isinstance(v, int | float) and v]
    return ", ".join(parts) or "all zero"


class CounterWatch:
    """Reports how the anomaly counters of each group grew since the last report."""

    def __init__(self, groups: Mapping[str, Callable[[], Any]], interval_s: float = 1.0) -> None:
        self._groups = dict(groups)
        self.interval_s = interval_s
        self._seen: dict[str, dict[str, Any]] = {name: {} for name in self._groups}
        self._next_s = interval_s

    def due(self, t_s: float) -> bool:
        return t_s >= self._next_s

    def changes(self, t_s: float) -> list[str]:
        """One line per group whose anomaly counters grew: `mocap: malformed +12 (40)`."""
        self._next_s = t_s + self.interval_s
        lines = []
        for name, get in self._groups.items():
            now = anomalies(counters_of(get()))
            before = self._seen[name]
            grew = [
                f"{k} +{v - before.get(k, 0)} ({v})" for k, v in now.items() if v > before.get(k, 0)
            ]
            self._seen[name] = now
            if grew:
                lines.append(f"{name}: {', '.join(grew)}")
        return lines
