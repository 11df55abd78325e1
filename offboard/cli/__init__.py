"""The ``offboard`` command: fly | demo | simulate | replay | bench | compare | tune | identify |
config | runs.

Each subcommand lives in its own module of this package exposing ``add_arguments(parser)`` and
``run(args) -> int``; this module only dispatches. Usage errors are one line on stderr, exit 2.
"""

from __future__ import annotations

from offboard.platform_info import pin_blas_environment

pin_blas_environment()  # one BLAS thread, set before numpy loads (the controller pins it too)

import argparse  # noqa: E402
import contextlib  # noqa: E402
import importlib  # noqa: E402
import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402

from offboard import __version__  # noqa: E402
from offboard.cli.args import (  # noqa: E402
    OneLineParser,
    UsageError,
    parse_vec3,
    positive_float,
    positive_int,
)

__all__ = ["COMMANDS", "UsageError", "main", "parse_vec3", "positive_float", "positive_int"]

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


def build_parser() -> OneLineParser:
    parser = OneLineParser(
        prog="offboard",
        description="PF-MPC offboard control of quadcopters over MAVLink; "
        "offboard COMMAND --help tells each command's flags",
    )
    parser.add_argument("--version", action="version", version=f"offboard {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        module = importlib.import_module(f"offboard.cli.{name}")
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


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
    parser = build_parser()
    args, extras = parser.parse_known_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    if extras:
        owner = subparser(parser, args.command) if args.command else parser
        owner.unknown_arguments(extras)
    return parser, args


def dispatch(args: argparse.Namespace) -> int:
    """Run the parsed command. With ``--json -`` the JSON alone goes to stdout: the command's
    human output goes to stderr meanwhile (``args.json_stream`` is the real stdout)."""
    if getattr(args, "json", None) == "-":
        args.json_stream = sys.stdout
        with contextlib.redirect_stdout(sys.stderr):
            return int(args._run(args))
    return int(args._run(args))


def main(argv: Sequence[str] | None = None) -> int:
    parser, args = parse(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return dispatch(args)
    except UsageError as exc:
        sys.stderr.write(f"offboard {args.command}: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
