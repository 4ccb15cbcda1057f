"""Session set-up shared by every test module."""

import pytest


@pytest.fixture(scope="session", autouse=True)
def _warm_physics_kernel():
    """Compile (or load) the numba physics kernel once, before any test starts a simulator.

    On a fresh clone the first compile takes 20-40 s; done here, it lands in numba's
    on-disk cache, so `flypend-sim` subprocesses started by later tests load it in < 1 s
    instead of each racing their start-up timeouts.
    """
    from vehicle_sim.vehicle import QuadPendulumSim

    QuadPendulumSim().step(1)
