"""``offboard config``: print the full TOML of the defaults, of a profile, or of a profile with
a --config over it: every key, loadable back by ``--config`` to an equal configuration.

``offboard config --completion bash`` prints a bash completion script made from the parser
(``source <(offboard config --completion bash)``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from offboard.cli.args import add_profile_argument, config_from_args
from offboard.config import Config, to_toml


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--defaults",
        action="store_true",
        help="the full TOML of the defaults (with --profile: of that profile); what "
        "offboard config prints when no other action is asked",
    )
    add_profile_argument(p)
    p.add_argument("--config", metavar="FILE.toml", help="a configuration over the profile")
    p.add_argument("--out", metavar="FILE.toml", help="write the TOML here instead of stdout")
    p.add_argument(
        "--completion",
        choices=("bash",),
        help="print a shell completion script for offboard instead",
    )


def run(args: argparse.Namespace) -> int:
    if args.completion:
        from offboard.cli import build_parser
        from offboard.cli.completion import bash_script

        sys.stdout.write(bash_script(build_parser()))
        return 0
    cfg = config_from_args(args) if (args.profile or args.config) else Config()
    source = args.profile or "defaults"
    if args.config:
        source += f" + {args.config}"
    text = f"# offboard configuration: {source} (every key; load it with --config)\n" + to_toml(cfg)
    if args.out:
        try:
            Path(args.out).write_text(text, encoding="utf-8")
        except OSError as exc:
            sys.stderr.write(f"offboard config: error: cannot write {args.out}: {exc}\n")
            return 1
        return 0
    sys.stdout.write(text)
    return 0
