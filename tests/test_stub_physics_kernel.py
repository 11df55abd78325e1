"""The compiled physics step (sitl_stub.physics_kernel) against the readable reference
(Vehicle._control + Plant.step, sitl_stub.physics and sitl_stub.flight): within a stated
tolerance on random states, demands and disturbances, and over whole scripted flights.

The kernel defines the stub's numbers; the reference computes the same equations with numpy's
BLAS products (the mixer's A^-1 w), LAPACK's A^-1 and libm's atan2, sin and cos, so the two
differ by rounding only. Per step, each output is compared as
``|kernel - ref| <= REL * (|ref| + scale)`` with ``scale`` the quantity's magnitude in flight
(``SCALES``): REL = 1e-12, about 5000 ulp, where a 4-term sum in another order or fused is off
by a few ulp of its largest term and the rotor speed's square root doubles a relative error;
the one amplifier is that square root near 0 (a rotor commanded to about 0 (rad/s)^2 from
cancelling terms, e.g. 1e-10 against -1e-10 (rad/s)^2 gives 1e-5 against 0 rad/s), hence the
absolute tolerance ROTOR_ATOL of the rotor command and of the rotor speeds that follow it. NaN
where the reference has NaN, the same infinities, the same landed state and setpoint kind.

Over a flight (scripted.py: lockstep, the pilot answering every frame) the closed loop carries
the differences on, and a last-bit change can flip a float32 rounding in the telemetry the pilot
answers (4 of the 13 scripts send other packets). Measured on the full-precision state at every
frame over the 13 scripts: at most 5e-12 of (|value| + scale), and 1.1e-6 rad/s on a rotor
saturated near 0 rad/s (the square root again). FLIGHT_REL = 1e-9 (the reference's BLAS and
libm differ per machine; the margin is theirs) and ROTOR_ATOL on the rotor speeds, with the
same steps, packet count, counters and every mode, armed and landed column.
"""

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
REL = 1e-12
ROTOR_ATOL = 1e-3  # rad/s: the square root of a few ulp of s^2 terms up to 1e8 (rad/s)^2
SCALES = {  # the magnitude of each quantity in flight
    "pos": 10.0,  # m
    "vel": 10.0,  # m/s
    "quat": 1.0,
    "rates": 10.0,  # rad/s
    "rotor": 1000.0,  # rad/s
    "integral": 0.05,  # N m (its clamp)
    "yaw": math.pi,
}
STATE_SCALE = np.repeat(
    [SCALES["pos"], SCALES["vel"], SCALES["quat"], SCALES["rates"], SCALES["rotor"]],
    [3, 3, 4, 3, 4],
)
STATE_ATOL = np.where(np.arange(17) >= 13, ROTOR_ATOL, 0.0)  # the rotors lag their command
FLIGHT_REL = 1e-9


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


def assert_close(
    name: str, got: object, want: object, scale: object, atol: object = 0.0, rel: float = REL
) -> None:
    """|got - want| <= rel (|want| + scale) + atol elementwise; NaN and infinities alike."""
    g = np.array(got, dtype=float, ndmin=1)
    w = np.array(want, dtype=float, ndmin=1)
    assert g.shape == w.shape, name
    assert (np.isnan(g) == np.isnan(w)).all(), f"{name}: NaN {g} against {w}"
    inf = np.isinf(w) | np.isinf(g)
    assert (g[inf] == w[inf]).all(), f"{name}: infinities {g} against {w}"
    ok = ~(np.isnan(w) | inf)
    with np.errstate(over="ignore", invalid="ignore"):
        bound = rel * (np.abs(w) + np.asarray(scale, dtype=float)) + np.asarray(atol)
        assert (np.abs(g - w)[ok] <= np.broadcast_to(bound, w.shape)[ok]).all(), (
            f"{name}: {g} against {w} (difference {g - w}, allowed {bound})"
        )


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
def test_one_step_agrees_with_the_reference(sit: dict) -> None:
    vehicles = pair(sit["personality"])
    kn = fast_step.load()
    integral = slice(kn.IO_INTEGRAL, kn.IO_INTEGRAL + 3)
    for v in vehicles:
        v.plant.s = np.array(sit["s"])
        v.plant.on_ground = sit["on_ground"]
        v.rate_pid.integral = np.array(sit["integral"])
        if v._fast is not None:
            v._fast.io[integral] = sit["integral"]
        v.autopilot.demand = lambda: sit["demand"]  # type: ignore[method-assign]
        v.env.current = sit["dist"]
        v.next_env_us = 10**12  # keep the disturbance drawn here
        if v._fast is not None:
            v._load_disturbance()
    fast, ref = vehicles
    assert fast._fast is not None
    for _ in range(sit["steps"]):
        for v in vehicles:
            v._physics()
            v.t_us += v.tick_us
            v._update_autopilot()
        assert fast.plant.on_ground == ref.plant.on_ground
        assert_close("state", fast.plant.s, ref.plant.s, STATE_SCALE, STATE_ATOL)
        assert_close("rates_sp", fast.rates_sp, ref.rates_sp, SCALES["rates"])
        assert_close("thrust_cmd", fast.thrust_cmd, ref.thrust_cmd, 1.0)
        assert (fast.q_sp is None) == (ref.q_sp is None)
        if ref.q_sp is not None:  # the position loop's (Python) on the state
            assert_close("q_sp", fast.q_sp, ref.q_sp, SCALES["quat"])
        assert_close("integral", fast._fast.io[integral], ref.rate_pid.integral, SCALES["integral"])
        assert_close("rotor_cmd", fast._rotor_cmd, ref._rotor_cmd, SCALES["rotor"], ROTOR_ATOL)
        assert_close("yaw", fast.autopilot._yaw, ref.autopilot._yaw, SCALES["yaw"])
        assert_close("vel_int", fast.pos_ctrl.vel_int, ref.pos_ctrl.vel_int, SCALES["vel"])


