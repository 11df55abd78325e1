"""The stub's simulated link faults on one direction: loss, duplication, latency.

Draws only from the ``numpy.random.Generator`` it is given (seeded from ``--seed``), and only
when a fault is switched on, so a clean link draws nothing. Latency is on the simulated clock
(integer microseconds).
"""

from __future__ import annotations

import heapq
from typing import Generic, TypeVar

import numpy as np

T = TypeVar("T")


class LinkFaults(Generic[T]):
    """drop, duplicate: probabilities per packet; latency_ms: delay on the simulated clock.

    ``copies()`` draws a packet's fate; ``hold`` queues a packet (any payload T) until
    ``latency`` after t_us; ``due(t_us)`` gives back those released by then, in order.
    """

    def __init__(
        self, drop: float, duplicate: float, latency_ms: float, rng: np.random.Generator
    ) -> None:
        self.drop = drop
        self.duplicate = duplicate
        self.latency_us = round(latency_ms * 1000)
        self.rng = rng
        self._queue: list[tuple[int, int, T]] = []
        self._seq = 0

    @property
    def active(self) -> bool:
        """Is any fault switched on?"""
        return self.drop > 0.0 or self.duplicate > 0.0 or self.latency_us > 0

    def copies(self) -> int:
        """How many copies of the next packet get through: 0 (lost), 1 or 2 (duplicated)."""
        if self.drop > 0.0 and self.rng.random() < self.drop:
            return 0
        if self.duplicate > 0.0 and self.rng.random() < self.duplicate:
            return 2
        return 1

    def hold(self, t_us: int, payload: T) -> None:
        """Queue payload, sent at simulated time t_us, for release at t_us + latency."""
        self._seq += 1
        heapq.heappush(self._queue, (t_us + self.latency_us, self._seq, payload))

    def due(self, t_us: int) -> list[T]:
        """The held payloads released by t_us, earliest first (ties: the order held)."""
        out: list[T] = []
        while self._queue and self._queue[0][0] <= t_us:
            out.append(heapq.heappop(self._queue)[2])
        return out

    def next_release_us(self) -> int | None:
        """When the next held payload is due, or None."""
        return self._queue[0][0] if self._queue else None
