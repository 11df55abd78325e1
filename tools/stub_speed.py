"""The stub vehicle's cost, measured: its start, its physics step, its 100 Hz frame, a demo.

    python tools/stub_speed.py [--repeat 3] [--demos 2] [--baseline SRC] [--json PATH]

Prints, for the compiled physics step (``sitl_stub.physics_kernel``), the readable reference
(``SITL_STUB_KERNEL=0``) and, with --baseline SRC, another source tree (the "before" of a
change: its compiled step, past any platform check it has, in-process; its stub as it starts
on this machine otherwise), measured alternately in the same run, each in a process of its own:
- start: ``python -m sitl_stub --lockstep`` from process start to its first HEARTBEAT on the
  wire (wall s), and the CPU s of that process (start, then SIGINT);
- in-process (no sockets, ``sitl_stub.scripted``, the pilot flying rates): CPU us per physics
  step inside the vehicle (``Vehicle.step`` and ``run_quiet``, its frame's messages built),
  and per 100 Hz frame of the whole flight (the pilot's setpoint handled, every message packed
  as on the wire, the pilot's own work included);
- demos (``--demos N``): ``offboard demo --quiet`` (20 s lockstep): wall s and the stub
  process's CPU s (RUSAGE_CHILDREN), and that CPU less the start's, per frame.
Medians over --repeat runs. Figures, not a test: the machine and whatever else runs on it set
them (quote them with the load, and compare ratios measured in one run). ``NUMBA_CPU_NAME``
(e.g. haswell) in the environment reaches every process: the figures of that target.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

BACKENDS = {"numba": "1", "numpy": "0"}  # SITL_STUB_KERNEL for each
BASE = "base"  # --baseline SRC: the stub (and offboard) of another source tree
_baseline: Path | None = None


def _cwd(backend: str) -> Path:
    """Where a child runs: its source tree first on sys.path (python -m / -c put the working
    directory there, ahead of PYTHONPATH)."""
    if backend == BASE:
        assert _baseline is not None
        return _baseline
    return Path(__file__).resolve().parent.parent


def _env(backend: str) -> dict[str, str]:
    if backend == BASE:
        assert _baseline is not None
        return {**os.environ, "PYTHONPATH": str(_baseline)}
    return {**os.environ, "SITL_STUB_KERNEL": BACKENDS[backend]}


def stub_start(backend: str) -> tuple[float, float]:
    """(wall s from process start to its first HEARTBEAT, CPU s of the process)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(60.0)
        port = sock.getsockname()[1]
        cmd = [sys.executable, "-m", "sitl_stub", "--connect", f"udpout:127.0.0.1:{port}"]
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [*cmd, "--lockstep"], env=_env(backend), cwd=_cwd(backend), stderr=subprocess.DEVNULL
        )
        sock.recv(65536)
        wall = time.perf_counter() - t0
        proc.send_signal(signal.SIGINT)
        _pid, _status, usage = os.wait4(proc.pid, 0)
        proc.returncode = 0  # reaped here
    return wall, usage.ru_utime + usage.ru_stime


def in_process(backend: str, duration_s: float) -> tuple[float, float]:
    """(CPU us per physics step of the vehicle: Vehicle.step and run_quiet, CPU us per frame
    of the whole scripted flight: the pilot's setpoint handled, every message packed), in
    this process, of the sitl_stub it imports; backend "numba" (past any platform check the
    tree has: an older one demanded one CPU's BLAS) or "numpy"."""
    from sitl_stub import fast_step, scripted
    from sitl_stub.vehicle import Vehicle, VehicleOptions

    script = scripted.Script("bench", duration_s=duration_s)
    kernel = backend == "numba"
    if kernel:
        fast_step.load()
        fast_step.platform_reason = lambda: None
        fast_step.unsupported_reason.cache_clear()
        if fast_step.unsupported_reason() is not None:
            raise SystemExit(f"stub_speed: no compiled step: {fast_step.unsupported_reason()}")
    made = scripted.make_vehicle(script)
    v = Vehicle(
        VehicleOptions(**{**vars(made.opts), "kernel": kernel}), made.env.rng, made.sensors.rng
    )
    in_vehicle = [0.0]
    step, run_quiet = v.step, v.run_quiet

    def timed_step() -> Any:
        t0 = time.process_time()
        out = step()
        in_vehicle[0] += time.process_time() - t0
        return out

    def timed_quiet(n: int) -> int:
        t0 = time.process_time()
        out = run_quiet(n)
        in_vehicle[0] += time.process_time() - t0
        return out

    v.step = timed_step  # type: ignore[method-assign]
    v.run_quiet = timed_quiet  # type: ignore[method-assign]
    t0 = time.process_time()
    flight = scripted.fly(script, v)
    per_frame = (time.process_time() - t0) / flight.frames * 1e6
    return in_vehicle[0] / flight.steps * 1e6, per_frame


