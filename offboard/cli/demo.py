"""``offboard demo``: fly the paper's scenario against the bundled stub vehicle, no set-up needed.

The command-line side: flags, the words on the terminal, the exit code. The work itself is in
``offboard.demo``.
"""

from __future__ import annotations

import argparse
import signal

import numpy as np

from offboard.cli.args import positive_float
from offboard.cli.fly import add_common_arguments, finish_flight, options_from_args
from offboard.config import PAPER_TARGET_NED_M
from offboard.demo import (
    EXIT_STUB,
    LOCKSTEP_PATIENCE_S,
    free_udp_port,
    start_stub,
    stop_stub,
    stub_command,
    tail,
)
from offboard.flight import collector
from offboard.flight.options import default_log_dir
from offboard.flight.terminal import Output


def add_arguments(p: argparse.ArgumentParser) -> None:

    p.add_argument(
        "--lockstep",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the stub advances time only when our setpoint answers its telemetry "
        "(fast, reproducible; default on)",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        default=20.0,
        metavar="S",
        help="vehicle seconds to fly from entering offboard (default 20)",
    )
    p.add_argument(
        "--plot",
        action="store_true",
        help="write flight.png and commands.png in the log directory (needs matplotlib)",
    )
    add_common_arguments(p)


def run(args: argparse.Namespace) -> int:
    args.connect = "udpin:127.0.0.1:14540"  # replaced below by a free port
    opts = options_from_args(args)
    opts.target_ned_m = PAPER_TARGET_NED_M
    opts.connect_timeout_s = 30.0  # the stub process needs a moment to start
    out = Output(opts.verbosity, prefix="offboard demo")
    log_dir = opts.log_dir or default_log_dir()
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        out.error(f"cannot create the log directory {log_dir}: {exc.strerror or exc}")
        return EXIT_STUB
    opts.log_dir = log_dir
    opts.lockstep = args.lockstep
    # the stub is the paper's vehicle: its hover thrust is known, not a prior to read from it
    opts.thrust_scale_given = True
    opts.lockstep_stall_s = LOCKSTEP_PATIENCE_S
    port = free_udp_port()
    opts.url = f"udpin:127.0.0.1:{port}"
    cmd = stub_command(port, opts.seed, log_dir, args.lockstep)
    out.line(
        f"starting the stub vehicle ({'lockstep' if args.lockstep else 'real time'}) "
        f"on udp 127.0.0.1:{port}"
    )
    stub_log = log_dir / "vehicle.log"
    # The stub starts first: its interpreter and imports run while the controller is built
    # (and its kernel loaded) here, on the other core. In lockstep its clock stands still until
    # our first packet, so the flight is the same whichever of the two is ready first.
    try:
        proc = start_stub(cmd, stub_log)
    except OSError as exc:
        out.error(f"cannot start the stub vehicle: {exc.strerror or exc}")
        return EXIT_STUB
    try:
        # What the flight needs is imported now, while the stub's interpreter starts on the
        # other core: the controller (numba and its kernels), the live loop, the link; with the
        # garbage collector paused (offboard.flight.collector).
        with collector.paused():
            from offboard.controller import make_controller
            from offboard.fly import fly

            controller = make_controller(
                opts.cfg, np.asarray(opts.target_ned_m, dtype=float), opts.seed
            )
        built_for = opts.cfg  # fly may rebuild it for the vehicle's hover thrust (no --profile)
        opts.controller_factory = lambda cfg, target, seed: (
            controller if cfg == built_for else make_controller(cfg, target, seed)
        )
        if proc.poll() is not None:
            out.error(f"the stub vehicle exited at once ({proc.returncode}): {tail(stub_log)}")
            return EXIT_STUB
        result = fly(opts, out)
    finally:
        code = stop_stub(proc)
    if code not in (0, None, -signal.SIGINT, 130):
        out.warning(f"the stub vehicle ended with {code}: {tail(stub_log)}")
    if args.plot:
        from offboard.plots.output import plot_run_folder

        out.line(plot_run_folder(log_dir))
    out.line(f"vehicle records: {log_dir / 'vehicle.tlog'}, {log_dir / 'truth.csv'}")
    finish_flight(args, result, own_log_dir=False)  # the stub's records stay for a diagnosis
    return result.exit_code
