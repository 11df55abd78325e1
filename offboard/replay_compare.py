"""What-if replay: a replay whose setup differs from the recorded flight's, and how far it goes.

``offboard replay own.tlog --controller pid`` (or ``--seed``, ``--particles``, ``--config``,
``--profile``, ``--target``) does not reproduce the flight: it asks what the controller would
have done. Exactness is judged only when the setup equals the recorded one (run.json beside the
log, else the banner's seed and target); otherwise the replay is a *what-if*: the commands are
compared channel by channel (max and RMS of computed - recorded) and the model predicts both
paths, the recorded setup's and the what-if's, flown closed-loop by ``offboard simulate`` from
the flight's first controlled position for the flight's controlled span (at most
``PREDICT_MAX_S``), so they differ by the setup alone (and by the simulated noise when the
seed is what changed).

Pure functions: the recorded setup in, figures (JSON-ready dicts) out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offboard.config import Config, config_to_dict
from offboard.flight.provenance import RunRecord, RunRecordError, parse_banner

Vec3 = tuple[float, float, float]
CHANNELS = ("thrust", "p_rad_s", "q_rad_s", "r_rad_s")  # thrust 0..1, body rates FRD rad/s
PREDICT_MAX_S = 60.0  # simulated seconds of the predicted paths, at most


@dataclass(frozen=True)
class RecordedSetup:
    """What the log says the flight ran with; None where the log does not say (a banner has
    seed and target only). origin: "run.json", "banner" or "none"."""

    cfg: Config | None
    seed: int | None
    target_ned_m: Vec3 | None
    origin: str


def recorded_setup(
    run: dict[str, Any] | None, banner: str | None, own: tuple[int, int]
) -> RecordedSetup:
    """The recorded setup from run.json (when usable), else the banner, else nothing."""
    if run is not None:
        try:
            rec = RunRecord.from_json(run, own)
            return RecordedSetup(rec.config, rec.seed, rec.target_ned_m, "run.json")
        except RunRecordError:
            pass
    parsed = parse_banner(banner) if banner else None
    if parsed is not None:
        return RecordedSetup(None, parsed[0], parsed[1], "banner")
    return RecordedSetup(None, None, None, "none")


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_changes(recorded: Config, used: Config) -> list[str]:
    """'key old -> new' for each configuration value that differs, in field order."""
    a, b = _flat(config_to_dict(recorded)), _flat(config_to_dict(used))
    return [f"{k} {a[k]!r} -> {b[k]!r}" for k in a if a[k] != b.get(k)]


def setup_changes(
    recorded: RecordedSetup, cfg: Config, seed: int, target_ned_m: Sequence[float]
) -> list[str]:
    """What the replay's setup changes against the recorded one: empty when it replays the
    flight as recorded (or when the log records no setup to differ from)."""
    changes: list[str] = []
    if recorded.cfg is not None:
        changes.extend(config_changes(recorded.cfg, cfg))
    if recorded.seed is not None and recorded.seed != seed:
        changes.append(f"seed {recorded.seed} -> {seed}")
    if recorded.target_ned_m is not None:
        used = tuple(float(x) for x in target_ned_m)
        if used != tuple(float(x) for x in recorded.target_ned_m):
            changes.append(f"target_ned_m {list(recorded.target_ned_m)} -> {list(used)}")
    return changes


@dataclass
class ChannelDeviation:
    """computed - recorded over the compared commands of one channel: max |d| and RMS."""

    max: float = 0.0
    rms: float = 0.0

    def to_json(self) -> dict[str, float]:
        return {"max": self.max, "rms": self.rms}


def command_deviation(computed: np.ndarray, recorded: np.ndarray) -> dict[str, ChannelDeviation]:
    """Per channel (thrust, p, q, r) deviation of computed (K, 4) from recorded (K, 4) commands;
    rows with a non-finite value are left out."""
    c = np.asarray(computed, dtype=float).reshape(-1, 4)
    r = np.asarray(recorded, dtype=float).reshape(-1, 4)
    d = c - r
    ok = np.all(np.isfinite(d), axis=1)
    d = d[ok]
    out: dict[str, ChannelDeviation] = {}
    for i, name in enumerate(CHANNELS):
        col = np.abs(d[:, i])
        if col.size:
            out[name] = ChannelDeviation(float(col.max()), float(np.sqrt(np.mean(col**2))))
        else:
            out[name] = ChannelDeviation()
    return out


@dataclass
class PredictedPaths:
    """The recorded setup and the what-if flown on the model from the same start, same truth
    seed. path_difference: |p_whatif(t) - p_recorded_setup(t)| in m, max and RMS."""

    start_ned_m: Vec3
    duration_s: float
    capped: bool
    recorded_setup: dict[str, Any]
    what_if: dict[str, Any]
    path_difference_max_m: float
    path_difference_rms_m: float
    what_if_path_ned_m: list[list[float]] = field(default_factory=list)  # every 0.1 s

    def to_json(self) -> dict[str, Any]:
        return {
            "model": "offboard simulate from the first controlled position, at rest",
            "start_ned_m": list(self.start_ned_m),
            "duration_s": self.duration_s,
            "capped_at_s": PREDICT_MAX_S if self.capped else None,
            "recorded_setup": self.recorded_setup,
            "what_if": self.what_if,
            "path_difference_m": {
                "max": self.path_difference_max_m,
                "rms": self.path_difference_rms_m,
            },
            "what_if_path_ned_m": self.what_if_path_ned_m,
        }


def _outcome(summary: dict[str, Any]) -> dict[str, Any]:
    return {
        "reached": summary["reached"],
        "time_to_target_s": summary["time_to_target_s"],
        "final_distance_m": summary["final_distance_m"],
    }


def predict_paths(
    recorded_cfg: Config,
    recorded_seed: int,
    recorded_target: Vec3,
    cfg: Config,
    seed: int,
    target: Vec3,
    start_ned_m: Vec3,
    span_s: float,
) -> PredictedPaths:
    """Fly both setups on the model for span_s (at most PREDICT_MAX_S, at least one step).
    Each flies with its own seed (simulate's one seed draws truth and controller), so a --seed
    what-if also meets other simulated noise; every other change meets the same."""
    from offboard.simulate import simulate

    capped = span_s > PREDICT_MAX_S
    duration = min(max(span_s, cfg.dt_s), PREDICT_MAX_S)
    base = simulate(recorded_cfg, recorded_target, recorded_seed, duration, start_ned_m)
    what = simulate(cfg, target, seed, duration, start_ned_m)
    n = min(len(base.t_s), len(what.t_s))
    diff = np.linalg.norm(what.true_ned_m[:n] - base.true_ned_m[:n], axis=1)
    finite = diff[np.isfinite(diff)]
    every = max(1, round(0.1 / cfg.dt_s))
    path = [[round(float(x), 3) for x in p] for p in what.true_ned_m[::every]]
    return PredictedPaths(
        start_ned_m=start_ned_m,
        duration_s=float(duration),
        capped=capped,
        recorded_setup=_outcome(base.summary),
        what_if=_outcome(what.summary),
        path_difference_max_m=float(finite.max()) if finite.size else math.nan,
        path_difference_rms_m=float(np.sqrt(np.mean(finite**2))) if finite.size else math.nan,
        what_if_path_ned_m=path,
    )


def what_if_lines(
    changes: list[str], dev: dict[str, ChannelDeviation], paths: PredictedPaths | None
) -> list[str]:
    """The terminal's account of a what-if replay."""
    lines = [f"what-if replay ({'; '.join(changes)}): the commands are not expected to match"]
    cells = ", ".join(f"{name} max {d.max:.3g} rms {d.rms:.3g}" for name, d in dev.items())
    lines.append(f"  commands - recorded: {cells}")
    if paths is not None:
        a, b = paths.recorded_setup, paths.what_if

        def said(o: dict[str, Any]) -> str:
            tt = o["time_to_target_s"]
            reach = f"reached at {tt:.2f} s" if o["reached"] and tt is not None else "not reached"
            return f"{reach}, final distance {o['final_distance_m']:.2f} m"

        lines.append(
            f"  predicted on the model over {paths.duration_s:.1f} s from "
            f"{tuple(round(x, 2) for x in paths.start_ned_m)}: recorded setup {said(a)}; "
            f"what-if {said(b)}; paths differ by max {paths.path_difference_max_m:.2f} m, "
            f"RMS {paths.path_difference_rms_m:.2f} m"
        )
    return lines
