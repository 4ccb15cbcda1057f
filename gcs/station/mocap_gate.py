"""The plausibility gate: which mocap observations may reach the controller and the supervisor.

A datagram that decodes can still be nonsense: a forged or corrupted frame with finite but
absurd coordinates (1e308 mm), a pose metres away from where the vehicle was 10 ms ago, an
attitude that turned half a revolution between two frames. One such frame fed to the
estimators poisons them for every frame after it. `MocapGate.check` decides per frame,
before anything else sees it:

- **bounds**: the vehicle inside the geofence box grown by `room_margin_m` on every side
  (and below the floor by as much); its quaternion of unit norm; the pendulum's offset
  (r, s) from the pivot no longer than `pendulum_reach_m` (1.5 rod lengths plus the
  tolerance);
- **prediction**: the vehicle within `max_speed_m_s * dt + position_tolerance_m` of the last
  accepted position, and within `max_accel_m_s2 * dt**2 / 2 + position_tolerance_m` of
  where the last accepted position and velocity put it now; its attitude within
  `max_rate_rad_s * dt + attitude_tolerance_rad` of the last accepted one; the pendulum's
  (r, s) within `max_pendulum_speed_m_s * dt + position_tolerance_m` of its last.

A rejected vehicle pose rejects the whole frame (the station handles it as a dropout: the
100 ms / 0.5 s mocap-loss failsafes); a rejected pendulum offset only marks the pendulum as
not seen in that frame. Nothing rejected ever becomes the reference of the next check.

Re-acquisition: a track whose last accepted frame is older than `stale_after_s` (a gap,
or a real jump the prediction refused) starts over: `acquire_frames` frames inside the
bounds, each consistent with the one before it in its chain by the speed and rate limits,
must agree before the next one of that chain is accepted. Frames that agree with no chain
start one of their own (up to `MAX_CHAINS`), so junk between the genuine frames never
breaks the genuine chain, and a burst of absurd frames never agrees with itself; a
vehicle that is really there is confirmed within a few frames, so no gap locks the
station out. The first frames of a flight are acquired the same way.

Before the pose, the station checks the frame's number (`FrameNumberGuard`): a number
that would start the frame clock over mid-stream is refused until five frames agree, so
the time a frame is judged against is the stream's own.

Pure: times come in (station seconds), nothing reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

# Below this, two frames are treated as this far apart (a burst stamped by arrival).
MIN_DT_S = 1e-3
# Candidate chains kept while a track is being confirmed (the shortest go first).
MAX_CHAINS = 8
# Velocity from two accepted frames closer than this is mostly tracker noise: kept as before.
MIN_VELOCITY_BASELINE_S = 5e-3


@dataclass(frozen=True)
class GateLimits:
    """What a quadrotor carrying a pendulum can physically do, with generous margins."""

    room_margin_m: float = 1.0
    max_speed_m_s: float = 10.0
    max_accel_m_s2: float = 50.0
    max_rate_rad_s: float = 20.0
    max_pendulum_speed_m_s: float = 10.0
    position_tolerance_m: float = 0.02
    attitude_tolerance_rad: float = 0.05
    quat_norm_tolerance: float = 1e-3
    stale_after_s: float = 0.15
    acquire_frames: int = 5

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"gate limit {name} must be positive, got {value!r}")


@dataclass(frozen=True)
class RoomBox:
    """Where the vehicle may plausibly be (W, metres): the geofence grown by the margin."""

    x_m: tuple[float, float]
    y_m: tuple[float, float]
    z_m: tuple[float, float]

    @classmethod
    def around(cls, geofence, floor_z_m: float, margin_m: float) -> RoomBox:
        """`geofence` has x_m, y_m (intervals) and z_max_m, like `StationConfig.geofence`."""
        return cls(
            (geofence.x_m[0] - margin_m, geofence.x_m[1] + margin_m),
            (geofence.y_m[0] - margin_m, geofence.y_m[1] + margin_m),
            (floor_z_m - margin_m, geofence.z_max_m + margin_m),
        )

    def contains(self, x: float, y: float, z: float) -> bool:
        # Written so that NaN is outside: every comparison with NaN is False.
        return (
            self.x_m[0] <= x <= self.x_m[1]
            and self.y_m[0] <= y <= self.y_m[1]
            and self.z_m[0] <= z <= self.z_m[1]
        )


@dataclass
class GateCounters:
    """Frames the gate has judged. A vehicle frame is accepted, held while acquiring, or
    rejected for one reason (implausible = out_of_bounds + position_jumps +
    attitude_jumps + bad_quaternions); `frame_number_jumps` counts the frames the
    `FrameNumberGuard` refused after that."""

    accepted: int = 0
    acquiring: int = 0
    implausible: int = 0
    out_of_bounds: int = 0
    position_jumps: int = 0
    attitude_jumps: int = 0
    bad_quaternions: int = 0
    reacquired: int = 0
    # Frames whose number would have started the frame clock over mid-stream (refused
    # until `FrameNumberGuard.confirm_frames` frames agree on the new numbering).
    frame_number_jumps: int = 0
    frame_clock_restarts: int = 0
    pendulum_implausible: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class Verdict:
    """`accepted`: the vehicle pose may be used; `pendulum_ok`: so may (r, s).
    `reason` (None when accepted) is one of the `GateCounters` reason names or
    "acquiring"; `detail` says what was wrong, in numbers."""

    accepted: bool
    pendulum_ok: bool
    reason: str | None = None
    detail: str = ""


class _Track:
    """The last accepted value of one quantity, and the candidate chains when stale."""

    __slots__ = ("chains", "t_s", "value", "velocity")

    def __init__(self) -> None:
        self.t_s: float | None = None
        self.value: tuple[float, ...] | None = None
        self.velocity: tuple[float, ...] | None = None
        # Each chain: consecutive candidates that agree with each other, oldest first.
        self.chains: list[list[tuple[float, tuple[float, ...], tuple[float, ...] | None]]] = []

    def fresh(self, t_s: float, stale_after_s: float) -> bool:
        return self.t_s is not None and 0.0 <= t_s - self.t_s <= stale_after_s

    def commit(self, t_s: float, value: tuple[float, ...], max_speed: float) -> None:
        if self.t_s is not None and self.value is not None and t_s - self.t_s <= 0.2:
            dt = t_s - self.t_s
            if dt >= MIN_VELOCITY_BASELINE_S:
                v = tuple((a - b) / dt for a, b in zip(value, self.value, strict=True))
                speed = math.sqrt(sum(c * c for c in v))
                if speed > max_speed:
                    v = tuple(c * max_speed / speed for c in v)
                self.velocity = v
        else:
            self.velocity = None
        self.t_s = t_s
        self.value = value
        self.chains.clear()

    def extend_chain(
        self,
        t_s: float,
        value: tuple[float, ...],
        extra: tuple[float, ...] | None,
        agrees,
        stale_after_s: float,
    ) -> int:
        """Add a candidate to the newest chain it agrees with (`agrees(last, t, value,
        extra)`), or start a chain; the length of its chain. Junk between the genuine
        frames starts chains of its own and so never breaks the genuine one."""
        chains = [c for c in self.chains if 0.0 <= t_s - c[-1][0] <= stale_after_s]
        for chain in reversed(chains):
            if agrees(chain[-1], t_s, value, extra):
                chain.append((t_s, value, extra))
                self.chains = chains
                return len(chain)
        chains.append([(t_s, value, extra)])
        if len(chains) > MAX_CHAINS:
            chains.sort(key=len)
            del chains[0]
        self.chains = chains
        return 1


def _distance(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return math.sqrt(sum((x - y) * (x - y) for x, y in zip(a, b, strict=True)))


def _rotation_angle(q: tuple[float, ...], p: tuple[float, ...]) -> float:
    """The angle of the rotation between unit quaternions q and p (either sign)."""
    dot = abs(q[0] * p[0] + q[1] * p[1] + q[2] * p[2] + q[3] * p[3])
    return 2.0 * math.acos(min(1.0, dot))


def _fmt(values: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{v:.3g}" for v in values) + ")"


class MocapGate:
    """Judges each frame's vehicle pose and pendulum offset (see the module docstring)."""

    def __init__(
        self,
        room: RoomBox,
        pendulum_length_m: float,
        limits: GateLimits | None = None,
    ) -> None:
        self.limits = limits or GateLimits()
        self.room = room
        self.pendulum_reach_m = 1.5 * pendulum_length_m + self.limits.position_tolerance_m
        self.counters = GateCounters()
        self._vehicle = _Track()
        self._attitude = _Track()
        self._pendulum = _Track()

    def check(
        self,
        t_s: float,
        pos_m: tuple[float, float, float],
        quat_wxyz: tuple[float, float, float, float],
        rs_m: tuple[float, float] | None = None,
    ) -> Verdict:
        """The verdict on one frame taken at station time `t_s`; `rs_m` None: no pendulum.

        Accepted values become the reference of the next frame's check.
        """
        lim = self.limits
        c = self.counters
        reason, detail = self._vehicle_problem(t_s, pos_m, quat_wxyz)
        if reason is not None:
            if reason == "acquiring":
                c.acquiring += 1
                if rs_m is not None:  # the pendulum confirms its track alongside
                    self._pendulum_problem(t_s, rs_m)
            else:
                c.implausible += 1
                setattr(c, reason, getattr(c, reason) + 1)
            return Verdict(False, False, reason, detail)
        if self._vehicle.t_s is not None and not self._vehicle.fresh(t_s, lim.stale_after_s):
            c.reacquired += 1
        self._vehicle.commit(t_s, pos_m, lim.max_speed_m_s)
        self._attitude.t_s, self._attitude.value = t_s, quat_wxyz
        c.accepted += 1
        pendulum_ok = False
        if rs_m is not None:
            problem = self._pendulum_problem(t_s, rs_m)
            if problem is None:
                pendulum_ok = True
                self._pendulum.commit(t_s, rs_m, lim.max_pendulum_speed_m_s)
            elif problem != "acquiring":
                c.pendulum_implausible += 1
        return Verdict(True, pendulum_ok)

    # --------------------------------------------------------------- the vehicle

    def _vehicle_problem(
        self, t_s: float, pos: tuple[float, ...], quat: tuple[float, ...]
    ) -> tuple[str | None, str]:
        lim = self.limits
        if not self.room.contains(*pos):
            return "out_of_bounds", f"vehicle at {_fmt(pos)} m, outside the room box"
        norm = math.sqrt(sum(v * v for v in quat))
        if not abs(norm - 1.0) <= lim.quat_norm_tolerance:
            return "bad_quaternions", f"attitude quaternion of norm {norm:.3g}"
        track, attitude = self._vehicle, self._attitude
        if track.fresh(t_s, lim.stale_after_s):
            assert track.t_s is not None and track.value is not None
            assert attitude.value is not None
            dt = max(t_s - track.t_s, MIN_DT_S)
            step = _distance(pos, track.value)
            if step > lim.max_speed_m_s * dt + lim.position_tolerance_m:
                return "position_jumps", (
                    f"vehicle moved {step:.3g} m in {dt * 1e3:.0f} ms"
                    f" (limit {lim.max_speed_m_s:g} m/s)"
                )
            if track.velocity is not None:
                predicted = tuple(
                    p + v * dt for p, v in zip(track.value, track.velocity, strict=True)
                )
                miss = _distance(pos, predicted)
                if miss > 0.5 * lim.max_accel_m_s2 * dt * dt + lim.position_tolerance_m:
                    return "position_jumps", (
                        f"vehicle {miss:.3g} m from its prediction after {dt * 1e3:.0f} ms"
                        f" (limit {lim.max_accel_m_s2:g} m/s²)"
                    )
            turn = _rotation_angle(quat, attitude.value)
            if turn > lim.max_rate_rad_s * dt + lim.attitude_tolerance_rad:
                return "attitude_jumps", (
                    f"vehicle turned {math.degrees(turn):.0f} deg in {dt * 1e3:.0f} ms"
                    f" (limit {math.degrees(lim.max_rate_rad_s):.0f} deg/s)"
                )
            return None, ""
        return self._acquire(t_s, pos, quat)

    def _acquire(
        self, t_s: float, pos: tuple[float, ...], quat: tuple[float, ...]
    ) -> tuple[str | None, str]:
        lim = self.limits

        def agrees(last, t, p, q) -> bool:
            t_prev, p_prev, q_prev = last
            dt = max(t - t_prev, MIN_DT_S)
            return (
                _distance(p, p_prev) <= lim.max_speed_m_s * dt + lim.position_tolerance_m
                and q_prev is not None
                and _rotation_angle(q, q_prev)
                <= lim.max_rate_rad_s * dt + lim.attitude_tolerance_rad
            )

        n = self._vehicle.extend_chain(t_s, pos, quat, agrees, lim.stale_after_s)
        if n > lim.acquire_frames:
            return None, ""
        return "acquiring", f"confirming a new track ({n} of {lim.acquire_frames + 1})"

    # -------------------------------------------------------------- the pendulum

    def _pendulum_problem(self, t_s: float, rs: tuple[float, float]) -> str | None:
        lim = self.limits
        reach = math.hypot(*rs)
        if not reach <= self.pendulum_reach_m:
            return "out_of_bounds"
        track = self._pendulum
        if track.fresh(t_s, lim.stale_after_s):
            assert track.t_s is not None and track.value is not None
            dt = max(t_s - track.t_s, MIN_DT_S)
            if _distance(rs, track.value) > lim.max_pendulum_speed_m_s * dt + (
                lim.position_tolerance_m
            ):
                return "jump"
            return None

        def agrees(last, t, v, _extra) -> bool:
            dt = max(t - last[0], MIN_DT_S)
            return _distance(v, last[1]) <= lim.max_pendulum_speed_m_s * dt + (
                lim.position_tolerance_m
            )

        n = track.extend_chain(t_s, rs, None, agrees, lim.stale_after_s)
        return None if n > lim.acquire_frames else "acquiring"


