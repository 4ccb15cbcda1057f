"""Values the evaluator's flags take beyond plain numbers: the compensation's latency
estimate τ̂ (`--tau-hat MS|match`) and the mocap noise (`--noise paper|off|MM,DEG`)."""

from __future__ import annotations

import math

from gcs.core import cli_toolkit
from gcs.core.profiles import NOISE_OFF, NOISE_PAPER, NoiseProfile

MAX_TAU_HAT_MS = 500.0


def tau_hat(text: str) -> str | float:
    """`--tau-hat`: "match" (each run's own latency) or milliseconds in 0..500."""
    if text.strip().lower() == "match":
        return "match"
    return cli_toolkit.number(0.0, MAX_TAU_HAT_MS)(text)


def parse_noise(text: str) -> NoiseProfile:
    """`paper`, `off`, or `MM,DEG` (one sigma per axis); ValueError for anything else."""
    key = text.strip().lower()
    if key == "paper":
        return NOISE_PAPER
    if key == "off":
        return NOISE_OFF
    try:
        mm, deg = (float(v) for v in key.split(","))
    except ValueError:
        raise ValueError(
            f"bad noise {text!r}: expected paper, off or MM,DEG such as 0.5,0.2"
        ) from None
    if not (math.isfinite(mm) and math.isfinite(deg) and mm >= 0.0 and deg >= 0.0):
        raise ValueError(f"bad noise {text!r}: sigmas must be >= 0")
    return NoiseProfile(mm / 1e3, math.radians(deg))
