"""The vehicle's MAVLink parameters: autopilot settings and the simulator's knobs.

A `ParamTable` is an ordered set of named values with fixed indices (the parameter
protocol's `param_index` / `param_count`), a type, bounds, and an optional callback that
applies a change to the running simulation. Names are at most 16 characters.

Wire encoding of integers differs by autopilot: PX4 puts the int32 *bits* into the
float field ("bytewise"), ArduPilot sends the value cast to float. `encode_value` /
`decode_value` do both.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
MAX_NAME_CHARS = 16


@dataclass
class Param:
    name: str
    value: float
    param_type: int = MAV_PARAM_TYPE_REAL32
    min_value: float = -math.inf
    max_value: float = math.inf
    description: str = ""
    # Called with the new value after a successful set.
    on_set: Callable[[float], None] | None = None

    @property
    def is_int(self) -> bool:
        return self.param_type == MAV_PARAM_TYPE_INT32


class ParamTable:
    def __init__(self, bytewise_ints: bool) -> None:
        self._params: list[Param] = []
        self._by_name: dict[str, int] = {}
        self.bytewise_ints = bytewise_ints

    def add(self, param: Param) -> Param:
        if len(param.name) > MAX_NAME_CHARS:
            raise ValueError(f"parameter name {param.name!r} is longer than 16 characters")
        if param.name in self._by_name:
            raise ValueError(f"parameter {param.name!r} defined twice")
        self._by_name[param.name] = len(self._params)
        self._params.append(param)
        return param

    def __len__(self) -> int:
        return len(self._params)

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def __iter__(self):
        return iter(self._params)

    def index_of(self, name: str) -> int:
        return self._by_name[name]

    def by_index(self, index: int) -> Param | None:
        return self._params[index] if 0 <= index < len(self._params) else None

    def get(self, name: str) -> Param | None:
        i = self._by_name.get(name)
        return None if i is None else self._params[i]

    def value(self, name: str) -> float:
        return self._params[self._by_name[name]].value

    def set(self, name: str, value: float) -> bool:
        """Set from the wire (already decoded); False (unchanged) when out of bounds."""
        param = self.get(name)
        if param is None or not math.isfinite(value):
            return False
        if param.is_int:
            if value != round(value):
                return False
            value = float(round(value))
        if not (param.min_value <= value <= param.max_value):
            return False
        param.value = value
        if param.on_set is not None:
            param.on_set(value)
        return True

    def encode_value(self, param: Param) -> float:
        if param.is_int and self.bytewise_ints:
            return struct.unpack("<f", struct.pack("<i", int(param.value)))[0]
        return float(param.value)

    def decode_value(self, param: Param, wire_value: float, wire_type: int) -> float:
        if param.is_int and self.bytewise_ints and wire_type == MAV_PARAM_TYPE_INT32:
            return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
        return float(wire_value)
