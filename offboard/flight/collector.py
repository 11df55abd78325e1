"""Python's cyclic garbage collector around a flight's start.

A flight's start makes ~180 000 long-lived objects (numba's typing tables and the kernels it
loads, pymavlink's dialect, the controller), and the collector walks them again and again
while they are made: 0.06-0.1 s of a demo's start, measured. ``paused()`` keeps it off while
the start runs and then freezes what the start made (``gc.freeze``: later collections, in the
flight's loop, no longer walk it) before it turns the collector back on, if it was on;
``thawed()`` gives those objects back to the collector when the flight has ended (a process
that flies more than once, a test run, does not keep them for good). ``before_exit()``: the
interpreter's exit collects several times over every object there is (0.1-0.2 s once numba is
loaded, measured); frozen, they are not walked (what they hold is freed all the same).
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def paused() -> Iterator[None]:
    """The collector off inside; on leaving, what exists frozen and the collector as it was."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        if was_enabled:
            gc.enable()


def thawed() -> None:
    """The objects frozen by ``paused`` back to the collector (oldest generation)."""
    gc.unfreeze()


def before_exit() -> None:
    """The process is about to exit: freeze every object (its collections skip them)."""
    gc.freeze()
