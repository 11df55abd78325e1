"""Latency in the core: the command history, the latency measured from the body-rate response,
the filter and the policy working L ahead, duplicates ignored, the [latency] keys, the
summary's latency figures, and the fault envelope reached (issue 12 item 10)."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest
from reference_tolerance import CHAIN_TOL, assert_close

from offboard.config import Config, ConfigError, LatencyParams, config_from_dict, with_overrides
from offboard.controller import LOST_SPEED_M_S, OffboardController, make_controller
from offboard.estimation.latency import CommandHistory, LatencyEstimator
from offboard.flight.summary import latency_figures
from offboard.interfaces import Observation
from offboard.model import dynamics
from offboard.sim.scenarios import SCENARIOS
from offboard.simulate import simulate

CFG = Config()
TARGET = np.array([20.0, 0.0, -5.0])


def _u(q: float) -> np.ndarray:
    return np.array([0.5, 0.0, q, 0.0])


def test_history_gives_the_command_in_effect_and_its_segments() -> None:
    h = CommandHistory(_u(0.0), keep_s=10.0)
    h.add(1.0, _u(1.0))
    h.add(2.0, _u(2.0))
    assert h.at(0.5)[2] == 0.0 and h.at(1.0)[2] == 1.0 and h.at(1.99)[2] == 1.0
    assert h.at(5.0)[2] == 2.0
    # Over [1.5, 2.5) with the commands acting 0.2 s late: 1.0 until 2.2, then 2.0.
    segs = h.segments(1.5, 2.5, 0.2)
    assert [(float(u[2]), round(d, 9)) for u, d in segs] == [(1.0, 0.7), (2.0, 0.3)]
    # No delay, no change inside: one segment of the command stamped before.
    assert [(float(u[2]), round(d, 9)) for u, d in h.segments(1.2, 1.7, 0.0)] == [(1.0, 0.5)]


def _means_reference(
    stamps_s: list[float], cmds: list[np.ndarray], initial: np.ndarray, t0_s: float, t1_s: float,
    d: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """CommandHistory.means as first written (arrays built from the lists, np.where for the
    ends before every stamp): the reference its faster form must equal bit for bit."""
    import bisect

    lo = max(bisect.bisect_right(stamps_s, t0_s - float(d.max())) - 1, 0)
    hi = bisect.bisect_right(stamps_s, t1_s - float(d.min()))
    if hi <= lo:
        j = bisect.bisect_right(stamps_s, t0_s - float(d.max()))
        return np.broadcast_to(cmds[j - 1] if j > 0 else initial, (d.size, 4)).copy()
    stamps = np.array(stamps_s[lo:hi])
    u = np.array(cmds[lo:hi])
    area = np.zeros((stamps.size, 4))
    np.cumsum(u[:-1] * np.diff(stamps)[:, None], axis=0, out=area[1:])
    ends = np.concatenate((t0_s - d, t1_s - d))
    i = np.searchsorted(stamps, ends, side="right")
    k = np.maximum(i - 1, 0)
    since = (ends - stamps[k])[:, None]
    level = np.where((i > 0)[:, None], u[k], initial)
    integral = np.where((i > 0)[:, None], area[k], 0.0) + level * since
    return (integral[d.size :] - integral[: d.size]) / (t1_s - t0_s)


@pytest.mark.parametrize("seed", range(4))
def test_history_means_equal_the_reference_bit_for_bit(seed: int) -> None:
    """Over a long history (its arrays compacted and grown, old commands cut, a command replaced
    for the same sample, irregular stamps) the means of every window equal the reference's."""
    rng = np.random.default_rng(seed)
    initial = rng.normal(0.0, 1.0, 4)
    hist = CommandHistory(initial, keep_s=0.35 + 0.3 * seed)
    delays = 0.01 * np.arange(31)
    t = 0.0
    compared = 0
    for step in range(600):
        t += float(rng.choice([0.01, 0.004, 0.02, 0.1]))
        hist.add(t, rng.normal(0.0, 1.0, 4))
        if step % 7 == 3:
            hist.add(t, rng.normal(0.0, 1.0, 4))  # a second command for the same sample
        t0 = t - float(rng.uniform(0.0, 0.3))
        t1 = t0 + float(rng.uniform(0.001, 0.05))
        ours = hist.means(t0, t1, delays)
        ref = _means_reference(hist._t, hist._u, hist._initial, t0, t1, delays)
        assert np.array_equal(ours.view(np.int64), ref.view(np.int64)), step
        compared += 1
    assert compared == 600 and len(hist._t) < 600  # old commands were cut


