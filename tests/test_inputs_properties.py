"""Issue 12, item 7, as properties (hypothesis): whatever a config file, a run.json or a tlog holds,
the loaders and the commands answer with a value or one line (exit 2), never a traceback, never a
hang, within the memory the estimate allows.

- config: random TOML documents over the schema's keys and unknown ones, with huge integers,
  NaN, infinities, strings, lists and nesting; and random text.
- run.json: each field of a real flight's run.json replaced by random JSON. The rule (decided
  in ``offboard.replay.build_setup``): a run.json that cannot be used is "no setup recorded",
  said in one warning line, and the replay goes on from the banner and the flags.
- tlogs: byte flips, truncations, spliced garbage, zeroed regions, reversed and duplicated
  records, through ``offboard replay``, its scanner and ``sitl-stub --replay``'s reader.

The CLI runs in-process (``offboard.cli.main``) to keep this fast; examples are few.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import tracemalloc
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from test_replay_build import flight_records, gcs_records, merge, tlog_bytes

from offboard import resources
from offboard.cli import main
from offboard.config import Config, ConfigError, config_to_dict, load_config
from offboard.flight.provenance import RunRecord, RunRecordError, find_run_json
from offboard.link import tlog_scan
from offboard.protocol.tlog import walk_records
from sitl_stub.replay import ReplayError, playlist

FIXTURES = Path(__file__).parent / "fixtures" / "pre_refactor"
HANG_S = 120  # far above any example here: an alarm, not a speed target


def few(examples: int) -> Any:
    """hypothesis settings: ``examples`` examples, no deadline (the CLI runs in-process)."""
    return settings(
        max_examples=examples,
        deadline=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )


@contextlib.contextmanager
def no_hang(seconds: int = HANG_S) -> Iterator[None]:
    """Fail (instead of blocking the suite) when the body runs longer than ``seconds``."""

    def expired(*_: Any) -> None:
        raise AssertionError(f"no answer within {seconds} s: a hang")

    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def no_traceback(err: str) -> None:
    assert "Traceback" not in err and "internal error" not in err, err


@pytest.fixture(autouse=True)
def small_limit(monkeypatch):
    """A 1 GB limit: an accepted config or log stays cheap to build."""
    monkeypatch.setenv(resources.ENV_MAX_MEMORY_GB, "1")


# --- config documents ----------------------------------------------------------------------------

SCHEMA = config_to_dict(Config())
SCALARS = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([0, 1, -1, 2**63, 10**20, 10**9]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, math.inf, -math.inf, math.nan]),
    st.booleans(),
    st.text(max_size=8),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: (
        st.lists(inner, max_size=7) | st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=12,
)


@st.composite
def value_for(draw: Any, default: Any) -> Any:
    """Near the default (scaled, wrong length, wrong type) or anything."""
    kind = draw(st.integers(0, 3))
    if kind == 0:
        return default
    if kind == 1 and isinstance(default, int | float) and not isinstance(default, bool):
        scale = draw(st.sampled_from([0, -1, 1e-9, 0.5, 2, 1e3, 1e9, 1e300, math.inf, math.nan]))
        value = default * scale
        return int(value) if isinstance(default, int) and math.isfinite(value) else value
    if kind == 1 and isinstance(default, list):
        n = draw(st.integers(0, len(default) + 1))
        return [draw(SCALARS) for _ in range(n)]
    return draw(VALUES)


@st.composite
def config_documents(draw: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {}
    for key, default in SCHEMA.items():
        if not draw(st.booleans()):
            continue
        if isinstance(default, dict):
            keys = draw(st.lists(st.sampled_from(sorted(default)), max_size=4, unique=True))
            doc[key] = {k: draw(value_for(default[k])) for k in keys}
            if draw(st.integers(0, 9)) == 0:
                doc[key][draw(st.text(min_size=1, max_size=6))] = draw(SCALARS)  # unknown key
        else:
            doc[key] = draw(value_for(default))
    if draw(st.integers(0, 9)) == 0:
        doc[draw(st.text(min_size=1, max_size=6))] = draw(VALUES)  # unknown table or key
    if draw(st.integers(0, 14)) == 0:
        depth = draw(st.integers(1, 6000))
        doc["deep"] = Nested(depth)
    return doc


@dataclass(frozen=True)
class Nested:
    """A value nested ``depth`` lists deep, written as TOML without recursion."""

    depth: int


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, Nested):
        return "[" * v.depth + "1" + "]" * v.depth
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def toml_text(doc: dict[str, Any]) -> str:
    lines = [
        f"{json.dumps(k)} = {toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)
    ]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{json.dumps(k)}]")
            lines.extend(f"{json.dumps(kk)} = {toml_value(vv)}" for kk, vv in v.items())
    return "\n".join(lines) + "\n"


@few(150)
@given(doc=config_documents())
def test_the_config_loader_answers_a_config_or_one_config_error(tmp_path, doc):
    path = tmp_path / "c.toml"
    path.write_text(toml_text(doc), encoding="utf-8")
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(exc)
        return
    assert isinstance(cfg, Config)
    assert resources.controller_bytes(cfg) <= 1e9  # the limit held


@few(60)
@given(text=st.text(max_size=200) | st.binary(max_size=200).map(lambda b: b.decode("latin-1")))
def test_the_config_loader_answers_any_text(tmp_path, text):
    path = tmp_path / "c.toml"
    path.write_bytes(text.encode("utf-8", "surrogatepass"))
    with contextlib.suppress(ConfigError):
        assert isinstance(load_config(path), Config)


@few(25)
@given(doc=config_documents())
def test_a_config_the_loader_takes_builds_a_controller_that_steps(tmp_path, doc):
    """Accepted means usable: the controller builds and its commands are finite or hover."""
    from offboard.controller import make_controller
    from offboard.interfaces import Observation

    path = tmp_path / "c.toml"
    path.write_text(toml_text(doc), encoding="utf-8")
    try:
        cfg = load_config(path)
    except ConfigError:
        return
    if cfg.filter.particles * max(cfg.planner.horizon, 1) > 200_000:
        return  # accepted, but too slow to step here
    ctrl = make_controller(cfg, np.array([1.0, 0.0, -1.0]), 0)
    for k in range(3):
        cmd = ctrl.update(Observation(0.05 * k, np.zeros(3), np.zeros(3), np.zeros(3)))
        assert np.isfinite(cmd.thrust) and np.all(np.isfinite(cmd.rates_frd_rad_s))


@few(15)
@given(doc=config_documents())
@example(doc={"\x1e": 0})  # a key str.splitlines breaks at (CI, 2026-12-15)
@example(doc={"dt_s": 1e-11})  # accepted, refused by the memory estimate (CI, 2026-12-15)
def test_simulate_answers_any_config_with_a_result_or_one_line(tmp_path, capsys, doc):
    path = tmp_path / "c.toml"
    path.write_text(toml_text(doc), encoding="utf-8")
    try:
        cfg = load_config(path)
    except ConfigError:
        cfg = None
    if cfg is not None and cfg.filter.particles * max(cfg.planner.horizon, 1) > 200_000:
        return
    with no_hang():
        code = main(["simulate", "--config", str(path), "--duration", "0.05", "--quiet"])
    err = capsys.readouterr().err
    no_traceback(err)
    if cfg is None:
        assert code == 2 and len(err.strip().splitlines()) == 1, err
    elif code == 2:  # accepted, but its flight would not fit (dt_s = 1e-11: 5e9 steps)
        assert len(err.strip().splitlines()) == 1 and "memory" in err, err
    else:
        assert code == 0, err


@given(text=st.text())
def test_an_error_line_is_one_printable_line_whatever_it_names(text):
    """A key or value named in an error can hold any character: the line stays one line."""
    from offboard.entry import one_line

    line = one_line(f"unknown config key '{text}'")
    assert len(line.splitlines()) == 1 and line.isprintable()


# --- run.json ------------------------------------------------------------------------------------

JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**80), max_value=2**80)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=10),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=15,
)
REAL_RUN = json.loads((FIXTURES / "pid" / "run.json").read_text())
FIELDS = [*sorted(REAL_RUN), "config.filter", "config.planner.horizon", "config.vehicle.mass_kg"]


def replaced(run: dict[str, Any], field: str, value: Any) -> dict[str, Any]:
    out = json.loads(json.dumps(run))
    node = out
    parts = field.split(".")
    for p in parts[:-1]:
        node = node[p]
    node[parts[-1]] = value
    return out


@few(200)
@given(field=st.sampled_from(FIELDS), value=JSON_VALUES)
def test_run_record_is_a_valid_record_or_one_run_record_error(field, value):
    run = replaced(REAL_RUN, field, value)
    try:
        rec = RunRecord.from_json(run, (245, 191))
    except RunRecordError as exc:
        assert str(exc)
        return
    assert isinstance(rec.seed, int) and rec.seed >= 0
    assert len(rec.target_ned_m) == 3 and all(math.isfinite(x) for x in rec.target_ned_m)
    assert 0 <= rec.source_system <= 255 and 0 <= rec.source_component <= 255
    assert resources.controller_bytes(rec.config) <= 1e9


@few(60)
@given(raw=st.binary(max_size=300) | JSON_VALUES.map(lambda v: json.dumps(v).encode()))
def test_find_run_json_never_raises(tmp_path, raw):
    (tmp_path / "run.json").write_bytes(raw)
    run = find_run_json(tmp_path / "x.tlog")
    if run is not None:
        with contextlib.suppress(RunRecordError):
            RunRecord.from_json(run, (245, 191))


@pytest.fixture(scope="module")
def pid_log(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("pid")
    (d / "offboard.tlog").write_bytes((FIXTURES / "pid" / "offboard.tlog").read_bytes())
    return d / "offboard.tlog"


@few(8)
@given(field=st.sampled_from(FIELDS), value=JSON_VALUES)
def test_replay_with_any_run_json_warns_once_or_uses_it(pid_log, tmp_path, capsys, field, value):
    run = replaced(REAL_RUN, field, value)
    (pid_log.parent / "run.json").write_text(json.dumps(run))
    with no_hang():
        code = main(["replay", str(pid_log), "--quiet", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    no_traceback(err)
    about_run_json = [ln for ln in err.splitlines() if "run.json" in ln]
    assert len(about_run_json) <= 1, err
    try:
        RunRecord.from_json(run, (245, 191))
        usable = True
    except RunRecordError:
        usable = False
    if not usable and run.get("tlog") == pid_log.name:
        assert about_run_json and "unusable" in about_run_json[0], err
    assert code in (0, 1), err  # used, or a mismatch reported as one (another config)


# --- mutated tlogs -------------------------------------------------------------------------------

BUILT = tlog_bytes(merge(flight_records(seconds=2.0, rate_hz=20.0), gcs_records(seconds=2.0)))


def _records(data: bytes) -> list[bytes]:
    w = walk_records(data)
    return [data[o - 8 : o + n] for o, n in zip(w.offsets, w.lengths, strict=True)]


@st.composite
def mutated(draw: Any, base: bytes) -> bytes:
    data = bytearray(base)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip", "truncate", "splice", "zero", "reverse", "dup"]))
        n = len(data)
        if n == 0:
            break
        at = draw(st.integers(0, n - 1))
        if kind == "flip":
            for _ in range(draw(st.integers(1, 16))):
                k = draw(st.integers(0, n - 1))
                data[k] ^= 1 << draw(st.integers(0, 7))
        elif kind == "truncate":
            del data[at:]
        elif kind == "splice":
            data[at:at] = draw(st.binary(min_size=1, max_size=200))
        elif kind == "zero":
            end = min(n, at + draw(st.integers(1, 400)))
            data[at:end] = bytes(end - at)
        elif kind == "reverse":
            data = bytearray(b"".join(reversed(_records(bytes(data)))))
        else:
            recs = _records(bytes(data))
            if recs:
                i = draw(st.integers(0, len(recs) - 1))
                recs[i:i] = [recs[i]] * draw(st.integers(1, 30))
                data = bytearray(b"".join(recs))
    return bytes(data)


def check_readers(data: bytes) -> None:
    """The scanner within its estimate; the stub's reader a playlist or one ReplayError."""
    tracemalloc.start()
    try:
        tlog_scan.summarize(tlog_scan.scan_bytes(data))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= resources.tlog_bytes(len(data)) + 2**16, (peak, len(data))
    try:
        plist = playlist(data, None, 1.0, "mutated")
    except ReplayError as exc:
        assert str(exc).startswith("mutated: ")
    else:
        assert len(plist.packets) == plist.due_s.size and np.all(np.diff(plist.due_s) >= 0)


