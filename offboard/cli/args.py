"""Argument types and the one-line parser shared by the ``offboard`` commands (and ``sitl-stub``).

Usage errors are one line on stderr and exit 2: argparse's own through ``OneLineParser``, later
ones by raising ``UsageError`` from a command's ``run``.
"""

from __future__ import annotations

import argparse
import math
import sys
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


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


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
