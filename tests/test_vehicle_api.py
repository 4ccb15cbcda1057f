"""The public API of `vehicle_sim` (docs/ARCHITECTURE.md): parameters, reset, step, truth."""

import dataclasses
import math

import numpy as np
import pytest

from gcs.core.frames import euler_to_quat
from vehicle_sim.params import PendulumParams, SimParams, VehicleParams
from vehicle_sim.vehicle import GroundTruth, QuadPendulumSim

CONTRACT_FIELDS = [
    "t_s",
    "pos_m",
    "vel_m_s",
    "acc_m_s2",
    "quat_wxyz",
    "omega_b_rad_s",
    "pivot_m",
    "pendulum_com_m",
    "pendulum_quat_wxyz",
    "r_m",
    "s_m",
    "zeta_m",
    "r_dot_m_s",
    "s_dot_m_s",
    "motor_rpm",
    "thrust_N",
    "disturbance_force_N",
    "disturbance_vehicle_force_N",
    "fallen",
    "landed",
]


def test_table_one_defaults_and_derived_thrust():
    p = SimParams()
    assert p.dt_s == 0.001
    assert p.vehicle.mass_kg == 0.55 and p.pendulum.mass_kg == 0.0135
    assert p.vehicle.kf_N_per_rpm2 == 5.9e-8 and p.vehicle.km_Nm_per_rpm2 == 1.3e-9
    # 13.1 m/s² horizontally while holding altitude
    total = p.vehicle.mass_kg + p.pendulum.mass_kg
    tilt = math.acos(total * p.g_m_s2 / p.max_thrust_N)
    assert p.g_m_s2 * math.tan(tilt) == pytest.approx(13.1, rel=1e-9)
    assert p.hover_thrust_norm == pytest.approx(total * p.g_m_s2 / p.max_thrust_N)
    assert 0.55 < p.hover_thrust_norm < 0.65


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: VehicleParams(mass_kg=0.0), "mass_kg"),
        (lambda: VehicleParams(mass_kg=-1.0), "mass_kg"),
        (lambda: VehicleParams(Jyy_kg_m2=float("nan")), "Jyy_kg_m2"),
        (lambda: VehicleParams(arm_m=-0.1), "arm_m"),
        (lambda: PendulumParams(com_length_m=0.0), "com_length_m"),
        (lambda: PendulumParams(mass_kg=float("nan")), "mass_kg"),
        (lambda: SimParams(dt_s=0.0), "dt_s"),
        (lambda: SimParams(g_m_s2=float("inf")), "g_m_s2"),
    ],
)
def test_invalid_parameters_name_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_truth_has_the_contract_fields_and_start_state():
    sim = QuadPendulumSim(SimParams(), seed=0)
    truth = sim.truth()
    assert isinstance(truth, GroundTruth)
    names = {f.name for f in dataclasses.fields(GroundTruth)}
    assert set(CONTRACT_FIELDS) <= names
    assert truth.t_s == 0.0
    np.testing.assert_allclose(truth.pos_m, [0, 0, 0.8])
    assert truth.r_m == pytest.approx(0.02) and truth.s_m == pytest.approx(-0.015)
    assert truth.zeta_m == pytest.approx(math.sqrt(0.39**2 - 0.02**2 - 0.015**2))
    np.testing.assert_allclose(truth.pivot_m, [0, 0, 0.87])
    np.testing.assert_allclose(
        truth.pendulum_com_m, truth.pivot_m + np.array([0.02, -0.015, truth.zeta_m])
    )
    assert not truth.fallen and not truth.landed


def test_step_advances_time_in_milliseconds():
    sim = QuadPendulumSim()
    sim.step(250)
    assert sim.t_s == pytest.approx(0.25)
    sim.step()
    assert sim.t_s == pytest.approx(0.251)


def test_deterministic():
    def fly():
        sim = QuadPendulumSim(seed=3)
        sim.set_attitude_target(euler_to_quat(0.05, -0.03, 0.1), 0.62)
        sim.apply_impulse([0.004, 0.0, 0.0])
        sim.step(700)
        return sim.state_vector()

    np.testing.assert_array_equal(fly(), fly())


def test_freeze_holds_the_physics_still():
    sim = QuadPendulumSim()
    before = sim.state_vector()
    sim.freeze(True)
    sim.step(100)
    np.testing.assert_array_equal(sim.state_vector(), before)
    assert sim.t_s == pytest.approx(0.1)
    sim.freeze(False)
    sim.step(100)
    assert not np.array_equal(sim.state_vector(), before)


def test_bad_inputs_raise_value_errors():
    sim = QuadPendulumSim()
    with pytest.raises(ValueError, match="quat"):
        sim.set_attitude_target([1.0, 0.0, float("nan"), 0.0], 0.5)
    with pytest.raises(ValueError, match="target"):
        sim.apply_impulse([1, 0, 0], target="moon")
    with pytest.raises(ValueError, match="duration"):
        sim.apply_impulse([1, 0, 0], duration_s=0.0)
    with pytest.raises(ValueError, match="r_m"):
        sim.reset(r_m=0.5)


def test_copy_continues_identically_and_independently():
    import copy

    sim = QuadPendulumSim()
    sim.set_attitude_target(euler_to_quat(0.02, 0.0, 0.0), 0.61)
    sim.apply_impulse([0.003, 0.0, 0.0], duration_s=0.02)
    sim.step(7)
    for clone in (sim.copy(), copy.deepcopy(sim)):
        clone.step(500)
        ref = QuadPendulumSim()
        ref.set_attitude_target(euler_to_quat(0.02, 0.0, 0.0), 0.61)
        ref.apply_impulse([0.003, 0.0, 0.0], duration_s=0.02)
        ref.step(507)
        np.testing.assert_array_equal(clone.state_vector(), ref.state_vector())
    assert sim.t_s == pytest.approx(0.007)


def test_kernel_cache_is_stamped_with_every_kernel_module():
    """numba alone would key the cached kernel on stepper.py only (see _jit_cache)."""
    from vehicle_sim import _jit_cache, dynamics, motors, stepper

    stamp = _jit_cache.kernel_source_hash()
    for fn in (stepper.run_single, stepper.run_batch, dynamics.derivative, motors._allocate_array):
        locator = fn._cache._impl._locator
        assert isinstance(locator, _jit_cache._KernelStampMixin)
        assert locator.get_source_stamp() == stamp
