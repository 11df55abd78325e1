"""Argument types and the one-line parser shared by the ``offboard`` commands (and ``sitl-stub``).

Usage errors are one line on stderr and exit 2: argparse's own through ``OneLineParser``, later
ones by raising ``UsageError`` from a command's ``run``.
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import re
import sys
from collections.abc import Callable, Sequence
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
from offboard.entry import one_line
from offboard.profiles import profile_path, shipped_profiles

Vec3 = tuple[float, float, float]


class UsageError(Exception):
    """A bad flag or value; reported as one line, exit 2."""


# A value that argparse would take for a flag: "-10,5,-3", "-1e1,0,-3", "-.5", "-inf".
_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)
# RST markup in docstrings and help strings: ``literal``, :role:`text`, `link`_.
_RST = (
    (re.compile(r"``([^`]+)``"), r"\1"),
    (re.compile(r":[a-z]+:`([^`]+)`"), r"\1"),
    (re.compile(r"`([^`]+)`_{0,2}"), r"\1"),
)


def plain_text(text: str) -> str:
    """``text`` without RST markup (for --help, which a terminal shows as it is)."""
    for pattern, repl in _RST:
        text = pattern.sub(repl, text)
    return text


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error instead of the usage block, negative numbers as the
    values of flags (``--target -10,5,-3``), help without RST markup, and a close-match
    suggestion for a mistyped flag."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")
        raise SystemExit(2)

    def _get_values(self, action: argparse.Action, arg_strings: list[str]) -> Any:
        # argparse drops a "--" given as a flag's value (--target=--) and passes no value on:
        # it is the value, and the flag's type judges it.
        if action.nargs is None and action.option_strings and arg_strings == ["--"]:
            value = self._get_value(action, "--")
            self._check_value(action, value)
            return value
        return super()._get_values(action, arg_strings)

    def format_help(self) -> str:
        return plain_text(super().format_help())

    def format_usage(self) -> str:
        return plain_text(super().format_usage())

    def parse_known_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        tokens = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(self.join_negative_values(tokens), namespace)

    def join_negative_values(self, tokens: list[str]) -> list[str]:
        """``--flag -10,5,-3`` -> ``--flag=-10,5,-3`` for a flag of this parser that takes one
        value (argparse alone reads "-10,5,-3" as a flag and says "expected one argument").
        Stops at the subcommand name: a subparser joins its own."""
        out: list[str] = []
        i = 0
        while i < len(tokens):
            tok = tokens[i]
            if tok == "--" or self._is_subcommand(tok):
                out.extend(tokens[i:])
                break
            action = self._flag_action(tok)
            nxt = tokens[i + 1] if i + 1 < len(tokens) else None
            if (
                action is not None
                and action.nargs is None
                and nxt is not None
                and _NEGATIVE_VALUE.match(nxt)
            ):
                out.append(f"{tok}={nxt}")
                i += 2
                continue
            out.append(tok)
            i += 1
        return out

    def _is_subcommand(self, tok: str) -> bool:
        return any(
            isinstance(a, argparse._SubParsersAction) and tok in a.choices for a in self._actions
        )

    def _flag_action(self, tok: str) -> argparse.Action | None:
        """The action of a long flag as typed (exact, or a unique prefix), else None."""
        if not tok.startswith("--") or "=" in tok:
            return None
        actions = self._option_string_actions
        if tok in actions:
            return actions[tok]
        matches = {actions[o] for o in actions if o.startswith(tok)}
        return matches.pop() if len(matches) == 1 else None

    def long_flags(self) -> list[str]:
        """Every long flag of this parser (for suggestions and completion)."""
        return sorted(o for o in self._option_string_actions if o.startswith("--"))

    def unknown_arguments(self, extras: Sequence[str]) -> NoReturn:
        """One line for arguments this parser does not know: the first unknown flag with the
        closest known ones, or the stray values; exit 2."""
        flags = [e.split("=", 1)[0] for e in extras if e.startswith("-") and len(e) > 1]
        if flags:
            bad = flags[0]
            close = difflib.get_close_matches(bad, self.long_flags(), n=3, cutoff=0.75)
            hint = f" (did you mean {' or '.join(close)}?)" if close else ""
            text = f"unknown flag {bad}{hint}"
        else:
            text = f"unexpected argument{'s' if len(extras) > 1 else ''} {' '.join(extras)}"
        sys.stderr.write(f"{self.prog}: {text}; see {self.prog} --help\n")
        raise SystemExit(2)


JSON_HELP = "write the summary as JSON to PATH, or to stdout with - (human output then on stderr)"


def json_to_stdout(args: argparse.Namespace) -> bool:
    """Whether --json - sends the JSON to stdout."""
    return getattr(args, "json", None) == "-"


def write_json_output(args: argparse.Namespace, data: Any) -> None:
    """``data`` as indented JSON to --json PATH, or to stdout for ``--json -`` (the stream
    ``offboard.cli.dispatch`` kept while the human output goes to stderr). OSError passes."""
    text = json.dumps(data, indent=2) + "\n"
    if json_to_stdout(args):
        stream = getattr(args, "json_stream", None) or sys.stdout
        stream.write(text)
        stream.flush()
    else:
        Path(args.json).write_text(text, encoding="utf-8")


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


def seed(text: str) -> int:
    """A seed: a non-negative integer of any size (argparse type; numpy's SeedSequence
    refuses negative ones)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return value


MAX_COUNT = 100_000_000  # particles, horizon steps: past this no array of them is allocated


def count(text: str) -> int:
    """A positive integer of at most MAX_COUNT (argparse type of --particles, --horizon): a
    number too large for any array is a usage error here, not a failed allocation later."""
    value = positive_int(text)
    if value > MAX_COUNT:
        raise argparse.ArgumentTypeError(f"expected at most {MAX_COUNT:_}, got {text!r}")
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

    p.add_argument("--particles", type=count, metavar="M", help="particles M (default 20)")
    p.add_argument("--horizon", type=count, metavar="N_P", help="horizon N_P (default 40)")
    p.add_argument("--config", metavar="FILE.toml", help="controller configuration file")
    add_profile_argument(p)
    if controller:
        p.add_argument(
            "--controller",
            choices=CONTROLLERS,
            help="paper (PF-MPC as written), improved (the default) or pid (cascaded baseline)",
        )
