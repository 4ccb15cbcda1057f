"""What the four command-line tools share: bad usage as one line and exit 2, the flag
validators, and JSON without NaN.

`flypend-gcs`, `flypend-eval`, `flypend-sim` and `flypend-mocap` print every usage error
as `PROG: error: MESSAGE` on one line of stderr and exit 2, never a traceback; an error
argparse finds also names the (sub)command whose `--help` explains the flag.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn, TextIO, TypeVar

import numpy as np

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
DEBUG_ENV = "FLYPEND_DEBUG"

T = TypeVar("T")


class UsageError(Exception):
    """Bad flags, values, configuration or environment: one line for the user, exit 2.

    `help_prog`: the (sub)command whose `--help` explains it (errors argparse finds).
    """

    def __init__(self, message: str, *, help_prog: str | None = None) -> None:
        super().__init__(message)
        self.help_prog = help_prog


class CliParser(argparse.ArgumentParser):
    """An argparse parser whose errors are a `UsageError` instead of usage text + exit."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message, help_prog=self.prog)


def usage_line(prog: str, error: BaseException | str) -> str:
    """`PROG: error: MESSAGE`, the message's first line, with the --help hint if known."""
    text = f"{prog}: error: {error}".splitlines()[0]
    help_prog = getattr(error, "help_prog", None)
    return f"{text} (see {help_prog} --help)" if help_prog else text


def report_usage(prog: str, error: BaseException | str, stream: TextIO | None = None) -> int:
    """Print `usage_line` on stderr (or `stream`); the exit status of bad usage."""
    print(usage_line(prog, error), file=stream if stream is not None else sys.stderr)
    return EXIT_USAGE


def parse_or_exit(
    parser: argparse.ArgumentParser, prog: str, argv: Sequence[str] | None
) -> argparse.Namespace:
    """`parser.parse_args(argv)`; on bad usage one line and SystemExit(2), as argparse does."""
    try:
        return parser.parse_args(argv)
    except UsageError as exc:
        raise SystemExit(report_usage(prog, exc)) from None


def report_internal_error(prog: str, exc: BaseException) -> int:
    """A bug: one line and exit 1, or the traceback when FLYPEND_DEBUG is set."""
    if os.environ.get(DEBUG_ENV):
        raise exc
    line = f"{prog}: internal error: {type(exc).__name__}: {exc}".splitlines()[0]
    print(f"{line} ({DEBUG_ENV}=1 shows the traceback)", file=sys.stderr)
    return 1


# --- validators: argparse `type=` callables, raising ArgumentTypeError ----------------------


def number(
    low: float = -math.inf, high: float = math.inf, *, above_low: bool = False
) -> Callable[[str], float]:
    """A finite float in [low, high] (or (low, high] with `above_low`)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        ok = math.isfinite(value) and value <= high
        ok = ok and (value > low if above_low else value >= low)
        if not ok:
            raise argparse.ArgumentTypeError(
                f"expected a finite number {_range_text(low, high, above_low)}, got {text!r}"
            )
        return value

    return parse


def integer(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """A whole number in [low, high] (None: unbounded)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if (low is not None and value < low) or (high is not None and value > high):
            lo = -math.inf if low is None else low
            hi = math.inf if high is None else high
            raise argparse.ArgumentTypeError(
                f"expected an integer {_range_text(lo, hi, False)}, got {text!r}"
            )
        return value

    return parse


def _range_text(low: float, high: float, above_low: bool) -> str:
    parts = []
    if low > -math.inf:
        parts.append(f"{'>' if above_low else '>='} {low:g}")
    if high < math.inf:
        parts.append(f"<= {high:g}")
    return " and ".join(parts)


non_negative = number(0.0)
positive = number(0.0, above_low=True)
fraction = number(0.0, 1.0)
count = integer(1)
# Seeds feed numpy's generators, which take any non-negative 64-bit value.
seed = integer(0, 2**63 - 1)


def checked_by(check: Callable[[str], Any]) -> Callable[[str], str]:
    """The text itself, once `check(text)` (a parser raising ValueError) accepts it."""

    def parse(text: str) -> str:
        try:
            check(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return text

    return parse


def parsed_by(parse_value: Callable[[str], T]) -> Callable[[str], T]:
    """What `parse_value(text)` returns; its ValueError becomes argparse's error."""

    def parse(text: str) -> T:
        try:
            return parse_value(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse


def key_value(text: str) -> tuple[str, str]:
    """`KEY=VALUE` -> (KEY, VALUE)."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE")
    return key, value


# --- JSON ----------------------------------------------------------------------------------


def clean_json(value: Any) -> Any:
    """`value` with every non-finite float (NaN, ±inf) as None and numpy scalars as Python
    numbers, through dicts and lists, so the document is strict JSON."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: clean_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean_json(v) for v in value]
    return value
