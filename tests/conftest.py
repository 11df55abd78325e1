"""Markers and scheduling for the suite.

``slow``: tests that fly the stub vehicle in real time, sweep seeds, or fly a real autopilot SITL;
``pytest -m "not slow"`` is the quick loop; plain ``pytest`` (and .ci/run) still runs them. Whole
modules are marked here (SLOW_MODULES), single tests where they are; ``sitl`` is marked where the
tests are. ``targets``: compile the kernels anew (for other CPU targets, from a built wheel,
into a cold cache: up to minutes each); skipped unless ``OFFBOARD_TARGET_TESTS=1``, which
.ci/run sets for a pass of its own.

Scheduling (pyproject: ``--dist loadgroup``): each test goes to whichever xdist worker is free,
so the long real-time flights of one file spread over the workers, except that the tests of a
module that share a module-scoped fixture (one recorded flight read by several tests) stay on one
worker, so the fixture is built once (``xdist_group`` named after the module). The longest
work goes first (SITL modules, then the other ``slow`` tests, each unit kept whole): xdist hands
the next unit to whichever worker runs low, so long units started last would leave one worker
finishing alone.

Workers: ``-n auto`` starts WORKERS_PER_CORE per core (``pytest_xdist_auto_num_workers``), 2:
about half of the suite's wall time is real-time flights waiting on the clock, which the extra
workers fill. Measured on this 2-core machine, quiet, without ../shared/sitl (994 tests): 3
workers 2 min 59 s (twice), 4 workers 2 min 34 s, all passing; with 948 tests earlier, 2
workers 3 min 24 s, 3 workers 2 min 41 s, 4 workers 2 min 24 s. Two per core once failed five
real-time flights at load 9-11 from other sessions on the same machine (the stub's
offboard-loss failsafe, the lockstep clock's stall patience): on a machine loaded by others,
pass a smaller ``-n``.

SITL: the real autopilot tests (``sitl``) are one unit on one worker of their own, one more than
the above when a SITL is here (``sitl_available``). They are about 130 s of flights, boots and
pre-arm waits on the wall clock, using about a fifth of one core: spread over the workers, they
kept three of them waiting at the start while the CPU idled. With them (1005 tests): 4 workers
3 min 16 s, 5 workers 3 min 00 s.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# every test of these flies in real time (the stub or a vehicle thread on the wall clock)
SLOW_MODULES = {
    "test_fly_e2e",
    "test_fly_model",
    "test_stub_clients",
    "test_stub_flight",
    "test_stub_fly_ardupilot",
}
WORKERS_PER_CORE = 2.0
KERNEL_MODULES = (
    "offboard.model.kernel",
    "offboard.model.pcg64_kernel",
    "offboard.estimation.update_kernel",
    "offboard.control.pf_mpc_kernel",
)
SITL_GROUP = "sitl"


def sitl_available() -> bool:
    """Whether a real autopilot SITL is here (tests/sitl.py's rule), so the SITL tests run."""
    import sitl

    return any(sitl.skip_reason(kind) is None for kind in ("px4", "arducopter"))


@pytest.hookimpl(optionalhook=True)  # -p no:xdist: no such hook
def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, round(WORKERS_PER_CORE * max(1, cores or 1))) + int(sitl_available())


def _shares_a_module_fixture(item: pytest.Item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    used = getattr(item, "fixturenames", ())
    if info is None:
        return False
    return any(
        defs and defs[-1].scope in ("module", "package")
        for name, defs in info.name2fixturedefs.items()
        if name in used
    )


def pytest_configure(config: pytest.Config) -> None:
    """Compile the numba kernels once, here, when their cache is empty (a fresh clone, or a
    kernel source edited), before xdist starts its workers: else every worker compiles
    offboard's at once (about 40 s of CPU each), the lockstep flights that start meanwhile wait
    past the stub's start patience and fly alone, and stubs started by the tests each spawn
    the background compile of theirs (sitl_stub.fast_step)."""
    if hasattr(config, "workerinput"):  # an xdist worker: the controller process did it
        return
    import importlib

    from offboard.model import kernel_support
    from sitl_stub import fast_step

    if kernel_support.unsupported_reason() is None:
        cache = Path(kernel_support.offboard_cache_dir(os.environ.get("NUMBA_CACHE_DIR") or None))
        if not (cache.is_dir() and any(cache.rglob("*.nbi"))):
            for module in KERNEL_MODULES:  # explicit signatures: importing compiles them
                importlib.import_module(module)
    if fast_step.platform_reason() is None and not fast_step.cache_warm():
        importlib.import_module("sitl_stub.physics_kernel")


TARGETS_ENV = "OFFBOARD_TARGET_TESTS"
"""Set to 1 (as .ci/run does) to run the ``targets`` tests: the kernels compiled anew for other
CPU targets in subprocesses, and the wheel built and installed: minutes of compiling each, which
would keep the README's ``pytest`` over its 3 minutes."""


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    run_targets = os.environ.get(TARGETS_ENV, "").strip() == "1"
    skip_targets = pytest.mark.skip(reason=f"compiles for other targets: {TARGETS_ENV}=1 runs it")
    for item in items:
        pymodule = getattr(item, "module", None)
        module = pymodule.__name__.rsplit(".", 1)[-1] if pymodule is not None else ""
        if module in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)
        if item.get_closest_marker("targets") is not None:
            item.add_marker(pytest.mark.slow)
            if not run_targets:
                item.add_marker(skip_targets)
        if item.get_closest_marker("sitl") is not None:
            item.add_marker(pytest.mark.xdist_group(SITL_GROUP))
        if _shares_a_module_fixture(item) and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(module))
    items[:] = longest_first(items)


def _rank(item: pytest.Item) -> int:
    """0: flies a real autopilot SITL, 1: other slow tests, 2: the rest."""
    if item.get_closest_marker("sitl") is not None:
        return 0
    return 1 if item.get_closest_marker("slow") is not None else 2


def longest_first(items: list[pytest.Item]) -> list[pytest.Item]:
    """items in a stable order by rank, each xdist_group's tests together at the rank of its
    longest member, so the order inside a group and between equals stays the collection's."""
    unit_rank: dict[str, int] = {}
    keys = []
    for item in items:
        group = item.get_closest_marker("xdist_group")
        key = str(group.args[0]) if group is not None and group.args else item.nodeid
        keys.append(key)
        unit_rank[key] = min(unit_rank.get(key, 2), _rank(item))
    first_seen = {key: i for i, key in reversed(list(enumerate(keys)))}
    order = sorted(range(len(items)), key=lambda i: (unit_rank[keys[i]], first_seen[keys[i]], i))
    return [items[i] for i in order]
