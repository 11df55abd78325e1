"""The compiled kernels (offboard/model/kernel.py, update_kernel, pf_mpc_kernel, pcg64_kernel)
against the numpy reference (backend "numpy"): the kernels define the numbers (the same bits
on every CPU), numpy states the same math with numpy's and libm's exp/log/sin/cos and the
BLAS's sum orders, so the two agree within tests/reference_tolerance.py's STEP_TOL (one call)
and CHAIN_TOL (a rollout, a plan, the filter over several steps), not bit for bit. Discrete
outcomes (resampling counts, ancestors, the best path) are asserted equal where they are for
these fixed seeds (a rounding difference could flip one comparison). Kernel against kernel
(the cost-only rollout, the inline PCG64's integers and state) stays bit-identical. Whole
flights are chaotic on improved: there the agreement is stated as flight figures. Also: pid
on numba runs the kernels' filter; nothing compiles after the controller is built.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from reference_tolerance import CHAIN_TOL, STEP_TOL, assert_close

from offboard.config import Config, with_overrides
from offboard.control.cost import PathCost
from offboard.control.improved_mpc import ImprovedPfMpcPlanner
from offboard.control.pf_mpc import PfMpcPlanner
from offboard.control.plan import LazyStates, Plan
from offboard.control.reference import Reference
from offboard.model import dynamics, kernel_support
from offboard.simulate import SimResult, simulate

pytestmark = pytest.mark.skipif(
    kernel_support.unsupported_reason() is not None,
    reason=f"the kernels run only where numba is installed: {kernel_support.unsupported_reason()}",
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


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| in units of the last place of the larger magnitude (0 where equal)."""
    return np.abs(a - b) / np.spacing(np.maximum(np.abs(a), np.abs(b)))


def _assert_normals_within_4_ulp(ours: np.ndarray, theirs: np.ndarray) -> None:
    """pcg64_kernel's docstring: the ziggurat's fast path (no exp, no log1p: about 79 draws in
    80) gives numpy's bits, its wedges and tail (this package's exp and log1p, not libm's)
    within 4 ulp. Measured here: all 2.4 M draws of numpy's bits."""
    assert ours.shape == theirs.shape and np.all(np.isfinite(ours))
    assert float(_ulps(ours, theirs).max(initial=0.0)) <= 4.0
    assert ours.size == 0 or np.count_nonzero(ours == theirs) >= 0.98 * ours.size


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
def test_step_agrees_within_step_tol(m: int, dt_s: float, trig: str) -> None:
    """One model step (measured: within 1 ulp with np.sin/np.cos, 0 with rotations.sincos)."""
    rng = np.random.default_rng(m)
    ref = dynamics.Stepper(V, dt_s, "numpy", trig)
    ker = dynamics.Stepper(V, dt_s, "numba", trig)
    for noise in (None, rng.normal(0.0, 3.0, (6, m)), rng.normal(0.0, 3.0, (6, 1))):
        x = _states(rng, m)
        u = np.empty((4, m))
        u[0] = rng.uniform(-0.2, 1.2, m)  # thrust beyond both rotor limits
        u[1:] = rng.normal(0.0, 0.5, (3, m))
        assert_close(ref(x, u, noise), ker(x, u, noise), STEP_TOL, "step")
        # A layout numpy's step would keep (after a resampling) is kept.
        xf = np.asfortranarray(x)
        a, b = ref(xf, u, noise), ker(xf, u, noise)
        assert_close(a, b, STEP_TOL, "step, F order")
        assert a.flags.f_contiguous == b.flags.f_contiguous


