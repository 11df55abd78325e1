"""Where the wall and CPU time of ``offboard demo`` go: start, flight, end.

    python tools/demo_timeline.py [--repeat 3] [--keep DIR] [--src DIR ...] [-- DEMO FLAGS...]

Each repeat runs ``offboard demo`` (lockstep, 20 s of flight unless the flags say otherwise) in a
fresh interpreter, exactly as the ``offboard`` entry point does (``offboard.cli.main``), with its
stdout lines stamped as they are written: wall time since the interpreter was started (s) and
the controller process's CPU time then (s). Printed per run, then as ranges over the runs:

- ``imports``: interpreter start to "starting the stub vehicle" (the CLI's imports, parsing);
- ``build``: to "waiting for a vehicle" (controller built, kernels loaded, logs opened);
- ``connect+arm``: to "armed" (handshake, the step timed on a copy, OFFBOARD, arming);
- ``flight``: to "leaving OFFBOARD" (the flight: both processes' per-frame work, alternating);
- ``end``: to the process's exit (summary, stub stopped, records, interpreter teardown);
- ``total`` wall, and CPU: the controller process's own, the stub's (its RUSAGE_CHILDREN);
- ``commands``: sha256 (first 16 hex digits) of the SET_ATTITUDE_TARGET fields the controller
  sent (offboard.tlog: time_boot_ms, type_mask, thrust, body rates) and of the stub's truth.csv:
  in lockstep the same seed must give the same figures before and after a change of speed.

The demo's own lines mark the phases, so it runs without --quiet (20 progress lines more than
``offboard demo --quiet`` writes). The machine may be shared: compare figures measured in one
invocation (``--repeat``), as medians and ranges.
``--src DIR`` (repeatable) runs the code of DIR (a checkout: DIR/offboard, DIR/sitl_stub, put first
on PYTHONPATH) instead of the installed one; ``--src .`` is the installed one. With several, the
runs alternate between them (before/after a change, measured in one go, in turns).
A benchmark that prints figures, not a test: it asserts nothing.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MARKS = (
    ("imports", "starting the stub vehicle"),
    ("build", "waiting for a vehicle"),
    ("connect+arm", "armed"),
    ("flight", "leaving OFFBOARD"),
)
REPORT = "@@demo_timeline "

# The child: offboard.cli.main as the entry point runs it, its stdout stamped line by line.
CHILD = r"""
import json, os, resource, sys, time
T0 = float(os.environ["DEMO_TIMELINE_T0"])
class Stamped:
    def __init__(self, raw):
        self.raw, self.buf = raw, ""
    def write(self, text):
        self.buf += text
        while "\n" in self.buf:
            line, self.buf = self.buf.split("\n", 1)
            self.raw.write(f"{time.time() - T0:.4f} {time.process_time():.4f} {line}\n")
            self.raw.flush()
        return len(text)
    def flush(self):
        self.raw.flush()
    def isatty(self):
        return False
