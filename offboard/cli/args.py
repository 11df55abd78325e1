"""Argument types and the one-line parser shared by the ``offboard`` commands (and ``sitl-stub``).

Usage errors are one line on stderr and exit 2: argparse's own through ``OneLineParser``, later
ones by raising ``UsageError`` from a command's ``run``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from typing import Any, NoReturn

from offboard.config import Config, ConfigError, load_config, with_overrides

Vec3 = tuple[float, float, float]


class UsageError(Exception):
    """A bad flag or value; reported as one line, exit 2."""


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error instead of the usage block."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


def parse_vec3(text: str) -> Vec3:
    """'N,E,D' -> three finite floats (argparse type)."""
    parts = text.replace(" ", "").split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected three numbers N,E,D, got {text!r}") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected three finite numbers N,E,D, got {text!r}")
    return values[0], values[1], values[2]


def integer(text: str) -> int:
    """Any integer (argparse type)."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def number(
    kind: str, low: float | None = None, high: float | None = None, low_open: bool = False
) -> Callable[[str], float]:
    """An argparse type for a finite float within [low, high] ((low, high] when low_open);
    ``kind`` words the error, e.g. "a probability in [0, 1]"."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind}, got {text!r}") from None
        bad = not math.isfinite(value)
        bad |= low is not None and (value <= low if low_open else value < low)
        bad |= high is not None and value > high
        if bad:
            raise argparse.ArgumentTypeError(f"expected {kind}, got {text!r}")
        return value

    return parse


positive_float = number("a positive number", 0.0, low_open=True)
non_negative_float = number("a non-negative number", 0.0)
probability = number("a probability in [0, 1]", 0.0, 1.0)


def config_from_args(args: argparse.Namespace) -> Config:
    """The Config of --config plus --particles / --horizon / --controller overrides."""
    try:
        cfg = load_config(args.config) if args.config else Config()
        overrides: dict[str, Any] = {}
        if getattr(args, "particles", None) is not None:
            overrides["filter.particles"] = args.particles
        if getattr(args, "horizon", None) is not None:
            overrides["planner.horizon"] = args.horizon
        if getattr(args, "controller", None) is not None:
            overrides["controller"] = args.controller
        return with_overrides(cfg, **overrides) if overrides else cfg
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
