"""The compiled physics step (sitl_stub.physics_kernel) against the readable reference
(Vehicle._control + Plant.step, sitl_stub.physics and sitl_stub.flight): bit for bit on random
states, demands and disturbances, and over whole scripted flights (every message packed as on
the wire, the truth rows, the counters)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sitl_stub import autopilot as ap
from sitl_stub import fast_step, scripted
from sitl_stub.physics import Disturbance
from sitl_stub.vehicle import Vehicle, VehicleOptions


def _compiled_here() -> str | None:
    """Why the compiled step cannot run here (None: it runs), compiling it now (once per
    version of its source) where only numba's cache was missing."""
    why = fast_step.unsupported_reason()
    if why is not None and why.startswith("the kernel is not compiled yet"):
        fast_step.load()
        fast_step.unsupported_reason.cache_clear()
        why = fast_step.unsupported_reason()
    return why


WHY_NOT = _compiled_here()
pytestmark = pytest.mark.skipif(
    WHY_NOT is not None, reason=f"the compiled step does not run here: {WHY_NOT}"
)

KINDS = ("off", "idle", "rates", "attitude", "hold", "land")


def pair(personality: str = "px4") -> tuple[Vehicle, Vehicle]:
    """The same vehicle twice: the compiled step and the reference."""
    out = []
    for kernel in (True, False):
        opts = VehicleOptions(personality=personality, kernel=kernel)
        ss = np.random.SeedSequence(5).spawn(2)
        out.append(Vehicle(opts, np.random.default_rng(ss[0]), np.random.default_rng(ss[1])))
    fast, ref = out
    assert fast.physics_backend == "numba" and ref.physics_backend == "numpy"
    return fast, ref


def bits(x: object) -> bytes:
    """The float64 bytes of x, NaN made one pattern (its sign is not part of the contract)."""
    a = np.array(x, dtype=float, ndmin=1)
    return np.where(np.isnan(a), np.nan, a).tobytes()


finite = st.floats(-1e3, 1e3, allow_nan=False, width=64)
special = st.sampled_from([0.0, -0.0, 1e-300, -1e-300, 1e300, math.inf, -math.inf, math.nan])
value = st.one_of(finite, finite, finite, special)


@st.composite
def situations(draw: st.DrawFn) -> dict[str, object]:
    """A state (17,), rate integral, on_ground, demand and disturbance."""
    s = np.array(
        [
            *(draw(st.floats(-5, 5)) for _ in range(2)),
            draw(st.sampled_from([0.0, 1e-9, -1e-9, 0.3, -0.01, -3.0])),
            *(draw(st.floats(-6, 6)) for _ in range(3)),
            *(draw(st.floats(-1, 1)) for _ in range(4)),
            *(draw(st.floats(-12, 12)) for _ in range(3)),
            *(draw(st.floats(0, 1400)) for _ in range(4)),
        ]
    )
    if np.linalg.norm(s[6:10]) < 1e-3:
        s[6] = 1.0
    s[6:10] /= np.linalg.norm(s[6:10])
    if draw(st.booleans()):  # sometimes a special value anywhere
        s[draw(st.integers(0, 16))] = draw(special)
    kind = draw(st.sampled_from(KINDS))
    q = np.array([draw(st.floats(-1, 1)) for _ in range(4)])
    q = q / np.linalg.norm(q) if np.linalg.norm(q) > 1e-3 else np.array([1.0, 0.0, 0.0, 0.0])
    rates = np.array([draw(st.one_of(st.floats(-20, 20), value)) for _ in range(3)])
    thrust = draw(st.one_of(st.floats(0, 1), st.sampled_from([0.0, 1.0])))
    demand = ap.Demand(
        kind,
        thrust=thrust,
        rates_frd_rad_s=rates if kind == "rates" else None,
        q_wxyz=q if kind == "attitude" else None,
        pos_sp_ned_m=np.array([draw(st.floats(-10, 10)) for _ in range(3)])
        if kind in ("hold", "land")
        else None,
        yaw_sp_rad=draw(st.floats(-4, 4)),
    )
    dist = [np.array([draw(st.floats(-8, 8)) for _ in range(3)]) for _ in range(3)]
    return {
        "s": s,
        "integral": np.array([draw(st.floats(-0.05, 0.05)) for _ in range(3)]),
        "on_ground": draw(st.booleans()),
        "demand": demand,
        "dist": Disturbance(*dist),
        "steps": draw(st.integers(1, 3)),
        "personality": draw(st.sampled_from(["px4", "ardupilot"])),
    }


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the reference on inf and NaN
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(situations())
def test_one_step_is_bit_identical_to_the_reference(sit: dict) -> None:
    vehicles = pair(sit["personality"])
    for v in vehicles:
        v.plant.s = np.array(sit["s"])
        v.plant.on_ground = sit["on_ground"]
        v.rate_pid.integral = np.array(sit["integral"])
        if v._fast is not None:
            v._fast.io[fast_step.load().IO_INTEGRAL : fast_step.load().IO_INTEGRAL + 3] = sit[
                "integral"
            ]
        v.autopilot.demand = lambda: sit["demand"]  # type: ignore[method-assign]
        v.env.current = sit["dist"]
        v.next_env_us = 10**12  # keep the disturbance drawn here
        if v._fast is not None:
            v._load_disturbance()
    fast, ref = vehicles
    for _ in range(sit["steps"]):
        for v in vehicles:
            v._physics()
            v.t_us += v.tick_us
            v._update_autopilot()
        assert bits(fast.plant.s) == bits(ref.plant.s)
        assert fast.plant.on_ground == ref.plant.on_ground
        assert bits(fast.rates_sp) == bits(ref.rates_sp)
        assert bits(fast.thrust_cmd) == bits(ref.thrust_cmd)
        assert (fast.q_sp is None) == (ref.q_sp is None)
        if ref.q_sp is not None:
            assert bits(fast.q_sp) == bits(ref.q_sp)
        kn = fast_step.load()
        assert bits(fast._fast.io[kn.IO_INTEGRAL : kn.IO_INTEGRAL + 3]) == bits(  # type: ignore[union-attr]
            ref.rate_pid.integral
        )
        assert bits(fast._rotor_cmd) == bits(ref._rotor_cmd)
        assert bits(fast.autopilot._yaw) == bits(ref.autopilot._yaw)
        assert bits(fast.pos_ctrl.vel_int) == bits(ref.pos_ctrl.vel_int)


