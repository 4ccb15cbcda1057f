"""The lockstep evaluator's configuration: the station's `FlypendConfig` with the
experiment settings of one run (controller kind, latency compensation, τ̂, the hover
thrust the station is told).
"""

from __future__ import annotations

import dataclasses

from gcs.control.config import ControllerConfig
from gcs.control.protocol import CONTROLLERS
from gcs.station.config import FlypendConfig


def evaluation_config(
    flypend: FlypendConfig,
    kind: str | None = None,
    *,
    delay_comp: bool = True,
    tau_hat_s: float | None = None,
    hover_thrust_norm: float | None = None,
) -> FlypendConfig:
    """`flypend` with the evaluator's experiment settings: the controller kind, compensation
    off, τ̂, and the hover thrust the station is told (`[station] hover_thrust_norm`, the
    one path it takes to the controller: `gcs.station.core`)."""
    station = flypend.station
    if hover_thrust_norm is not None:
        station = dataclasses.replace(station, hover_thrust_norm=float(hover_thrust_norm))
    control = _controller_config(flypend.control, kind, delay_comp, tau_hat_s)
    return dataclasses.replace(flypend, station=station, control=control)


def _controller_config(
    base: ControllerConfig, kind: str | None, delay_comp: bool, tau_hat_s: float | None
) -> ControllerConfig:
    if kind is not None and kind not in CONTROLLERS:
        raise ValueError(f"unknown controller {kind!r} (known: {', '.join(CONTROLLERS)})")
    delay = base.delay
    if not delay_comp:
        delay = dataclasses.replace(delay, method="none")
    if tau_hat_s is not None:
        delay = dataclasses.replace(delay, latency_s=float(tau_hat_s))
    controller = base.controller if kind is None else kind
    return dataclasses.replace(base, controller=controller, delay=delay)


def as_flypend_config(config: FlypendConfig | ControllerConfig | None) -> FlypendConfig:
    if config is None:
        return FlypendConfig()
    if isinstance(config, ControllerConfig):
        return FlypendConfig(control=config)
    return config
