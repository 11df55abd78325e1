"""FlightTraces from what each command has: a headless simulation, a replay, a run folder.

A run folder is what ``offboard fly`` (and the demo) leave: ``run.json``, ``offboard.tlog`` and,
when the vehicle was the stub, its ``truth.csv``. The controller's estimate is not on the wire:
it is recomputed by replaying the controlled samples through a fresh controller with the
recorded configuration and seed (the replay reproduces the flight's commands exactly).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from offboard.config import Config
from offboard.plots import PlotError
from offboard.plots.trace import FlightTrace, Series, reached_time

TRUTH_CSV = "truth.csv"


def trace_from_sim(result: Any, cfg: Config, title: str = "offboard simulate") -> FlightTrace:
    """A trace of ``offboard.simulate.SimResult`` (time origin: the start of the simulation)."""
    s = result.summary
    t = np.asarray(result.t_s, dtype=float)
    sent = np.asarray(result.sent, dtype=bool)
    return FlightTrace(
        title=f"{title}: {s['controller']}, seed {s['seed']}",
        target_ned_m=np.asarray(s["target_ned_m"], dtype=float),
        paths=(
            Series(t, np.asarray(result.true_ned_m), "true path"),
            Series(t, np.asarray(result.meas_ned_m), "measured"),
            Series(t, np.asarray(result.est_ned_m), "estimate (filter)"),
        ),
        cmd_t_s=t[sent],
        thrust=np.asarray(result.commands)[sent, 0],
        rates_frd_rad_s=np.asarray(result.commands)[sent, 1:4],
        hover_thrust=cfg.vehicle.hover_thrust,
        max_rate_rad_s=np.asarray(cfg.vehicle.max_rate_rad_s, dtype=float),
        reached_s=s.get("time_to_target_s"),
    )


def trace_from_replay(
    rows: list[Any], target_ned_m: tuple[float, float, float], cfg: Config, title: str
) -> FlightTrace:
    """A trace of ``offboard.replay`` rows: lines broken at telemetry gaps, t = 0 at the first
    sample the replayed controller answered (else the first sample); boot time in the label."""
    if not rows:
        raise PlotError("nothing to plot: no samples")
    t_boot = np.array([r.sample.obs.t_s for r in rows], dtype=float)
    ran = [i for i, r in enumerate(rows) if r.ran]
    t0 = float(t_boot[ran[0]] if ran else t_boot[0])
    t = t_boot - t0
    meas = np.array([r.sample.obs.pos_ned_m for r in rows], dtype=float)
    paths = [Series(t, meas, "reported position (LOCAL_POSITION_NED)")]
    est_rows = [i for i in ran if rows[i].estimate is not None]
    if est_rows:
        est = np.array([rows[i].estimate[:3] for i in est_rows], dtype=float)
        paths.append(Series(t[est_rows], est, "estimate (replayed filter)"))
    cmd_rows = [i for i in ran if rows[i].computed is not None]
    cmds = np.array(
        [[rows[i].computed.thrust, *rows[i].computed.rates_frd_rad_s] for i in cmd_rows],
        dtype=float,
    ).reshape(-1, 4)
    target = np.asarray(target_ned_m, dtype=float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else cfg.dt_s
    controlled = t[ran] if ran else t
    pos = meas[ran] if ran else meas
    return FlightTrace(
        title=title,
        target_ned_m=target,
        paths=tuple(paths),
        cmd_t_s=t[cmd_rows],
        thrust=cmds[:, 0],
        rates_frd_rad_s=cmds[:, 1:4],
        hover_thrust=cfg.vehicle.hover_thrust,
        max_rate_rad_s=np.asarray(cfg.vehicle.max_rate_rad_s, dtype=float),
        reached_s=reached_time(controlled, pos, target, dt),
        t0_boot_s=t0,
        break_gaps=True,
    )


def read_truth_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t_s (N,) stub boot time s, pos_ned_m (N, 3)) of a stub's truth.csv; rows that do not
    parse are skipped. PlotError when the file cannot be read or has no position columns."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise PlotError(f"cannot read {path}: {exc.strerror or exc}") from None
    out: list[tuple[float, float, float, float]] = []
    for r in rows:
        try:
            vals = tuple(float(r[k]) for k in ("t_s", "pos_n_m", "pos_e_m", "pos_d_m"))
        except (KeyError, TypeError, ValueError):
            continue
        if all(math.isfinite(v) for v in vals):
            out.append(vals)  # type: ignore[arg-type]
    if not out:
        raise PlotError(f"{path}: no rows with t_s, pos_n_m, pos_e_m, pos_d_m")
    a = np.asarray(out, dtype=float)
    return a[:, 0], a[:, 1:4]


def trace_from_run_folder(folder: Path) -> FlightTrace:
    """The trace of a flight's run folder (run.json, offboard.tlog, truth.csv when present).

    PlotError (one line) when the folder has no usable run.json or tlog, or no controlled
    sample."""
    from offboard.flight.provenance import RUN_JSON, RunRecord, RunRecordError
    from offboard.link import convert
    from offboard.link.tlog import read_flight
    from offboard.replay import replay_samples

    try:
        run = json.loads((folder / RUN_JSON).read_text(encoding="utf-8"))
        rec = RunRecord.from_json(run, (convert.OWN_SYSTEM_ID, convert.OWN_COMPONENT_ID))
    except (OSError, ValueError, RunRecordError) as exc:
        raise PlotError(f"{folder / RUN_JSON}: {exc}") from None
    tlog = folder / rec.tlog
    try:
        samples = read_flight(tlog, rec.source_system, rec.source_component)
    except OSError as exc:
        raise PlotError(f"cannot read {tlog}: {exc.strerror or exc}") from None
    if not any(s.controlled for s in samples):
        raise PlotError(f"{tlog}: no sample was answered by the controller: nothing to plot")
    outcome = replay_samples(samples, rec.config, rec.target_ned_m, rec.seed, only_controlled=True)
    rows = outcome.rows
    # the flight's own commands (as recorded), not the replay's: they are what was flown
    for r in rows:
        if r.ran and r.sample.recorded is not None:
            r.computed = r.sample.recorded
    summary = run.get("summary") or {}
    trace = trace_from_replay(rows, rec.target_ned_m, rec.config, _title(run, folder))
    paths = list(trace.paths)
    truth = folder / TRUTH_CSV
    if truth.exists():
        t_truth, pos = read_truth_csv(truth)
        t0 = trace.t0_boot_s or 0.0
        t_begin = t0 + float(min(s.t_s[0] for s in trace.paths))
        t_end = t0 + float(max(s.t_s[-1] for s in trace.paths))
        keep = (t_truth >= t_begin - 1e-9) & (t_truth <= t_end + 1e-9)
        if keep.any():
            paths.insert(0, Series(t_truth[keep] - t0, pos[keep], "true path (truth.csv)"))
    reached = summary.get("time_to_target_s", trace.reached_s) if summary else trace.reached_s
    return FlightTrace(
        **{
            **trace.__dict__,
            "paths": tuple(paths),
            "reached_s": reached,
            "break_gaps": True,
        }
    )


def _title(run: dict[str, Any], folder: Path) -> str:
    ctrl = (run.get("config") or {}).get("controller", "?")
    who = (run.get("vehicle") or {}).get("autopilot") or "vehicle"
    return (
        f"{run.get('program', 'offboard fly')} ({who}): {ctrl}, seed {run.get('seed')} — {folder}"
    )
