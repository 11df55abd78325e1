"""The compiled particle step (offboard/model/kernel.py) against its numpy reference: the same
random inputs give bit-identical states, distances, costs and commands; pid never loads numba;
nothing compiles after the controller is built."""

from __future__ import annotations

import dataclasses
import hashlib
import subprocess
import sys

import numpy as np
import pytest

from offboard.config import Config, with_overrides
from offboard.control.cost import PathCost
from offboard.control.improved_mpc import ImprovedPfMpcPlanner
from offboard.control.pf_mpc import PfMpcPlanner
from offboard.control.plan import LazyStates
from offboard.control.reference import Reference
from offboard.model import dynamics, kernel_support
from offboard.simulate import simulate

pytestmark = pytest.mark.skipif(
    kernel_support.unsupported_reason() is not None,
    reason=f"kernel not bit-exact here: {kernel_support.unsupported_reason()}",
)

CFG = Config()
V = CFG.vehicle
SIZES = (1, 20, 1000)
TARGET = np.array([20.0, 0.0, -5.0])


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float).view(np.int64)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Bit-identical (NaN payloads and the sign of zero included)."""
    return a.shape == b.shape and bool(np.array_equal(_bits(a), _bits(b)))


def _states(rng: np.random.Generator, m: int) -> np.ndarray:
    """Random states (12, M): positions, velocities, attitudes up to 1.5 rad, fast rates."""
    x = np.empty((12, m))
    x[:3] = rng.normal(0.0, 5.0, (3, m))
    x[3:6] = rng.normal(0.0, 2.0, (3, m))
    x[6:9] = rng.normal(0.0, 0.5, (3, m))
    x[9:] = rng.normal(0.0, 1.0, (3, m))
    return x


@pytest.mark.parametrize("m", SIZES)
@pytest.mark.parametrize("dt_s", [0.01, 0.05, 0.0037])
@pytest.mark.parametrize("trig", dynamics.TRIGS)
def test_step_is_bit_identical(m: int, dt_s: float, trig: str) -> None:
    rng = np.random.default_rng(m)
    ref = dynamics.Stepper(V, dt_s, "numpy", trig)
    ker = dynamics.Stepper(V, dt_s, "numba", trig)
    for noise in (None, rng.normal(0.0, 3.0, (6, m)), rng.normal(0.0, 3.0, (6, 1))):
        x = _states(rng, m)
        u = np.empty((4, m))
        u[0] = rng.uniform(-0.2, 1.2, m)  # thrust beyond both rotor limits
        u[1:] = rng.normal(0.0, 0.5, (3, m))
        assert _same(ref(x, u, noise), ker(x, u, noise))
        # A layout numpy's step would keep (after a resampling) is kept, values unchanged.
        xf = np.asfortranarray(x)
        a, b = ref(xf, u, noise), ker(xf, u, noise)
        assert _same(a, b) and a.flags.f_contiguous == b.flags.f_contiguous


@pytest.mark.parametrize("m", SIZES)
@pytest.mark.parametrize("target", [(20.0, 0.0, -5.0), (0.0, 0.0, -5.0), (3.0, -4.0, 2.0)])
def test_reference_distance_is_bit_identical(m: int, target: tuple[float, float, float]) -> None:
    rng = np.random.default_rng(7 + m)
    ref = Reference.for_planner(rng.normal(0.0, 1.0, 3), np.array(target), CFG.planner)
    for rows in (_states(rng, m), np.asfortranarray(_states(rng, m))):
        a = PathCost(ref, 0.46, rows, "numpy")
        b = PathCost(ref, 0.46, rows, "numba")
        assert _same(a.value, b.value)
        nxt = _states(rng, m)
        assert _same(a.add_step(nxt), b.add_step(nxt))
        assert _same(a.finish(nxt), b.finish(nxt))


def _belief(m: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.zeros((m, 12))
    x[:, :3] = rng.normal(0.0, 0.05, (m, 3))
    x[:, 3:6] = rng.normal(0.0, 0.2, (m, 3))
    x[:, 6:9] = rng.normal(0.0, 0.02, (m, 3))
    return x, rng.normal(0.0, 1.0, m)


@pytest.mark.parametrize("m", SIZES)
@pytest.mark.parametrize("push", [None, np.array([0.3, -0.2, 0.1])])
@pytest.mark.parametrize("process_noise", [False, True])
@pytest.mark.parametrize("trig", dynamics.TRIGS)
def test_improved_rollouts_are_bit_identical(
    m: int, push: np.ndarray | None, process_noise: bool, trig: str
) -> None:
    overrides = {"improved.process_noise": process_noise, "improved.rollout_trig": trig}
    im = with_overrides(CFG, **overrides).improved
    x, logw = _belief(m, 11)
    ref = Reference.for_planner(np.zeros(3), TARGET, CFG.planner)
    plans = []
    for backend in ("numpy", "numba"):
        pl = ImprovedPfMpcPlanner(
            V, CFG.planner, im, CFG.dt_s, CFG.filter.process_var, np.random.default_rng(5), backend
        )
        # Two calls: the second starts from the warm-started plan.
        pl.plan(x, logw, np.array([0.5, 0.0, 0.0, 0.0]), ref, 0.0, push)
        plans.append(pl.plan(x, logw, np.array([0.5, 0.0, 0.0, 0.0]), ref, 0.01, push))
    a, b = plans
    assert _same(a.cost, b.cost) and _same(a.u, b.u) and _same(a.sequence, b.sequence)
    assert isinstance(b.states, LazyStates)  # computed now, by the full rollout
    assert all(_same(sa, sb) for sa, sb in zip(a.states, b.states, strict=True))
    assert b.states[0] is x and len(b.states) == CFG.planner.horizon + 1


@pytest.mark.parametrize("m", SIZES)
@pytest.mark.parametrize("mode", ["none", "column", "full"])
def test_rollout_cost_without_states_equals_the_full_rollouts(m: int, mode: str) -> None:
    from offboard.model import kernel

    rng = np.random.default_rng(40 + m)
    n = 7
    x = _states(rng, m)
    inputs = np.empty((n, 4, m))
    inputs[:, 0] = rng.uniform(-0.2, 1.2, (n, m))
    inputs[:, 1:] = rng.normal(0.0, 0.5, (n, 3, m))
    noise_mode, noise = {
        "none": (kernel.NOISE_NONE, kernel.EMPTY_NOISE3),
        "column": (kernel.NOISE_COLUMN, rng.normal(0.0, 1.0, (1, 6, 1))),
        "full": (kernel.NOISE_FULL, rng.normal(0.0, 1.0, (n, 6, m))),
    }[mode]
    consts = dynamics.Stepper(V, 0.1, "numba").kernel_consts
    assert consts is not None
    for target in ((20.0, 0.0, -5.0), (0.0, 0.0, -5.0)):
        ref = Reference.for_planner(np.zeros(3), np.array(target), CFG.planner)
        packed = kernel.pack_reference(ref.start_ned_m, ref.target_ned_m, ref.ts_m, ref.direction)
        full, alone = np.empty(m), np.empty(m)
        kernel.rollout_into(x, inputs, noise, noise_mode, consts, packed, 0.46,
                            np.empty((n + 1, 12, m)), full)  # fmt: skip
        kernel.rollout_cost_into(x, inputs, noise, noise_mode, consts, packed, 0.46,
                                 np.empty((2, 12, m)), alone)  # fmt: skip
        assert _same(full, alone)


@pytest.mark.parametrize("m", SIZES)
def test_paper_plan_is_bit_identical(m: int) -> None:
    x, logw = _belief(m, 12)
    ref = Reference.for_planner(np.zeros(3), TARGET, CFG.planner)
    plans = []
    for backend in ("numpy", "numba"):
        pl = PfMpcPlanner(
            V, CFG.planner, CFG.dt_s, CFG.filter.process_var, np.random.default_rng(6), backend
        )
        plans.append(pl.plan(x, logw, np.array([0.5, 0.0, 0.0, 0.0]), ref))
    a, b = plans
    assert a.resamples == b.resamples and a.best == b.best
    assert _same(a.cost, b.cost) and _same(a.u, b.u) and _same(a.sequence, b.sequence)
    assert all(_same(sa, sb) for sa, sb in zip(a.states, b.states, strict=True))


def _command_hash(controller: str, backend: str, duration_s: float, trig: str = "libm") -> str:
    cfg = with_overrides(
        CFG, controller=controller, backend=backend, **{"improved.rollout_trig": trig}
    )
    r = simulate(cfg, seed=3, duration_s=duration_s)
    return hashlib.sha256(np.ascontiguousarray(r.commands).tobytes()).hexdigest()


def test_simulate_commands_hash_identically_over_15_s() -> None:
    assert _command_hash("improved", "numpy", 15.0) == _command_hash("improved", "numba", 15.0)


def test_simulate_with_the_polynomial_trig_hashes_identically() -> None:
    a = _command_hash("improved", "numpy", 5.0, "poly")
    assert a == _command_hash("improved", "numba", 5.0, "poly")
    assert a != _command_hash("improved", "numba", 5.0, "libm")  # it is another math


def test_paper_simulate_commands_hash_identically() -> None:
    assert _command_hash("paper", "numpy", 3.0) == _command_hash("paper", "numba", 3.0)


def test_kernel_never_compiles_after_import() -> None:
    from offboard.control import pf_mpc_kernel
    from offboard.estimation import update_kernel
    from offboard.model import kernel, pcg64_kernel

    _command_hash("improved", "numba", 0.3)
    _command_hash("paper", "numba", 0.3)
    compiled = (
        kernel.step_into,
        kernel.distance_into,
        kernel.rollout_into,
        kernel.rollout_cost_into,
        kernel.exp_into,
        kernel.log_into,
        kernel.np_sum,
        kernel.np_dot,
        kernel.normal_scaled_into,
        kernel.smooth_inputs_into,
        pcg64_kernel.pcg64_standard_normal_into,
        pcg64_kernel.smooth_inputs_pcg64_into,
        pcg64_kernel.normal_scaled_pcg64_into,
        kernel.interp_columns_into,
        update_kernel.weigh_into,
        update_kernel.resample_into,
        update_kernel.predict_weigh_into,
        update_kernel.predict_weigh_drawn_into,
        update_kernel.resample_shrink_into,
        update_kernel.resample_shrink_drawn_into,
        pf_mpc_kernel.paper_plan_into,
    )
    for fn in compiled:
        assert len(fn.signatures) == 1, fn
    # Another layout is refused, not compiled.
    xf = np.asfortranarray(np.zeros((12, 3)))
    with pytest.raises(TypeError):
        kernel.step_into(xf, np.zeros((4, 3)), kernel.EMPTY_NOISE, 0, np.zeros(62), xf)
    assert len(kernel.step_into.signatures) == 1


def test_pid_controller_does_not_import_numba() -> None:
    code = (
        "import sys, numpy as np\n"
        "import offboard.controller as c\n"
        "from offboard.config import Config, with_overrides\n"
        "from offboard.interfaces import Observation\n"
        "ctrl = c.make_controller(with_overrides(Config(), controller='pid'), np.zeros(3), 0)\n"
        "for k in range(3):\n"
        "    ctrl.update(Observation(t_s=0.01 * k, pos_ned_m=np.zeros(3)))\n"
        "assert ctrl.backend == 'numpy'\n"
        "print('numba' in sys.modules, 'offboard.model.kernel' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False"]


def test_backend_is_a_config_key_checked_by_name() -> None:
    from offboard.config import ConfigError, config_from_dict

    assert config_from_dict({"backend": "numpy"}).backend == "numpy"
    with pytest.raises(ConfigError, match="backend"):
        config_from_dict({"backend": "fortran"})


def test_kernel_normals_equal_numpys_and_leave_the_same_state() -> None:
    from offboard.model import kernel

    a, b = np.random.default_rng(21), np.random.default_rng(21)
    std = np.array([1.0, 0.0, 2.5, -0.5])
    # 2.4 M draws: the ziggurat's rejections and its tail (|z| > 3.65) occur many times.
    ours = np.empty((600, 4, 1000))
    kernel.normal_scaled_into(a, std, ours)
    theirs = b.standard_normal((600, 4, 1000))
    theirs *= std[:, None]
    assert _same(ours, theirs) and np.abs(theirs).max() > 3.7
    assert a.bit_generator.state == b.bit_generator.state
    assert a.random() == b.random()


def test_inline_pcg64_normals_equal_numpys_and_leave_the_same_state() -> None:
    """The inline PCG64 + ziggurat: 2.4 M draws in pieces of sizes around its 256-draw blocks
    (rejections and the tail included), after a 32-bit draw (numpy's buffered half-word is
    kept), the same numbers and the same state as numpy's own standard_normal."""
    from offboard.model import pcg64_kernel

    a, b = np.random.default_rng(22), np.random.default_rng(22)
    a.integers(0, 2**31, dtype=np.uint32)
    b.integers(0, 2**31, dtype=np.uint32)
    stream = pcg64_kernel.Pcg64Stream.for_generator(a)
    assert stream is not None
    for n in (0, 1, 255, 256, 257, 511, 1000, 4097, 2_400_000):
        ours = np.empty(n)
        pcg64_kernel.pcg64_standard_normal_into(stream.begin(), stream.jump, ours)
        stream.end()
        theirs = b.standard_normal(n)
        assert _same(ours, theirs)
        assert a.bit_generator.state == b.bit_generator.state
    assert np.abs(theirs).max() > 3.7  # the ziggurat's tail
    assert a.integers(0, 2**31, dtype=np.uint32) == b.integers(0, 2**31, dtype=np.uint32)
    assert a.random() == b.random()