@pytest.mark.parametrize("script", scripted.SCRIPTS, ids=[s.name for s in scripted.SCRIPTS])
def test_scripted_flight_is_bit_identical_to_the_reference(script: scripted.Script) -> None:
    """Every packet (as on the wire), truth row and counter of a whole flight: the compiled
    step with the physics-only steps merged (as the server runs it), the compiled step one
    step at a time, and the reference."""
    v = scripted.make_vehicle(script)
    merged = scripted.fly(script, v)
    single = scripted.fly(script, scripted.make_vehicle(script), quiet=False)
    ref_vehicle = Vehicle(VehicleOptions(**{**vars(v.opts), "kernel": False}), *_rngs(script.seed))
    ref = scripted.fly(script, ref_vehicle)
    assert ref_vehicle.physics_backend == "numpy"
    for flight in (merged, single):
        assert flight.steps == ref.steps > 1000
        assert len(flight.packets) == len(ref.packets) > 100
        assert flight.truth == ref.truth
        assert flight.packets == ref.packets
        assert flight.counters == ref.counters


def _rngs(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    ss = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(ss[0]), np.random.default_rng(ss[1])


def test_scripted_flights_take_the_paths_they_name() -> None:
    """The flights above do reach what they are for: saturation, ground, failsafe, landing."""
    by_name = {s.name: s for s in scripted.SCRIPTS}
    fs = scripted.fly(by_name["failsafe"])
    modes = {row[11] for row in fs.truth}
    assert {"OFFBOARD", "AUTO.LOITER", "AUTO.LAND"} <= modes
    assert fs.counters["armed"] is False and fs.truth[-1][16] == "1"  # landed, disarmed
    assert {row[17] for row in fs.truth} >= {"hold", "land"}
    ap_timeout = scripted.fly(by_name["ardupilot_timeout"])
    assert "guid_timeout" in {row[17] for row in ap_timeout.truth}
    airborne = scripted.fly(by_name["aggressive"])
    assert "0" in {row[16] for row in airborne.truth}


def test_reference_when_switched_off(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(fast_step.ENV_SWITCH, "0")
    fast_step.unsupported_reason.cache_clear()
    try:
        v = scripted.make_vehicle(scripted.SCRIPTS[0])
        assert v.physics_backend == "numpy" and v._fast is None
        assert "SITL_STUB_KERNEL" in (v.physics_backend_note or "")
    finally:
        monkeypatch.delenv(fast_step.ENV_SWITCH)
        fast_step.unsupported_reason.cache_clear()
    assert scripted.make_vehicle(scripted.SCRIPTS[0]).physics_backend == "numba"


@pytest.mark.slow
def test_a_cold_cache_is_compiled_in_the_background(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No compiled kernel in the cache: the vehicle flies the reference at once and one
    detached process fills the cache; then the next vehicle runs the compiled step."""
    import time

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert not fast_step.cache_warm()
    assert fast_step.compile_in_background()
    lock = fast_step.cache_folder() / "compiling.lock"
    assert lock.exists()
    assert not fast_step.compile_in_background()  # one compile at a time
    end = time.monotonic() + 180
    while lock.exists() and time.monotonic() < end:
        time.sleep(0.5)
    assert not lock.exists(), "the background compile did not finish in 180 s"
    assert fast_step.cache_warm()


def test_the_stub_kernel_cache_is_apart_from_offboards(tmp_path: Path) -> None:
    """numba's cache folder of the stub's kernel is keyed on the stub's kernel sources, not on
    offboard's (editing one never loads stale code of the other); one signature, compiled at
    import (a call with another layout is a TypeError, never a compile)."""
    from offboard.model.kernel_support import FMA_SOURCE, keyed_cache_dir

    kernel = fast_step.load()
    assert len(kernel.physics_steps.signatures) == 1
    folder = Path(kernel.physics_steps._cache._cache_path).parent
    assert folder == fast_step.cache_folder()
    assert folder.name.startswith("numba-")
    here = Path(str(kernel.__file__)).parent
    # The names only, made in tmp_path: a new keyed folder (here: the stub's sources without
    # the fma) would remove its stale siblings, the real cache among them.
    names = str(tmp_path)
    assert folder.name == Path(keyed_cache_dir(names, here, extra=(FMA_SOURCE,))).name
    assert folder.name != Path(keyed_cache_dir(names, here)).name  # the shared fma is in the key
    assert folder.name != Path(keyed_cache_dir(names)).name
    assert fast_step.cache_warm()
    with pytest.raises(TypeError):
        kernel.physics_steps(np.zeros(17)[::-1], np.zeros(kernel.N_IO), np.zeros(kernel.N_K), 1)
