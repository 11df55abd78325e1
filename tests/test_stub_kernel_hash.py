"""The stub's compiled physics step gives the same bits on every CPU: its outputs over a fixed set
of inputs hash to the value committed in tests/fixtures/kernel_hashes.json ("stub_physics", the
one an ARM machine checks too), here and compiled for other x86 CPUs in subprocesses.

The inputs (``kernel_cases``): states, demands (off, rates, attitude), disturbances, rate
integrals, ground contact (resting, lifting off, touching down), NaN, inf and huge values, one
to 400 steps per call, and one chained run of 3000 steps with changing inputs, for two vehicles
at 1000 and 500 Hz; all from ``Generator.random`` (its doubles are integer operations, the same
everywhere) scaled by IEEE operations. The outputs hashed: the state, the I/O vector and the
step count after every call, NaN as one pattern (its sign and payload are the CPU's, not ours).

The other CPUs (``TARGETS``): numba compiling for ``generic`` x86-64 (SSE2, no FMA: LLVM calls
the C library's ``fma``, exact by definition), for ``haswell`` and for the host, each with its
own ``NUMBA_CACHE_DIR`` so that no machine code is shared, and all with
``OPENBLAS_CORETYPE=Nehalem`` and ``GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA``, which on an
AVX2+FMA machine give numpy's BLAS and glibc's exp, log, sin, cos and atan2 other last bits (as
another CPU would): the kernel must use neither. The subprocesses also check the compiled code
(no call but sqrt and fma, no libm, BLAS or SVML; FMA instructions where the target has them),
hash the stub's random draws (numpy's ziggurat calls libm's exp and log1p in its rare branches:
equal on these draws, see ``draws_digest``) and fly whole scripted lockstep flights
(``sitl_stub.scripted``: every packet, truth row and counter), which must be equal between the
targets.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import subprocess
import sys
import types
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
FIXTURE = ROOT / "tests" / "fixtures" / "kernel_hashes.json"
KEY = "stub_physics"
OTHER_CPU_ENV = {
    "OPENBLAS_CORETYPE": "Nehalem",
    "GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA",
}
TARGETS = ("generic", "haswell", "host")  # NUMBA_CPU_NAME (host: unset)
SPECIAL = (0.0, -0.0, 1e-300, -1e-300, 1e300, -1e300, math.inf, -math.inf, math.nan)
ALLOWED_SYMBOLS = re.compile(
    r"^(llvm\.(sqrt|fma|fabs|copysign|floor)\.f64|sqrt|fma|floor"
    r"|llvm\.(memcpy|memset|x86\.atomic)[\w.]*|memcpy|memset|NRT_\w+|_?Py\w+|numba_\w+|_ZN\w+)$"
)
"""What the compiled step may name in its LLVM IR and machine code: the exact operations sqrt,
fma, fabs, copysign and floor (a C library call only where the CPU has no instruction for it:
IEEE defines each result to the last bit, so every C library gives the same), memcpy / memset,
numba's runtime (NRT_: np.empty; numba_: errors, the GIL), the CPython API of its wrapper and
its own mangled functions (_ZN). No other libm function, no BLAS, no SVML."""
T = TypeVar("T")


class _Uniform:
    """Doubles in [0, 1) from a seeded Generator, consumed one at a time."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.buf: list[float] = []

    def __call__(self, lo: float = 0.0, hi: float = 1.0) -> float:
        if not self.buf:
            self.buf = self.rng.random(4096).tolist()[::-1]
        return lo + (hi - lo) * self.buf.pop()

    def pick(self, seq: Sequence[T]) -> T:
        return seq[min(len(seq) - 1, int(self(0.0, float(len(seq)))))]


def _unit_quaternion(u: _Uniform) -> list[float]:
    q = [u(-1.0, 1.0) for _ in range(4)]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return [1.0, 0.0, 0.0, 0.0] if n < 1e-3 else [v / n for v in q]


def _vehicles() -> list[np.ndarray]:
    """The constant vectors k of two vehicles at 1000 and 500 Hz."""
    from offboard.model.params import VehicleParams
    from sitl_stub import fast_step
    from sitl_stub.flight import RatePID

    out = []
    for p in (
        VehicleParams(),
        VehicleParams(mass_kg=0.61, arm_length_m=0.17, motor_time_constant_s=0.035),
    ):
        for dt_s in (0.001, 0.002):
            out.append(fast_step.constants(p, RatePID(p), dt_s, np.full(3, 4.0)))
    return out


