"""What the ``offboard`` and ``sitl-stub`` entry points share: the last-resort guard (a bug is
one line and exit 70, ``OFFBOARD_DEBUG=1`` adds the traceback; Ctrl-C is exit 130) and the
``--max-memory-gb`` argument type. Small and import-light: the stub loads it before anything."""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Callable, Sequence

from offboard import resources

EXIT_INTERNAL_ERROR = 70  # EX_SOFTWARE: a bug, not an input
EXIT_INTERRUPTED = 130
DEBUG_ENV = "OFFBOARD_DEBUG"


def one_line(text: object) -> str:
    """str(text) as one printable line: every character that would end a line (``\\n``, but
    also the ``\\x1c``-``\\x1e``, ``\\x85`` and ``\\u2028`` that str.splitlines breaks at) or
    control a terminal is written as its Python escape (a key named in an error can be anything)."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


def internal_error(prog: str, exc: BaseException) -> int:
    """The last resort of an entry point: one line naming the exception (its traceback too
    when OFFBOARD_DEBUG is set to anything but 0), exit 70."""
    if os.environ.get(DEBUG_ENV, "0") not in ("", "0"):
        traceback.print_exception(exc, file=sys.stderr)
    msg = one_line(" ".join(str(exc).split()))[:300]
    sys.stderr.write(
        f"{prog}: internal error: {type(exc).__name__}: {msg} "
        f"(please report; run with {DEBUG_ENV}=1 for the traceback)\n"
    )
    return EXIT_INTERNAL_ERROR


def guarded(
    prog: str, body: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None
) -> int:
    """``body(argv)``, with Ctrl-C as exit 130 and any escaping exception as ``internal_error``."""
    try:
        return body(argv)
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return EXIT_INTERRUPTED
    except (SystemExit, GeneratorExit):
        raise
    except Exception as exc:  # the documented last resort
        return internal_error(prog, exc)


def memory_gb(text: str) -> float:
    """argparse type of --max-memory-gb."""
    try:
        return resources.parse_memory_gb(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
