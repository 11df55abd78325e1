"""Flights on dask: a two-worker LocalCluster started here on loopback gives the same figures as
one process (compare and tune), and a worker killed mid-sweep costs only its flights."""

from __future__ import annotations

import json
import logging
import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

distributed = pytest.importorskip("distributed")

from offboard.cli import main  # noqa: E402
from offboard.compare import Executor, Flight, FlightTask, run_flights  # noqa: E402
from offboard.config import Config, load_config  # noqa: E402
from offboard.sim.scenarios import SCENARIOS  # noqa: E402

TIMINGS = ("controller_step_ms",)


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    c = distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=logging.ERROR,
    )
    try:
        yield c
    finally:
        c.close()


def _without_timings(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _without_timings(v) for k, v in d.items()
                if k not in (*TIMINGS, "wall_s", "executor")}  # fmt: skip
    if isinstance(d, list):
        return [_without_timings(v) for v in d]
    return d


def test_compare_on_a_two_worker_cluster_equals_one_process(tmp_path: Path, cluster: Any) -> None:
    args = ["compare", "--controllers", "improved,pid", "--scenarios", "wind",
            "--seeds", "2", "--duration", "0.5", "--quiet"]  # fmt: skip
    one, two = tmp_path / "one.json", tmp_path / "two.json"
    assert main([*args, "--jobs", "1", "--json", str(one)]) == 0
    assert main([*args, "--scheduler", cluster.scheduler_address, "--json", str(two)]) == 0
    d1, d2 = json.loads(one.read_text()), json.loads(two.read_text())
    assert d2["executor"] == f"dask scheduler {cluster.scheduler_address}"
    assert _without_timings(d1) == _without_timings(d2)
    # the comparison is not empty: three controllers, two seeds each, and their paired tests
    assert len(d1["per_seed"]["pid"]["wind"]) == 2
    assert set(d1["paired_tests"]["wind"]) == {"improved vs pid"}


def test_tune_on_the_cluster_writes_the_same_profile(tmp_path: Path, cluster: Any) -> None:
    args = ["tune", "--controller", "pid", "--scenarios", "paper", "--seeds", "2",
            "--duration", "2", "--evaluations", "5", "--quiet"]  # fmt: skip
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    assert main([*args, "--out", str(a)]) == 0
    assert main([*args, "--scheduler", cluster.scheduler_address, "--out", str(b)]) == 0
    assert load_config(a) == load_config(b)
    assert a.read_text() == b.read_text()


def test_unreachable_scheduler_is_a_one_line_error(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("offboard.compare.CONNECT_TIMEOUT_S", 1.0)
    # a loopback port nothing listens on (the OS picks it, then it is closed)
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code = main(["compare", "--controllers", "pid", "--scenarios", "paper", "--seeds", "1",
                 "--duration", "0.1", "--quiet",
                 "--scheduler", f"tcp://127.0.0.1:{port}"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert len(err) == 1 and "cannot reach dask scheduler" in err[0]


def test_a_worker_killed_mid_sweep_costs_only_its_flights(cluster: Any) -> None:
    """SIGKILL the process of a worker that is flying; its nanny starts a new one, the scheduler
    reschedules the lost flights, and every figure still equals the one-process figure."""
    cfg = Config()
    tasks: list[FlightTask] = [
        (cfg, Flight("improved", SCENARIOS["paper"], seed), 1.5) for seed in range(4)
    ]
    expected = run_flights(tasks)
    client = distributed.Client(cluster.scheduler_address)
    killed: list[tuple[str, int, int]] = []

    def kill_a_busy_worker(done: int, total: int) -> None:
        if killed or done == total:
            return
        busy = {w: keys for w, keys in client.processing().items() if keys}
        if not busy:
            return
        pids = client.run(os.getpid)
        worker, keys = next(iter(busy.items()))
        os.kill(pids[worker], signal.SIGKILL)
        killed.append((worker, pids[worker], len(keys)))

    try:
        before = set(client.run(os.getpid).values())
        got = run_flights(tasks, Executor(scheduler=cluster.scheduler_address), kill_a_busy_worker)
        client.wait_for_workers(2, timeout=60)
        after = set(client.run(os.getpid).values())
    finally:
        client.close()
    assert killed, "no worker was busy when the first flight finished"
    _worker, pid, lost = killed[0]
    assert lost >= 1 and pid in before and pid not in after  # it was flying, and it died
    assert _without_timings(got) == _without_timings(expected)
