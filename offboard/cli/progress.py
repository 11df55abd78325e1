"""Progress of long work (compare, tune, replay) on the terminal: done/total, elapsed and ETA,
drawn by tqdm on stderr.

Quiet when stderr is not a terminal (a pipe, a file, CI) or with --quiet: then nothing is
written at all, so logs and ``--json -`` output stay clean. The object is the
``progress(done, total)`` callable the work functions take.
"""

from __future__ import annotations

import shutil
import sys
from typing import Any, TextIO


class ProgressBar:
    """``progress(done, total)``: a tqdm bar on ``stream`` (default stderr) when it is a
    terminal and ``quiet`` is False; ``close()`` ends the line. ``unit``: what is counted."""

    def __init__(
        self, label: str, unit: str, quiet: bool = False, stream: TextIO | None = None
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.label, self.unit = label, unit
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = not quiet and bool(isatty and isatty())
        self._bar: Any = None

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(
                total=total,
                initial=done,
                desc=self.label,
                unit=f" {self.unit}",
                file=self.stream,
                # a terminal that reports no size (0 x 0) gets 80 columns, not an empty bar
                ncols=shutil.get_terminal_size().columns,
                mininterval=0.2,
                leave=True,
            )
        bar = self._bar
        if bar.total != total:
            bar.total = total
        if done > bar.n:
            bar.update(done - bar.n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
