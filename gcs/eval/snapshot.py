"""Copies of a paused lockstep run's simulator (`Lockstep.snapshot`)."""

from __future__ import annotations

import numpy as np

from vehicle_sim.vehicle import QuadPendulumSim

_SIM_ARRAYS = ("_X", "_A", "_D", "_S", "_AUX")


def clone_sim(sim: QuadPendulumSim) -> QuadPendulumSim | None:
    """A copy of `sim` in the same state, or None if its layout is not the known one.

    `copy.deepcopy` does not work on `QuadPendulumSim`: it keeps row views (`_x`, `_s`,
    ...) into its state arrays, and a deep copy turns them into separate arrays. A fresh
    simulator with the arrays copied in place keeps its own views; the result is checked
    against the original's truth.
    """
    clone = QuadPendulumSim(sim.params, seed=sim.seed)
    try:
        for name in _SIM_ARRAYS:
            np.copyto(getattr(clone, name), getattr(sim, name))
    except (AttributeError, TypeError, ValueError):
        return None
    a, b = sim.truth(), clone.truth()
    same = a.t_s == b.t_s and np.array_equal(a.pos_m, b.pos_m) and a.r_m == b.r_m
    same = same and np.array_equal(sim.state_vector(), clone.state_vector())
    return clone if same else None
