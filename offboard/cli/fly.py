"""``offboard fly``: take a vehicle into offboard control and fly the PF-MPC core to a target.

The command-line side: flags, their checks, the exit code. The flight itself is in
``offboard.fly``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from offboard.cli.args import (
    JSON_HELP,
    UsageError,
    add_model_arguments,
    config_from_args,
    json_to_stdout,
    parse_vec3,
    positive_float,
    seed,
    thrust_scale_given,
    write_json_output,
)
from offboard.cli.runs import command_line, exchanged_data, note_command, remove_run_folder
from offboard.config import PAPER_TARGET_NED_M, Config, with_overrides
from offboard.flight.options import DEFAULT_URL, FlyOptions
from offboard.interfaces import CommandSource
from offboard.link.connection import LinkError, normalize_url, signing_key

if TYPE_CHECKING:  # offboard.fly (the live loop, the link) is imported when a flight starts
    from offboard.fly import FlightResult


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """Flags that fly and demo share."""

    p.add_argument("--seed", type=seed, default=0, help="seed of the controller (default 0)")
    add_model_arguments(p)
    p.add_argument("--log", metavar="DIR", help="log directory (default runs/<timestamp>/)")
    p.add_argument("--json", metavar="PATH|-", help=JSON_HELP)
    p.add_argument("--land", action="store_true", help="land and disarm at the end")
    p.add_argument(
        "--control-rate",
        type=positive_float,
        metavar="HZ",
        help="telemetry rate asked of the vehicle (default 1/dt_s = 100 Hz)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quiet", action="store_true", help="print nothing but errors")
    g.add_argument("--verbose", action="store_true", help="also print vehicle messages and retries")


def add_arguments(p: argparse.ArgumentParser) -> None:

    p.add_argument(
        "--connect",
        default=DEFAULT_URL,
        metavar="URL",
        help=f"pymavlink or MAVSDK-style connection (default {DEFAULT_URL})",
    )
    p.add_argument(
        "--target",
        type=parse_vec3,
        required=True,
        metavar="N,E,D",
        help="target in local NED metres, e.g. 20,0,-5 or -10,5,-3 (required: no flight "
        "nobody asked for)",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="vehicle seconds to fly from entering offboard (default: until Ctrl-C)",
    )
    p.add_argument(
        "--connect-timeout",
        type=positive_float,
        default=10.0,
        metavar="S",
        help="seconds to wait for the autopilot's heartbeat (default 10)",
    )
    p.add_argument(
        "--system-id",
        type=int,
        metavar="ID",
        help="fly this autopilot system id (default: the first autopilot heard)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="the vehicle is a lockstep simulator (sitl-stub --lockstep): run the session's "
        "timers on its clock, so the same seed flies the same flight",
    )
    p.add_argument(
        "--identify",
        action="store_true",
        help="excitation flight for offboard identify: the pid controller holds the target "
        "while doublets on thrust and each body rate in turn are added (its commands are not "
        "those of a replay)",
    )
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key, 32 raw bytes")
    p.add_argument(
        "--signing-passphrase",
        metavar="TEXT",
        help="MAVLink 2 signing key as SHA-256 of TEXT (as MAVProxy)",
    )
    p.add_argument(
        "--plot",
        action="store_true",
        help="after the flight, write flight.png and commands.png in the log directory (with "
        "the true path when the stub's truth.csv is there; needs matplotlib)",
    )
    add_common_arguments(p)


def options_from_args(args: argparse.Namespace) -> FlyOptions:
    """FlyOptions from parsed flags; UsageError for a bad value."""

    cfg = config_from_args(args)
    url = getattr(args, "connect", DEFAULT_URL)
    try:
        normalize_url(url)
        key = signing_key(
            getattr(args, "signing_key", None), getattr(args, "signing_passphrase", None)
        )
    except LinkError as exc:
        raise UsageError(str(exc)) from None
    sysid = getattr(args, "system_id", None)
    if sysid is not None and not 1 <= sysid <= 255:
        raise UsageError(f"--system-id must be within 1..255, got {sysid}")
    if args.seed < 0:
        raise UsageError(f"--seed must be a non-negative integer, got {args.seed}")
    factory = None
    if getattr(args, "identify", False):
        if cfg.controller != "pid" and getattr(args, "controller", None) not in (None, "pid"):
            raise UsageError("--identify flies the pid controller; leave out --controller")
        cfg = with_overrides(cfg, controller="pid")
        factory = _excitation_factory
    return FlyOptions(
        controller_factory=factory,
        cfg=cfg,
        url=url,
        target_ned_m=getattr(args, "target", PAPER_TARGET_NED_M),
        seed=args.seed,
        duration_s=getattr(args, "duration", None),
        log_dir=Path(args.log) if args.log else None,
        json_path=Path(args.json) if args.json and not json_to_stdout(args) else None,
        land=args.land,
        key=key,
        connect_timeout_s=getattr(args, "connect_timeout", 10.0),
        control_rate_hz=args.control_rate,
        system_id=sysid,
        thrust_scale_given=thrust_scale_given(args),
        verbosity=0 if args.quiet else (2 if args.verbose else 1),
        lockstep=bool(getattr(args, "lockstep", False)),
    )


def _excitation_factory(cfg: Config, target: np.ndarray, seed: int) -> CommandSource:
    from offboard.controller import make_controller
    from offboard.identify import Excitation

    return Excitation(make_controller(cfg, target, seed), cfg.vehicle.max_rate_rad_s)


def run(args: argparse.Namespace) -> int:
    opts = options_from_args(args)
    from offboard.fly import fly
    from offboard.plots.output import plot_run_folder

    result = fly(opts)
    finish_flight(args, result, own_log_dir=args.log is None)
    if getattr(args, "plot", False) and result.log_dir is not None and result.log_dir.exists():
        note = plot_run_folder(result.log_dir)
        if not args.quiet:
            print(note)
    return result.exit_code


def finish_flight(args: argparse.Namespace, result: FlightResult, own_log_dir: bool) -> None:
    """After a flight: the run folder is kept only when the flight exchanged data (one we
    made ourselves is removed otherwise, else it notes the command line), and --json - prints
    the summary."""
    if result.log_dir is not None:
        if own_log_dir and not exchanged_data(result.summary):
            if remove_run_folder(result.log_dir) and not args.quiet:
                print(f"no vehicle answered: run folder {result.log_dir} removed")
        else:
            note_command(result.log_dir, command_line(args))
    if json_to_stdout(args):
        write_json_output(args, result.summary)