def _rngs(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    ss = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(ss[0]), np.random.default_rng(ss[1])


def _fly_with_states(
    script: scripted.Script, v: Vehicle, quiet: bool = True
) -> tuple[scripted.Flight, np.ndarray]:
    """scripted.fly, and the plant's full state (17,) at every truth row."""
    states: list[np.ndarray] = []
    row = v.truth_row

    def truth_row() -> list[str]:
        states.append(v.plant.s.copy())
        return row()

    v.truth_row = truth_row  # type: ignore[method-assign]
    flight = scripted.fly(script, v, quiet=quiet)
    return flight, np.array(states)


@pytest.mark.parametrize("script", scripted.SCRIPTS, ids=[s.name for s in scripted.SCRIPTS])
def test_scripted_flight_agrees_with_the_reference(script: scripted.Script) -> None:
    """A whole flight: the compiled step with the physics-only steps merged (as the server
    runs it) equals the compiled step one step at a time bit for bit (every packet, truth row
    and counter); the reference flies the same flight within FLIGHT_ATOL of the state at every
    frame (FLIGHT_REL, and ROTOR_ATOL on the rotor speeds), through the same modes, arming and
    ground contacts."""
    v = scripted.make_vehicle(script)
    assert v.physics_backend == "numba"
    merged, states = _fly_with_states(script, v)
    single = scripted.fly(script, scripted.make_vehicle(script), quiet=False)
    assert single.steps == merged.steps and single.digest() == merged.digest()
    ref_vehicle = Vehicle(VehicleOptions(**{**vars(v.opts), "kernel": False}), *_rngs(script.seed))
    ref, ref_states = _fly_with_states(script, ref_vehicle)
    assert ref_vehicle.physics_backend == "numpy"
    assert merged.steps == ref.steps > 1000
    assert len(merged.packets) == len(ref.packets) > 100
    assert merged.counters == ref.counters
    assert states.shape == ref_states.shape
    assert_close("states", states, ref_states, STATE_SCALE, STATE_ATOL, rel=FLIGHT_REL)
    for row, ref_row in zip(merged.truth, ref.truth, strict=True):
        assert row[0] == ref_row[0] and row[11:13] == ref_row[11:13] and row[16:] == ref_row[16:]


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


def test_the_kernel_runs_without_a_platform_check(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only a missing numba or the switch keep the compiled step off; no CPU or BLAS check."""
    assert not hasattr(fast_step, "DERIVED_BLAS")
    assert fast_step.platform_reason() is None
    monkeypatch.setattr(fast_step.importlib.util, "find_spec", lambda name: None)
    assert fast_step.platform_reason() == "numba is not installed"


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


def test_the_constants_are_the_parameters_without_lapack() -> None:
    """The kernel's A^-1 (Gauss-Jordan on Python floats) inverts A as numpy's LAPACK does."""
    from offboard.model.params import VehicleParams, inverse

    for p in (VehicleParams(), VehicleParams(arm_length_m=0.17, torque_coeff_n_m_s2=4.1e-8)):
        inv = inverse(p.allocation)
        assert np.array_equal(inv, p.allocation_inv)
        assert np.allclose(inv, np.linalg.inv(p.allocation), rtol=1e-14, atol=0.0)
        assert np.allclose(p.allocation @ inv, np.eye(4), atol=1e-12)
    with pytest.raises(ValueError, match="singular"):
        inverse(np.zeros((2, 2)))


@pytest.mark.targets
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
    from offboard.model.kernel_support import FMA_SOURCES, keyed_cache_dir

    kernel = fast_step.load()
    assert len(kernel.physics_steps.signatures) == 1
    folder = Path(kernel.physics_steps._cache._cache_path).parent
    assert folder == fast_step.cache_folder()
    assert folder.name.startswith("numba-")
    here = Path(str(kernel.__file__)).parent
    # The names only, made in tmp_path: a new keyed folder (here: the stub's sources without
    # the fma) would remove its stale siblings, the real cache among them.
    names = str(tmp_path)
    assert folder.name == Path(keyed_cache_dir(names, here, extra=FMA_SOURCES)).name
    assert folder.name != Path(keyed_cache_dir(names, here)).name  # the shared fma is in the key
    assert folder.name != Path(keyed_cache_dir(names)).name
    assert fast_step.cache_warm()
    with pytest.raises(TypeError):
        kernel.physics_steps(np.zeros(17)[::-1], np.zeros(kernel.N_IO), np.zeros(kernel.N_K), 1)
