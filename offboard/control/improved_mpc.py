"""Improved PF-MPC: the paper's planner with what sampling MPC shows helps at small M.

Same particle filter, same model, same cost (eq. 29 against the reference of eq. 27), but:
1. a longer prediction step (``improved.step_s``), so the N_P-step horizon spans seconds, not 0.4 s;
2. a warm start: the sampled sequences perturb the previous plan, shifted by the elapsed time;
3. temporally smooth (AR(1)) perturbations instead of a per-step random walk;
4. the input sequence is the average of all sampled sequences weighted by
   w_m * exp(-cost_m / temperature) (MPPI), not the sequence of the single best particle;
5. by default the rollouts leave out the system noise xi: the filter particles they start from
   already carry the state uncertainty;
6. the rollouts carry the disturbance acceleration the controller estimates (offset-free MPC,
   ``offboard.estimation.disturbance``), so a steady wind or a wrong mass leaves no offset.
``improved.warm_start`` and ``improved.averaging`` switch 2 and 4 off for ablations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from offboard.config import ImprovedParams, PlannerParams
from offboard.control.cost import PathCost
from offboard.control.plan import LazyStates, RolloutPlan
from offboard.control.policy import Belief, Decision
from offboard.control.reference import Reference
from offboard.estimation.disturbance import DisturbanceObserver
from offboard.model import dynamics
from offboard.model.params import VehicleParams


class ImprovedPfMpcPlanner:
    """Warm-started, smoothed, importance-averaged PF-MPC, a ``Policy``. Keeps its plan between
    calls."""

    def __init__(
        self,
        vehicle: VehicleParams,
        params: PlannerParams,
        improved: ImprovedParams,
        dt_s: float,
        process_var: ArrayLike,
        rng: np.random.Generator,
        backend: str = "numpy",
    ) -> None:
        self.vehicle = vehicle
        self.params = params
        self.improved = improved
        self.rng = rng
        self.step_s = improved.step_s
        self.backend = backend
        # The rollouts' sin/cos (dynamics.TRIGS): "poly" is the one the kernel vectorizes.
        self._step = dynamics.Stepper(vehicle, self.step_s, backend, improved.rollout_trig)
        self._pcg64 = None  # the numba backend's normal draws: the inline PCG64 on rng
        if self._step.kernel_consts is not None:
            from offboard.model import pcg64_kernel

            self._pcg64 = pcg64_kernel.Pcg64Stream.for_generator(rng)
        self._std = np.asarray(improved.noise_std, dtype=float)
        # xi is specified per dt_s; averaged over a longer step its std shrinks by sqrt(dt/step).
        self._xi_std = np.sqrt(np.asarray(process_var, dtype=float) * min(1.0, dt_s / self.step_s))
        self._use_xi = improved.process_noise and bool(np.any(self._xi_std > 0))
        lo, hi = vehicle.input_limits
        self._u_lo, self._u_hi = lo[:, None], hi[:, None]
        self._lo_vec = np.ascontiguousarray(lo, dtype=float)  # (4,), for the kernel
        self._hi_vec = np.ascontiguousarray(hi, dtype=float)
        n = params.horizon
        self._horizon_s = self.step_s * np.arange(n)  # (N_P,) s, offsets of the plan's steps
        self.nominal = np.tile([vehicle.hover_thrust, 0.0, 0.0, 0.0], (n, 1))
        self.nominal_t_s: float | None = None

    def _shift_nominal(self, t_s: float) -> np.ndarray:
        """The previous plan (N_P, 4) resampled on the new horizon's times (hold at the end)."""
        if self.nominal_t_s is None or not self.improved.warm_start:
            return self.nominal
        t_old = self.nominal_t_s + self._horizon_s
        t_new = t_s + self._horizon_s
        out = np.empty_like(self.nominal)
        if self._step.kernel_consts is not None:  # np.interp of the four columns in one call
            from offboard.model import kernel

            if kernel.interp_columns_into(t_new, t_old, np.ascontiguousarray(self.nominal), out):
                return out
        for i in range(4):
            out[:, i] = np.interp(t_new, t_old, self.nominal[:, i])
        return out

    def _sample_kernel(
        self, nominal: np.ndarray, n: int, m: int
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The sampled inputs (N_P, 4, M) and xi (N_P, 6, M) or None of ``plan``, drawn
        (``pcg64_kernel``) and smoothed by the compiled kernel: the numpy lines' operations in
        their order."""
        from offboard.model import pcg64_kernel

        inputs = np.empty((n, 4, m))
        beta = float(self.improved.noise_smoothing)
        nominal = np.ascontiguousarray(nominal, dtype=float)
        xi = np.empty((n, 6, m)) if self._use_xi else None
        stream = self._pcg64
        assert stream is not None
        state = stream.begin()
        pcg64_kernel.smooth_inputs_pcg64_into(
            state, stream.jump, self._std, beta, nominal, self._lo_vec, self._hi_vec, inputs
        )
        if xi is not None:
            pcg64_kernel.normal_scaled_pcg64_into(state, stream.jump, self._xi_std, xi)
        stream.end()
        return inputs, xi

    def _rollout_kernel(
        self,
        xt: np.ndarray,
        inputs: np.ndarray,
        xi: np.ndarray | None,
        push: np.ndarray | None,
        reference: Reference,
        particles: np.ndarray,
    ) -> tuple[np.ndarray, LazyStates, np.ndarray]:
        """The loop of ``plan`` in one compiled call: eq. 29 costs (M,) of xt (12, M) = the
        particles (M, 12) rolled out under inputs (N_P, 4, M) with xi or push, their states,
        each (M, 12), the particles first, computed again when first read, and the final
        states (M, 12), left in the work buffer (the same bits as the states' last)."""
        from offboard.model import kernel

        n, _, m = inputs.shape
        if xi is not None:
            mode, noise = kernel.NOISE_FULL, xi
        elif push is not None:
            mode, noise = kernel.NOISE_COLUMN, push[None]
        else:
            mode, noise = kernel.NOISE_NONE, kernel.EMPTY_NOISE3
        noise = np.ascontiguousarray(noise, dtype=float)
        cost = np.empty(m)
        consts = self._step.kernel_consts
        assert consts is not None
        packed = kernel.pack_reference(
            reference.start_ned_m, reference.target_ned_m, reference.ts_m, reference.direction
        )
        lam = float(self.params.lam)
        work = np.empty((2, dynamics.NX, m))
        kernel.rollout_cost_into(xt, inputs, noise, mode, consts, packed, lam, work, cost)

        def states() -> list[np.ndarray]:
            buf = np.empty((n + 1, dynamics.NX, m))
            kernel.rollout_into(xt, inputs, noise, mode, consts, packed, lam, buf, np.empty(m))
            out = list(buf.transpose(0, 2, 1))
            out[0] = particles
            return out

        final = work[(n - 1) % 2].T if n > 0 else particles
        return cost, LazyStates(states), final

    def act(self, belief: Belief, reference: Reference, t_s: float) -> Decision:
        """``plan`` on the belief, its rollouts pushed by the belief's disturbance estimate."""
        plan = self.plan(
            belief.particles,
            belief.logw,
            belief.u_prev,
            reference,
            t_s,
            belief.disturbance_ned_m_s2,
        )
        return Decision(plan.u, plan)

    def disturbance_observer(self) -> DisturbanceObserver | None:
        """The offset-free observer of ``improved.disturbance_time_constant_s`` (None when 0)."""
        im = self.improved
        if im.disturbance_time_constant_s <= 0:
            return None
        return DisturbanceObserver(im.disturbance_time_constant_s, im.disturbance_max_m_s2)

    def plan(
        self,
        particles: np.ndarray,
        logw: np.ndarray,
        u_prev: np.ndarray,
        reference: Reference,
        t_s: float = 0.0,
        accel_ned_m_s2: np.ndarray | None = None,
    ) -> RolloutPlan:
        """One MPPI-style update from filter particles (M, 12) and log-weights (M,); the
        rollouts add accel_ned_m_s2 (3,) m/s^2 NED, an estimated disturbance, when given."""
        p = self.params
        m = particles.shape[0]
        n = p.horizon
        beta = self.improved.noise_smoothing
        nominal = self._shift_nominal(t_s)
        # Component-major inside the loop: states (12, M), perturbations and inputs (N_P, 4, M).
        if self._step.kernel_consts is not None:  # the same draws and sums, compiled
            inputs, xi = self._sample_kernel(nominal, n, m)
        else:
            z = self.rng.standard_normal((n, 4, m))
            z *= self._std[:, None]
            eps = np.empty_like(z)
            eps[0] = z[0]
            c = math.sqrt(1.0 - beta * beta)
            for j in range(1, n):
                np.multiply(eps[j - 1], beta, out=eps[j])
                eps[j] += c * z[j]
            eps[:, :, 0] = 0.0  # slot 0 replays the nominal plan itself
            inputs = nominal[:, :, None] + eps
            np.maximum(inputs, self._u_lo, out=inputs)
            np.minimum(inputs, self._u_hi, out=inputs)
            xi = None
            if self._use_xi:
                xi = self.rng.standard_normal((n, 6, m))
                xi *= self._xi_std[:, None]
        push = None
        if accel_ned_m_s2 is not None and np.any(accel_ned_m_s2):
            push = np.zeros((6, 1))
            push[:3, 0] = accel_ned_m_s2
            if xi is not None:
                xi += push

        xt = np.ascontiguousarray(particles.T)
        states: Sequence[np.ndarray]
        if self._step.kernel_consts is not None:
            cost, states, final = self._rollout_kernel(xt, inputs, xi, push, reference, particles)
        else:
            path_cost = PathCost(reference, p.lam, xt[:3])
            states = [particles]
            for j in range(n):
                xt = self._step(xt, inputs[j], push if xi is None else xi[j])
                states.append(xt.T)
                path_cost.add_step(xt)
            cost = path_cost.finish(xt)
            final = states[-1]
        score = cost
        if self.improved.terminal_speed_weight > 0:
            score = cost + self.improved.terminal_speed_weight * terminal_speed(final)
        logq = (logw - np.max(logw)) - (score - np.min(score)) / self.improved.temperature
        if self.improved.averaging and self._step.kernel_consts is not None:
            from offboard.model import kernel

            sequence = np.empty((n, 4))
            kernel.mppi_sequence_into(np.ascontiguousarray(logq), inputs, sequence)
        elif self.improved.averaging:
            q = np.exp(logq - np.max(logq))
            q /= q.sum()
            sequence = inputs @ q  # (N_P, 4)
        else:
            sequence = inputs[:, :, int(np.argmax(logq))].copy()
        if self.improved.warm_start:
            self.nominal = sequence
        self.nominal_t_s = t_s
        return RolloutPlan(
            u=sequence[0].copy(),
            sequence=sequence,
            cost=cost,
            states=states,
            inputs=inputs.transpose(0, 2, 1),
        )


def terminal_speed(final_states: np.ndarray) -> np.ndarray:
    """Speed (M,) m/s of the rollouts' final states (M, 12): |velocity NED|."""
    v0, v1, v2 = final_states[:, 3], final_states[:, 4], final_states[:, 5]
    return np.sqrt((v0 * v0 + v1 * v1) + v2 * v2)