def kernel_cases(
    seed: int = 23, n_cases: int = 1500
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    """(s (17,), io (N_IO,), k (N_K,), steps) for one call each; the arrays are fresh."""
    from sitl_stub import fast_step

    kn = fast_step.load()
    u = _Uniform(seed)
    ks = _vehicles()
    modes = (kn.MODE_OFF, kn.MODE_RATES, kn.MODE_RATES, kn.MODE_ATTITUDE, kn.MODE_ATTITUDE)
    for i in range(n_cases):
        k = ks[i % len(ks)]
        s = np.zeros(17)
        s[0], s[1] = u(-5.0, 5.0), u(-5.0, 5.0)
        s[2] = u.pick((0.0, 1e-9, -1e-9, 0.3, -0.01, -3.0, -1e-4))
        s[3:6] = [u(-6.0, 6.0) for _ in range(3)]
        s[6:10] = _unit_quaternion(u)
        s[10:13] = [u(-12.0, 12.0) for _ in range(3)]
        s[13:17] = [u(0.0, 1400.0) for _ in range(4)]
        io = np.zeros(kn.N_IO)
        io[kn.IO_MODE] = u.pick(modes)
        io[kn.IO_THRUST] = u.pick((0.0, 1.0, u(), u(), u()))
        io[kn.IO_RATES : kn.IO_RATES + 3] = [u(-20.0, 20.0) for _ in range(3)]
        io[kn.IO_Q : kn.IO_Q + 4] = _unit_quaternion(u)
        for base in (kn.IO_WIND, kn.IO_ACCEL, kn.IO_ANG):
            io[base : base + 3] = [u(-8.0, 8.0) for _ in range(3)]
        io[kn.IO_INTEGRAL : kn.IO_INTEGRAL + 3] = [u(-0.05, 0.05) for _ in range(3)]
        io[kn.IO_GROUND] = float(u() < 0.3)
        kind = i % 10
        if kind == 0:  # a special value anywhere in the state or the inputs
            (s if u() < 0.5 else io)[int(u(0.0, 17.0))] = u.pick(SPECIAL)
        elif kind == 1:  # resting on the ground, level, below or near hover thrust
            s[2:6] = 0.0
            s[6:10] = [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)] if u() < 0.5 else [1, 0, 0, 0]
            s[10:13] = 0.0
            io[kn.IO_GROUND] = 1.0
            io[kn.IO_THRUST] = u(0.0, 0.8)
            io[kn.IO_MODE] = kn.MODE_RATES
            io[kn.IO_RATES : kn.IO_RATES + 3] = 0.0
        elif kind == 2:  # descending onto the ground
            s[2], s[5] = -u(0.0, 2e-3), u(0.0, 2.0)
            io[kn.IO_GROUND] = 0.0
        steps = u.pick((1, 1, 1, 2, 3, 50, 400))
        yield s, io, k.copy(), steps


def _canonical(a: np.ndarray) -> bytes:
    return np.where(np.isnan(a), np.nan, a).tobytes()


