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
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from offboard import __version__
from offboard.config import Config, ConfigError, config_from_record, config_to_dict
from offboard.platform_info import fingerprint

Vec3 = tuple[float, float, float]
PROGRAM = "offboard fly"
RUN_JSON = "run.json"
UNUSABLE = "_unusable"
"""The key find_run_json puts the reason under when a run.json is there but cannot be read."""
_BANNER = re.compile(
    r"^offboard (\S+) seed=(-?\d+) target=([-+0-9.eE]+),([-+0-9.eE]+),([-+0-9.eE]+)"
)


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
        n, e, d = (float(x) for x in m.group(3, 4, 5))
    except ValueError:
        return None
    return int(m.group(2)), (n, e, d)


def banner_version(text: str) -> str | None:
    """The offboard version a banner names, or None when ``text`` is not one."""
    m = _BANNER.match(text)
    return m.group(1) if m is not None else None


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
    # offboard.platform_info.fingerprint: the backend run (and why not numba's, when not),
    # numpy/numba versions, numba's CPU target, SIMD, BLAS core and threads; written when None.
    # Replay demands bit-equality only on an equal platform.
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
            "platform": self.platform or fingerprint(self.config.backend, self.config.controller),
        }

    @classmethod
    def from_json(cls, run: dict[str, Any], default_ids: tuple[int, int]) -> RunRecord:
        """The record of a parsed run.json; RunRecordError (one line) names what is wrong.

        Strict: seed a non-negative integer, target_ned_m three finite numbers, source ids
        integers 0..255 (absent: ``default_ids``), config a table of the --config schema whose
        controller fits in memory. Nothing else is raised, whatever the JSON holds.
        """
        if not isinstance(run, dict):
            raise RunRecordError(f"run.json must hold an object, got {type(run).__name__}")
        if UNUSABLE in run:
            raise RunRecordError(str(run[UNUSABLE]))
        raw_cfg = run.get("config", {})
        if raw_cfg is None:
            raw_cfg = {}
        if not isinstance(raw_cfg, dict):
            raise RunRecordError(f"config must be a table, got {_short(raw_cfg)}")
        try:
            version = run.get("version")
            cfg = config_from_record(raw_cfg, version if isinstance(version, str) else None)
        except ConfigError as exc:
            raise RunRecordError(str(exc)) from None
        if "seed" not in run:
            raise RunRecordError("no seed")
        seed = run["seed"]
        if not _is_int(seed) or seed < 0:
            raise RunRecordError(f"seed must be a non-negative integer, got {_short(seed)}")
        target = run.get("target_ned_m")
        if not (
            isinstance(target, list)
            and len(target) == 3
            and all(_is_number(x) and math.isfinite(x) for x in target)
        ):
            raise RunRecordError(f"target_ned_m must be three finite numbers, got {_short(target)}")
        n, e, d = (float(x) for x in target)
        sysid = run.get("source_system", default_ids[0])
        compid = run.get("source_component", default_ids[1])
        for name, value in (("source_system", sysid), ("source_component", compid)):
            if not _is_int(value) or not 0 <= value <= 255:
                raise RunRecordError(f"{name} must be an integer 0..255, got {_short(value)}")
        return cls(
            seed=int(seed),
            target_ned_m=(n, e, d),
            config=cfg,
            source_system=int(sysid),
            source_component=int(compid),
            tlog=str(run.get("tlog", "")),
            version=str(run.get("version", "")),
            platform=run["platform"] if isinstance(run.get("platform"), dict) else None,
        )


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _short(x: Any, limit: int = 60) -> str:
    text = repr(x)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _utc_now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def write_json(path: Path, data: Any) -> None:
    """``data`` as indented JSON (run.json, a --json summary)."""
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")


def find_run_json(tlog_path: Path) -> dict[str, Any] | None:
    """The run.json of ``offboard fly`` beside a tlog, parsed; None when there is none (or it
    is another program's). A run.json that is there but cannot be used (not a regular file,
    over ``resources.MAX_TEXT_INPUT_BYTES``, unreadable, not JSON, nested too deeply, not an
    object) comes back as ``{"program": PROGRAM, UNUSABLE: reason}``: ``RunRecord.from_json``
    raises RunRecordError with the reason, so replay warns once and goes on without it."""
    from offboard import resources

    path = tlog_path.parent / RUN_JSON
    if not os.path.lexists(path):
        return None
    try:
        raw = resources.read_input_bytes(path, "run.json", resources.MAX_TEXT_INPUT_BYTES)
        run = json.loads(raw.decode("utf-8"))
    except resources.InputFileError as exc:
        return _unusable(str(exc))
    except UnicodeDecodeError:
        return _unusable(f"{path}: not UTF-8 text")
    except ValueError as exc:  # json.JSONDecodeError
        return _unusable(f"{path}: not JSON ({exc})")
    except RecursionError:
        return _unusable(f"{path}: nested too deeply")
    if not isinstance(run, dict):
        return _unusable(f"{path}: holds {type(run).__name__}, not an object")
    if run.get("program") != PROGRAM:
        return None
    return run


def _unusable(reason: str) -> dict[str, Any]:
    return {"program": PROGRAM, UNUSABLE: reason}


def run_json_applies(run: dict[str, Any], tlog_path: Path, seen_banner: str | None) -> bool:
    """run.json describes this log: it names the file, or the log's banner has its seed and
    target (the stub's own vehicle.tlog of the same flight, say). An unusable run.json
    applies (so that its reason is reported)."""
    if UNUSABLE in run or run.get("tlog") == tlog_path.name:
        return True
    parsed = parse_banner(seen_banner) if seen_banner else None
    if parsed is None:
        return False
    try:
        target = run["target_ned_m"]
        return parsed == (int(run["seed"]), tuple(float(x) for x in target))
    except (KeyError, TypeError, ValueError, OverflowError):
        return False
