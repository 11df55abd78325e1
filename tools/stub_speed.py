"""The stub vehicle's cost, measured: its start, its physics step, its 100 Hz frame, a demo.

    python tools/stub_speed.py [--repeat 3] [--demos 2] [--json PATH]

Prints, for the compiled physics step (``sitl_stub.physics_kernel``) and the readable reference
(``SITL_STUB_KERNEL=0``) measured alternately in the same run:
- start: ``python -m sitl_stub --lockstep`` from process start to its first HEARTBEAT on the
  wire (wall s), and the CPU s of that process (start, then SIGINT);
- in-process (no sockets, ``sitl_stub.scripted``): CPU us per physics step of
  ``Vehicle.step`` alone, and per 100 Hz frame with the pilot's setpoint handled and every
  message packed as on the wire;
- demos (``--demos N``): ``offboard demo --quiet`` (20 s lockstep): wall s and the stub
  process's CPU s (RUSAGE_CHILDREN), and that CPU less the start's, per frame.
Medians over --repeat runs. Figures, not a test: the machine and whatever else runs on it set
them (quote them with the load, and compare ratios measured in one run).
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


def _env(backend: str) -> dict[str, str]:
    return {**os.environ, "SITL_STUB_KERNEL": BACKENDS[backend]}


def stub_start(backend: str) -> tuple[float, float]:
    """(wall s from process start to its first HEARTBEAT, CPU s of the process)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(60.0)
        port = sock.getsockname()[1]
        cmd = [sys.executable, "-m", "sitl_stub", "--connect", f"udpout:127.0.0.1:{port}"]
        t0 = time.perf_counter()
        proc = subprocess.Popen([*cmd, "--lockstep"], env=_env(backend), stderr=subprocess.DEVNULL)
        sock.recv(65536)
        wall = time.perf_counter() - t0
        proc.send_signal(signal.SIGINT)
        _pid, _status, usage = os.wait4(proc.pid, 0)
        proc.returncode = 0  # reaped here
    return wall, usage.ru_utime + usage.ru_stime


def in_process(backend: str, duration_s: float) -> tuple[float, float]:
    """(CPU us per physics step of Vehicle.step, CPU us per frame of the scripted flight)."""
    from sitl_stub import fast_step, scripted
    from sitl_stub.vehicle import Vehicle, VehicleOptions

    script = scripted.Script("bench", duration_s=duration_s)
    kernel = backend == "numba"
    if kernel and fast_step.unsupported_reason() is not None:
        raise SystemExit(f"stub_speed: no compiled step here: {fast_step.unsupported_reason()}")

    def vehicle() -> Vehicle:
        v = scripted.make_vehicle(script)
        opts = VehicleOptions(**{**vars(v.opts), "kernel": kernel})
        return Vehicle(opts, v.env.rng, v.sensors.rng)

    t0 = time.process_time()
    flight = scripted.fly(script, vehicle())
    per_frame = (time.process_time() - t0) / flight.frames * 1e6
    # Vehicle.step alone: the flight's vehicle state replayed without the pilot's work
    v = vehicle()
    scripted.fly(scripted.Script("bench", duration_s=1.0), v)  # armed, flying
    n = round(duration_s * 1e6 / v.tick_us)
    t0 = time.process_time()
    for _ in range(n):
        v.step()
    per_step = (time.process_time() - t0) / n * 1e6
    return per_step, per_frame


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
        out = subprocess.run(
            [sys.executable, "-c", code],
            env=_env(backend),
            capture_output=True,
            text=True,
            check=True,
            stdin=subprocess.DEVNULL,
        )
        doc = json.loads((Path(tmp) / "run" / "vehicle.json").read_text())
    wall, cpu = (float(x) for x in out.stdout.split()[-2:])
    return wall, cpu, round(doc["sim_time_s"] * 1e6 / 10_000)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure (median)")
    ap.add_argument("--demos", type=int, default=0, help="offboard demo runs per backend")
    ap.add_argument("--duration", type=float, default=5.0, help="in-process flight, vehicle s")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)
    rows: dict[str, dict[str, list[float]]] = {b: {} for b in BACKENDS}

    def add(backend: str, name: str, value: float) -> None:
        rows[backend].setdefault(name, []).append(value)

    for _ in range(args.repeat):
        for b in BACKENDS:
            wall, cpu = stub_start(b)
            add(b, "start_wall_s", wall)
            add(b, "start_cpu_s", cpu)
            step_us, frame_us = in_process(b, args.duration)
            add(b, "step_us", step_us)
            add(b, "frame_us", frame_us)
    for _ in range(args.demos):
        for b in BACKENDS:
            wall, cpu, frames = demo(b)
            add(b, "demo_wall_s", wall)
            add(b, "demo_stub_cpu_s", cpu)
            add(b, "demo_frames", frames)
    med: dict[str, dict[str, float]] = {
        b: {k: statistics.median(v) for k, v in r.items()} for b, r in rows.items()
    }
    for b in BACKENDS:
        m = med[b]
        if "demo_stub_cpu_s" in m:
            m["demo_stub_flight_cpu_ms_per_frame"] = (
                (m["demo_stub_cpu_s"] - m["start_cpu_s"]) / m["demo_frames"] * 1e3
            )
    load = os.getloadavg()
    print(f"stub speed, medians of {args.repeat} (demos: {args.demos}); load {load[0]:.2f}")
    names = list(med["numba"])
    print(f"{'figure':36s} {'numba':>10s} {'numpy':>10s} {'numpy/numba':>12s}")
    for name in names:
        a, b = med["numba"][name], med["numpy"].get(name, float("nan"))
        print(f"{name:36s} {a:10.3f} {b:10.3f} {b / a if a else float('nan'):12.2f}")
    if args.json is not None:
        doc: dict[str, Any] = {"medians": med, "runs": rows, "load": load}
        args.json.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
