"""`BatchSim`: N independent vehicles, each bit-identical to a `QuadPendulumSim`."""

import numpy as np
import pytest

from gcs.core.frames import euler_to_quat
from vehicle_sim.batch import BatchSim
from vehicle_sim.params import SimParams, VehicleParams
from vehicle_sim.vehicle import QuadPendulumSim


@pytest.mark.parametrize("n", [1, 7, 21])  # odd sizes exercise the SIMD remainder loop
def test_batch_vehicles_are_bit_identical_to_single_vehicles(n):
    p = SimParams(vehicle=VehicleParams(drag_N_s_m=0.05))
    rng = np.random.default_rng(n)
    r = rng.uniform(-0.03, 0.03, n)
    s = rng.uniform(-0.03, 0.03, n)
    quats = np.array([euler_to_quat(*rng.uniform(-0.2, 0.2, 3)) for _ in range(n)])
    thrust = rng.uniform(0.4, 0.8, n)
    knocks = rng.uniform(-0.01, 0.01, (n, 3))
    wind = rng.uniform(-0.2, 0.2, (n, 3))

    batch = BatchSim(n, p)
    batch.reset(r_m=r, s_m=s)
    batch.set_wind(wind)
    batch.step(50)
    batch.apply_impulse(knocks)
    batch.step(150)
    batch.set_attitude_targets(quats, thrust)
    batch.step(500)

    for i in range(n):
        sim = QuadPendulumSim(p)
        sim.reset(r_m=r[i], s_m=s[i])
        sim.set_wind(wind[i])
        sim.step(50)
        sim.apply_impulse(knocks[i])
        sim.step(150)
        sim.set_attitude_target(quats[i], thrust[i])
        sim.step(500)
        np.testing.assert_array_equal(batch.X[:, i], sim.state_vector())
        assert batch.fallen[i] == sim.truth().fallen
        np.testing.assert_allclose(batch.rs_m[i], [sim.truth().r_m, sim.truth().s_m], rtol=1e-15)
    assert np.all(batch.t_s == pytest.approx(0.7))


def test_batch_rejects_bad_sizes_and_inputs():
    with pytest.raises(ValueError, match="n_vehicles"):
        BatchSim(0)
    batch = BatchSim(2)
    with pytest.raises(ValueError, match="quat"):
        batch.set_attitude_targets([[1, 0, 0, float("nan")], [1, 0, 0, 0]], [0.5, 0.5])
    with pytest.raises(ValueError, match="target"):
        batch.apply_impulse(np.zeros((2, 3)), target="moon")


def test_threaded_batch_is_bit_identical_to_one_thread():
    n = 150
    rng = np.random.default_rng(3)
    r, s = rng.uniform(-0.03, 0.03, (2, n))
    runs = []
    for threads in (1, 2):
        batch = BatchSim(n, threads=threads)
        batch.reset(r_m=r, s_m=s)
        batch.step(300)
        runs.append(batch.X.copy())
        batch.close()
    np.testing.assert_array_equal(runs[0], runs[1])