def test_inline_pcg64_is_used_only_on_pcg64() -> None:
    from offboard.model import pcg64_kernel

    assert pcg64_kernel.pcg64_self_check()
    for bg in (np.random.MT19937(1), np.random.Philox(1), np.random.SFC64(1)):
        assert pcg64_kernel.Pcg64Stream.for_generator(np.random.Generator(bg)) is None


@pytest.mark.parametrize("m", SIZES)
def test_inline_pcg64_smoothing_equals_the_generator_kernels(m: int) -> None:
    """smooth_inputs_pcg64_into / normal_scaled_pcg64_into against smooth_inputs_into /
    normal_scaled_into on numba's Generator: the same inputs, xi and state after."""
    from offboard.model import kernel, pcg64_kernel

    a, b = np.random.default_rng(23 + m), np.random.default_rng(23 + m)
    n = CFG.planner.horizon
    lo, hi = (np.ascontiguousarray(v, dtype=float) for v in V.input_limits)
    std = np.array([0.2, 1.5, 1.5, 0.8])  # wide: many inputs clipped at both limits
    nominal = np.ascontiguousarray(np.tile([V.hover_thrust, 0.3, -0.2, 0.0], (n, 1)))
    xi_std = np.array([0.5, 0.5, 0.5, 2.0, 2.0, 2.0])
    for beta in (0.0, 0.8, 1.0):
        ours, theirs = np.empty((n, 4, m)), np.empty((n, 4, m))
        xo, xt = np.empty((n, 6, m)), np.empty((n, 6, m))
        stream = pcg64_kernel.Pcg64Stream.for_generator(a)
        assert stream is not None
        state = stream.begin()
        pcg64_kernel.smooth_inputs_pcg64_into(state, stream.jump, std, beta, nominal, lo, hi, ours)
        pcg64_kernel.normal_scaled_pcg64_into(state, stream.jump, xi_std, xo)
        stream.end()
        kernel.smooth_inputs_into(b, std, beta, nominal, lo, hi, theirs)
        kernel.normal_scaled_into(b, xi_std, xt)
        assert _same(ours, theirs) and _same(xo, xt)
        assert a.bit_generator.state == b.bit_generator.state