def physics_digest() -> dict[str, str]:
    """sha256 of the kernel's outputs over ``kernel_cases`` ("cases"), of one chained run
    ("chain"), and of both ("stub_physics", the committed value)."""
    from sitl_stub import fast_step

    kn = fast_step.load()
    parts = {}
    h = hashlib.sha256()
    for s, io, k, steps in kernel_cases():
        done = kn.physics_steps(s, io, k, steps)
        h.update(int(done).to_bytes(8, "little") + _canonical(s) + _canonical(io))
    parts["cases"] = h.hexdigest()
    # a chained run: one vehicle from the ground up, the inputs changed every 10 steps
    u = _Uniform(7)
    k = _vehicles()[0]
    s = np.zeros(17)
    s[6] = 1.0
    io = np.zeros(kn.N_IO)
    io[kn.IO_GROUND] = 1.0
    h = hashlib.sha256()
    for i in range(300):
        io[kn.IO_MODE] = kn.MODE_ATTITUDE if (i // 50) % 2 else kn.MODE_RATES
        io[kn.IO_THRUST] = 0.62 if i < 200 else 0.3
        io[kn.IO_RATES : kn.IO_RATES + 3] = [u(-0.6, 0.6) for _ in range(3)]
        io[kn.IO_Q : kn.IO_Q + 4] = [1.0, u(-0.05, 0.05), u(-0.05, 0.05), u(-1.0, 1.0)]
        io[kn.IO_Q : kn.IO_Q + 4] /= math.sqrt(float(sum(v * v for v in io[kn.IO_Q : kn.IO_Q + 4])))
        for base, amp in ((kn.IO_WIND, 3.0), (kn.IO_ACCEL, 0.5), (kn.IO_ANG, 0.5)):
            io[base : base + 3] = [u(-amp, amp) for _ in range(3)]
        left = 10
        while left:
            done = int(kn.physics_steps(s, io, k, left))
            left -= done
            h.update(done.to_bytes(8, "little") + _canonical(s) + _canonical(io))
    parts["chain"] = h.hexdigest()
    parts[KEY] = hashlib.sha256((parts["cases"] + parts["chain"]).encode()).hexdigest()
    return parts


def draws_digest() -> str:
    """sha256 of the stub's random draws as a flight makes them: process noise, wind with gust
    (``offboard.sim.disturbances.Wind``, its decay exp(-dt/tau) included) and measurement noise,
    seeded as the server seeds them (20 s of 100 Hz for 5 seeds, about 120000 normals)."""
    from offboard.config import Config
    from sitl_stub.sensors import Environment, Sensors

    noise = Config().noise
    h = hashlib.sha256()
    for seed in range(5):
        env_rng, sensor_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2)
        )
        env = Environment(env_rng, noise.process_var, 0.01, (2.0, -1.0, 0.3), 1.5)
        sensors = Sensors(sensor_rng, noise.measurement_var)
        h.update(np.float64(env.wind.decay).tobytes())
        for _ in range(2000):
            d = env.advance()
            h.update(d.wind_ned_m_s.tobytes() + d.accel_ned_m_s2.tobytes())
            h.update(d.ang_accel_frd_rad_s2.tobytes())
            h.update(
                sensors.position(np.zeros(3)).tobytes() + sensors.attitude(np.zeros(3)).tobytes()
            )
    return h.hexdigest()


def flight_digests(cpu_independent_pilot: bool = False) -> dict[str, str]:
    """Flight.digest() (every packet, truth row and counter) of every scripted flight.

    cpu_independent_pilot: the scripted pilot's sin, cos and tanh (libm's, whose variants
    differ per CPU) taken from ``offboard.model.scalar_kernel`` (compiled, the same bits on
    every CPU), so that every number of the flight is the stub's."""
    from sitl_stub import scripted

    if cpu_independent_pilot:
        from offboard.model import scalar_kernel as sk

        def tanh(x: float) -> float:
            if abs(x) > 20.0:
                return math.copysign(1.0, x)
            e = sk.exp(2.0 * x)
            return (e - 1.0) / (e + 1.0)

        pilot_math = types.SimpleNamespace(sin=sk.sin, cos=sk.cos, tanh=tanh)
    else:
        pilot_math = math  # type: ignore[assignment]
    saved = scripted.math
    scripted.math = pilot_math  # type: ignore[assignment]
    try:
        out = {}
        for script in scripted.SCRIPTS:
            v = scripted.make_vehicle(script)
            assert v.physics_backend == "numba", v.physics_backend_note
            out[script.name] = scripted.fly(script, v).digest()
    finally:
        scripted.math = saved
    return out


def compiled_calls() -> dict[str, list[str]]:
    """The functions the compiled step's optimized LLVM IR declares, the symbols its machine
    code loads or calls, and whether it has FMA instructions (needs a fresh compile: cached
    code is not inspectable)."""
    from sitl_stub import fast_step

    d = fast_step.load().physics_steps
    sig = d.signatures[0]
    ir = d.inspect_llvm(sig)
    asm = d.inspect_asm(sig)
    return {
        "declared": sorted(set(re.findall(r'declare [^@]*@"?([\w.$]+)', ir))),
        "called": sorted(
            set(re.findall(r"movabsq\s+\$([A-Za-z_][\w.$]*)", asm))
            | set(re.findall(r"\b(?:callq?|jmpq?|bl|b)\s+([A-Za-z_][\w.$]*)", asm))
        ),
        "fma_instructions": ["yes"] if re.search(r"\bvfn?m(add|sub)\d", asm) else [],
    }


