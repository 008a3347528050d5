"""Types for command-line options that argparse alone would take as any number.

Each one turns the option's text into a value or raises ArgumentTypeError with the reason,
which argparse prints after the option's name ("argument --port: must be 0 to 65535, got
70000") before exiting with status 2: a bad value stops the command before it starts work,
opens a port or moves a robot.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Callable


def integer_at_least(minimum: int) -> Callable[[str], int]:
    """An integer option that must be at least `minimum`."""

    def parse(text: str) -> int:
        value = _number(text, int, "an integer")
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    return parse


seed = integer_at_least(0)
"""A random seed: numpy's generators take non-negative integers only."""

count = integer_at_least(1)
"""How many of something: episodes, workers, pursuers."""


def team_sizes(text: str) -> tuple[int, ...]:
    """Team sizes separated by commas (3,4,5,6), each at least 1."""
    try:
        sizes = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"team sizes must be integers separated by commas, got {text!r}") from None
    if min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"team sizes must be at least 1, got {text!r}")
    return sizes


def non_negative(text: str) -> float:
    """A finite float >= 0 (a gain, a length in metres)."""
    value = _number(text, float, "a number")
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def positive(text: str) -> float:
    """A finite float > 0 (a duration in seconds, a size in millimetres)."""
    value = _number(text, float, "a number")
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number above 0, got {text}")
    return value


def port(text: str) -> int:
    """A TCP port to serve on (0: any free one)."""
    value = _number(text, int, "an integer")
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be 0 to 65535, got {value}")
    return value


def output_folder(text: str) -> str:
    """A folder to write files into: one that exists, or a path where one can be made."""
    if os.path.exists(text) and not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text} exists and is not a folder")
    return text


def existing_folder(text: str) -> str:
    """A folder that exists."""
    if not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text} is not a folder")
    return text


def output_file(text: str) -> str:
    """A file to write when the work is done: checked first, so a typo does not cost the run.
    Its missing parent folders are made when it is written."""
    path = os.path.abspath(text)
    if os.path.isdir(path):
        raise argparse.ArgumentTypeError(f"{text} is a folder, not a file")
    parent = os.path.dirname(path)
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise argparse.ArgumentTypeError(f"cannot write {text}: {parent} is a file, not a folder")
    return text


def _number(text: str, kind: type, what: str):
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None


SHARED = {
    "--arena": dict(default="training", help="a shipped arena's name or an arena JSON file"),
    "--pursuers": dict(type=count, default=None, help="team size (default: the arena's)"),
    "--seed": dict(type=seed, default=0, help="seed of the first episode (episode k plays a seed drawn from it)"),
    "--episodes": dict(type=count, default=1000, help="episodes to play"),
    "--json": dict(type=output_file, default=None, help="also write the numbers to this JSON file"),
    "--quiet": dict(action="store_true", help="no progress bar"),
}
"""The options every command and script that plays episodes shares, declared once: each with one
type that refuses a bad value, one help text and one default."""


def add_shared(parser: argparse.ArgumentParser, *options: str, **defaults) -> None:
    """Declare the SHARED options named; defaults={"seed": 1000, ...} where a command's own
    default must differ (say so in its help), help_arena="..." to add to an option's help."""
    for option in options:
        spec = dict(SHARED[option])
        name = option.lstrip("-")
        if name in defaults:
            spec["default"] = defaults[name]
            spec["help"] = re.sub(r" \(default[^)]*\)$", "", spec["help"])
            if defaults[name] is not None:
                spec["help"] += f" (default {defaults[name]})"
        if f"help_{name}" in defaults:
            spec["help"] += f"; {defaults[f'help_{name}']}"
        parser.add_argument(option, **spec)