@pytest.mark.parametrize("seed", range(4))
def test_history_mean_rates_equal_the_means_bit_for_bit(seed: int) -> None:
    """The per-step path in Python floats (``mean_rates``) gives the rate columns of the
    vectorized ``means`` bit for bit: irregular stamps, commands replaced for the same sample,
    old ones cut, windows before every stamp, the default 31 candidates and a coarser grid."""
    rng = np.random.default_rng(100 + seed)
    initial = rng.normal(0.0, 1.0, 4)
    hist = CommandHistory(initial, keep_s=0.35 + 0.3 * seed)
    grids = [0.01 * np.arange(31), 0.02 * np.arange(8)]
    t = 0.0
    for step in range(600):
        t += float(rng.choice([0.01, 0.004, 0.02, 0.1]))
        hist.add(t, rng.normal(0.0, 1.0, 4))
        if step % 7 == 3:
            hist.add(t, rng.normal(0.0, 1.0, 4))  # a second command for the same sample
        if step % 11 == 5:
            hist.add(t + 0.001, np.array([0.5, -0.0, 0.0, 0.0]))  # signed zeros too
            t += 0.001
        t0 = t - float(rng.uniform(-0.05, 0.4))
        t1 = t0 + float(rng.uniform(0.001, 0.05))
        for delays in grids:
            want = hist.means(t0, t1, delays)[:, 1:3]
            got = np.array(hist.mean_rates(t0, t1, delays.tolist()))
            assert np.array_equal(want.view(np.int64), got.view(np.int64)), step


class _ArrayLatencyEstimator(LatencyEstimator):
    """``observe`` in numpy arrays as it was written before the per-candidate Python floats
    (the sums an (M,) array, the prediction and its errors (M, 2) arrays, the commanded rates
    from the vectorized ``CommandHistory.means``): the oracle the float form must equal bit for
    bit, sums and estimates."""

    def observe(
        self, t_s: float, rates_frd_rad_s: np.ndarray | None, history: CommandHistory
    ) -> None:
        from offboard.estimation import latency as lat

        if self.params.mode != "measured" or rates_frd_rad_s is None:
            return
        rates = np.asarray(rates_frd_rad_s, dtype=float)
        prev = self._prev
        if prev is not None and list(prev[1]) == rates.tolist():
            return
        self._prev = (t_s, rates.tolist())
        if prev is None:
            return
        dt = t_s - prev[0]
        if not 0.0 < dt <= lat.MAX_SAMPLE_GAP_S:
            return
        thrust = history.at(t_s)[0]
        if not lat.THRUST_LINEAR[0] <= thrust <= lat.THRUST_LINEAR[1]:
            return
        a = math.exp(-dt / self.tau_s)
        cmd = history.means(prev[0], t_s, self.candidates_s)[:, 1:3]
        if not self._follows(dt, rates[:2], cmd[0]):
            self.unresponsive += 1
            return
        pred = a * np.asarray(prev[1])[:2] + (1.0 - a) * cmd
        err = np.sum((rates[:2] - pred) ** 2, axis=1)
        forget = math.exp(-dt / self.params.window_s)
        self._sum = (np.asarray(self._sum) * forget + err).tolist()
        self._seen_s += dt
        self.samples += 1
        if self._seen_s < self.params.window_s:
            return
        s = np.asarray(self._sum)
        good = np.flatnonzero(s <= (1.0 + lat.CONTRAST) * s.min())
        best = int(good[0])
        if s[best] < (1.0 - lat.HYSTERESIS) * s[self._best] or best < self._best:
            self._best = best


@pytest.mark.parametrize("index", range(4))
@pytest.mark.parametrize("window_s", [0.5, 2.0])
def test_the_float_estimator_agrees_with_the_array_one(index: int, window_s: float) -> None:
    """The estimator's scalar code (the kernels' exp) against the readable array one (libm's
    exp): the error sums within CHAIN_TOL (tests/reference_tolerance.py), the same best lag."""
    name, seq = _recorded_sequences()[index]
    params = LatencyParams(window_s=window_s)
    floats = LatencyEstimator(params, 0.01, 0.05)
    arrays = _ArrayLatencyEstimator(params, 0.01, 0.05)
    hist = CommandHistory(_u(0.0), keep_s=params.max_s + 0.5)
    estimates = []
    for t, rates, cmd in seq:
        floats.observe(t, rates, hist)
        arrays.observe(t, rates, hist)
        want, got = np.asarray(arrays._sum), np.asarray(floats._sum)
        assert_close(want, got, CHAIN_TOL, f"{name} t {t}")
        assert (floats._best, floats.samples, floats.unresponsive) == (
            arrays._best, arrays.samples, arrays.unresponsive
        ), (name, t)  # fmt: skip
        estimates.append(floats._best)
        hist.add(t, cmd)
    assert floats.samples > 100, name
    if name.startswith("synthetic"):  # the estimate moves there: the comparison means something
        assert len(set(estimates)) > 1, name


