"""A bash completion script for ``offboard``, made from the argparse parser itself (no extra
dependency): subcommand names, then each subcommand's long flags and the choices of a flag
that has them."""

from __future__ import annotations

import argparse
import shlex


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def bash_script(parser: argparse.ArgumentParser) -> str:
    """The script: ``source <(offboard config --completion bash)``."""
    subs = _subparsers(parser)
    cases = []
    for name, sub in subs.items():
        flags = sorted(o for o in sub._option_string_actions if o.startswith("--"))
        choice_cases = []
        for action in sub._actions:
            if action.choices and action.option_strings:
                words = " ".join(shlex.quote(str(c)) for c in action.choices)
                opts = "|".join(o for o in action.option_strings if o.startswith("--"))
                if opts:
                    choice_cases.append(f'                {opts}) words="{words}" ;;')
        choice_block = "\n".join(choice_cases)
        cases.append(
            f"        {name})\n"
            f'            words="{" ".join(flags)}"\n'
            f'            case "$prev" in\n{choice_block}\n'
            f"            esac ;;"
            if choice_cases
            else f'        {name}) words="{" ".join(flags)}" ;;'
        )
    body = "\n".join(cases)
    return f"""# bash completion for offboard: source <(offboard config --completion bash)
_offboard() {{
    local cur prev words cmd
    cur="${{COMP_WORDS[COMP_CWORD]}}"
    prev="${{COMP_WORDS[COMP_CWORD-1]}}"
    if [ "$COMP_CWORD" -eq 1 ]; then
        COMPREPLY=($(compgen -W "{" ".join(subs)} --help --version" -- "$cur"))
        return
    fi
    cmd="${{COMP_WORDS[1]}}"
    words=""
    case "$cmd" in
{body}
    esac
    if [ -n "$words" ]; then
        COMPREPLY=($(compgen -W "$words" -- "$cur"))
    else
        COMPREPLY=($(compgen -f -- "$cur"))
    fi
}}
complete -o default -F _offboard offboard
"""
