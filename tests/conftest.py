"""Markers by module for tests that fly the stub vehicle over a real link (``slow``):
``pytest -m "not slow"`` is the quick loop; plain ``pytest`` (and .ci/run) still runs them.
``sitl`` is for tests against the real autopilots of ../shared/sitl, marked where they are."""

from __future__ import annotations

import pytest

SLOW_MODULES = {"test_fly_e2e", "test_stub_flight"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.module is not None and item.module.__name__.rsplit(".", 1)[-1] in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)
