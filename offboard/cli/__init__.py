"""The ``offboard`` command: fly | demo | simulate | replay | bench | compare | tune | identify |
config | runs.

Each subcommand lives in its own module of this package exposing ``add_arguments(parser)`` and
``run(args) -> int``; this module only dispatches. Usage errors are one line on stderr, exit 2;
so are a configuration or an input file that cannot be used, and a run whose estimated memory
exceeds ``--max-memory-gb`` (every command takes it; ``offboard.resources``). Anything else that
escapes a command is a bug: one line, exit 70 (``internal_error``; ``OFFBOARD_DEBUG=1`` prints
the traceback too).
"""

from __future__ import annotations

from offboard.platform_info import pin_blas_environment

pin_blas_environment()  # one BLAS thread, set before numpy loads (the controller pins it too)

import argparse  # noqa: E402
import contextlib  # noqa: E402
import importlib  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402

from offboard import __version__, resources  # noqa: E402
from offboard.cli.args import (  # noqa: E402
    OneLineParser,
    UsageError,
    parse_vec3,
    positive_float,
    positive_int,
)
from offboard.config import ConfigError  # noqa: E402
from offboard.entry import (  # noqa: E402
    EXIT_INTERNAL_ERROR,
    guarded,
    internal_error,
    memory_gb,
    one_line,
)
from offboard.flight import collector  # noqa: E402

__all__ = [
    "COMMANDS",
    "EXIT_INTERNAL_ERROR",
    "UsageError",
    "internal_error",
    "main",
    "parse_vec3",
    "positive_float",
    "positive_int",
]


COMMANDS: dict[str, str] = {
    "simulate": "fly the controller core headless against the model",
    "bench": "time one controller step for several particle counts",
    "fly": "take a vehicle into offboard control and fly it to a target",
    "demo": "fly the paper's scenario against the bundled stub vehicle",
    "replay": "run the controller over a recorded tlog (or only scan it)",
    "compare": "fly every controller on every scenario and seed; tabulate",
    "tune": "search a controller's parameters on tuning seeds; write a profile TOML",
    "identify": "fit hover thrust, rate time constants, drag, latency to a flight; a profile",
    "config": "print the full TOML of the defaults or of a profile (loadable by --config)",
    "runs": "list the last flights under runs/ (time, command, vehicle, outcome, folder)",
}


def build_parser(only: str | None = None) -> OneLineParser:
    """The whole command line's parser. only: the one subcommand whose module is imported and
    whose flags are known (the others are listed, with their help line, but take no flags):
    ``parse`` builds that for a command line that names its command, so ``offboard demo``
    does not import what simulate, replay, compare, tune and identify need."""
    parser = OneLineParser(
        prog="offboard",
        description="PF-MPC offboard control of quadcopters over MAVLink; "
        "offboard COMMAND --help tells each command's flags",
    )
    parser.add_argument("--version", action="version", version=f"offboard {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only is not None and name != only:
            continue
        module = importlib.import_module(f"offboard.cli.{name}")
        module.add_arguments(p)
        p.add_argument(
            resources.FLAG_MAX_MEMORY_GB,
            type=memory_gb,
            metavar="GB",
            help="refuse a run whose estimated memory exceeds GB (default: half this machine's "
            f"RAM, or ${resources.ENV_MAX_MEMORY_GB})",
        )
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The ``offboard`` command; argv None: this process's command line (sys.argv), and the
    process exits next (its objects are frozen for a quicker exit: flight.collector)."""
    code = guarded("offboard", _main, argv)
    if argv is None:
        collector.before_exit()
    return code


def subparser(parser: argparse.ArgumentParser, command: str) -> OneLineParser:
    """The parser of one subcommand."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            found = action.choices[command]
            assert isinstance(found, OneLineParser)
            return found
    raise KeyError(command)


def parse(argv: Sequence[str] | None = None) -> tuple[OneLineParser, argparse.Namespace]:
    """The parser and the parsed flags; a usage error (one line, exit 2) raises SystemExit,
    an unknown flag with the subcommand's closest ones."""
    words = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(only=named_command(words))
    args, extras = parser.parse_known_args(words)
    args.argv = words
    if extras:
        owner = subparser(parser, args.command) if args.command else parser
        owner.unknown_arguments(extras)
    return parser, args


def named_command(words: Sequence[str]) -> str | None:
    """The command a command line names when its first word is one (``offboard demo ...``),
    else None (no command, a top-level flag first, or a typo: the whole parser answers)."""
    return words[0] if words and words[0] in COMMANDS else None


def dispatch(args: argparse.Namespace) -> int:
    """Run the parsed command. With ``--json -`` the JSON alone goes to stdout: the command's
    human output goes to stderr meanwhile (``args.json_stream`` is the real stdout)."""
    if getattr(args, "json", None) == "-":
        args.json_stream = sys.stdout
        with contextlib.redirect_stdout(sys.stderr):
            return int(args._run(args))
    return int(args._run(args))


def _main(argv: Sequence[str] | None) -> int:
    parser, args = parse(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    saved = os.environ.get(resources.ENV_MAX_MEMORY_GB)
    if getattr(args, "max_memory_gb", None) is not None:
        resources.set_memory_limit_gb(args.max_memory_gb)  # also for the workers it starts
    try:
        return dispatch(args)
    except (UsageError, ConfigError, resources.InputFileError) as exc:
        sys.stderr.write(f"offboard {args.command}: error: {one_line(exc)}\n")
        return 2
    finally:
        if saved is None:
            os.environ.pop(resources.ENV_MAX_MEMORY_GB, None)
        else:
            os.environ[resources.ENV_MAX_MEMORY_GB] = saved


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
