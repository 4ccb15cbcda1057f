"""The `flypend-sim --config FILE` table: the flags' own names as TOML keys, flags winning.

mavlink = ["udpout:127.0.0.1:14540"]
start = "ground"
latency = 60
knock = ["2:0.01:y"]
"""

from __future__ import annotations

import argparse
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gcs.core.cli_toolkit import UsageError

CONFIG_KEYS = (
    "mavlink",
    "mocap_out",
    "start",
    "autopilot",
    "latency",
    "noise_mm",
    "seed",
    "knock",
    "signing_key",
    "speed",
    "max_catchup_ms",
    "station_sysid",
    "hil",
    "frame",
    "hil_timeout_s",
)


def read_options_file(path: str) -> dict[str, Any]:
    try:
        with Path(path).open("rb") as f:
            table = tomllib.load(f)
    except OSError as exc:
        raise UsageError(f"cannot read config {path!r}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"config {path!r} is not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise UsageError(
            f"config {path!r} is not a TOML text file (not UTF-8 at byte {exc.start})"
        ) from None
    for key in table:
        if key not in CONFIG_KEYS:
            raise UsageError(
                f"config {path!r}: unknown key {key!r} (known: {', '.join(CONFIG_KEYS)})"
            )
    return table


def as_list(value: Any, key: str) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return list(value)
    raise UsageError(f"config key {key!r} must be a string or a list of strings")


def typed(value: Any, key: str, kind: type) -> Any:
    if kind is float and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if kind is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if kind is str and isinstance(value, str):
        return value
    raise UsageError(f"config key {key!r} must be a {kind.__name__}, got {value!r}")


def picker(args: argparse.Namespace, cfg: dict[str, Any]) -> Callable[[str, type, Any], Any]:
    """`pick(name, kind, default)`: the flag, else the config key (typed), else the default."""

    def pick(name: str, kind: type, default: Any) -> Any:
        flag = getattr(args, name)
        if flag is not None:
            return flag
        if name in cfg:
            return typed(cfg[name], name, kind)
        return default

    return pick