sys.stdout = Stamped(sys.stdout)
from offboard.cli import main
sys.argv[0] = "offboard"
code = main()
me = resource.getrusage(resource.RUSAGE_SELF)
kids = resource.getrusage(resource.RUSAGE_CHILDREN)
sys.stdout.raw.write("@@demo_timeline " + json.dumps({
    "wall_s": time.time() - T0,
    "cpu_s": me.ru_utime + me.ru_stime,
    "stub_cpu_s": kids.ru_utime + kids.ru_stime,
    "code": code,
}) + "\n")
sys.stdout.raw.flush()
sys.exit(code)
"""


def commands_hash(log_dir: Path) -> str:
    """sha256 (16 hex digits) of the setpoints in DIR/offboard.tlog, in order."""
    from offboard.link.tlog import iter_messages

    h = hashlib.sha256()
    for _, m in iter_messages(log_dir / "offboard.tlog"):
        if m.get_type() == "SET_ATTITUDE_TARGET":
            fields = (m.time_boot_ms, m.type_mask, m.thrust, m.body_roll_rate)
            h.update(repr((*fields, m.body_pitch_rate, m.body_yaw_rate)).encode())
    return h.hexdigest()[:16]


def truth_hash(log_dir: Path) -> str:
    return hashlib.sha256((log_dir / "truth.csv").read_bytes()).hexdigest()[:16]


def one_run(demo_args: list[str], log_dir: Path, src: str = ".") -> dict[str, float]:
    """One demo in a fresh interpreter (the code of src: "." the installed one): the phase
    walls (s) and the CPU figures (s)."""
    env = dict(os.environ)
    if src != ".":
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [src, env.get("PYTHONPATH")]))
        # and for the stub the demo starts (python -m sitl_stub puts the current directory,
        # a checkout perhaps, first on sys.path): -P for every child
        env["PYTHONSAFEPATH"] = "1"
    start = time.time()
    env["DEMO_TIMELINE_T0"] = repr(start)
    # -P: not the current directory first on sys.path (a checkout there would shadow --src)
    cmd = [sys.executable, "-P", "-c", CHILD, "demo", "--log", str(log_dir), *demo_args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None
    stamps: dict[str, float] = {}
    report: dict[str, float] = {}
    for line in proc.stdout:
        if line.startswith(REPORT):
            report = json.loads(line[len(REPORT) :])
            continue
        wall, cpu, text = line.rstrip("\n").split(" ", 2)
        for name, words in MARKS:
            if name not in stamps and text.startswith(words):
                stamps[name] = float(wall)
                stamps[name + "_cpu"] = float(cpu)
    _, status, usage = os.wait4(proc.pid, 0)
    total = time.time() - start
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0 or len(stamps) < 2 * len(MARKS):
        sys.exit(f"demo_timeline: the demo exited {proc.returncode}, lines seen: {sorted(stamps)}")
    both = usage.ru_utime + usage.ru_stime  # the controller process and its waited-for stub
    stub = report.get("stub_cpu_s", float("nan"))
    phases: dict[str, float] = {}
    previous = 0.0
    for name, _ in MARKS:
        phases[name] = stamps[name] - previous
        previous = stamps[name]
    phases["end"] = total - previous
    phases["end: after main returned"] = total - report.get("wall_s", float("nan"))
    phases["total"] = total
    phases["cpu_to_waiting"] = stamps["build_cpu"]
    phases["cpu_before_arming"] = stamps["connect+arm_cpu"]
    phases["cpu_flight"] = stamps["flight_cpu"] - stamps["connect+arm_cpu"]
    phases["cpu_controller"] = both - stub
    phases["cpu_stub"] = stub
    return phases


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=3, help="demos to run (default 3)")
    parser.add_argument("--keep", type=Path, help="keep the run folders under DIR")
    parser.add_argument(
        "--src",
        action="append",
        metavar="DIR",
        help="run the code of the checkout DIR (repeatable: the runs alternate; . = installed)",
    )
    parser.add_argument("demo_args", nargs="*", help="flags for offboard demo (after --)")
    args = parser.parse_args(argv)
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; {os.cpu_count()} cores")
    sources = args.src or ["."]
    runs: dict[str, list[dict[str, float]]] = {src: [] for src in sources}
    with tempfile.TemporaryDirectory(prefix="demo_timeline") as tmp:
        base = args.keep or Path(tmp)
        for k in range(args.repeat * len(sources)):
            src = sources[k % len(sources)]
            runs[src].append(one_run(args.demo_args, base / f"run{k + 1}", src))
            r = runs[src][-1]
            print(
                f"run {k + 1} ({src}): "
                + "  ".join(f"{n} {r[n]:.2f}" for n in ("imports", "build", "connect+arm"))
                + f"  flight {r['flight']:.2f}  end {r['end']:.2f}  total {r['total']:.2f} s"
                f" wall; CPU controller {r['cpu_controller']:.2f} (before arming "
                f"{r['cpu_before_arming']:.2f}, flight {r['cpu_flight']:.2f}), stub "
                f"{r['cpu_stub']:.2f} s"
            )
            base_k = base / f"run{k + 1}"
            print(f"  commands {commands_hash(base_k)}  truth.csv {truth_hash(base_k)}")
    if args.repeat > 1:
        print(
            "median (min-max) over the runs, s:" + "".join(f"  {src[-22:]:>22s}" for src in sources)
        )
        for name in runs[sources[0]][0]:
            cells = []
            for src in sources:
                values = sorted(r[name] for r in runs[src])
                mid = statistics.median(values)
                cells.append(f"{mid:5.2f} ({values[0]:5.2f}-{values[-1]:5.2f})")
            print(f"  {name:32s}" + "".join(f"  {c:>22s}" for c in cells))
    own = resource.getrusage(resource.RUSAGE_SELF)
    print(f"(this script's own CPU {own.ru_utime + own.ru_stime:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