def _child(code: str, backend: str) -> str:
    """The standard output of ``python -c code`` on the backend's environment and tree."""
    return subprocess.run(
        [sys.executable, "-c", code],
        env=_env(backend),
        cwd=_cwd(backend),
        capture_output=True,
        text=True,
        check=True,
        stdin=subprocess.DEVNULL,
    ).stdout


def in_process_child(backend: str, duration_s: float) -> tuple[float, float]:
    """in_process in a process of its own, on the backend's source tree."""
    code = (
        "import importlib.util, json, sys\n"
        f"spec = importlib.util.spec_from_file_location('stub_speed', {str(Path(__file__))!r})\n"
        "m = importlib.util.module_from_spec(spec)\n"
        "spec.loader.exec_module(m)\n"
        f"print(json.dumps(m.in_process({'numba' if backend == BASE else backend!r}, "
        f"{duration_s!r})))\n"
    )
    step_us, frame_us = json.loads(_child(code, backend).strip().splitlines()[-1])
    return float(step_us), float(frame_us)


def demo(backend: str) -> tuple[float, float, int]:
    """(wall s, stub CPU s, telemetry frames) of one ``offboard demo --quiet`` in a child."""
    with tempfile.TemporaryDirectory() as tmp:
        code = (
            "import resource, sys, time\n"
            "t0 = time.perf_counter()\n"
            "from offboard.cli import main\n"
            "try:\n"
            f"    main(['demo', '--quiet', '--log', {str(Path(tmp) / 'run')!r}])\n"
            "except SystemExit:\n"
            "    pass\n"
            "c = resource.getrusage(resource.RUSAGE_CHILDREN)\n"
            "print(time.perf_counter() - t0, c.ru_utime + c.ru_stime)\n"
        )
        stdout = _child(code, backend)
        doc = json.loads((Path(tmp) / "run" / "vehicle.json").read_text())
    wall, cpu = (float(x) for x in stdout.split()[-2:])
    return wall, cpu, round(doc["sim_time_s"] * 1e6 / 10_000)


def main(argv: list[str] | None = None) -> int:
    global _baseline
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure (median)")
    ap.add_argument("--demos", type=int, default=0, help="offboard demo runs per backend")
    ap.add_argument("--duration", type=float, default=5.0, help="in-process flight, vehicle s")
    ap.add_argument(
        "--baseline",
        type=Path,
        metavar="SRC",
        help="also measure the source tree SRC (e.g. `git archive COMMIT | tar -x -C SRC`), "
        "on PYTHONPATH: the 'base' column",
    )
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)
    _baseline = args.baseline
    from sitl_stub import fast_step

    fast_step.load()  # numba's cache filled before the first start is measured
    backends = [*BACKENDS, *([BASE] if args.baseline is not None else [])]
    rows: dict[str, dict[str, list[float]]] = {b: {} for b in backends}

    def add(backend: str, name: str, value: float) -> None:
        rows[backend].setdefault(name, []).append(value)

    for _ in range(args.repeat):
        for backend in backends:
            wall, cpu = stub_start(backend)
            add(backend, "start_wall_s", wall)
            add(backend, "start_cpu_s", cpu)
            step_us, frame_us = in_process_child(backend, args.duration)
            add(backend, "step_us", step_us)
            add(backend, "frame_us", frame_us)
    for _ in range(args.demos):
        for backend in backends:
            wall, cpu, frames = demo(backend)
            add(backend, "demo_wall_s", wall)
            add(backend, "demo_stub_cpu_s", cpu)
            add(backend, "demo_frames", frames)
    med: dict[str, dict[str, float]] = {
        b: {k: statistics.median(v) for k, v in r.items()} for b, r in rows.items()
    }
    for m in med.values():
        if "demo_stub_cpu_s" in m:
            flight_cpu_s = m["demo_stub_cpu_s"] - m["start_cpu_s"]
            m["demo_stub_flight_cpu_ms_per_frame"] = flight_cpu_s / m["demo_frames"] * 1e3
    load = os.getloadavg()
    print(
        f"stub speed, medians of {args.repeat} (demos: {args.demos}); "
        f"load {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
    )
    header = f"{'figure':36s}" + "".join(f"{b:>10s}" for b in backends)
    print(header + "".join(f"{b + '/numba':>13s}" for b in backends[1:]))
    for name in med["numba"]:
        vals = [med[b].get(name, float("nan")) for b in backends]
        ratios = [v / vals[0] if vals[0] else float("nan") for v in vals[1:]]
        print(
            f"{name:36s}"
            + "".join(f"{v:10.3f}" for v in vals)
            + "".join(f"{r:13.2f}" for r in ratios)
        )
    if args.json is not None:
        doc: dict[str, Any] = {"medians": med, "runs": rows, "load": load}
        args.json.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