@pytest.mark.parametrize("m", SIZES)
@pytest.mark.parametrize("target", [(20.0, 0.0, -5.0), (0.0, 0.0, -5.0), (3.0, -4.0, 2.0)])
def test_reference_distance_agrees_within_step_tol(
    m: int, target: tuple[float, float, float]
) -> None:
    """PathCost's distance, one step and the terminal cost (measured: within 2 ulp)."""
    rng = np.random.default_rng(7 + m)
    ref = Reference.for_planner(rng.normal(0.0, 1.0, 3), np.array(target), CFG.planner)
    for rows in (_states(rng, m), np.asfortranarray(_states(rng, m))):
        a = PathCost(ref, 0.46, rows, "numpy")
        b = PathCost(ref, 0.46, rows, "numba")
        assert_close(a.value, b.value, STEP_TOL, "distance")
        nxt = _states(rng, m)
        assert_close(a.add_step(nxt), b.add_step(nxt), STEP_TOL, "add_step")
        assert_close(a.finish(nxt), b.finish(nxt), STEP_TOL, "finish")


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
def test_improved_rollouts_agree_within_chain_tol(
    m: int, push: np.ndarray | None, process_noise: bool, trig: str
) -> None:
    """Two plans (the second warm-started): costs, input, sequence and the rollouts' states
    within CHAIN_TOL (measured: within 2.2e-15)."""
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
    assert_close(a.cost, b.cost, CHAIN_TOL, "cost")
    assert_close(a.u, b.u, CHAIN_TOL, "u")
    assert_close(a.sequence, b.sequence, CHAIN_TOL, "sequence")
    assert isinstance(b.states, LazyStates)  # computed now, by the full rollout
    assert len(a.states) == len(b.states) == CFG.planner.horizon + 1
    for j, (sa, sb) in enumerate(zip(a.states, b.states, strict=True)):
        assert_close(sa, sb, CHAIN_TOL, f"states[{j}]")
    assert b.states[0] is x


@pytest.mark.parametrize("m", SIZES)
@pytest.mark.parametrize("mode", ["none", "column", "full"])
def test_rollout_cost_without_states_equals_the_full_rollouts(m: int, mode: str) -> None:
    """Kernel against kernel: the cost-only rollout is bit-identical to the full one."""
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


def _assert_paper_plans_agree(a: Plan, b: Plan) -> None:
    """Two paper plans: the discrete outcomes equal (measured so for every seed and size
    here: the same resamplings, ancestors and best path), the numbers within CHAIN_TOL
    (measured: within 1.6e-16)."""
    assert a.resamples == b.resamples and a.best == b.best
    for ia, ib in zip(a.ancestors, b.ancestors, strict=True):
        assert (ia is None) == (ib is None)
        assert ia is None or ib is None or np.array_equal(ia, ib)
    for name in ("cost", "u", "sequence", "inputs"):
        assert_close(getattr(a, name), getattr(b, name), CHAIN_TOL, name)
    for j, (sa, sb) in enumerate(zip(a.states, b.states, strict=True)):
        assert_close(sa, sb, CHAIN_TOL, f"states[{j}]")


@pytest.mark.parametrize("m", SIZES)
def test_paper_plan_agrees_within_chain_tol(m: int) -> None:
    x, logw = _belief(m, 12)
    ref = Reference.for_planner(np.zeros(3), TARGET, CFG.planner)
    plans = []
    for backend in ("numpy", "numba"):
        pl = PfMpcPlanner(
            V, CFG.planner, CFG.dt_s, CFG.filter.process_var, np.random.default_rng(6), backend
        )
        plans.append(pl.plan(x, logw, np.array([0.5, 0.0, 0.0, 0.0]), ref))
    _assert_paper_plans_agree(*plans)


def _flight(
    controller: str, backend: str, duration_s: float, seed: int = 3, trig: str = "poly"
) -> SimResult:
    cfg = with_overrides(
        CFG, controller=controller, backend=backend, **{"improved.rollout_trig": trig}
    )
    return simulate(cfg, seed=seed, duration_s=duration_s)


def _distance_to_target(r: SimResult) -> float:
    return float(np.linalg.norm(r.true_ned_m[-1] - TARGET))


IMPROVED_AGREE_STEPS = 40
"""The improved flights' commands agree within CHAIN_TOL for at least this many control steps
(measured: the first step beyond it was 75 to 298 for seeds 0-5, both trigs)."""


