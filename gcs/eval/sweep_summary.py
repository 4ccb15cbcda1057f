"""The few readable lines `flypend-eval sweep` prints for each kind of sweep (the JSON
document has everything)."""

from __future__ import annotations

from typing import Any


def _fmt(value: Any, spec: str = "{:.4g}") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return spec.format(value)
    return str(value)


def format_summary(doc: dict[str, Any]) -> str:
    """A few readable lines per sweep (the JSON has everything)."""
    lines: list[str] = []
    kind = doc["sweep"]
    if kind == "latency":
        lines.append(
            "balanced latency band around the paper's 40 ms (τ̂ "
            f"{doc['settings']['tau_hat_ms']}): lowest and highest balanced, first failure above"
        )
        lines.append(f"{'case':<12} {'scenario':<10} {'from_ms':>7} {'to_ms':>6} {'fails_at':>8}")
        for row in doc["limits"]:
            lines.append(
                f"{row['case']:<12} {row['scenario']:<10} "
                f"{_fmt(row['min_balanced_latency_ms'], '{:.0f}'):>7} "
                f"{_fmt(row['max_balanced_latency_ms'], '{:.0f}'):>6} "
                f"{_fmt(row['first_unbalanced_above_ms'], '{:.0f}'):>8}"
            )
    elif kind == "knock":
        b = doc["ideal_bound"]
        lines.append(
            f"ideal bound: closed form {b['closed_form_Ns']:.4f} N·s (a_max {b['a_max_m_s2']:g} "
            f"m/s²); planar numeric {b['planar_linear_Ns']:.4f} linear / "
            f"{b['planar_nonlinear_Ns']:.4f} nonlinear; simulated delay-free "
            f"{_fmt(b['simulated_Ns'])} N·s (± {b['simulated_resolution_Ns']:.5f})"
        )
        if b.get("closed_form_at_latency_Ns") is not None:
            lines.append(
                f"blind for the sweep's {1e3 * b['latency_s']:g} ms latency: closed form "
                f"{b['closed_form_at_latency_Ns']:.4f} N·s, simulated "
                f"{_fmt(b['simulated_at_latency_Ns'])} N·s"
            )
        if b.get("closed_form_at_tilt_limit_Ns") is not None:
            lines.append(
                f"closed form at the controllers' {b['tilt_limit_deg']:g}° tilt limit: "
                f"{b['closed_form_at_tilt_limit_Ns']:.4f} N·s"
            )
        lines.append(
            f"{'case':<12} {'max_J_Ns':>9} {'/closed':>8} {'/simulated':>10} "
            f"{'/at_latency':>11} {'runs':>5}"
        )
        for row in doc["controllers"]:
            lines.append(
                f"{row['case']:<12} {_fmt(row['knock_max_impulse_Ns'], '{:.4f}'):>9} "
                f"{_fmt(row['ratio_to_closed_form'], '{:.2f}'):>8} "
                f"{_fmt(row['ratio_to_simulated_ideal'], '{:.2f}'):>10} "
                f"{_fmt(row.get('ratio_to_simulated_ideal_at_latency'), '{:.2f}'):>11} "
                f"{row['bisection_runs']:>5}"
            )
    else:
        s = doc["settings"]
        lines.append(
            f"{s['flights']} flights of {s['scenario']} ({s['duration_s']:g} s), "
            f"latency {s['ranges']['latency_ms']} ms, ±{100 * s['ranges']['physical_rel']:.0f} % "
            f"physical, ±{100 * s['ranges']['hover_thrust_rel']:.0f} % hover thrust, "
            f"τ̂ {s['tau_hat_ms']} ms"
        )
        lines.append(
            f"{'case':<12} {'success':>8} {'r_mae p50/p95':>14} {'x_mae p50/p95':>14} "
            f"{'settle p50/p95':>15}"
        )
        for row in doc["summary"]:
            m = row["metrics"]

            def pair(key: str, metrics: dict[str, Any] = m) -> str:
                d = metrics[key]
                return f"{_fmt(d['median'], '{:.1f}')}/{_fmt(d['p95'], '{:.1f}')}"

            rate = row["success_rate"]
            lines.append(
                f"{row['case']:<12} {_fmt(100 * rate if rate is not None else None, '{:.1f}'):>7}% "
                f"{pair('r_mae_mm'):>14} {pair('x_mae_mm'):>14} {pair('settling_time_s'):>15}"
            )
        for row in doc["summary"]:
            split = row.get("draws_balanced_vs_failed", {})
            if not row["failed_flights"] or not split:
                continue
            parts = []
            for key, label, scale in (
                ("latency_ms", "latency ms", 1.0),
                ("hover_error_rel", "hover-thrust error %", 100.0),
                ("pendulum_length_m", "L mm", 1e3),
                ("vehicle_mass_kg", "mass g", 1e3),
                ("pos_sigma_mm", "noise mm", 1.0),
            ):
                d = split[key]
                if d["failed_mean"] is None or d["balanced_mean"] is None:
                    parts.append(f"{label} -")
                    continue
                bad, ok = scale * d["failed_mean"], scale * d["balanced_mean"]
                parts.append(f"{label} {bad:.3g} (balanced {ok:.3g})")
            lines.append(f"  {row['case']} failed flights' means: " + ", ".join(parts))
        for row in doc["summary"]:
            cells = [
                f"{b['from_ms']:.0f}-{b['to_ms']:.0f}: "
                + ("-" if b["success_rate"] is None else f"{100 * b['success_rate']:.0f}%")
                for b in row.get("success_by_latency_ms", [])
            ]
            if cells:
                lines.append(f"  {row['case']} success by latency (ms): " + ", ".join(cells))
    lines.append(f"{len(doc['runs'])} runs in {doc['wall_seconds']:.1f} s wall")
    return "\n".join(lines)
