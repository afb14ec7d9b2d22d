"""argparse types shared by the command lines (the robot process's too, so it lives in agent/)."""

from __future__ import annotations

import argparse
import math


def positive_seconds(text: str) -> float:
    """A finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be > 0 seconds (got {text})")
    return value


def _integer(text: str, least: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < least:
        raise argparse.ArgumentTypeError(f"must be >= {least} (got {text})")
    return value


def non_negative_int(text: str) -> int:
    """An integer >= 0 (a random seed: numpy takes no negative ones)."""
    return _integer(text, 0)


def positive_int(text: str) -> int:
    """An integer >= 1 (how many seeds, workers)."""
    return _integer(text, 1)
