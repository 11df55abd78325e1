"""``offboard runs``: list the last flights under runs/ from their run.json files.

Also what fly and demo do with their run folder when the flight ends: it is kept only when the
flight exchanged data with a vehicle (a connection attempt that heard nobody removes the folder
it made), and run.json gets the command line that flew it. A run.json that cannot be read is
listed as unreadable, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import json
import shlex
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from offboard.cli.args import JSON_HELP, positive_int, write_json_output
from offboard.flight.provenance import RUN_JSON

RUNS_DIR = Path("runs")
# What fly writes into its run folder before it hears a vehicle: removed with the folder.
FLY_FILES = (RUN_JSON, "config.toml", "offboard.tlog")


def command_line(args: argparse.Namespace) -> str:
    """The command as typed: ``offboard fly --target ...`` (``args.argv`` kept by cli.parse)."""
    argv = getattr(args, "argv", None)
    if argv is None:
        argv = sys.argv[1:]
    return "offboard " + shlex.join(argv)


def exchanged_data(summary: dict[str, Any]) -> bool:
    """Whether a flight's summary shows that a vehicle answered (heartbeat, telemetry or even
    packets we rejected: those are worth their tlog)."""
    return bool(
        summary.get("autopilot")
        or summary.get("telemetry_samples")
        or summary.get("bad_packets")
        or summary.get("commands_sent")
    )


def remove_run_folder(folder: Path) -> bool:
    """Remove the files fly wrote into ``folder`` and the folder when it is then empty (a file
    of anything else keeps it); True when the folder is gone."""
    for name in FLY_FILES:
        with contextlib.suppress(OSError):
            (folder / name).unlink(missing_ok=True)
    try:
        folder.rmdir()
    except OSError:
        return not folder.exists()
    return True


def note_command(folder: Path, command: str) -> None:
    """Add ``"command": command`` to the folder's run.json (left as it is when unreadable)."""
    path = folder / RUN_JSON
    try:
        run = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(run, dict):
            return
        run["command"] = command
        path.write_text(json.dumps(run, indent=2) + "\n", encoding="utf-8")
    except (OSError, ValueError):
        return


@dataclass(frozen=True)
class RunEntry:
    """One run folder as listed: started_utc ISO 8601, exit_code None when unknown."""

    started_utc: str
    command: str
    vehicle: str
    outcome: str
    exit_code: int | None
    folder: str
    readable: bool = True


def _mtime_utc(path: Path) -> str:
    try:
        t = path.stat().st_mtime
    except OSError:
        t = 0.0
    return _dt.datetime.fromtimestamp(t, _dt.UTC).isoformat(timespec="seconds")


def _text(value: Any, default: str = "-") -> str:
    return value if isinstance(value, str) and value else default


def read_entry(folder: Path) -> RunEntry:
    """The listing of one run folder with a run.json; ``readable`` False when it is not JSON
    of a flight (its fields are then '-')."""
    path = folder / RUN_JSON
    try:
        run = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError) as exc:
        why = "cannot read" if isinstance(exc, OSError) else "not JSON"
        return RunEntry(_mtime_utc(path), "-", "-", f"unreadable run.json ({why})", None,
                        str(folder), readable=False)  # fmt: skip
    if not isinstance(run, dict):
        return RunEntry(_mtime_utc(path), "-", "-", "unreadable run.json (not an object)", None,
                        str(folder), readable=False)  # fmt: skip
    started = _text(run.get("started_utc"), _mtime_utc(path))
    command = _text(run.get("command"), _text(run.get("program"), "-"))
    vehicle = "-"
    v = run.get("vehicle")
    if isinstance(v, dict):
        name = _text(v.get("autopilot"), "?")
        vehicle = f"{name} sys {v.get('system_id', '?')}"
    summary = run.get("summary")
    code: int | None = None
    if isinstance(summary, dict):
        raw = summary.get("exit_code")
        code = raw if isinstance(raw, int) and not isinstance(raw, bool) else None
        outcome = _outcome(summary, code)
    else:
        outcome = "no summary (still flying, or stopped at once)"
    return RunEntry(started, command, vehicle, outcome, code, str(folder))


def _outcome(summary: dict[str, Any], code: int | None) -> str:
    reason = _text(summary.get("reason"), "")
    reached = summary.get("reached")
    tt = summary.get("time_to_target_s")
    if reached is True and isinstance(tt, int | float):
        text = f"reached at {tt:.2f} s"
    elif reached is True:
        text = "reached"
    elif reached is False and summary.get("autopilot"):
        text = "not reached"
    else:
        text = "no flight"
    if reason:
        text += f"; {reason}"
    return f"exit {code if code is not None else '?'}: {text}"


def list_runs(base: Path = RUNS_DIR, last: int | None = None) -> list[RunEntry]:
    """The run folders under ``base`` that hold a run.json, oldest first, the last ``last``."""
    try:
        folders = [p for p in base.iterdir() if p.is_dir() and (p / RUN_JSON).exists()]
    except OSError:
        return []
    entries = sorted((read_entry(p) for p in folders), key=lambda e: (e.started_utc, e.folder))
    return entries[-last:] if last else entries


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--last", type=positive_int, default=10, metavar="N", help="the last N runs (default 10)"
    )
    p.add_argument("--all", action="store_true", help="every run, not only the last N")
    p.add_argument(
        "--dir",
        default=str(RUNS_DIR),
        metavar="DIR",
        help=f"where the runs are (default {RUNS_DIR})",
    )
    p.add_argument("--json", metavar="PATH|-", help=JSON_HELP)


def run(args: argparse.Namespace) -> int:
    base = Path(args.dir)
    entries = list_runs(base, None if args.all else args.last)
    if args.json:
        try:
            write_json_output(args, {"dir": str(base), "runs": [asdict(e) for e in entries]})
        except OSError as exc:
            sys.stderr.write(f"offboard runs: error: cannot write {args.json}: {exc}\n")
            return 1
    if not entries:
        print(f"no runs with a run.json under {base}/")
        return 0
    print(f"{'started (UTC)':25s} {'vehicle':16s} {'outcome':40s} command / folder")
    for e in entries:
        print(f"{e.started_utc:25s} {e.vehicle:16s} {e.outcome:40s} {e.command}")
        print(f"{'':25s} {'':16s} {'':40s} {e.folder}")
    return 0