def test_interp_columns_follow_numpys_interp() -> None:
    """The warm start's resampling of the plan (four np.interp calls) in one compiled call:
    shifted horizons, nodes hit exactly, both ends, NaN and infinite values and times."""
    from offboard.model import kernel

    rng = np.random.default_rng(31)
    step = 0.1 * np.arange(40)
    for trial in range(300):
        t_old = rng.uniform(-5.0, 50.0) + step
        shift = rng.choice([0.0, 0.01, 0.1, 0.35, -0.2, 4.0, 10.0, rng.uniform(-1.0, 1.0)])
        t_new = t_old + shift
        fp = rng.normal(0.0, 1.0, (40, 4)) * 10.0 ** rng.uniform(-3, 3, 4)
        if trial % 5 == 0:
            fp[rng.integers(0, 40, 3), rng.integers(0, 4, 3)] = rng.choice(
                [np.nan, np.inf, -np.inf]
            )
        if trial % 7 == 0:
            t_new[rng.integers(0, 40)] = np.nan
        out = np.empty((40, 4))
        assert kernel.interp_columns_into(t_new, t_old, fp, out)
        want = np.stack([np.interp(t_new, t_old, fp[:, c]) for c in range(4)], axis=1)
        assert _same(out, want)
    out = np.full((3, 4), 7.0)
    flat = np.array([0.0, 1.0, 1.0])  # not strictly increasing: numpy's search decides there
    assert not kernel.interp_columns_into(flat, flat, np.zeros((3, 4)), out)
    assert not kernel.interp_columns_into(flat[:1], flat[:1], np.zeros((1, 4)), out)
    assert np.all(out == 7.0)


