"""The controller step as flown: one observation in, the command that goes on the wire out.

``offboard fly`` and ``offboard replay`` both call ``step_on_wire``; a replay reproduces a
flight's commands bit for bit because there is only this one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from offboard.interfaces import Command, CommandSource, Observation
from offboard.link import convert


@dataclass(frozen=True)
class WireStep:
    """One step: ``command`` (finalized: clamped, non-finite replaced by hover, stamped with the
    sample's vehicle time t_s), whether the controller's own command was not finite, the
    exception when it raised (hover sent), and the controller's wall time in ms."""

    command: Command
    nonfinite: bool
    error: Exception | None
    step_ms: float


def step_on_wire(
    controller: CommandSource, obs: Observation, max_rate_rad_s: tuple[float, float, float]
) -> WireStep:
    """``controller.update(obs)`` made safe to send: an exception or a non-finite command
    becomes the level hover, every field is clamped (thrust 0..1, rates +-max_rate_rad_s)."""
    error: Exception | None = None
    t0 = time.perf_counter()
    try:
        cmd = controller.update(obs)
    except Exception as exc:  # a failing controller must not stop the stream: hover instead
        error = exc
        cmd = Command(obs.t_s, float("nan"), np.zeros(3))
    step_ms = (time.perf_counter() - t0) * 1e3
    final, bad = convert.finalize_command(
        cmd, controller.hover_command(obs.t_s), max_rate_rad_s, obs.t_s
    )
    return WireStep(final, bad, error, step_ms)
