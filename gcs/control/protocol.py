"""The controller contract the station core flies with, and the one place controllers are made.

A controller is pure: measurements and references come in with their time stamps, an
attitude command goes out; it schedules its own loops from the stamps and reads no clock.
The cascade ADRC (`cascade.py`) and the LQR baseline (`lqr.py`) implement it.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from gcs.control.config import ControllerConfig
from gcs.core.types import AttitudeCommand, Measurement, RefSample

CONTROLLERS = ("adrc", "lqr")


@runtime_checkable
class Controller(Protocol):
    @property
    def balancing(self) -> bool:
        """True while the pendulum loops are engaged."""
        ...

    def set_balancing(self, enabled: bool) -> None:
        """Allow balancing (it engages by the controller's own switch-on rule) or hover."""
        ...

    def update(self, meas: Measurement, ref: RefSample) -> AttitudeCommand:
        """The command for one measurement; the command path, kept short."""
        ...

    def complete_sample(self) -> None:
        """The bookkeeping of the last `update` the command does not need (after the send)."""
        ...

    def reset(self) -> None:
        """Start afresh (take-off, arming): the estimators forget the past."""
        ...

    def estimates(self) -> dict[str, float]:
        """Named internal estimates, for telemetry."""
        ...


def make_controller(config: ControllerConfig) -> Controller:
    """The controller `config.controller` names, on `config`."""
    if config.controller == "lqr":
        from gcs.control.lqr import LQRController

        return LQRController(config)
    if config.controller == "adrc":
        from gcs.control.cascade import CascadeADRC

        return CascadeADRC(config)
    raise ValueError(f"unknown controller {config.controller!r} (known: {', '.join(CONTROLLERS)})")
