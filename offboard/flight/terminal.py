"""The human output of a flight: phase lines and the summary on stdout, warnings and errors on
stderr, progress lines rewritten in place on a terminal. Import-light."""

from __future__ import annotations

import sys
from typing import TextIO


class Output:
    """Human output: phase lines and the summary on stdout; warnings and errors on stderr."""

    def __init__(
        self,
        verbosity: int = 1,
        out: TextIO | None = None,
        err: TextIO | None = None,
        prefix: str = "offboard fly",
    ) -> None:
        self.verbosity = verbosity
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        self.prefix = prefix
        self._progress_open = False
        self.tty = bool(getattr(self.out, "isatty", lambda: False)())

    def _end_progress(self) -> None:
        if self._progress_open:
            self.out.write("\n")
            self._progress_open = False

    def line(self, text: str, level: int = 1) -> None:
        if self.verbosity >= level:
            self._end_progress()
            self.out.write(text + "\n")
            self.out.flush()

    def progress(self, text: str) -> None:
        if self.verbosity < 1:
            return
        if self.tty:
            self.out.write("\r" + text + "   ")
            self._progress_open = True
        else:
            self.out.write(text + "\n")
        self.out.flush()

    def warning(self, text: str) -> None:
        if self.verbosity >= 1:
            self._end_progress()
            self.err.write(f"{self.prefix}: warning: {text}\n")
            self.err.flush()

    def error(self, text: str) -> None:
        self._end_progress()
        self.err.write(f"{self.prefix}: error: {text}\n")
        self.err.flush()