@pytest.mark.parametrize("m", SIZES)
@pytest.mark.parametrize("velocity_std_m_s", [0.0, 0.2])  # 0: the reported velocity unweighed
def test_particle_filter_is_bit_identical(m: int, velocity_std_m_s: float) -> None:
    from offboard.estimation.particle_filter import ParticleFilter
    from offboard.interfaces import Observation

    params = dataclasses.replace(CFG.filter, velocity_std_m_s=velocity_std_m_s)
    obs_rng = np.random.default_rng(30)
    filters = [
        ParticleFilter(V, params, CFG.dt_s, np.random.default_rng(31), m, backend)
        for backend in ("numpy", "numba")
    ]
    u = np.array([0.5, 0.1, -0.1, 0.0])
    for k in range(12):
        obs = Observation(
            t_s=0.01 * k,
            pos_ned_m=obs_rng.normal(0.0, 0.05, 3),
            euler_rad=obs_rng.normal(0.0, 0.01, 3),
            rates_frd_rad_s=obs_rng.normal(0.0, 0.01, 3),
            vel_ned_m_s=obs_rng.normal(0.0, 0.1, 3),
        )
        for pf in filters:
            if not pf.initialized:
                pf.initialize(obs)
            else:
                pf.predict(u, 0.01, np.array([0.1, 0.0, -0.2]))
                pf.update(obs)
        a, b = filters
        assert _same(a.particles, b.particles) and _same(a.logw, b.logw)
        assert a.ess == b.ess and _same(a.estimate(), b.estimate())
    assert filters[0].resample_count == filters[1].resample_count
    assert m == 1 or filters[0].resample_count > 0  # one particle never resamples


