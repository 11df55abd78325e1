"""Argument types and the one-line parser shared by the ``offboard`` commands (and ``sitl-stub``).

Usage errors are one line on stderr and exit 2: argparse's own through ``OneLineParser``, later
ones by raising ``UsageError`` from a command's ``run``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from offboard.config import (
    Config,
    ConfigError,
    config_from_dict,
    gives_hover_thrust,
    read_toml,
    with_overrides,
)
from offboard.profiles import profile_path, shipped_profiles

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


PROFILE_HELP = (
    "vehicle profile: a shipped name ({names}) or a FILE.toml of the --config schema; "
    "--config, when also given, is applied over it (its keys win)"
)


def add_profile_argument(p: argparse.ArgumentParser) -> None:
    """--profile NAME|FILE.toml, for every command that builds a Config."""
    p.add_argument(
        "--profile",
        metavar="NAME|FILE.toml",
        help=PROFILE_HELP.format(names=", ".join(shipped_profiles())),
    )


def resolve_profile(name_or_path: str) -> Path:
    """The TOML file of --profile; UsageError naming the shipped profiles otherwise."""
    path = profile_path(name_or_path)
    if path is None:
        raise UsageError(
            f"--profile {name_or_path}: neither a shipped profile "
            f"({', '.join(shipped_profiles())}) nor a file"
        )
    return path


def config_tables(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The TOML tables of --profile then --config (later ones win), as read."""
    tables: list[dict[str, Any]] = []
    profile = getattr(args, "profile", None)
    try:
        if profile:
            tables.append(read_toml(resolve_profile(profile)))
        if getattr(args, "config", None):
            tables.append(read_toml(args.config))
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    return tables


def thrust_scale_given(args: argparse.Namespace) -> bool:
    """Whether --profile or --config sets the model's thrust scale (hover_thrust or
    thrust_coeff_n_s2): if not, fly takes the autopilot's hover parameter as the prior."""
    return any(gives_hover_thrust(t) for t in config_tables(args))


def config_from_args(args: argparse.Namespace) -> Config:
    """The Config of --profile, then --config over it, plus --particles / --horizon /
    --controller overrides."""
    tables = config_tables(args)
    try:
        cfg = Config()
        for table in tables:
            cfg = config_from_dict(table, cfg)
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


def add_model_arguments(p: argparse.ArgumentParser, controller: bool = True) -> None:
    """--particles, --horizon, --config, --profile and (unless ``controller`` is False)
    --controller: what every command that builds a controller takes."""
    from offboard.config import CONTROLLERS

    p.add_argument("--particles", type=positive_int, metavar="M", help="particles M (default 20)")
    p.add_argument("--horizon", type=positive_int, metavar="N_P", help="horizon N_P (default 40)")
    p.add_argument("--config", metavar="FILE.toml", help="controller configuration file")
    add_profile_argument(p)
    if controller:
        p.add_argument(
            "--controller",
            choices=CONTROLLERS,
            help="paper (PF-MPC as written), improved (the default) or pid (cascaded baseline)",
        )
