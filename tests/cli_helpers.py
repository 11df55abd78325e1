"""The two command lines run in the test's own process, their output captured by pytest's
``capsys``: a usage or contract test then costs milliseconds, not a new interpreter with its
imports (about 1 s of CPU each, several seconds of wall on a loaded machine).

Tests that need a fresh process (what gets imported, the environment at start, signals) keep
their subprocess.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import pytest


@dataclass(frozen=True)
class CliResult:
    """What a subprocess.CompletedProcess would hold: exit code, stdout, stderr."""

    returncode: int
    stdout: str
    stderr: str


def _run(main: Callable[[Sequence[str]], int], capsys: pytest.CaptureFixture[str],
         argv: Sequence[str]) -> CliResult:  # fmt: skip
    capsys.readouterr()  # start from empty buffers
    try:
        code: object = main(list(argv))
    except SystemExit as exc:  # argparse's usage errors and --help
        code = exc.code
    out = capsys.readouterr()
    err = out.err
    if isinstance(code, str):  # sys.exit("message"): Python prints it, the status is 1
        err, code = err + code + "\n", 1
    return CliResult(0 if code is None else int(code), out.out, err)  # type: ignore[call-overload]


def offboard(capsys: pytest.CaptureFixture[str], *argv: str) -> CliResult:
    """``python -m offboard ARGV`` in this process."""
    from offboard.cli import main

    return _run(main, capsys, argv)


def sitl_stub(capsys: pytest.CaptureFixture[str], *argv: str) -> CliResult:
    """``python -m sitl_stub ARGV`` in this process."""
    from sitl_stub.__main__ import main

    return _run(main, capsys, argv)
