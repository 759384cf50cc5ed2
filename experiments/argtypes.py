"""argparse ``type`` callables of the command line (``sb3-hcmix`` and its ``tune``): the one integer
and number parsers.

Each raises ``argparse.ArgumentTypeError`` with the value and what is allowed, so argparse prints one line naming the
option.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def integer(text: str) -> int:
    """An argparse ``type`` parsing any integer."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None


def real(text: str) -> float:
    """An argparse ``type`` parsing any number (the option's consumer validates its range)."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse ``type`` parsing an integer >= ``minimum``."""

    def parse(text: str) -> int:
        value = integer(text)
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {value}")
        return value

    parse.__name__ = f"int>={minimum}"
    return parse


positive_int = int_at_least(1)
non_negative_int = int_at_least(0)


def positive_float(text: str) -> float:
    """An argparse ``type`` parsing a finite number > 0 (``nan`` or ``inf`` are refused: a limit of ``inf`` or
    ``nan`` seconds would never expire)."""
    value = real(text)
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value
