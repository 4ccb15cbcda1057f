"""Parameters of the simulated quadrotor, its pendulum and its onboard autopilot.

Defaults are the paper's Table I. Where the paper is silent the choice is stated here:

- Pivot 7 cm above the quadrotor's centre of mass along Z_B (Section 4.2.1).
- Motor speed limit: the paper's "maximal acceleration around 13.1 m/s²" (Section 3.3) is
  read as the largest *horizontal* acceleration the vehicle can produce while holding its
  altitude, with the pendulum on board: T_max = (m + m_p)·sqrt(g² + a_max²) ≈ 9.22 N,
  i.e. n_max ≈ 6250 rpm per motor and a hover thrust of ≈ 0.60 of the maximum. That is the
  figure the balancing loops are limited by (docs/conventions.md, "Scenarios").
- Normalised collective thrust 0..1 maps linearly onto 0..T_max (PX4 semantics, no tilt
  compensation by the vehicle).
- First-order motor lag of 20 ms on the rotor speed; no rotor inertia torque.
- Linear translational drag is off by default (the paper does not give one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields


def _check_fields(obj: object, positive: tuple[str, ...], non_negative: tuple[str, ...]) -> None:
    cls = type(obj).__name__
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        if not math.isfinite(value):
            raise ValueError(f"{cls}.{f.name} must be finite, got {value!r}")
        if f.name in positive and not value > 0.0:
            raise ValueError(f"{cls}.{f.name} must be positive, got {value!r}")
        if f.name in non_negative and not value >= 0.0:
            raise ValueError(f"{cls}.{f.name} must be non-negative, got {value!r}")


@dataclass(frozen=True)
class VehicleParams:
    """The quadrotor (Table I) and its rotors (Eq. 11, speeds in rpm)."""

    mass_kg: float = 0.55
    Jxx_kg_m2: float = 0.0023
    Jyy_kg_m2: float = 0.0028
    Jzz_kg_m2: float = 0.0046
    arm_m: float = 0.17
    kf_N_per_rpm2: float = 5.9e-8  # noqa: N815
    km_Nm_per_rpm2: float = 1.3e-9  # noqa: N815
    pivot_offset_m: float = 0.07
    motor_tau_s: float = 0.020
    max_horizontal_accel_m_s2: float = 13.1
    # None: derived from max_horizontal_accel_m_s2 (see the module docstring).
    motor_max_rpm: float | None = None
    motor_min_rpm: float = 0.0
    drag_N_s_m: float = 0.0  # noqa: N815

    def __post_init__(self) -> None:
        _check_fields(
            self,
            positive=(
                "mass_kg",
                "Jxx_kg_m2",
                "Jyy_kg_m2",
                "Jzz_kg_m2",
                "arm_m",
                "kf_N_per_rpm2",
                "km_Nm_per_rpm2",
                "motor_tau_s",
                "max_horizontal_accel_m_s2",
                "motor_max_rpm",
            ),
            non_negative=("pivot_offset_m", "motor_min_rpm", "drag_N_s_m"),
        )
        if self.motor_max_rpm is not None and self.motor_min_rpm >= self.motor_max_rpm:
            raise ValueError(
                f"VehicleParams.motor_min_rpm must be below motor_max_rpm, got "
                f"{self.motor_min_rpm!r} >= {self.motor_max_rpm!r}"
            )


@dataclass(frozen=True)
class PendulumParams:
    """Uniform rod on a spherical joint; com_length_m is pivot to centre of mass (L)."""

    mass_kg: float = 0.0135
    com_length_m: float = 0.39
    fallen_tilt_rad: float = math.radians(45.0)

    def __post_init__(self) -> None:
        _check_fields(
            self, positive=("mass_kg", "com_length_m", "fallen_tilt_rad"), non_negative=()
        )
        if self.fallen_tilt_rad >= math.pi:
            raise ValueError(
                f"PendulumParams.fallen_tilt_rad must be below pi, got {self.fallen_tilt_rad!r}"
            )

    @property
    def inertia_com_kg_m2(self) -> float:
        """About the centre of mass, perpendicular to the rod: m_p (2L)²/12 (Eq. 1)."""
        return self.mass_kg * self.com_length_m**2 / 3.0


@dataclass(frozen=True)
class AutopilotParams:
    """Onboard 1 kHz attitude loop: quaternion attitude P -> body-rate P (+ D) -> mixer.

    Gains per body axis (roll, pitch, yaw). The rate loop commands an angular
    acceleration, turned into torque with the vehicle's inertia.
    """

    attitude_gain_1_s: tuple[float, float, float] = (20.0, 20.0, 6.0)
    rate_gain_1_s: tuple[float, float, float] = (80.0, 80.0, 25.0)
    rate_d_gain: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("attitude_gain_1_s", "rate_gain_1_s", "rate_d_gain"):
            values = getattr(self, name)
            if len(values) != 3:
                raise ValueError(f"AutopilotParams.{name} must have 3 entries, got {values!r}")
            for v in values:
                if not math.isfinite(v) or v < 0.0:
                    raise ValueError(
                        f"AutopilotParams.{name} must be finite and non-negative, got {values!r}"
                    )


@dataclass(frozen=True)
class SimParams:
    """Everything the simulator needs; `dt_s` is the physics and autopilot step."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    pendulum: PendulumParams = field(default_factory=PendulumParams)
    autopilot: AutopilotParams = field(default_factory=AutopilotParams)
    dt_s: float = 0.001
    g_m_s2: float = 9.81
    # False reproduces the paper's Assumption 3 (pendulum forces do not act on the vehicle).
    reaction_enabled: bool = True
    ground_enabled: bool = True

    def __post_init__(self) -> None:
        _check_fields(self, positive=("dt_s",), non_negative=("g_m_s2",))
        if self.dt_s > 0.01:
            raise ValueError(f"SimParams.dt_s must be at most 0.01 s, got {self.dt_s!r}")

    @property
    def total_mass_kg(self) -> float:
        return self.vehicle.mass_kg + self.pendulum.mass_kg

    @property
    def max_rpm(self) -> float:
        if self.vehicle.motor_max_rpm is not None:
            return self.vehicle.motor_max_rpm
        t_max = self.total_mass_kg * math.hypot(self.g_m_s2, self.vehicle.max_horizontal_accel_m_s2)
        return math.sqrt(t_max / (4.0 * self.vehicle.kf_N_per_rpm2))

    @property
    def max_thrust_N(self) -> float:
        """Collective thrust with all four rotors at their speed limit."""
        return 4.0 * self.vehicle.kf_N_per_rpm2 * self.max_rpm**2

    @property
    def hover_thrust_norm(self) -> float:
        """Collective thrust that carries vehicle + pendulum, as a fraction of the maximum."""
        return self.total_mass_kg * self.g_m_s2 / self.max_thrust_N