@pytest.mark.parametrize("m", (1, 2, 5, 20, 1003))
@pytest.mark.parametrize("layout", ["C", "F"])
def test_filter_weighing_is_bit_identical(m: int, layout: str) -> None:
    """The compiled likelihood, log-weights and N_eff against numpy's, for both layouts of the
    particles (numpy's (M, 3) @ (3,) sums differently for each), with and without attitude and
    rates, non-finite particles and a cloud that has lost the vehicle."""
    from offboard.estimation.particle_filter import ParticleFilter
    from offboard.interfaces import Observation

    rng = np.random.default_rng(40 + m)
    pfs = [
        ParticleFilter(V, CFG.filter, CFG.dt_s, np.random.default_rng(0), m, backend)
        for backend in ("numpy", "numba")
    ]
    for trial in range(6):
        x = _states(rng, m).T * 0.05
        x[:, 6:9] += rng.choice([0.0, 6.0, -7.0], (m, 3))  # angles beyond +-pi wrap
        if trial == 3 and m > 2:
            x[0, 0] = np.nan
            x[1, 4] = np.inf
        x = np.ascontiguousarray(x) if layout == "C" else np.asfortranarray(x)
        logw = rng.normal(0.0, 1.0, m)
        if trial == 4:
            logw[: max(1, m // 2)] = -np.inf
        far = 100.0 if trial == 5 else 0.0
        obs = Observation(
            t_s=0.1,
            pos_ned_m=rng.normal(far, 0.05, 3),
            euler_rad=None if trial == 1 else rng.normal(0.0, 0.02, 3),
            rates_frd_rad_s=None if trial == 2 else rng.normal(0.0, 0.02, 3),
        )
        got = []
        for pf in pfs:
            pf.particles, pf.logw = x, logw.copy()
            got.append(pf._weigh_kernel(obs) if pf.backend == "numba" else pf._weigh(obs))
        a, b = got
        assert (a is None) == (b is None) and (trial != 5 or a is None)
        if a is not None and b is not None:
            assert _same(a[0], b[0]) and _same(a[1], b[1]) and a[2] == b[2]


@pytest.mark.parametrize("scheme", ["systematic", "stratified", "multinomial"])
@pytest.mark.parametrize("m", (1, 3, 20, 1000))
def test_compiled_resampling_is_bit_identical(scheme: str, m: int) -> None:
    from offboard.estimation import resampling, update_kernel

    rng = np.random.default_rng(50 + m)
    for trial in range(20):
        w = rng.random(m) ** rng.uniform(1.0, 30.0)
        w /= w.sum()
        if trial % 5 == 0:  # a cdf that rounds past 1 before its last entry
            w = np.full(m, 1.0 / 3.0) if m == 3 else w
        a, b = np.random.default_rng(trial), np.random.default_rng(trial)
        ref = resampling.resampler(scheme)(w, a)
        idx = np.empty(m, dtype=np.int64)
        update_kernel.resample_into(b, update_kernel.SCHEME_CODES[scheme], w, idx)
        assert np.array_equal(ref, idx) and a.random() == b.random()


def test_searchsorted_follows_numpys_steps_on_unsorted_cdfs() -> None:
    from offboard.estimation.update_kernel import _searchsorted_right

    rng = np.random.default_rng(60)
    for _ in range(300):
        cdf = rng.choice([0.1, 0.3, 0.5, 0.7, 1.0, np.nan], rng.integers(1, 9))
        u = np.sort(rng.choice([0.0, 0.1, 0.3, 0.4, 0.7, 0.99, 1.0], rng.integers(1, 9)))
        out = np.empty(u.size, dtype=np.int64)
        _searchsorted_right(cdf, u, out)
        assert np.array_equal(out, np.searchsorted(cdf, u, side="right"))


@pytest.mark.parametrize("n", (0, 1, 7, 8, 9, 16, 17, 31, 32, 33, 128, 129, 257, 1000, 4001))
def test_sum_dot_and_log_follow_numpy(n: int) -> None:
    from offboard.model import kernel
    from offboard.platform_info import pin_blas_threads

    pin_blas_threads()  # OpenBLAS splits a long ddot over threads otherwise
    rng = np.random.default_rng(70 + n)
    a = rng.random(n) ** 7 * 10.0 ** rng.uniform(-3, 3, n)
    out = np.empty(n)
    kernel.log_into(np.maximum(a, 1e-300), out)
    assert kernel.np_sum(a) == a.sum() and kernel.np_dot(a, a) == np.dot(a, a)
    assert _same(out, np.log(np.maximum(a, 1e-300)))


@pytest.mark.parametrize("m", (2, 20, 1000))
@pytest.mark.parametrize("scheme", ["stratified", "multinomial"])
@pytest.mark.parametrize("process_noise", [False, True])
def test_compiled_paper_loop_is_bit_identical(m: int, scheme: str, process_noise: bool) -> None:
    """The paper planner's horizon loop in one compiled call: resampling schemes, with and
    without xi, twice in a row (the Generator's state carries over)."""
    cfg = with_overrides(
        CFG, **{"planner.resampling": scheme, "planner.process_noise": process_noise}
    )
    x, logw = _belief(m, 13)
    ref = Reference.for_planner(np.zeros(3), TARGET, cfg.planner)
    plans = []
    for backend in ("numpy", "numba"):
        pl = PfMpcPlanner(
            V, cfg.planner, cfg.dt_s, cfg.filter.process_var, np.random.default_rng(8), backend
        )
        pl.plan(x, logw, np.array([0.5, 0.0, 0.0, 0.0]), ref)
        plans.append(pl.plan(x, logw, np.array([0.45, 0.1, 0.0, -0.1]), ref))
    a, b = plans
    assert a.resamples == b.resamples and a.best == b.best
    assert m == 2 or a.resamples > 0
    assert _same(a.cost, b.cost) and _same(a.u, b.u) and _same(a.inputs, b.inputs)
    assert all(_same(sa, sb) for sa, sb in zip(a.states, b.states, strict=True))
    for ia, ib in zip(a.ancestors, b.ancestors, strict=True):
        assert (ia is None) == (ib is None) and (ia is None or np.array_equal(ia, ib))


@pytest.mark.parametrize("controller", ["paper", "improved"])
def test_building_the_controller_loads_every_compiled_module(controller: str) -> None:
    """The compiled code is loaded (or compiled) when the controller is built, before any
    arming: never at the first update or plan in flight."""
    code = (
        "import sys, numpy as np\n"
        "import offboard.controller as c\n"
        "from offboard.config import Config, with_overrides\n"
        f"cfg = with_overrides(Config(), controller={controller!r})\n"
        "ctrl = c.make_controller(cfg, np.zeros(3), 0)\n"
        "mods = ['offboard.model.kernel', 'offboard.estimation.update_kernel']\n"
        f"mods += ['offboard.control.pf_mpc_kernel'] if {controller!r} == 'paper' else []\n"
        "print(ctrl.backend, all(m in sys.modules for m in mods))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["numba", "True"]


def test_the_kernel_leaves_scipy_lapack_alone() -> None:
    """Importing the kernel before scipy.linalg must not hand scipy numpy's ILP64 LAPACK
    (it did: least_squares raised "Too large work array required")."""
    code = (
        "import numpy as np, offboard.model.kernel\n"
        "from scipy.optimize import least_squares\n"
        "f = lambda x: np.array([x[0] - 1, x[1] - 2, x[0] * x[1] - 2, x[0] + x[1]])\n"
        "print(np.round(least_squares(f, [0.5, 0.5]).x, 4).tolist())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-500:]
    assert out.stdout.strip() == "[0.6551, 1.093]"
