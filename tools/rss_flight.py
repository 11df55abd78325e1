"""The memory of a long flight, measured: flies the stub vehicle in real time and prints RSS.

    python tools/rss_flight.py [--duration 600] [--controller improved] [--json PATH]

Starts the stub vehicle (``sitl_stub``) on a free loopback port, flies ``offboard fly``'s loop in
this process to the paper's target and holds there for --duration s of flight (default 600 s,
10 minutes), then prints the resident set size (RSS, from /proc/self/status) at the first
controlled step and at the last, and the growth per control step. Figures, not a test: the
machine and whatever else runs on it set them (say so when quoting them).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from offboard.config import CONTROLLERS, Config, with_overrides
from offboard.controller import make_controller
from offboard.demo import free_udp_port, start_stub, stop_stub, stub_command
from offboard.fly import FlyOptions, Output, fly
from offboard.interfaces import Command, Observation


def rss_bytes() -> int:
    """This process's resident set size, bytes (VmRSS; peak RSS where /proc is missing)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    import resource

    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


class RssProbe:
    """The controller, reading RSS at its first flown step and at every one after (cheap: a
    /proc read every ``every`` steps)."""

    settle_s = 10.0  # the settled mark: this long after the first step

    def __init__(self, cfg: Config, target: np.ndarray, seed: int, every: int = 100) -> None:
        self.c = make_controller(cfg, target, seed)
        self.every = every
        self.steps = 0
        self.first: tuple[int, int, float] | None = None  # (step, rss, wall s)
        self.settled: tuple[int, int, float] | None = None
        self.last: tuple[int, int, float] | None = None

    def hover_command(self, t_s: float) -> Command:
        return self.c.hover_command(t_s)

    @property
    def disturbance_estimate(self) -> Any:
        return getattr(self.c, "disturbance_estimate", None)

    def update(self, obs: Observation) -> Command:
        cmd = self.c.update(obs)
        self.steps += 1
        if self.steps == 1 or self.steps % self.every == 0:
            mark = (self.steps, rss_bytes(), time.monotonic())
            self.first = self.first or mark
            if self.settled is None and mark[2] - self.first[2] >= self.settle_s:
                self.settled = mark
            self.last = mark
        return cmd

    def __deepcopy__(self, memo: dict[int, Any]) -> Any:
        """The copy fly times before OFFBOARD: the bare controller, which reads no RSS."""
        import copy

        return copy.deepcopy(self.c, memo)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=600.0, help="flight s (default 600)")
    p.add_argument("--controller", choices=CONTROLLERS, default="improved")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the figures here")
    p.add_argument(
        "--settle", type=float, default=10.0, help="s after the first step of the settled mark"
    )
    args = p.parse_args(argv)
    if not args.duration > 0:
        p.error(f"--duration must be positive, got {args.duration}")
    cfg = with_overrides(Config(), controller=args.controller)
    probes: list[RssProbe] = []

    def factory(cfg: Config, target: np.ndarray, seed: int) -> RssProbe:
        probes.append(RssProbe(cfg, target, seed))
        probes[-1].settle_s = args.settle
        return probes[-1]

    port = free_udp_port()
    log_dir = Path(tempfile.mkdtemp(prefix="rss_flight-"))
    vehicle_cmd = stub_command(port, args.seed, log_dir / "vehicle", False)
    stub = start_stub(vehicle_cmd, log_dir / "stub.log")
    rss_before = rss_bytes()
    try:
        opts = FlyOptions(
            cfg=cfg,
            url=f"udpin:127.0.0.1:{port}",
            seed=args.seed,
            duration_s=args.duration,
            log_dir=log_dir / "fly",
            connect_timeout_s=30.0,
            controller_factory=factory,
        )
        err = io.StringIO()
        result = fly(opts, Output(0, io.StringIO(), err))
    finally:
        stop_stub(stub)
    probe = probes[-1] if probes else None
    if probe is None or probe.first is None or probe.last is None:
        code = result.exit_code
        sys.stderr.write(f"rss_flight: no controlled step (exit {code}): {err.getvalue()}")
        return 1
    (s0, rss0, w0), (s1, rss1, w1) = probe.first, probe.last
    per_step = (rss1 - rss0) / max(1, s1 - s0)
    figures = {
        "exit_code": result.exit_code,
        "controller": args.controller,
        "flown_s": result.summary.get("flown_s"),
        "steps": s1,
        "rss_before_flight_mib": round(rss_before / 2**20, 1),
        "rss_first_step_mib": round(rss0 / 2**20, 1),
        "rss_last_step_mib": round(rss1 / 2**20, 1),
        "growth_bytes_per_step": round(per_step, 2),
        "growth_mib_per_hour": round(per_step * s1 / max(w1 - w0, 1e-9) * 3600 / 2**20, 2),
        "wall_s": round(w1 - w0, 1),
    }
    settled = ""
    if probe.settled is not None and probe.settled[0] < s1:
        s2, rss2, _ = probe.settled
        after = (rss1 - rss2) / (s1 - s2)
        figures["rss_settled_mib"] = round(rss2 / 2**20, 1)
        figures["settled_step"] = s2
        figures["growth_after_settle_bytes_per_step"] = round(after, 2)
        settled = (
            f"; from step {s2} ({args.settle:g} s in, {figures['rss_settled_mib']} MiB): "
            f"{after:.2f} bytes per step"
        )
    print(
        f"RSS {figures['rss_first_step_mib']} MiB at step {s0}, "
        f"{figures['rss_last_step_mib']} MiB at step {s1} ({figures['wall_s']} s of flight): "
        f"{per_step:.2f} bytes per step ({figures['growth_mib_per_hour']} MiB per hour at this "
        f"rate){settled}; exit {result.exit_code}"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2) + "\n", encoding="utf-8")
    return 0 if result.exit_code == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
