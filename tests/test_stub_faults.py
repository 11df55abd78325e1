"""The stub's link faults (sitl_stub.faults): draw order, rates, latency on the simulated clock."""

from __future__ import annotations

import math

import numpy as np

from sitl_stub.faults import LinkFaults


def test_a_clean_link_draws_nothing() -> None:
    rng = np.random.default_rng(4)
    before = rng.bit_generator.state
    link: LinkFaults[str] = LinkFaults(0.0, 0.0, 0.0, rng)
    assert not link.active
    assert [link.copies() for _ in range(100)] == [1] * 100
    assert rng.bit_generator.state == before


def test_draws_loss_then_duplication_from_its_generator() -> None:
    """One uniform for loss; only a packet that got through draws one for duplication."""
    link: LinkFaults[str] = LinkFaults(0.3, 0.4, 0.0, np.random.default_rng(11))
    ref = np.random.default_rng(11)
    expected = []
    for _ in range(500):
        if ref.random() < 0.3:
            expected.append(0)
        else:
            expected.append(2 if ref.random() < 0.4 else 1)
    assert [link.copies() for _ in range(500)] == expected
    assert link.active


def test_loss_and_duplication_rates() -> None:
    n = 20_000
    link: LinkFaults[str] = LinkFaults(0.25, 0.1, 0.0, np.random.default_rng(5))
    got = np.array([link.copies() for _ in range(n)])
    lost = np.mean(got == 0)
    assert abs(lost - 0.25) < 4 * math.sqrt(0.25 * 0.75 / n)
    dup = np.mean(got[got > 0] == 2)  # duplication among the packets that got through
    assert abs(dup - 0.1) < 4 * math.sqrt(0.1 * 0.9 / np.sum(got > 0))
    assert [LinkFaults(1.0, 0.0, 0.0, np.random.default_rng(0)).copies()] == [0]
    assert [LinkFaults(0.0, 1.0, 0.0, np.random.default_rng(0)).copies()] == [2]


def test_latency_holds_packets_on_the_simulated_clock_in_order() -> None:
    link: LinkFaults[str] = LinkFaults(0.0, 0.0, 20.0, np.random.default_rng(0))
    assert link.active and link.latency_us == 20_000
    assert link.next_release_us() is None
    link.hold(1000, "a")
    link.hold(1000, "b")
    link.hold(500, "c")
    assert link.next_release_us() == 20_500
    assert link.due(20_499) == []
    assert link.due(21_000) == ["c", "a", "b"]  # by release time, then the order held
    assert link.next_release_us() is None and link.due(10**9) == []


def test_latency_rounds_to_microseconds() -> None:
    assert LinkFaults(0.0, 0.0, 0.0125, np.random.default_rng(0)).latency_us == 12
