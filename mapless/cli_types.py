"""argparse value types shared by every `mapless` subcommand.

Each type refuses a bad value while the command line is parsed, before anything starts, and
argparse names the flag: ``mapless controller: error: argument --sensor-timeout: must be a
number > 0, got '0'``. :class:`OneLineParser` keeps that to the one line (argparse would print
the whole usage first).
"""
from __future__ import annotations

import argparse
import math
import re
from typing import Callable

MAVLINK_ID_MAX = 255  # system and component ids are uint8; 0 addresses all (broadcast)
SEED_MAX = 2**31 - 1  # fits the FMU's seed (an FMI Integer, int32) as well as numpy and torch
CURRENT_MAX_M_S = 2.0  # a current faster than the vehicle's top speed leaves nothing to plan


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line naming the flag, with a pointer to --help;
    subparsers made by add_subparsers() are of the same class."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return v


def finite_float(text: str) -> float:
    """Any finite number (no nan, no inf)."""
    return _float(text)


def positive_float(text: str) -> float:
    """A finite number > 0: durations, timeouts, rates, learning rates."""
    v = _float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}")
    return v


def nonnegative_float(text: str) -> float:
    """A finite number >= 0: noise levels, shares."""
    v = _float(text)
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}")
    return v


def float_in(low: float, high: float, *, low_open: bool = False, unit: str = "") -> Callable[[str], float]:
    """A type for a finite number in [low, high] (or (low, high] with low_open)."""
    shown = f"{'(' if low_open else '['}{low:g}, {high:g}]{' ' + unit if unit else ''}"

    def parse(text: str) -> float:
        v = _float(text)
        if not ((v > low) if low_open else (v >= low)) or not v <= high:
            raise argparse.ArgumentTypeError(f"must be in {shown}, got {text!r}")
        return v

    parse.__name__ = f"number in {shown}"
    return parse


def _int(text: str) -> int:
    """A whole number, also written as 2e6 or 100.0."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v.is_integer()):
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}")
    return int(v)


def int_in(low: int, high: int | None = None, what: str = "a whole number") -> Callable[[str], int]:
    """A type for a whole number in [low, high] (no upper bound when high is None)."""
    shown = f">= {low}" if high is None else f"in {low}..{high}"

    def parse(text: str) -> int:
        v = _int(text)
        if v < low or (high is not None and v > high):
            raise argparse.ArgumentTypeError(f"must be {what} {shown}, got {text!r}")
        return v

    parse.__name__ = f"{what} {shown}"
    return parse


positive_int = int_in(1)
nonnegative_int = int_in(0)
seed = int_in(0, SEED_MAX, what="a seed")
mavlink_id = int_in(1, MAVLINK_ID_MAX, what="a MAVLink id")  # 0 would be the broadcast address


def current_pair(text: str) -> tuple[float, float]:
    """'NORTH,EAST' in m/s, e.g. -0.25,0 -> (north, east); finite, at most CURRENT_MAX_M_S."""
    parts = [t.strip() for t in str(text).split(",")]
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected NORTH,EAST in m/s (e.g. -0.25,0), got {text!r}")
    try:
        n, e = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two numbers NORTH,EAST in m/s (e.g. -0.25,0), got {text!r}") from None
    if not (math.isfinite(n) and math.isfinite(e)):
        raise argparse.ArgumentTypeError(f"both components must be finite numbers, got {text!r}")
    if math.hypot(n, e) > CURRENT_MAX_M_S:
        raise argparse.ArgumentTypeError(f"{math.hypot(n, e):.3g} m/s is faster than the vehicle "
                                         f"(at most {CURRENT_MAX_M_S:g} m/s), got {text!r}")
    return n, e


# argparse reads "-0.25,0" as an option unless the parser counts it as a negative number
_NEGATIVE_NUMBERS = re.compile(r"^-\d*\.?\d+(?:[eE][-+]?\d+)?(?:,\s*-?\d*\.?\d+(?:[eE][-+]?\d+)?)*$")


def accept_negative_pairs(parser: argparse.ArgumentParser) -> None:
    """Let `--current -0.25,0` read as a value (the parser must have no option that looks like
    a negative number)."""
    parser._negative_number_matcher = _NEGATIVE_NUMBERS
