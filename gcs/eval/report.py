"""`flypend-eval report`: PNG figures laid out like the paper's Figs. 4-12.

Two lockstep flights per controller (cascade ADRC on the left, LQR on the right, as in the
paper): the `paper` scenario (step at 5 s, knock at 20 s) for Figs. 4-9 and `circle` for
Figs. 10-12. Every control frame is captured through the runner's telemetry hook (the same
`TelemetryFrame`s a Rerun recording gets): truth (r, s) and position, the reference, the
commanded and the measured (mocap) roll and pitch, the observers' disturbance estimates
and the truth counterpart of the middle loop's one (the paper's Fig. 9 "calculated
unmodelled dynamics", computed by the runner from the simulator's state).

matplotlib is the optional extra `[plots]`; it is imported only here, and a missing one is
`MatplotlibMissingError` (an ImportError with a one-line message).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.eval.frame_collector import FrameCollector
from gcs.eval.progress import parallel_map
from gcs.eval.runner import run_scenario
from gcs.station.config import FlypendConfig

CONTROLLER_TITLES = {"adrc": "(a) cascade ADRC (proposed)", "lqr": "(b) LQR baseline"}


class MatplotlibMissingError(ImportError):
    """The report needs matplotlib (the `[plots]` extra)."""


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise MatplotlibMissingError(
            f"the report needs matplotlib ({exc}); install it with pip install 'flypend[plots]'"
        ) from None
    return plt


@dataclass(frozen=True)
class _Flight:
    scenario: str
    controller: str
    latency: str
    seed: int
    config: FlypendConfig | None
    knock_impulse_Ns: float | None = None  # noqa: N815


def _fly(job: _Flight) -> dict[str, Any]:
    collector = FrameCollector()
    result = run_scenario(
        job.scenario,
        job.controller,
        job.latency,
        job.seed,
        config=job.config,
        telemetry=collector,
        knock_impulse_Ns=job.knock_impulse_Ns,
    )
    return {
        "scenario": job.scenario,
        "controller": job.controller,
        "metrics": result.metrics,
        "series": collector.series(),
    }


def fly_report_runs(
    *,
    latency: str = "paper",
    seed: int = 0,
    config: FlypendConfig | None = None,
    workers: int | None = None,
    knock_impulse_Ns: float | None = None,
    scenarios: Sequence[str] = ("paper", "circle"),
    controllers: Sequence[str] = ("adrc", "lqr"),
) -> dict[tuple[str, str], dict[str, Any]]:
    jobs = [
        _Flight(s, c, latency, seed, config, knock_impulse_Ns)
        for s in scenarios
        for c in controllers
    ]
    results = parallel_map(_fly, jobs, workers)
    return {(r["scenario"], r["controller"]): r for r in results}


def _mark_end(ax: Any, run: dict[str, Any]) -> None:
    if not run["metrics"]["balanced"]:
        t_end = run["metrics"]["sim_seconds"]
        ax.axvline(t_end, color="k", lw=0.8, ls=":")
        ax.text(t_end, 0.03, "fell ", transform=ax.get_xaxis_transform(), ha="right", fontsize=8)


def _two_columns(plt: Any, rows: int, title: str) -> tuple[Any, Any]:
    fig, axes = plt.subplots(rows, 2, figsize=(11, 2.6 * rows + 0.8), sharex=True, squeeze=False)
    fig.suptitle(title, fontsize=11)
    return fig, axes


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    fig.clf()
    return path


def _pendulum_fig(plt: Any, runs: dict, scenario: str, title: str, path: Path) -> Path:
    fig, axes = _two_columns(plt, 1, title)
    for j, ctrl in enumerate(("adrc", "lqr")):
        run = runs[(scenario, ctrl)]
        d, ax = run["series"], axes[0, j]
        ax.plot(d["t_s"], 1e3 * d["r_m"], label="r")
        ax.plot(d["t_s"], 1e3 * d["s_m"], label="s")
        ax.set_title(CONTROLLER_TITLES[ctrl], fontsize=10)
        ax.set_ylabel("pendulum position (mm)")
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
        _mark_end(ax, run)
    return _save(fig, path)


def _position_fig(plt: Any, runs: dict, scenario: str, title: str, path: Path) -> Path:
    fig, axes = _two_columns(plt, 2, title)
    for j, ctrl in enumerate(("adrc", "lqr")):
        run = runs[(scenario, ctrl)]
        d = run["series"]
        for i, axis in enumerate("xy"):
            ax = axes[i, j]
            ax.plot(d["t_s"], d[f"{axis}_m"], label=f"{axis}")
            ax.plot(d["t_s"], d[f"{axis}_ref_m"], "--", color="gray", label=f"{axis} reference")
            ax.set_ylabel(f"{axis} (m)")
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
            _mark_end(ax, run)
        axes[0, j].set_title(CONTROLLER_TITLES[ctrl], fontsize=10)
        axes[1, j].set_xlabel("t (s)")
    return _save(fig, path)


def _angle_fig(
    plt: Any, runs: dict, scenario: str, names: Sequence[str], title: str, path: Path
) -> Path:
    fig, axes = _two_columns(plt, len(names), title)
    for j, ctrl in enumerate(("adrc", "lqr")):
        run = runs[(scenario, ctrl)]
        d = run["series"]
        for i, name in enumerate(names):
            ax = axes[i, j]
            ax.plot(d["t_s"], np.degrees(d[f"cmd_{name}_rad"]), label=f"{name} command")
            ax.plot(d["t_s"], np.degrees(d[f"{name}_rad"]), label=f"{name} (mocap)", alpha=0.8)
            ax.set_ylabel(f"{name} (deg)")
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
            _mark_end(ax, run)
        axes[0, j].set_title(CONTROLLER_TITLES[ctrl], fontsize=10)
        axes[-1, j].set_xlabel("t (s)")
    return _save(fig, path)


def _disturbance_fig(plt: Any, runs: dict, path: Path) -> Path:
    d = runs[("paper", "adrc")]["series"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.4))
    fig.suptitle(
        "Fig. 8. Disturbance estimation of the cascade ADRC (paper scenario; "
        "the truth is in Fig. 9)",
        fontsize=11,
    )
    for ax, names, title in (
        (axes[0], ("r_z3", "s_z3"), "(a) middle loop: total disturbance of r, s"),
        (axes[1], ("x_z3", "y_z3"), "(b) outer loop: total disturbance of x, y"),
    ):
        for name in names:
            ax.plot(d["t_s"], d[f"est_{name}"], label=f"{name[0]} estimate (z3)")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("m/s²")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def _fr_fig(plt: Any, runs: dict, path: Path) -> Path:
    d = runs[("paper", "adrc")]["series"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.4))
    fig.suptitle(
        "Fig. 9. Calculated unmodelled dynamics f_r (from the simulator's truth) "
        "and the middle-loop ESO's estimate",
        fontsize=11,
    )
    knock_t = (
        d["t_s"][np.argmax(np.abs(d["knock_force_x_N"]) > 0)]
        if np.any(np.abs(d["knock_force_x_N"]) > 0)
        else 20.0
    )
    for ax, window, title in (
        (axes[0], (d["t_s"][0], d["t_s"][-1]), "whole flight"),
        (axes[1], (knock_t - 1.0, knock_t + 4.0), "around the knock"),
    ):
        sel = (d["t_s"] >= window[0]) & (d["t_s"] <= window[1])
        ax.plot(
            d["t_s"][sel],
            _smooth(d["true_r_z3"], 10)[sel],
            label="f_r calculated (truth, 100 ms mean)",
            lw=1.0,
        )
        ax.plot(d["t_s"][sel], d["est_r_z3"][sel], label="f_r estimated (ESO z3)", lw=1.0)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("m/s²")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def _smooth(values: np.ndarray, frames: int = 5) -> np.ndarray:
    """Centred moving mean (the truth f_r is differenced from 100 Hz samples)."""
    finite = np.where(np.isfinite(values), values, 0.0)
    kernel = np.ones(frames) / frames
    out = np.convolve(finite, kernel, mode="same")
    out[~np.isfinite(values)] = np.nan
    return out


def _circle_pendulum_fig(plt: Any, runs: dict, path: Path) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    fig.suptitle("Fig. 11. Pendulum relative position while flying circles (s against r)")
    for j, ctrl in enumerate(("adrc", "lqr")):
        run = runs[("circle", ctrl)]
        d = run["series"]
        sel = d["t_s"] >= 10.0
        ax = axes[j]
        ax.plot(1e3 * d["r_m"][sel], 1e3 * d["s_m"][sel], lw=0.8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("r (mm)")
        ax.set_ylabel("s (mm)")
        status = "" if run["metrics"]["balanced"] else " — lost"
        ax.set_title(CONTROLLER_TITLES[ctrl] + f", t ≥ 10 s{status}", fontsize=10)
        ax.grid(alpha=0.3)
    return _save(fig, path)


def _metrics_text(runs: dict) -> str:
    lines = ["scenario    controller  balanced  settle_s  x_mae_mm  r_mae_mm  trk_rmse_mm"]
    for (scenario, ctrl), run in sorted(runs.items()):
        m = run["metrics"]

        def f(key: str, metrics: dict = m) -> str:
            v = metrics.get(key)
            return "-" if v is None else f"{v:.2f}"

        lines.append(
            f"{scenario:<11} {ctrl:<11} {m['balanced']!s:<9} {f('settling_time_s'):>8}  "
            f"{f('x_mae_mm'):>8}  {f('r_mae_mm'):>8}  {f('track_rmse_mm'):>11}"
        )
    return "\n".join(lines) + "\n"


def write_report(
    out_dir: Path,
    *,
    latency: str = "paper",
    seed: int = 0,
    config: FlypendConfig | None = None,
    workers: int | None = None,
    knock_impulse_Ns: float | None = None,
) -> list[Path]:
    """Fly the four runs and write the PNGs (and metrics.txt) into `out_dir`.
    `knock_impulse_Ns`: the paper scenario's knock (default 0.01 N·s, docs/conventions.md)."""
    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = fly_report_runs(
        latency=latency,
        seed=seed,
        config=config,
        workers=workers,
        knock_impulse_Ns=knock_impulse_Ns,
    )
    paths = [
        _pendulum_fig(
            plt,
            runs,
            "paper",
            "Fig. 4. Pendulum relative position (paper scenario: step at 5 s, knock of "
            f"{0.01 if knock_impulse_Ns is None else knock_impulse_Ns:g} N·s at 20 s)",
            out_dir / "fig04_pendulum.png",
        ),
        _position_fig(
            plt, runs, "paper", "Fig. 5. Quadrotor position", out_dir / "fig05_position.png"
        ),
        _angle_fig(
            plt,
            runs,
            "paper",
            ("roll",),
            "Fig. 6. Roll angle command and output",
            out_dir / "fig06_roll.png",
        ),
        _angle_fig(
            plt,
            runs,
            "paper",
            ("pitch",),
            "Fig. 7. Pitch angle command and output",
            out_dir / "fig07_pitch.png",
        ),
        _disturbance_fig(plt, runs, out_dir / "fig08_disturbance.png"),
        _fr_fig(plt, runs, out_dir / "fig09_fr_estimate.png"),
        _position_fig(
            plt,
            runs,
            "circle",
            "Fig. 10. Circle tracking (radius 1 m, period 10 s from 5 s)",
            out_dir / "fig10_circle_tracking.png",
        ),
        _circle_pendulum_fig(plt, runs, out_dir / "fig11_circle_pendulum.png"),
        _angle_fig(
            plt,
            runs,
            "circle",
            ("roll", "pitch"),
            "Fig. 12. Quadrotor attitude while flying circles",
            out_dir / "fig12_circle_attitude.png",
        ),
    ]
    plt.close("all")
    text_path = out_dir / "metrics.txt"
    text_path.write_text(_metrics_text(runs), encoding="utf-8")
    return [*paths, text_path]
