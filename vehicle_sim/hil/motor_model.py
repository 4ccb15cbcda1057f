"""Motor outputs of a firmware -> rotor speed commands of the physics, in its frame order.

The physics' rotors sit on +X_B, +Y_B, -X_B, -Y_B (`vehicle_sim.motors`, FLU body), the
front and back ones spinning clockwise seen from above. A firmware numbers its motors by
its own frame table:

- ArduPilot quad + (FRAME_TYPE 0): motor 1 right (CCW), 2 left (CCW), 3 front (CW),
  4 back (CW) (`AP_MotorsMatrix::setup_quad_matrix`).
- Quad X (ArduPilot FRAME_TYPE 1, PX4 quad X): 1 front-right (CCW), 2 rear-left (CCW),
  3 front-left (CW), 4 rear-right (CW). The physics is the + airframe, so an X firmware
  flies it with its body frame turned 45° to the right of B: its front-left motor is the
  physics' front rotor. Sensors and the mocap body are reported in that turned frame.

Both tables then map firmware motors 1..4 onto the physics' rotors (-Y, +Y, +X, -X).

Thrust curve (as ArduPilot's MOT_THST_EXPO and PX4's THR_MDL_FAC model it): with
throttle x = (output - spin_min) / (spin_max - spin_min) clipped to 0..1, a rotor's thrust
is (1 - e) x + e x² of its maximum, and its speed n = n_max sqrt(that).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gcs.core import frames

# firmware motor k (0-based) drives physics rotor FIRMWARE_TO_ROTOR[k]
FIRMWARE_TO_ROTOR = (3, 1, 0, 2)
FRAMES = ("plus", "x")


@dataclass(frozen=True)
class ThrustCurve:
    """A firmware output (PWM µs or a 0..1 actuator value) -> rotor speed."""

    out_min: float = 1000.0
    out_max: float = 2000.0
    spin_min: float = 0.15
    spin_max: float = 0.95
    expo: float = 0.65

    def __post_init__(self) -> None:
        if not self.out_max > self.out_min:
            raise ValueError(f"out_max must exceed out_min, got {self.out_min}..{self.out_max}")
        if not 0.0 <= self.spin_min < self.spin_max <= 1.0:
            raise ValueError(f"need 0 <= spin_min < spin_max <= 1, got {self}")
        if not 0.0 <= self.expo <= 1.0:
            raise ValueError(f"expo must be 0..1, got {self.expo!r}")

    def thrust_fraction(self, output: float) -> float:
        """Thrust of one rotor as a fraction of its maximum."""
        if not math.isfinite(output):
            return 0.0
        a = (output - self.out_min) / (self.out_max - self.out_min)
        x = (a - self.spin_min) / (self.spin_max - self.spin_min)
        x = min(max(x, 0.0), 1.0)
        return (1.0 - self.expo) * x + self.expo * x * x

    def rpm(self, output: float, max_rpm: float) -> float:
        return max_rpm * math.sqrt(self.thrust_fraction(output))


# ArduPilot's defaults for MOT_PWM_MIN/MAX, MOT_SPIN_MIN/MAX and MOT_THST_EXPO.
ARDUPILOT_CURVE = ThrustCurve()
# PX4 sends motor outputs 0..1 after its THR_MDL_FAC curve; the project's parameter file
# sets THR_MDL_FAC to the same 0.65.
PX4_CURVE = ThrustCurve(out_min=0.0, out_max=1.0, spin_min=0.0, spin_max=1.0, expo=0.65)


@dataclass(frozen=True)
class MotorLayout:
    """Which physics rotor each firmware motor drives, and the firmware's body frame."""

    frame: str = "plus"

    def __post_init__(self) -> None:
        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {', '.join(FRAMES)}, got {self.frame!r}")

    @property
    def body_quat_wxyz(self) -> np.ndarray:
        """The firmware's body frame F in B (FLU): identity for +, 45° right for X."""
        yaw = 0.0 if self.frame == "plus" else -math.pi / 4.0
        return frames.euler_to_quat(0.0, 0.0, yaw)

    def rotor_rpm(self, outputs, curve: ThrustCurve, max_rpm: float) -> list[float]:
        """Rotor speed commands (physics order) for the firmware's first four outputs."""
        rpm = [0.0, 0.0, 0.0, 0.0]
        for k in range(4):
            rpm[FIRMWARE_TO_ROTOR[k]] = curve.rpm(float(outputs[k]), max_rpm)
        return rpm
