"""How a sweep scales on dask, measured: writes docs/scaling.json (tools/benchmarks.py shows it).

    python tools/scaling.py [--flights 1000] [--duration 1] [--out docs/scaling.json]

1. Executors for a small sweep (3 controllers x 2 scenarios x 2 seeds, --duration s, as
   ``offboard compare --jobs 2``): one process, a process pool of 2, a dask LocalCluster of 2
   workers; wall clock including starting the workers, each once, in this one run.
2. Throughput: --flights flights (controllers paper, improved, pid in turn, scenario `paper`,
   seeds 1000 + i, --duration s each) on a dask LocalCluster on loopback with 1 and then 2 workers
   (one thread each); wall clock from the first submission to the last result (the cluster's
   start is timed apart), flights per second and the ratio 2 / 1.

The ratio is bounded by the cores of the machine (2 here) and by whatever else runs on it.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

from distributed import LocalCluster

from offboard.compare import Executor, Flight, FlightRunner, FlightTask, run_flights
from offboard.config import CONTROLLERS, Config
from offboard.sim.scenarios import SCENARIOS


def small_sweep(duration_s: float) -> dict[str, Any]:
    cfg = Config()
    tasks: list[FlightTask] = [
        (cfg, Flight(c, SCENARIOS[s], seed), duration_s)
        for c in CONTROLLERS
        for s in ("paper", "wind")
        for seed in (0, 1)
    ]
    walls: dict[str, float] = {}
    figures = {}
    for name, ex in (
        ("1 process", Executor(jobs=1)),
        ("process pool, 2 processes", Executor(jobs=2, kind="pool")),
        ("dask LocalCluster, 2 workers", Executor(jobs=2, kind="dask")),
    ):
        t0 = time.perf_counter()
        figs = run_flights(tasks, ex)
        walls[name] = time.perf_counter() - t0
        figures[name] = [{k: v for k, v in f.items() if k != "controller_step_ms"} for f in figs]
        print(f"small sweep on {name}: {walls[name]:.2f} s", flush=True)
    same = all(f == figures["1 process"] for f in figures.values())
    pool, dask = walls["process pool, 2 processes"], walls["dask LocalCluster, 2 workers"]
    faster = "process pool" if pool <= dask else "dask LocalCluster"
    return {
        "flights": len(tasks),
        "what": f"3 controllers x 2 scenarios x 2 seeds, {duration_s:g} s each",
        "wall_s": walls,
        "same_figures": same,
        "verdict": f"The {faster} is faster here ({min(pool, dask):.2f} s against "
        f"{max(pool, dask):.2f} s; mostly the cost of starting dask's scheduler and worker "
        f"processes), so `--jobs J` uses a "
        f"{'process pool' if pool <= dask else 'local dask cluster'} by default "
        "(`--executor dask` for the other); every executor gave the same figures: "
        f"{'yes' if same else 'NO'}.",
    }


def throughput(flights: int, duration_s: float) -> dict[str, Any]:
    cfg = Config()
    tasks: list[FlightTask] = [
        (cfg, Flight(CONTROLLERS[i % len(CONTROLLERS)], SCENARIOS["paper"], 1000 + i), duration_s)
        for i in range(flights)
    ]
    rows: dict[str, dict[str, float]] = {}
    for n in (1, 2):
        t0 = time.perf_counter()
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None,
                               silence_logs=logging.ERROR)  # fmt: skip
        try:
            # the same path as `offboard compare --scheduler tcp://HOST:8786`
            with FlightRunner(Executor(scheduler=cluster.scheduler_address)) as runner:
                start_s = time.perf_counter() - t0
                t1 = time.perf_counter()
                runner.run(tasks)
                wall = time.perf_counter() - t1
        finally:
            cluster.close()
        rows[str(n)] = {"wall_s": wall, "flights_per_s": flights / wall, "start_s": start_s}
        print(f"{flights} flights on {n} worker(s): {wall:.1f} s, {flights / wall:.2f} flights/s "
              f"(cluster start {start_s:.1f} s)", flush=True)  # fmt: skip
    return {
        "flights": flights,
        "what": f"paper, improved, pid in turn on `paper`, {duration_s:g} s each",
        "workers": rows,
        "ratio": rows["2"]["flights_per_s"] / rows["1"]["flights_per_s"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--flights", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=1.0, help="seconds of each flight")
    ap.add_argument("--out", default="docs/scaling.json")
    ap.add_argument("--skip-small", action="store_true")
    args = ap.parse_args()
    if args.flights < 1 or not args.duration > 0:
        ap.error("--flights and --duration must be positive")
    logging.getLogger("distributed").setLevel(logging.ERROR)
    out: dict[str, Any] = {
        "platform": f"{platform.platform()}, Python {platform.python_version()}",
        "cpus": os.cpu_count(),
        "machine": f"{os.cpu_count()} cores, shared with other work (load average at start "
        f"{os.getloadavg()[0]:.1f})",
    }
    if not args.skip_small:
        out["small"] = small_sweep(args.duration)
    out["throughput"] = throughput(args.flights, args.duration)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print(f"ratio 2 workers / 1 worker: {out['throughput']['ratio']:.2f}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
