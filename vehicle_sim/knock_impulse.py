"""Knocks as the physics applies them: one impulse per target at a time.

`QuadPendulumSim.apply_impulse` keeps a single impulse per target (pendulum or vehicle).
A knock that lands while another is still acting, such as a diagonal knock sent as one
command per axis, must carry the rest of the earlier one so no impulse is lost.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gcs.core.knock import KNOCK_DURATION_S, axis_tuple, check_impulse

TARGETS = ("pendulum", "vehicle")


class KnockApplier:
    """Applies knocks to one `QuadPendulumSim`, merging overlapping ones per target."""

    def __init__(self, sim, duration_s: float = KNOCK_DURATION_S) -> None:
        self.sim = sim
        self.duration_s = duration_s
        self._active: dict[str, tuple[float, np.ndarray]] = {}

    def refusal(self, impulse_Ns: float, target: str) -> str | None:
        """Why the physics cannot take this knock now, or None."""
        try:
            check_impulse(impulse_Ns)
        except ValueError as exc:
            return f"knock refused: {exc}"
        if target not in TARGETS:
            return f"knock refused: target {target!r} is not pendulum or vehicle"
        if self.sim.frozen:
            return "knock refused: physics held until armed with set-points"
        if target == "pendulum" and self.sim.holding_pendulum:
            return "knock refused: the pendulum is on its stand"
        return None

    def apply(
        self, t_s: float, impulse_Ns: float, axis: str | Sequence[float], target: str = "pendulum"
    ) -> None:
        """Knock now along `axis` ("x", "y", "z" or a 3-vector; the caller has checked
        `refusal`)."""
        impulse = np.array(axis_tuple(axis)) * impulse_Ns
        active = self._active.get(target)
        if active is not None and t_s < active[0] + self.duration_s - 1e-9:
            remaining = (active[0] + self.duration_s - t_s) / self.duration_s
            impulse = impulse + active[1] * remaining
        self.sim.apply_impulse(impulse, self.duration_s, target)
        self._active[target] = (t_s, impulse)