def _subprocess_report(target: str, cache_dir: Path) -> dict[str, object]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CPU")}
    env.update(OTHER_CPU_ENV)
    env["NUMBA_CACHE_DIR"] = str(cache_dir)
    env["PYTHONPATH"] = str(ROOT)
    if target != "host":
        env["NUMBA_CPU_NAME"] = target
    out = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--report"],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
        stdin=subprocess.DEVNULL,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _report() -> dict[str, object]:
    """What a subprocess prints: its target and every digest (the kernel compiled here)."""
    import numba

    from sitl_stub import fast_step

    fast_step.load()
    return {
        "cpu_name": str(numba.config.CPU_NAME),  # type: ignore[attr-defined]
        "physics": physics_digest(),
        "draws": draws_digest(),
        "flights": flight_digests(),
        "flights_cpu_independent_pilot": flight_digests(cpu_independent_pilot=True),
        "compiled": compiled_calls(),
    }


def _committed() -> str:
    return str(json.loads(FIXTURE.read_text(encoding="utf-8"))[KEY])


# ---- the tests ------------------------------------------------------------------------------


def _compiled() -> bool:
    if __name__ == "__main__":
        return True
    from sitl_stub import fast_step

    return fast_step.platform_reason() is None


needs_kernel = pytest.mark.skipif(not _compiled(), reason="numba is not installed")


@needs_kernel
def test_the_kernel_hashes_to_the_committed_value() -> None:
    assert physics_digest()[KEY] == _committed()


def test_the_fixture_is_a_flat_json_object() -> None:
    doc = json.loads(FIXTURE.read_text(encoding="utf-8"))
    assert isinstance(doc, dict) and all(isinstance(v, str) for v in doc.values())
    assert re.fullmatch(r"[0-9a-f]{64}", doc[KEY])


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, object]]:
    """Each target's report, one subprocess after the other (each compiles the kernel anew)."""
    base = tmp_path_factory.mktemp("numba-targets")
    return {t: _subprocess_report(t, base / t) for t in TARGETS}


@needs_kernel
@pytest.mark.targets
@pytest.mark.parametrize("target", TARGETS)
def test_other_cpus_compute_the_same_bits(
    target: str, reports: dict[str, dict[str, object]]
) -> None:
    """Compiled for another CPU, with another BLAS core and libm variant: the committed hash,
    machine code that calls nothing but sqrt and fma, and the same draws as here."""
    r = reports[target]
    assert r["cpu_name"] == ("None" if target == "host" else target)
    compiled = r["compiled"]
    assert isinstance(compiled, dict)
    for name in (*compiled["declared"], *compiled["called"]):
        assert ALLOWED_SYMBOLS.match(name), f"the compiled step calls {name} ({target})"
    assert bool(compiled["fma_instructions"]) == (target != "generic")
    physics = r["physics"]
    assert isinstance(physics, dict)
    assert physics == physics_digest()
    assert physics[KEY] == _committed()
    assert r["draws"] == draws_digest()


@needs_kernel
@pytest.mark.targets
def test_a_scripted_flight_is_the_same_on_every_target(
    reports: dict[str, dict[str, object]],
) -> None:
    """Every scripted lockstep flight, compiled for generic x86-64, haswell and the host (under
    the same libm variant, which the scripted pilot's own sin and cos use): the same packets,
    truth rows and counters. With the pilot's sin, cos and tanh the same on every CPU too, the
    flights there are the flights here, whose libm variant and BLAS core are others: the stub's
    Python side (the position loop, the Euler angles it reports) did not differ either."""
    for kind in ("flights", "flights_cpu_independent_pilot"):
        host = reports["host"][kind]
        for target in TARGETS:
            assert reports[target][kind] == host, (kind, target)
    assert reports["host"]["flights_cpu_independent_pilot"] == flight_digests(True)


if __name__ == "__main__":
    if sys.argv[1:] == ["--report"]:
        print(json.dumps(_report()))
    else:
        print(json.dumps(physics_digest(), indent=1))
