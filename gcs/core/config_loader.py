"""Strict TOML -> dataclass loading: every key known, every value typed, errors that name the key.

A config file is a tree of TOML tables mirroring a tree of dataclasses. Unknown keys, wrong
types and values that a dataclass's own validation rejects raise `ConfigError` with the dotted
key (`control.middle.omega_c`), which the CLIs print as one line and exit 2.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration problem, worded for the user; names the offending key or file."""


def read_toml(path: str | Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"cannot read config {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config {path} is not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:  # a binary file: tomllib reads UTF-8 text only
        raise ConfigError(
            f"config {path} is not a TOML text file (not UTF-8 at byte {exc.start})"
        ) from None


def build(cls: type[T], table: dict[str, Any] | None, where: str = "", base: T | None = None) -> T:
    """Construct dataclass `cls` from a TOML table, starting from `base` (or the defaults).

    Nested dataclass fields take nested tables; tuples take arrays of the right length.
    """
    table = table or {}
    if not isinstance(table, dict):
        raise ConfigError(f"{where or 'config'}: expected a table, got {type(table).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    current = base if base is not None else cls()
    values: dict[str, Any] = {}
    for key, raw in table.items():
        dotted = f"{where}.{key}" if where else key
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"unknown config key {dotted!r} (known here: {known})")
        values[key] = _coerce(hints[key], raw, dotted, getattr(current, key))
    try:
        return dataclasses.replace(current, **values)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where or 'config'}: {exc}") from None


def _coerce(hint: Any, raw: Any, dotted: str, current: Any) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return build(hint, raw, dotted, base=current)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        if raw is None:
            return None
        return _coerce(options[0], raw, dotted, current)
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if raw not in allowed:
            raise ConfigError(f"{dotted}: {raw!r} is not one of {', '.join(map(repr, allowed))}")
        return raw
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(raw, list):
            raise ConfigError(f"{dotted}: expected an array, got {raw!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, dotted, None) for v in raw)
        if len(raw) != len(args):
            raise ConfigError(f"{dotted}: expected {len(args)} values, got {len(raw)}")
        return tuple(_coerce(a, v, dotted, None) for a, v in zip(args, raw, strict=True))
    if hint is float:
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ConfigError(f"{dotted}: expected a number, got {raw!r}")
        if not math.isfinite(raw):
            raise ConfigError(f"{dotted}: must be finite, got {raw!r}")
        return float(raw)
    if hint is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ConfigError(f"{dotted}: expected an integer, got {raw!r}")
        return raw
    if hint is bool:
        if not isinstance(raw, bool):
            raise ConfigError(f"{dotted}: expected true or false, got {raw!r}")
        return raw
    if hint is str:
        if not isinstance(raw, str):
            raise ConfigError(f"{dotted}: expected a string, got {raw!r}")
        return raw
    return raw