@pytest.mark.parametrize("trig", dynamics.TRIGS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_improved_flights_agree_at_first(seed: int, trig: str) -> None:
    """Closed loop on improved, the two backends fly two realizations of one controller: the
    commands differ from step 0 (~1e-16) and the differences grow (the planner's sampling and
    the filter's resampling feed them back: ~1e-14 after 20 steps, ~1e-11 after 50), so only
    the first IMPROVED_AGREE_STEPS steps are within CHAIN_TOL."""
    a = _flight("improved", "numpy", 0.5, seed, trig)
    b = _flight("improved", "numba", 0.5, seed, trig)
    assert np.array_equal(a.sent, b.sent) and a.sent[:IMPROVED_AGREE_STEPS].all()
    n = IMPROVED_AGREE_STEPS
    assert_close(a.commands[:n], b.commands[:n], CHAIN_TOL, "commands")


def test_improved_flights_both_reach_the_target() -> None:
    """Over 12 s (seed 0) the two realizations end within 0.3 m of the target (measured, seeds
    0-3: 0.10-0.21 m at 12 s, 0.03-0.18 m at 15 s, on either backend), their truth positions
    apart by less than 4 m at any time (measured: 0.97-1.86 m)."""
    a = _flight("improved", "numpy", 12.0, seed=0)
    b = _flight("improved", "numba", 12.0, seed=0)
    assert _distance_to_target(a) < 0.3 and _distance_to_target(b) < 0.3
    assert float(np.abs(a.true_ned_m - b.true_ned_m).max()) < 4.0


def test_the_rollout_trig_changes_nothing_on_the_kernel() -> None:
    """improved.rollout_trig picks the numpy reference's sin/cos (np.sin or rotations.sincos);
    the kernel's is fma_kernel.sincos either way: the same flight bit for bit (measured: 3 s,
    seeds 0-2)."""
    a = _flight("improved", "numba", 1.0, seed=0, trig="poly")
    b = _flight("improved", "numba", 1.0, seed=0, trig="libm")
    assert _same(a.commands, b.commands) and _same(a.true_state, b.true_state)


@pytest.mark.parametrize("seed", [0, 1])
def test_paper_flights_fly_the_same_commands(seed: int) -> None:
    """The paper planner's command is the last command plus one drawn increment (the same
    draws on both backends), clipped: a choice of the best path, not a computed number. So
    while every step's choice agrees the commands are equal bit for bit (measured: 15 s, seeds
    0-3, every step), and the truth positions within 1e-9 m (measured: within 1.2e-16 m: the
    truth steps on the backend's model step)."""
    a = _flight("paper", "numpy", 3.0, seed)
    b = _flight("paper", "numba", 3.0, seed)
    assert np.array_equal(a.sent, b.sent)
    assert _same(a.commands, b.commands)
    assert float(np.abs(a.true_ned_m - b.true_ned_m).max()) <= 1e-9


@pytest.mark.parametrize("seed", [0, 1])
def test_pid_flights_agree_over_15_s(seed: int) -> None:
    """The pid's law is smooth and its filter resamples the same particles on both backends
    for these seeds: the commands stay within 1e-9 over the whole 15 s flight (measured, seeds
    0-3: within 1.8e-12), the truth positions within 1e-9 m (measured: 1.5e-13 m), and both end
    within 0.3 m of the target (measured: 0.13-0.20 m)."""
    a = _flight("pid", "numpy", 15.0, seed)
    b = _flight("pid", "numba", 15.0, seed)
    assert np.array_equal(a.sent, b.sent)
    assert_close(a.commands, b.commands, 1e-9, "commands")
    assert float(np.abs(a.true_ned_m - b.true_ned_m).max()) <= 1e-9
    assert _distance_to_target(a) < 0.3 and _distance_to_target(b) < 0.3


def test_kernel_never_compiles_after_import() -> None:
    from offboard.control import pf_mpc_kernel
    from offboard.estimation import update_kernel
    from offboard.model import kernel, pcg64_kernel

    _flight("improved", "numba", 0.3)
    _flight("paper", "numba", 0.3)
    _flight("pid", "numba", 0.3)
    compiled = (
        kernel.step_into,
        kernel.distance_into,
        kernel.rollout_into,
        kernel.rollout_cost_into,
        kernel.exp_into,
        kernel.log_into,
        kernel.np_sum,
        kernel.np_dot,
        kernel.mppi_sequence_into,
        pcg64_kernel.pcg64_standard_normal_into,
        pcg64_kernel.smooth_inputs_pcg64_into,
        pcg64_kernel.normal_scaled_pcg64_into,
        kernel.interp_columns_into,
        update_kernel.weigh_into,
        update_kernel.resample_into,
        update_kernel.predict_weigh_drawn_into,
        update_kernel.resample_shrink_drawn_into,
        update_kernel.mean_state_into,
        update_kernel.normalized_weights_into,
        update_kernel.liu_west_into,
        update_kernel.jitter_into,
        pf_mpc_kernel.paper_plan_into,
    )
    for fn in compiled:
        assert len(fn.signatures) == 1, fn
    # Another layout is refused, not compiled.
    xf = np.asfortranarray(np.zeros((12, 3)))
    with pytest.raises(TypeError):
        kernel.step_into(xf, np.zeros((4, 3)), kernel.EMPTY_NOISE, 0, np.zeros(62), xf)
    assert len(kernel.step_into.signatures) == 1


def test_pid_runs_the_kernels_filter_on_numba_and_none_on_numpy() -> None:
    """pid has no rollouts, but its filter is the backend's: on "numba" the compiled filter
    (update_kernel and the inline PCG64 loaded), on "numpy" neither is loaded. (numba itself
    is imported either way: offboard.model.scalar_kernel's exp/sin/atan2 serve the PID law.)"""
    code = (
        "import sys, numpy as np\n"
        "import offboard.controller as c\n"
        "from offboard.config import Config, with_overrides\n"
        "from offboard.interfaces import Observation\n"
        "mods = ('offboard.estimation.update_kernel', 'offboard.model.pcg64_kernel')\n"
        "for backend in ('numpy', 'numba'):\n"
        "    cfg = with_overrides(Config(), controller='pid', backend=backend)\n"
        "    ctrl = c.make_controller(cfg, np.zeros(3), 0)\n"
        "    for k in range(3):\n"
        "        ctrl.update(Observation(t_s=0.01 * k, pos_ned_m=np.zeros(3)))\n"
        "    print(ctrl.backend, ctrl.filter.backend, all(m in sys.modules for m in mods))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["numpy", "numpy", "False", "numba", "numba", "True"]


def test_backend_is_a_config_key_checked_by_name() -> None:
    from offboard.config import ConfigError, config_from_dict

    assert config_from_dict({"backend": "numpy"}).backend == "numpy"
    with pytest.raises(ConfigError, match="backend"):
        config_from_dict({"backend": "fortran"})


def test_inline_pcg64_normals_follow_numpys_and_leave_the_same_state() -> None:
    """The inline PCG64 + ziggurat: 2.4 M draws in pieces of sizes around its 256-draw blocks
    (rejections and the tail included), after a 32-bit draw (numpy's buffered half-word is
    kept): numpy's integers in numpy's order (the same state after every piece), the normals
    within 4 ulp of numpy's standard_normal and at least 98 % of them equal (measured: all)."""
    from offboard.model import pcg64_kernel

    a, b = np.random.default_rng(22), np.random.default_rng(22)
    a.integers(0, 2**31, dtype=np.uint32)
    b.integers(0, 2**31, dtype=np.uint32)
    stream = pcg64_kernel.Pcg64Stream.for_generator(a)
    for n in (0, 1, 255, 256, 257, 511, 1000, 4097, 2_400_000):
        ours = np.empty(n)
        pcg64_kernel.pcg64_standard_normal_into(stream.begin(), stream.jump, ours)
        stream.end()
        theirs = b.standard_normal(n)
        _assert_normals_within_4_ulp(ours, theirs)
        assert a.bit_generator.state == b.bit_generator.state
    assert np.abs(theirs).max() > 3.7  # the ziggurat's tail
    assert a.integers(0, 2**31, dtype=np.uint32) == b.integers(0, 2**31, dtype=np.uint32)
    assert a.random() == b.random()


def test_inline_pcg64_runs_only_on_pcg64() -> None:
    """A stream on any other bit generator is refused (ValueError), not drawn differently."""
    from offboard.model import pcg64_kernel

    assert pcg64_kernel.Pcg64Stream.for_generator(np.random.default_rng(1)) is not None
    for bg in (np.random.MT19937(1), np.random.Philox(1), np.random.SFC64(1)):
        with pytest.raises(ValueError, match="PCG64"):
            pcg64_kernel.Pcg64Stream.for_generator(np.random.Generator(bg))


def _smoothed_numpy(
    rng: np.random.Generator, std: np.ndarray, beta: float, nominal: np.ndarray,
    lo: np.ndarray, hi: np.ndarray, m: int
) -> np.ndarray:  # fmt: skip
    """The improved planner's AR(1) input sampling in numpy (its ``plan`` lines)."""
    n = nominal.shape[0]
    z = rng.standard_normal((n, 4, m)) * std[:, None]
    eps = np.empty_like(z)
    eps[0] = z[0]
    c = np.sqrt(1.0 - beta * beta)
    for j in range(1, n):
        eps[j] = eps[j - 1] * beta + c * z[j]
    eps[:, :, 0] = 0.0
    return np.minimum(np.maximum(nominal[:, :, None] + eps, lo[:, None]), hi[:, None])


@pytest.mark.parametrize("m", SIZES)
def test_inline_pcg64_smoothing_follows_numpy(m: int) -> None:
    """smooth_inputs_pcg64_into / normal_scaled_pcg64_into against the same sampling in numpy
    on numpy's draws: the same state after, xi within 4 ulp, the smoothed inputs within
    STEP_TOL (measured: all equal)."""
    from offboard.model import pcg64_kernel

    a, b = np.random.default_rng(23 + m), np.random.default_rng(23 + m)
    n = CFG.planner.horizon
    lo, hi = (np.ascontiguousarray(v, dtype=float) for v in V.input_limits)
    std = np.array([0.2, 1.5, 1.5, 0.8])  # wide: many inputs clipped at both limits
    nominal = np.ascontiguousarray(np.tile([V.hover_thrust, 0.3, -0.2, 0.0], (n, 1)))
    xi_std = np.array([0.5, 0.5, 0.5, 2.0, 2.0, 2.0])
    for beta in (0.0, 0.8, 1.0):
        ours, xo = np.empty((n, 4, m)), np.empty((n, 6, m))
        stream = pcg64_kernel.Pcg64Stream.for_generator(a)
        state = stream.begin()
        pcg64_kernel.smooth_inputs_pcg64_into(state, stream.jump, std, beta, nominal, lo, hi, ours)
        pcg64_kernel.normal_scaled_pcg64_into(state, stream.jump, xi_std, xo)
        stream.end()
        theirs = _smoothed_numpy(b, std, beta, nominal, lo, hi, m)
        xt = b.standard_normal((n, 6, m)) * xi_std[:, None]
        assert_close(ours, theirs, STEP_TOL, "smoothed inputs")
        _assert_normals_within_4_ulp(xo, xt)
        assert a.bit_generator.state == b.bit_generator.state


def test_interp_columns_follow_numpys_interp() -> None:
    """The warm start's resampling of the plan (four np.interp calls) in one compiled call:
    shifted horizons, nodes hit exactly, both ends, NaN and infinite values and times. Still
    bit for bit: np.interp is IEEE arithmetic in a written order (no libm, no BLAS)."""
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
def test_particle_filter_agrees_within_chain_tol(m: int, velocity_std_m_s: float) -> None:
    """The filter over 12 steps: particles, log-weights, N_eff and estimate within CHAIN_TOL
    after every step (measured: within 9.1e-14); the resampling counts equal (measured so:
    the same resamplings, 4-8 of them, for these seeds)."""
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
        assert_close(a.particles, b.particles, CHAIN_TOL, f"particles, step {k}")
        assert_close(a.logw, b.logw, CHAIN_TOL, f"logw, step {k}")
        assert_close(a.ess, b.ess, CHAIN_TOL, f"ess, step {k}")
        assert_close(a.estimate(), b.estimate(), CHAIN_TOL, f"estimate, step {k}")
        assert a.resample_count == b.resample_count
    assert m == 1 or filters[0].resample_count > 0  # one particle never resamples


@pytest.mark.parametrize("m", (1, 2, 5, 20, 1003))
@pytest.mark.parametrize("layout", ["C", "F"])
def test_filter_weighing_agrees_within_step_tol(m: int, layout: str) -> None:
    """The compiled likelihood, log-weights and N_eff against numpy's, for both layouts of the
    particles (numpy's (M, 3) @ (3,) sums differently for each), with and without attitude and
    rates, non-finite particles and a cloud that has lost the vehicle (measured: within 3.8
    ulp)."""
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
            for i in range(3):
                assert_close(a[i], b[i], STEP_TOL, f"weighing output {i}, trial {trial}")


@pytest.mark.parametrize("scheme", ["systematic", "stratified", "multinomial"])
@pytest.mark.parametrize("m", (1, 3, 20, 1000))
def test_compiled_resampling_draws_numpys_ancestors(scheme: str, m: int) -> None:
    """The same uniforms as numpy (the same state after) and the same ancestors (measured so
    for every trial: systematic and stratified add and search exactly as numpy does; the
    multinomial's log1p could flip one comparison, and did not)."""
    from offboard.estimation import resampling, update_kernel

    rng = np.random.default_rng(50 + m)
    scheme_of = resampling.SCHEMES[scheme]
    for trial in range(20):
        w = rng.random(m) ** rng.uniform(1.0, 30.0)
        w /= w.sum()
        if trial % 5 == 0:  # a cdf that rounds past 1 before its last entry
            w = np.full(m, 1.0 / 3.0) if m == 3 else w
        a, b = np.random.default_rng(trial), np.random.default_rng(trial)
        ref = scheme_of(w, a)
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
    """np_sum is numpy's pairwise sum, bit for bit (no libm, no BLAS in it); np_dot (one
    written FMA order, not this CPU's BLAS) and log_into (fma_kernel's log, not libm's) within
    STEP_TOL (measured: 1.6 and 1 ulp)."""
    from offboard.model import kernel
    from offboard.platform_info import pin_blas_threads

    pin_blas_threads()  # OpenBLAS splits a long ddot over threads otherwise
    rng = np.random.default_rng(70 + n)
    a = rng.random(n) ** 7 * 10.0 ** rng.uniform(-3, 3, n)
    out = np.empty(n)
    kernel.log_into(np.maximum(a, 1e-300), out)
    assert kernel.np_sum(a) == a.sum()
    assert_close(kernel.np_dot(a, a), np.dot(a, a), STEP_TOL, "dot")
    assert_close(out, np.log(np.maximum(a, 1e-300)), STEP_TOL, "log")


@pytest.mark.parametrize("m", (2, 20, 1000))
@pytest.mark.parametrize("scheme", ["stratified", "multinomial"])
@pytest.mark.parametrize("process_noise", [False, True])
def test_compiled_paper_loop_agrees_within_chain_tol(
    m: int, scheme: str, process_noise: bool
) -> None:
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
    assert m == 2 or plans[0].resamples > 0
    _assert_paper_plans_agree(*plans)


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