def test_history_forgets_old_commands_but_keeps_the_one_still_acting() -> None:
    h = CommandHistory(_u(0.0), keep_s=1.0)
    for k in range(1, 101):
        h.add(0.1 * k, _u(float(k)))
    assert len(h.changes(-1.0, 100.0)) <= 12
    assert h.at(10.0)[2] == 100.0
    assert h.at(9.05)[2] == 90.0


def _rate_response(delay_s: float, seconds: float = 6.0, seed: int = 0) -> LatencyEstimator:
    """Body rates of a first-order rate loop (tau of the model) driven by random commands
    that act delay_s after their stamp, sampled at 100 Hz with noise, fed to the estimator."""
    rng = np.random.default_rng(seed)
    dt, tau = 0.01, CFG.vehicle.rate_time_constant_s
    est = LatencyEstimator(LatencyParams(), dt, tau)
    hist = CommandHistory(_u(0.0), keep_s=2.0)
    fine = 0.001
    rate = np.zeros(3)
    q = 0.0
    for k in range(int(seconds / dt)):
        t = k * dt
        for j in range(int(dt / fine)):
            u = hist.at(t + j * fine - delay_s + 1e-12)
            rate += (u[1:] - rate) * (1.0 - math.exp(-fine / tau))
        meas = rate + rng.normal(0.0, 0.005, 3)
        est.observe(t + dt, meas, hist)
        if k % 10 == 0:
            q = float(rng.uniform(-0.4, 0.4))
        hist.add(t + dt, np.array([0.5, 0.5 * q, q, 0.0]))
    return est


@pytest.mark.parametrize("delay_s", [0.0, 0.06, 0.12, 0.2])
def test_the_estimator_finds_the_delay_of_the_rate_response(delay_s: float) -> None:
    est = _rate_response(delay_s)
    assert est.raw_latency_s == pytest.approx(delay_s, abs=0.011)
    assert est.latency_s == (0.0 if delay_s < LatencyParams().min_s else est.raw_latency_s)


def test_constant_commands_give_no_latency() -> None:
    """Nothing to measure (a hover, a rate limit held): the shortest candidate, 0."""
    est = LatencyEstimator(LatencyParams(), 0.01, 0.1)
    hist = CommandHistory(_u(0.3), keep_s=2.0)
    rng = np.random.default_rng(2)
    for k in range(500):
        est.observe(0.01 * k, np.array([0.0, 0.3, 0.0]) + rng.normal(0, 0.01, 3), hist)
    assert est.latency_s == 0.0


def test_fixed_and_off_modes() -> None:
    fixed = LatencyEstimator(LatencyParams(mode="fixed", latency_s=0.123), 0.01, 0.1)
    assert fixed.latency_s == pytest.approx(0.12)
    off = LatencyEstimator(LatencyParams(mode="off", latency_s=0.2), 0.01, 0.1)
    assert off.latency_s == 0.0
    below = LatencyEstimator(LatencyParams(mode="fixed", latency_s=0.02), 0.01, 0.1)
    assert below.latency_s == 0.0


