"""Where a flight came from: the banner it sends and the run.json it writes, with their readers.

A flight by ``offboard fly`` announces ``offboard VERSION seed=S target=N,E,D`` as a STATUSTEXT
(it lands in every tlog of the link, ours and the vehicle's) and writes ``run.json`` beside its
tlog: everything needed to build the same controller again. ``offboard replay`` reads both back
through this module, so writer and reader cannot drift apart.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from offboard import __version__
from offboard.config import Config, ConfigError, config_from_dict, config_to_dict
from offboard.platform_info import fingerprint

Vec3 = tuple[float, float, float]
PROGRAM = "offboard fly"
RUN_JSON = "run.json"
_BANNER = re.compile(r"^offboard \S+ seed=(-?\d+) target=([-+0-9.eE]+),([-+0-9.eE]+),([-+0-9.eE]+)")


class RunRecordError(ValueError):
    """A run.json that does not describe a flight we can rebuild (one line, names the field)."""


def banner(seed: int, target_ned_m: Vec3, version: str = __version__) -> str:
    """The STATUSTEXT a flight announces itself with (kept under MAVLink's 50 bytes for the
    usual targets; the reader accepts what was cut only when all three numbers survived)."""
    tgt = ",".join(f"{x:g}" for x in target_ned_m)
    return f"offboard {version} seed={seed} target={tgt}"


def parse_banner(text: str) -> tuple[int, Vec3] | None:
    """(seed, target) from a banner, or None when ``text`` is not one."""
    m = _BANNER.match(text)
    if m is None:
        return None
    try:
        n, e, d = (float(x) for x in m.group(2, 3, 4))
    except ValueError:
        return None
    return int(m.group(1)), (n, e, d)


@dataclass(frozen=True)
class RunRecord:
    """What run.json holds before the flight: enough to rebuild the controller exactly.

    target_ned_m: local NED m. control_rate_hz: telemetry rate asked of the vehicle.
    source_system / source_component: the MAVLink ids our packets carry.
    """

    seed: int
    target_ned_m: Vec3
    config: Config
    source_system: int
    source_component: int
    control_rate_hz: float | None = None
    connect: str | None = None
    duration_s: float | None = None
    land: bool = False
    signed: bool = False
    tlog: str = "offboard.tlog"
    version: str = __version__
    started_utc: str | None = None
    # offboard.platform_info.fingerprint: backend, numpy/numba versions, SIMD, BLAS core and
    # threads; written when None. Replay demands bit-equality only on an equal platform.
    platform: dict[str, Any] | None = None

    def banner(self) -> str:
        return banner(self.seed, self.target_ned_m, self.version)

    def to_json(self) -> dict[str, Any]:
        return {
            "program": PROGRAM,
            "version": self.version,
            "controller": "offboard.controller.make_controller",
            "seed": self.seed,
            "target_ned_m": [float(x) for x in self.target_ned_m],
            "config": config_to_dict(self.config),
            "control_rate_hz": self.control_rate_hz,
            "connect": self.connect,
            "source_system": self.source_system,
            "source_component": self.source_component,
            "duration_s": self.duration_s,
            "land": self.land,
            "signed": self.signed,
            "tlog": self.tlog,
            "started_utc": self.started_utc or _utc_now(),
            "platform": self.platform or fingerprint(self.config.backend),
        }

    @classmethod
    def from_json(cls, run: dict[str, Any], default_ids: tuple[int, int]) -> RunRecord:
        """The record of a parsed run.json; RunRecordError names what is wrong."""
        try:
            cfg = config_from_dict(run.get("config") or {})
        except ConfigError as exc:
            raise RunRecordError(str(exc)) from None
        try:
            seed = int(run["seed"])
            n, e, d = (float(x) for x in run["target_ned_m"])
            sysid = int(run.get("source_system", default_ids[0]))
            compid = int(run.get("source_component", default_ids[1]))
        except (KeyError, TypeError, ValueError) as exc:
            raise RunRecordError(f"{type(exc).__name__}: {exc}") from None
        if not all(math.isfinite(x) for x in (n, e, d)):
            raise RunRecordError(f"target_ned_m is not finite: {run['target_ned_m']!r}")
        return cls(
            seed=seed,
            target_ned_m=(n, e, d),
            config=cfg,
            source_system=sysid,
            source_component=compid,
            tlog=str(run.get("tlog", "")),
            version=str(run.get("version", "")),
            platform=run["platform"] if isinstance(run.get("platform"), dict) else None,
        )


def _utc_now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def write_json(path: Path, data: Any) -> None:
    """``data`` as indented JSON (run.json, a --json summary)."""
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")


def find_run_json(tlog_path: Path) -> dict[str, Any] | None:
    """The run.json of ``offboard fly`` beside a tlog, parsed, else None."""
    try:
        run = json.loads((tlog_path.parent / RUN_JSON).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(run, dict) or run.get("program") != PROGRAM:
        return None
    return run


def run_json_applies(run: dict[str, Any], tlog_path: Path, seen_banner: str | None) -> bool:
    """run.json describes this log: it names the file, or the log's banner has its seed and
    target (the stub's own vehicle.tlog of the same flight, say)."""
    if run.get("tlog") == tlog_path.name:
        return True
    parsed = parse_banner(seen_banner) if seen_banner else None
    if parsed is None:
        return False
    try:
        return parsed == (int(run["seed"]), tuple(float(x) for x in run["target_ned_m"]))
    except (KeyError, TypeError, ValueError):
        return False
