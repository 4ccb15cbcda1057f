"""The simulator's knobs as MAVLink parameters: latencies, mocap noise, wind and knocks,
changed while it runs by any station (`param set SIM_LINK_LAT_MS 60`), and the knock
command MAV_CMD_USER_1."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from gcs.core.knock import AXES
from vehicle_sim.flight_stack import MAV_SEVERITY_CRITICAL
from vehicle_sim.sim_params import MAV_PARAM_TYPE_INT32, Param

if TYPE_CHECKING:
    from vehicle_sim.realtime import RealtimeSimulator


class SimKnobs:
    """The SIM_* parameters of a `RealtimeSimulator` (a base class of it)."""

    def _add_knob_params(self: RealtimeSimulator) -> None:
        o = self.options
        lat = o.latency
        noise = o.noise
        self.param_table.add(
            Param(
                "SIM_MOCAP_LAT_MS",
                lat.mocap_s * 1e3,
                min_value=0.0,
                max_value=1000.0,
                description="mocap latency, ms",
                on_set=self._set_mocap_latency,
            )
        )
        self.param_table.add(
            Param(
                "SIM_LINK_LAT_MS",
                lat.link_s * 1e3,
                min_value=0.0,
                max_value=1000.0,
                description="command-link latency, ms",
                on_set=self._set_link_latency,
            )
        )
        self.param_table.add(
            Param(
                "SIM_NOISE_MM",
                noise.pos_sigma_m * 1e3,
                min_value=0.0,
                max_value=100.0,
                description="mocap position noise, mm",
                on_set=self._set_noise_mm,
            )
        )
        self.param_table.add(
            Param(
                "SIM_NOISE_DEG",
                math.degrees(noise.rot_sigma_rad),
                min_value=0.0,
                max_value=10.0,
                description="mocap rotation noise, deg",
                on_set=self._set_noise_deg,
            )
        )
        self.param_table.add(
            Param(
                "SIM_KNOCK_J",
                0.0,
                min_value=-10.0,
                max_value=10.0,
                description="set: knock the pendulum now, N s",
                on_set=self._knock_param,
            )
        )
        self.param_table.add(
            Param("SIM_KNOCK_AX", 0, MAV_PARAM_TYPE_INT32, 0, 2, "knock axis 0 x, 1 y, 2 z")
        )
        for axis in AXES:
            self.param_table.add(
                Param(
                    f"SIM_WIND_{axis.upper()}",
                    0.0,
                    min_value=-20.0,
                    max_value=20.0,
                    description=f"wind force on the vehicle along {axis}, N",
                    on_set=lambda _value: self._set_wind(),
                )
            )

    def _set_mocap_latency(self: RealtimeSimulator, ms: float) -> None:
        if self.mocap is not None:
            self.mocap.latency_s = ms / 1000.0

    def _set_link_latency(self: RealtimeSimulator, ms: float) -> None:
        if self.vehicle is not None:
            self.vehicle.link_latency_s = ms / 1000.0

    def _set_noise_mm(self: RealtimeSimulator, mm: float) -> None:
        if self.mocap is not None:
            self.mocap.set_noise(pos_sigma_m=mm / 1000.0)

    def _set_noise_deg(self: RealtimeSimulator, deg: float) -> None:
        if self.mocap is not None:
            self.mocap.set_noise(rot_sigma_rad=math.radians(deg))

    def _set_wind(self: RealtimeSimulator) -> None:
        wind = [self.param_table.value(f"SIM_WIND_{a.upper()}") for a in AXES]
        self.sim.set_wind(np.array(wind))

    def _knock_param(self: RealtimeSimulator, impulse_Ns: float) -> None:
        if impulse_Ns != 0.0:
            refusal = self.knock(impulse_Ns, AXES[int(self.param_table.value("SIM_KNOCK_AX"))])
            if refusal is not None:
                self.stack.say(MAV_SEVERITY_CRITICAL, refusal)

    def _knock_command(
        self: RealtimeSimulator, impulse_Ns: float, axis_index: int, target: int
    ) -> str | None:
        """MAV_CMD_USER_1: param1 J (0: SIM_KNOCK_J), param2 axis (0 x, 1 y, 2 z; other:
        SIM_KNOCK_AX), param3 target (0 pendulum, 1 vehicle)."""
        if not math.isfinite(impulse_Ns) or impulse_Ns == 0.0:
            impulse_Ns = self.param_table.value("SIM_KNOCK_J")
        if impulse_Ns == 0.0:
            return "knock refused: no impulse (param1 or SIM_KNOCK_J)"
        if axis_index not in (0, 1, 2):
            axis_index = int(self.param_table.value("SIM_KNOCK_AX"))
        if target not in (0, 1):
            return f"knock refused: target {target} is not 0 or 1"
        return self.knock(impulse_Ns, AXES[axis_index], "vehicle" if target else "pendulum")