@pytest.mark.parametrize(
    "table, needle",
    [
        ({"mode": "sometimes"}, "latency.mode"),
        ({"latency_s": -0.1}, "latency.latency_s"),
        ({"max_s": 0.0}, "latency.max_s"),
        ({"max_s": 5.0}, "latency.max_s"),
        ({"latency_s": 0.5, "max_s": 0.3}, "latency.latency_s"),
        ({"window_s": 0.0}, "latency.window_s"),
        ({"lag": 1.0}, "latency.lag"),
    ],
)
def test_bad_latency_keys_name_the_key(table: dict, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.")):
        config_from_dict({"latency": table})


def test_latency_keys_load_from_toml() -> None:
    cfg = config_from_dict({"latency": {"mode": "fixed", "latency_s": 0.1, "max_s": 0.25}})
    assert cfg.latency == LatencyParams(mode="fixed", latency_s=0.1, max_s=0.25)


@pytest.mark.parametrize("controller", ["improved", "pid"])
def test_without_latency_measured_mode_flies_as_the_paper_loop(controller: str) -> None:
    """On a link without latency the measured latency stays below min_s: the commands are
    bit-identical to mode "off" (which is what keeps the recorded flights replaying)."""
    on = with_overrides(CFG, controller=controller)
    off = with_overrides(on, **{"latency.mode": "off"})
    a = simulate(on, seed=4, duration_s=6.0)
    b = simulate(off, seed=4, duration_s=6.0)
    np.testing.assert_array_equal(a.commands, b.commands)


def _fly_with_delay(
    cfg: Config, delay_s: float, seconds: float, seed: int = 0
) -> OffboardController:
    """Truth and controller as offboard.simulate, samples delayed by delay_s; the controller.
    The truth steps on the configured backend's step (the kernel's: the same flight on every
    CPU; numpy's sin/cos differ between numpy's SIMD targets)."""
    rng = np.random.default_rng(seed)
    truth = dynamics.Stepper(cfg.vehicle, cfg.dt_s, cfg.backend)
    ctrl = make_controller(cfg, TARGET, seed)
    dt = cfg.dt_s
    delay = round(delay_s / dt)
    x = dynamics.hover_state(np.zeros(3))
    eta_std = np.sqrt(np.asarray(cfg.noise.measurement_var))
    queue: deque[tuple[int, Observation]] = deque()
    cmd = ctrl.hover_command(0.0)
    for k in range(round(seconds / dt)):
        eta = rng.standard_normal(6) * eta_std
        obs = Observation(k * dt, x[0, :3] + eta[:3], x[0, 6:9] + eta[3:], x[0, 9:12].copy())
        queue.append((k + delay, obs))
        while queue and queue[0][0] <= k:
            cmd = ctrl.update(queue.popleft()[1])
        u = np.array([[cmd.thrust, *cmd.rates_frd_rad_s]])
        x = truth(x.T, u.T).T
    return ctrl


def test_the_controller_measures_the_delay_and_plans_that_far_ahead() -> None:
    ctrl = _fly_with_delay(CFG, 0.15, 6.0)
    assert ctrl.latency_s == pytest.approx(0.15, abs=0.021)
    # Most samples measured; the few left out came before the rates' response was established.
    assert ctrl.latency.samples > 350
    assert ctrl.latency.unresponsive < 60


def test_a_duplicated_sample_is_ignored() -> None:
    ctrl = make_controller(CFG, TARGET, 0)
    obs = Observation(0.01, np.zeros(3), np.zeros(3), np.zeros(3))
    first = ctrl.update(obs)
    particles = ctrl.filter.particles.copy()
    again = ctrl.update(Observation(0.01, np.zeros(3), np.zeros(3), np.zeros(3)))
    assert again is first
    assert ctrl.rejected_observations == 1 and ctrl.steps == 1
    np.testing.assert_array_equal(ctrl.filter.particles, particles)


def test_the_envelope_scenario_is_reached_with_the_latency_modelled() -> None:
    """The fault envelope of issue 12 (30 % lost, 200 ms): reached with the latency measured
    and modelled; the same seed without it is not reached within the scenario's 25 s."""
    sc = SCENARIOS["envelope"]
    with_latency = simulate(CFG, sc.target_ned_m, seed=0, duration_s=sc.duration_s, world=sc.world)
    off = with_overrides(CFG, **{"latency.mode": "off"})
    without = simulate(off, sc.target_ned_m, seed=0, duration_s=sc.duration_s, world=sc.world)
    assert with_latency.summary["reached"] is True
    assert with_latency.summary["final_distance_m"] < 0.5
    assert without.summary["reached"] is False


def test_latency_figures_of_a_flight() -> None:
    t = np.arange(5) * 0.01
    received = 100.0 + t + np.array([0.1, 0.1, 0.13, 0.1, 0.12])
    now = t + np.array([0.0, 0.01, 0.0, 0.0, 0.0])
    f = latency_figures(t, received, now, [0.0, 0.2, 0.2, 0.21, 0.21])
    assert f["sample_age_ms"]["p50"] == pytest.approx(0.0, abs=1e-6)
    assert f["sample_age_ms"]["p99"] == pytest.approx(29.52, abs=0.1)
    assert f["sample_behind_vehicle_ms"]["p99"] == pytest.approx(9.6, abs=0.1)
    assert f["command_latency_s"] == 0.21 and f["command_latency_p50_s"] == 0.2
    empty = latency_figures([], [], [], [])
    assert empty["command_latency_s"] is None and empty["sample_age_ms"]["p50"] is None


def test_sample_age_takes_out_a_clock_rate_difference() -> None:
    """A vehicle clock 1 % slower than ours is a rate, not a growing delay."""
    t = np.arange(1000) * 0.01
    jitter = np.where(np.arange(1000) % 50 == 0, 0.02, 0.0)
    f = latency_figures(t, 5.0 + 1.01 * t + jitter, t, np.zeros(1000))
    assert f["vehicle_clock_rate_error_ppm"] == pytest.approx(-10000, rel=0.01)
    assert f["sample_age_ms"]["p50"] < 1.0
    assert f["sample_age_ms"]["p99"] == pytest.approx(20.0, abs=1.0)


class _LoopLatencyEstimator(LatencyEstimator):
    """The estimator as first written (issue 10): a Python loop over the candidates summing
    ``CommandHistory.segments``; the oracle of the vectorized ``mean_rate_commands``. (Its
    segments took each command at ``(c + d) - d``, which rounds below the stamp c on about half
    the samples of a jittered sequence and gave the command before; segments now take it at c.)"""

    def mean_rate_commands(self, history: CommandHistory, t0_s: float, t1_s: float) -> np.ndarray:
        dt = t1_s - t0_s
        cmd = np.empty((self.candidates_s.size, 2))
        for j, delay in enumerate(self.candidates_s):
            acc = np.zeros(2)
            for u, h in history.segments(t0_s, t1_s, float(delay)):
                acc += u[1:3] * h
            cmd[j] = acc / dt
        return cmd


def _recorded_sequences() -> list[tuple[str, list[tuple[float, np.ndarray, np.ndarray]]]]:
    """(name, [(t_s, measured rates (3,), command sent (4,))]) of the flights recorded in
    tests/fixtures/pre_refactor (the stub vehicle, 100 Hz) and of synthetic rate responses."""
    from pathlib import Path

    from offboard.link.tlog import read_flight

    out = []
    fixtures = Path(__file__).resolve().parent / "fixtures" / "pre_refactor"
    for name in ("improved", "pid"):
        seq = []
        for s in read_flight(fixtures / name / "offboard.tlog"):
            if s.recorded is None or s.obs.rates_frd_rad_s is None:
                continue
            c = s.recorded
            seq.append((s.obs.t_s, s.obs.rates_frd_rad_s, np.array([c.thrust, *c.rates_frd_rad_s])))
        out.append((name, seq))
    rng = np.random.default_rng(7)
    for delay_s in (0.03, 0.09):
        seq, rate, u = [], np.zeros(3), _u(0.0)
        pending: deque[tuple[float, np.ndarray]] = deque()
        for k in range(400):
            t = 0.01 * (k + 1) + float(rng.uniform(-0.002, 0.002))  # jittered sampling
            while pending and pending[0][0] + delay_s <= t:
                u = pending.popleft()[1]
            rate = rate + (u[1:] - rate) * 0.2 + rng.normal(0.0, 0.005, 3)
            cmd = np.array([0.5, *rng.uniform(-0.5, 0.5, 2), 0.0])
            seq.append((t, rate.copy(), cmd))
            pending.append((t, cmd))
        out.append((f"synthetic-{delay_s:g}", seq))
    return out


@pytest.mark.parametrize("index", range(4))
def test_vectorized_latency_estimator_matches_the_loop_on_recorded_sequences(index: int) -> None:
    name, seq = _recorded_sequences()[index]
    params = LatencyParams(max_s=0.2, window_s=0.5)
    fast = LatencyEstimator(params, 0.01, 0.05)
    loop = _LoopLatencyEstimator(params, 0.01, 0.05)
    hist = CommandHistory(_u(0.0), keep_s=params.max_s + 0.5)
    estimates_fast, estimates_loop = [], []
    for t, rates, cmd in seq:
        np.testing.assert_allclose(
            fast.mean_rate_commands(hist, t - 0.013, t),
            loop.mean_rate_commands(hist, t - 0.013, t),
            rtol=0.0,
            atol=1e-12,
        )
        fast.observe(t, rates, hist)
        loop.observe(t, rates, hist)
        estimates_fast.append(fast.raw_latency_s)
        estimates_loop.append(loop.raw_latency_s)
        hist.add(t, cmd)
    assert fast.samples == loop.samples > 100, name
    assert estimates_fast == estimates_loop, name
    np.testing.assert_allclose(fast._sum, loop._sum, rtol=1e-9, atol=1e-15)
    if name.startswith("synthetic"):  # the estimate moves there: the comparison means something
        assert len(set(estimates_fast)) > 1, name


def test_the_estimator_does_not_learn_while_the_vehicle_does_not_turn() -> None:
    """On the ground (rates zero whatever is commanded) no sample is used and the estimate
    stays the prior; once the rates follow the commands 0.06 s late, that is found."""
    rng = np.random.default_rng(3)
    dt, tau, delay_s = 0.01, CFG.vehicle.rate_time_constant_s, 0.06
    est = LatencyEstimator(LatencyParams(latency_s=0.02), dt, tau)
    hist = CommandHistory(_u(0.0), keep_s=2.0)
    rate, q = np.zeros(3), 0.0
    for k in range(800):
        t = k * dt
        flying = k >= 300
        u = hist.at(t - delay_s + 1e-12)
        rate = rate + (u[1:] - rate) * (1.0 - math.exp(-dt / tau)) if flying else np.zeros(3)
        est.observe(t + dt, rate + rng.normal(0.0, 0.003, 3), hist)
        if k == 299:
            assert est.samples == 0 and est.unresponsive > 250
            assert est.raw_latency_s == pytest.approx(0.02)
        if k % 10 == 0:
            q = float(rng.uniform(-0.4, 0.4))
        hist.add(t + dt, np.array([0.5, 0.5 * q, q, 0.0]))
    assert est.samples > 400
    assert est.raw_latency_s == pytest.approx(delay_s, abs=0.011)


def _on_the_ground(ctrl: OffboardController, seconds: float, t0_s: float = 0.0) -> list[float]:
    """Feed samples of a vehicle resting at the origin (speed and rates 0, 100 Hz, 2 cm position
    noise); the thrusts commanded."""
    rng = np.random.default_rng(5)
    thrusts = []
    for k in range(round(seconds / 0.01)):
        pos = rng.normal(0.0, 0.02, 3)
        obs = Observation(t0_s + 0.01 * (k + 1), pos, np.zeros(3), np.zeros(3), np.zeros(3))
        thrusts.append(ctrl.update(obs).thrust)
    return thrusts


@pytest.mark.parametrize("controller", ["pid", "improved"])
def test_a_vehicle_held_on_the_ground_is_not_believed_to_climb(controller: str) -> None:
    """Asked to climb 3 m from the ground, the model flies the particles off while the vehicle
    sits; the controller takes it as held, keeps the filter at the reported state, and keeps
    asking for more than hover thrust (what lifts it), here with the latency modelled too."""
    cfg = with_overrides(
        CFG, controller=controller, **{"latency.mode": "fixed", "latency.latency_s": 0.05}
    )
    ctrl = make_controller(cfg, np.array([0.0, 0.0, -3.0]), 0)
    thrusts = _on_the_ground(ctrl, 3.0)
    assert ctrl.held and ctrl.held_resets >= 1
    assert abs(ctrl.estimate()[5]) < LOST_SPEED_M_S
    assert np.mean(thrusts[-100:]) > cfg.vehicle.hover_thrust
    # Moving again (reported speed above MOVING_SPEED_M_S): no longer held.
    ctrl.update(Observation(3.02, np.zeros(3), np.zeros(3), np.zeros(3), np.array([0, 0, -0.5])))
    assert not ctrl.held


def test_without_the_held_rule_the_filter_believes_the_grounded_vehicle_climbs() -> None:
    """The failure the held rule answers: the same samples without reported velocity (never
    held) leave the filter's vertical velocity far from the vehicle's 0."""
    cfg = with_overrides(CFG, controller="pid")
    ctrl = make_controller(cfg, np.array([0.0, 0.0, -3.0]), 0)
    rng = np.random.default_rng(5)
    worst = 0.0
    for k in range(300):
        obs = Observation(0.01 * (k + 1), rng.normal(0.0, 0.02, 3), np.zeros(3), np.zeros(3))
        ctrl.update(obs)
        worst = max(worst, abs(float(ctrl.estimate()[5])))
    assert ctrl.held_resets == 0
    assert worst > LOST_SPEED_M_S
