"""argparse types shared by the command lines (the robot process's too, so it lives in agent/)."""

from __future__ import annotations

import argparse
import math
import re


def _finite(text: str, unit: str, ok, must: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number{unit}: {text!r}") from None
    if not (ok(value) and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be {must} (got {text})")
    return value


def positive_seconds(text: str) -> float:
    """A finite number of seconds > 0."""
    return _finite(text, " of seconds", lambda v: v > 0, "> 0 seconds")


def positive_metres(text: str) -> float:
    """A finite distance > 0 (a sensing radius: inf was taken, and its summary's JSON said Infinity)."""
    return _finite(text, " of metres", lambda v: v > 0, "a finite number of metres > 0")


def non_negative_number(text: str) -> float:
    """A finite number >= 0 (a tolerance)."""
    return _finite(text, "", lambda v: v >= 0, "a finite number >= 0")


def integer_in(text: str, least: int, most: int | None = None, why: str = "") -> int:
    """An integer least..most (no most: >= least); why, if given, says where most comes from."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < least or (most is not None and value > most):
        must = f">= {least}" if most is None else f"{least}..{most}" + (f", {why}" if why else "")
        raise argparse.ArgumentTypeError(f"must be {must} (got {text})")
    return value


def non_negative_int(text: str) -> int:
    """An integer >= 0 (a random seed: numpy takes no negative ones)."""
    return integer_in(text, 0)


def positive_int(text: str) -> int:
    """An integer >= 1 (how many seeds, workers)."""
    return integer_in(text, 1)


_RUN_ID = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}")


def run_id_arg(text: str) -> str:
    """A run's name: one chunk of its Zenoh keys (vform/RUN_ID/...) and the name of its folder. Unchecked, '../x'
    made a folder outside runs/, 'a/b' one inside another, and 'a*b' or 'a#b' a Zenoh error in the world or robots."""
    if not _RUN_ID.fullmatch(text):
        raise argparse.ArgumentTypeError(f"{text!r}: a run id is up to 100 letters, digits, '_', '.' and '-', not "
                                         "starting with '.' or '-'")
    return text


def output_file(text: str) -> str:
    """A file the command will write: checked before the run, so that a mistyped folder is an error at once rather
    than a traceback after a long run (a --plot's was: the run's summary was lost with it)."""
    import os
    import tempfile

    folder = os.path.dirname(os.path.abspath(text))
    if not text:
        raise argparse.ArgumentTypeError("an empty file name")
    if os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text!r} is a folder, not a file")
    if not os.path.isdir(folder):
        raise argparse.ArgumentTypeError(f"cannot write {text}: no folder {folder}")
    if os.path.exists(text):
        if not os.access(text, os.W_OK):
            raise argparse.ArgumentTypeError(f"cannot write {text}: permission denied")
        return text
    # a file made beside it and removed: os.access says yes to root for a folder no one can write in (/proc). Not
    # the file itself: the launcher and tests take a status or summary file's being there for the world's doing
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".vform-write-check-")
        os.close(fd)
        os.remove(probe)
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot write {text}: {exc.strerror.lower()}") from None
    return text