def check_replay(tmp_path: Path, data: bytes, capsys: Any) -> None:
    tlog = tmp_path / "m" / "offboard.tlog"
    tlog.parent.mkdir(exist_ok=True)
    tlog.write_bytes(data)
    for extra in (["--summary-only"], []):
        with no_hang():
            code = main(["replay", str(tlog), "--quiet", "--out", str(tmp_path / "o"), *extra])
        err = capsys.readouterr().err
        no_traceback(err)
        errors = [ln for ln in err.splitlines() if ": error: " in ln]
        if code == 2:
            assert len(errors) == 1, err
        else:
            assert code in (0, 1) and (code == 1) == bool(errors), err


@few(40)
@given(data=mutated(BUILT))
# one HEARTBEAT: the first scan in a process built 32 MB of dense per-id CRC tables (a helper's
# run, 2026-12-15); the tables are now the dialect's sorted ids
@example(
    data=b"\x00\x06\n$\x18\x1e@\x00\xfd\t\x00\x00\x00\x01\x01\x00\x00\x00\x00\x00\x00"
    b"\x00\x02\x0c\x01\x04\x03\r\xa1\x00"
)
def test_a_mutated_vehicle_log_replays_or_is_one_line(tmp_path, capsys, data):
    check_readers(data)
    check_replay(tmp_path, data, capsys)


@pytest.fixture(scope="module")
def fly_log_head() -> bytes:
    """The first 40 % of a fly log and the last 20 % (OFFBOARD is in it): a log of ours."""
    data = (FIXTURES / "improved" / "offboard.tlog").read_bytes()
    recs = _records(data)
    return b"".join(recs[: len(recs) * 2 // 5] + recs[-len(recs) // 5 :])


@few(10)
@given(draw=st.data())
def test_a_mutated_fly_log_replays_or_is_one_line(tmp_path, capsys, fly_log_head, draw):
    data = draw.draw(mutated(fly_log_head))
    check_readers(data)
    check_replay(tmp_path, data, capsys)