class FrameNumberGuard:
    """Keeps one forged or corrupted frame number from starting the station's frame clock
    over (`motion_capture.frame_clock`): in a live stream, a frame whose number would
    restart the clock is refused until `confirm_frames` consecutive frames continue its
    numbering (a tracker that really restarted). After `live_s` without a frame the next
    number is taken as it comes."""

    def __init__(self, counters: GateCounters, confirm_frames: int = 5, live_s: float = 0.5):
        self.counters = counters
        self.confirm_frames = confirm_frames
        self.live_s = live_s
        self._last_ok_s: float | None = None
        self._candidate: tuple[int, int] | None = None  # (last number, frames agreeing)

    def check(self, t_recv_s: float, number: int, would_restart: bool) -> bool:
        """True when the frame may be stamped (and the clock restarted, if it says so)."""
        live = self._last_ok_s is not None and t_recv_s - self._last_ok_s <= self.live_s
        if not would_restart or not live:
            if would_restart:
                self.counters.frame_clock_restarts += 1
            self._candidate = None
            self._last_ok_s = t_recv_s
            return True
        cand = self._candidate
        if cand is not None and 0 < (number - cand[0]) & 0xFFFFFFFF <= 10:
            self._candidate = (number, cand[1] + 1)
        else:
            self._candidate = (number, 1)
        if self._candidate[1] > self.confirm_frames:
            self._candidate = None
            self._last_ok_s = t_recv_s
            self.counters.frame_clock_restarts += 1
            return True
        self.counters.frame_number_jumps += 1
        return False


class RejectionLog:
    """Rate-limits the lines the station writes about rejected frames: one line with the
    numbers of the rejection for each reason at most every `interval_s` (the counters
    say how many there were, once a second, `gcs.station.run_health.CounterWatch`)."""

    def __init__(self, interval_s: float = 10.0) -> None:
        self.interval_s = interval_s
        self._last_s: dict[str, float] = {}
        self._since: dict[str, int] = {}

    def note(self, t_s: float, verdict: Verdict) -> str | None:
        """The line to log for this rejection now, or None (rate-limited)."""
        reason = verdict.reason or "rejected"
        last = self._last_s.get(reason)
        if last is not None and t_s - last < self.interval_s:
            self._since[reason] = self._since.get(reason, 0) + 1
            return None
        self._last_s[reason] = t_s
        skipped = self._since.pop(reason, 0)
        more = f" ({skipped} more since the last such line)" if skipped else ""
        return f"mocap frame rejected ({reason.replace('_', ' ')}): {verdict.detail}{more}"
