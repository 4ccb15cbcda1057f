"""The metrics of `flypend-eval` runs as an aligned text table, one row per run."""

from __future__ import annotations

from typing import Any

_TABLE = (
    ("scenario", "scenario", "{}"),
    ("controller", "ctrl", "{}"),
    ("balanced", "balanced", "{}"),
    ("settling_time_s", "settle_s", "{:.2f}"),
    ("x_mae_mm", "x_mae", "{:.1f}"),
    ("y_mae_mm", "y_mae", "{:.1f}"),
    ("r_mae_mm", "r_mae", "{:.1f}"),
    ("s_mae_mm", "s_mae", "{:.1f}"),
    ("track_rmse_mm", "trk_rmse", "{:.1f}"),
    ("track_max_mm", "trk_max", "{:.1f}"),
    ("knock_peak_r_mm", "knk_r", "{:.1f}"),
    ("knock_peak_x_mm", "knk_x", "{:.1f}"),
    ("knock_recovery_s", "knk_rec_s", "{:.2f}"),
    ("max_tilt_deg", "tilt_deg", "{:.1f}"),
    ("sim_seconds", "sim_s", "{:.1f}"),
    ("wall_seconds", "wall_s", "{:.2f}"),
)


def format_table(rows: list[dict[str, Any]]) -> str:
    columns = list(_TABLE)
    for extra, title, fmt in (
        ("knock_max_impulse_Ns", "max_J_Ns", "{:.4f}"),
        ("max_latency_ms", "max_lat_ms", "{:.1f}"),
    ):
        if any(extra in row for row in rows):
            columns.append((extra, title, fmt))
    cells = [[title for _, title, _ in columns]]
    for row in rows:
        line = []
        for key, _, fmt in columns:
            value = row.get(key)
            line.append("-" if value is None else fmt.format(value))
        cells.append(line)
    widths = [max(len(r[i]) for r in cells) for i in range(len(columns))]
    lines = []
    for r in cells:
        pairs = enumerate(zip(r, widths, strict=True))
        parts = [c.rjust(w) if i > 1 else c.ljust(w) for i, (c, w) in pairs]
        lines.append("  ".join(parts).rstrip())
    return "\n".join(lines)
