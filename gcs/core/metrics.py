"""Flight logs and the metrics of docs/conventions.md, shared by `flypend-eval` and `--sim`.

`FlightLog` takes one row per control frame: the evaluator fills it from the simulator's
ground truth, the ground station from what it measured. `compute_metrics` turns a log and
its `Scenario` into the public JSON keys (`METRIC_KEYS`, in that order). Positions are in
millimetres, times in seconds, angles in degrees; a metric that does not apply to the
scenario (no knock, no circle) or never happened (never settled) is None (JSON null).

Interpretations the spec leaves open, fixed here:

- the settling bands (|r|, |s| <= 10 mm and horizontal position error <= 20 mm) must hold
  from the settling moment to the end of the run *or to the first knock*, whichever comes
  first; the knock is then measured by `knock_recovery_s` instead;
- `knock_peak_x_mm` is the largest |x - x_ref| after the knock; with several knocks each
  knock's window ends at the next one, and the worst knock is reported;
- `max_tilt_deg` is the tilt of the commanded attitude, acos(cos φ cos θ).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.core.frame_store import FrameStore
from gcs.core.geofence import LOWEST_FLIGHT_Z_M, Geofence

if TYPE_CHECKING:
    from gcs.core.scenarios import Scenario

# What only a flight with a pendulum has.
PENDULUM_METRIC_KEYS = (
    "balanced",
    "r_mae_mm",
    "s_mae_mm",
    "r_rms_mm",
    "s_rms_mm",
    "knock_peak_r_mm",
)
METRIC_KEYS: tuple[str, ...] = (
    "balanced",
    "settling_time_s",
    "x_mae_mm",
    "y_mae_mm",
    "r_mae_mm",
    "s_mae_mm",
    "x_rms_mm",
    "y_rms_mm",
    "r_rms_mm",
    "s_rms_mm",
    "track_rmse_mm",
    "track_max_mm",
    "knock_peak_r_mm",
    "knock_peak_x_mm",
    "knock_recovery_s",
    "max_tilt_deg",
    "sim_seconds",
    "wall_seconds",
)

FALL_TILT_RAD = math.radians(45.0)
MAE_WINDOW_S = 10.0


@dataclass(frozen=True)
class SettlingBands:
    pendulum_m: float = 0.010
    position_m: float = 0.020


FLIGHT_LOG_COLUMNS: tuple[str, ...] = (
    "t_s",
    "x_m",
    "y_m",
    "z_m",
    "x_ref_m",
    "y_ref_m",
    "z_ref_m",
    "r_m",
    "s_m",
    "pendulum_tilt_rad",
    "cmd_roll_rad",
    "cmd_pitch_rad",
    "vehicle_tilt_rad",
)
_T, _X, _Y, _Z, _XR, _YR, _ZR, _R, _S, _PTILT, _ROLL, _PITCH, _VTILT = range(13)


@dataclass
class FlightLog:
    """One row per control frame, plus how the run ended.

    `fallen` is the simulator's own latch (tilt > 45° at any physics step, even between
    frames); the station leaves it False and relies on `pendulum_tilt_rad`. The rows
    (`FLIGHT_LOG_COLUMNS`) are kept in a `FrameStore`: with a `spill_path` (the station)
    at most one block is in memory, the rest in that file until `load_spill()`.
    """

    finished: bool = False
    fallen: bool = False
    sim_seconds: float | None = None
    wall_seconds: float | None = None
    spill_path: Path | None = None
    _store: FrameStore = field(init=False, repr=False, compare=False)
    _array: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._store = FrameStore(FLIGHT_LOG_COLUMNS, spill_path=self.spill_path)

    def append(
        self,
        t_s: float,
        pos_m: Any,
        ref_pos_m: Any,
        r_m: float,
        s_m: float,
        pendulum_tilt_rad: float,
        cmd_roll_rad: float,
        cmd_pitch_rad: float,
        vehicle_tilt_rad: float = math.nan,
    ) -> None:
        self._store.append(
            (
                t_s,
                float(pos_m[0]),
                float(pos_m[1]),
                float(pos_m[2]),
                float(ref_pos_m[0]),
                float(ref_pos_m[1]),
                float(ref_pos_m[2]),
                r_m,
                s_m,
                pendulum_tilt_rad,
                cmd_roll_rad,
                cmd_pitch_rad,
                vehicle_tilt_rad,
            )
        )
        self._array = None

    def __len__(self) -> int:
        return len(self._store)

    @property
    def rows(self) -> FrameStore:
        """The rows: `len(rows)`, `rows[i]` (a tuple in column order), `rows.array()`."""
        return self._store

    def load_spill(self, *, delete: bool = True) -> None:
        """Bring spilled rows back into memory and delete the spill file (end of a flight;
        `delete=False` leaves it where the rows could not be saved elsewhere)."""
        self._store.load_spill(delete=delete)
        self.spill_path = None

    @property
    def array(self) -> np.ndarray:
        if self._array is None:
            self._array = self._store.array()
        return self._array

    @property
    def t_s(self) -> np.ndarray:
        return self.array[:, _T]

    @property
    def pos_m(self) -> np.ndarray:
        return self.array[:, _X : _Z + 1]

    @property
    def ref_pos_m(self) -> np.ndarray:
        return self.array[:, _XR : _ZR + 1]

    @property
    def r_m(self) -> np.ndarray:
        return self.array[:, _R]

    @property
    def s_m(self) -> np.ndarray:
        return self.array[:, _S]

    @property
    def pendulum_tilt_rad(self) -> np.ndarray:
        return self.array[:, _PTILT]

    @property
    def cmd_roll_rad(self) -> np.ndarray:
        return self.array[:, _ROLL]

    @property
    def cmd_pitch_rad(self) -> np.ndarray:
        return self.array[:, _PITCH]

    @property
    def vehicle_tilt_rad(self) -> np.ndarray:
        return self.array[:, _VTILT]


def pendulum_tilt_from_rs(r_m: float, s_m: float, length_m: float) -> float:
    """Tilt of the rod from vertical seen from its horizontal offset (valid below 90°)."""
    return math.asin(min(1.0, math.hypot(r_m, s_m) / length_m))


def compute_metrics(
    log: FlightLog,
    scenario: Scenario,
    *,
    geofence: Geofence | None = None,
    bands: SettlingBands = SettlingBands(),
    pendulum: bool = True,
) -> dict[str, Any]:
    """The metrics (docs/conventions.md, "Metrics") for one run, keys in `METRIC_KEYS` order.

    `pendulum=False` (a flight without one): every pendulum metric, `balanced` included, is
    None, and settling needs only the position band.
    """
    geofence = geofence if geofence is not None else Geofence()
    a = log.array
    out: dict[str, Any] = dict.fromkeys(METRIC_KEYS)
    sim_seconds = log.sim_seconds if log.sim_seconds is not None else _last(a[:, _T])
    out["sim_seconds"] = sim_seconds
    out["wall_seconds"] = log.wall_seconds
    if len(a) == 0:
        out["balanced"] = False if pendulum else None
        return out
    if not pendulum:
        a = a.copy()
        a[:, _R] = a[:, _S] = a[:, _PTILT] = 0.0  # no pendulum: nothing of it can fail

    t = a[:, _T]
    ex = a[:, _X] - a[:, _XR]
    ey = a[:, _Y] - a[:, _YR]
    r, s = a[:, _R], a[:, _S]
    e_h = np.hypot(ex, ey)
    ok = (np.abs(r) <= bands.pendulum_m) & (np.abs(s) <= bands.pendulum_m)
    ok &= e_h <= bands.position_m

    out["balanced"] = bool(
        log.finished
        and not log.fallen
        and _all_finite(a[:, _X : _S + 1])
        and not np.any(a[:, _PTILT] > FALL_TILT_RAD)
        and np.all(geofence.contains_rows(a[:, _X : _Z + 1], z_min_m=LOWEST_FLIGHT_Z_M))
    )

    knock_times = sorted(k.t_s for k in scenario.knocks)
    t_from = scenario.step_time_s if scenario.step_time_s is not None else 0.0
    t_until = next((tk for tk in knock_times if tk > t_from), math.inf)
    out["settling_time_s"] = _settle_after(t, ok, t_from, t_until)

    last = t >= t[-1] - MAE_WINDOW_S
    for key, err in (("x", ex), ("y", ey), ("r", r), ("s", s)):
        window = err[last]
        out[f"{key}_mae_mm"] = 1e3 * float(np.max(np.abs(window)))
        out[f"{key}_rms_mm"] = 1e3 * float(np.sqrt(np.mean(window**2)))

    if scenario.track_window_s is not None:
        t0, t1 = scenario.track_window_s
        lap = (t >= t0) & (t <= t1)
        if np.any(lap):
            out["track_rmse_mm"] = 1e3 * float(np.sqrt(np.mean(e_h[lap] ** 2)))
            out["track_max_mm"] = 1e3 * float(np.max(e_h[lap]))

    if knock_times:
        peaks_r, peaks_x, recoveries = [], [], []
        for i, tk in enumerate(knock_times):
            t_next = knock_times[i + 1] if i + 1 < len(knock_times) else math.inf
            after = (t >= tk) & (t < t_next)
            if not np.any(after):
                continue
            peaks_r.append(float(np.max(np.abs(r[after]))))
            peaks_x.append(float(np.max(np.abs(ex[after]))))
            recoveries.append(_settle_after(t, ok, tk, t_next))
        if peaks_r:
            out["knock_peak_r_mm"] = 1e3 * max(peaks_r)
            out["knock_peak_x_mm"] = 1e3 * max(peaks_x)
            out["knock_recovery_s"] = None if None in recoveries else max(recoveries)

    if not pendulum:
        for key in PENDULUM_METRIC_KEYS:
            out[key] = None
    cmd_tilt = np.arccos(np.clip(np.cos(a[:, _ROLL]) * np.cos(a[:, _PITCH]), -1.0, 1.0))
    if _any_finite(cmd_tilt):
        out["max_tilt_deg"] = math.degrees(float(np.nanmax(cmd_tilt)))
    return out


def _settle_after(t: np.ndarray, ok: np.ndarray, t_from: float, t_until: float) -> float | None:
    """Seconds from t_from until `ok` holds for good within [t_from, t_until); None if never."""
    window = np.flatnonzero((t >= t_from) & (t < t_until))
    if window.size == 0:
        return None
    bad = np.flatnonzero(~ok[window])
    if bad.size == 0:
        return float(t[window[0]] - t_from)
    first_good = bad[-1] + 1
    if first_good >= window.size:
        return None
    return float(t[window[first_good]] - t_from)


def _last(values: np.ndarray) -> float:
    return float(values[-1]) if values.size else 0.0


def _all_finite(values: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(values)))


def _any_finite(values: np.ndarray) -> bool:
    return bool(np.any(np.isfinite(values)))
