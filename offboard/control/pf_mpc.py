"""PF-MPC planner (eq. 21-29): random-walk input sequences, weighted against the reference,
resampled inside the horizon with their ancestry, and the input chosen by the cost of eq. 29.

Inputs are (thrust 0..1, p, q, r rad/s). The paper's Sigma_u is over its input [a; alpha]
(m/s^2, rad/s^2); it maps onto ours as thrust std = sqrt(Sigma_u[a_z]) * m / F_max and rate
std = sqrt(Sigma_u[alpha_i]) * tau_rate (docs/paper.md).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from offboard.config import PlannerParams
from offboard.control.cost import PathCost
from offboard.control.plan import Plan, path_slots
from offboard.control.policy import Belief, Decision
from offboard.control.reference import Reference
from offboard.estimation.resampling import resampler
from offboard.model import dynamics
from offboard.model.params import VehicleParams

if TYPE_CHECKING:
    from offboard.estimation.disturbance import DisturbanceObserver


def input_std(vehicle: VehicleParams, params: PlannerParams) -> np.ndarray:
    """Per-step random-walk std (4,) of (thrust, p, q, r) from the paper's Sigma_u."""
    var = np.asarray(params.input_var, dtype=float)
    return np.array(
        [
            math.sqrt(var[2]) * vehicle.mass_kg / vehicle.max_thrust_n,
            math.sqrt(var[3]) * vehicle.rate_time_constant_s,
            math.sqrt(var[4]) * vehicle.rate_time_constant_s,
            math.sqrt(var[5]) * vehicle.rate_time_constant_s,
        ]
    )


class PfMpcPlanner:
    """The paper's planner, a ``Policy``: ``act`` (or ``plan``) is called once per control step."""

    def __init__(
        self,
        vehicle: VehicleParams,
        params: PlannerParams,
        dt_s: float,
        process_var: ArrayLike,
        rng: np.random.Generator,
        backend: str = "numpy",
    ) -> None:
        self.vehicle = vehicle
        self.params = params
        self.dt_s = dt_s
        self.rng = rng
        self.backend = backend
        self._step = dynamics.Stepper(vehicle, dt_s, backend)
        self._stream = None  # the numba backend's normal draws: the inline PCG64 on rng
        if self._step.kernel_consts is not None:
            # The compiled horizon loop is loaded now, when the controller is built, not in flight.
            from offboard.control import pf_mpc_kernel  # noqa: F401
            from offboard.model.pcg64_kernel import Pcg64Stream

            self._stream = Pcg64Stream.for_generator(rng)
        self._u_std = input_std(vehicle, params)[:, None]
        self._xi_std = np.sqrt(np.asarray(process_var, dtype=float))[:, None]
        self._use_xi = params.process_noise and bool(np.any(self._xi_std > 0))
        self._u_std_vec = np.ascontiguousarray(self._u_std[:, 0], dtype=float)
        self._xi_std_vec = np.ascontiguousarray(self._xi_std[:, 0], dtype=float)
        lo, hi = vehicle.input_limits
        self._u_lo, self._u_hi = lo[:, None], hi[:, None]
        self._resample = resampler(params.resampling)

    def act(self, belief: Belief, reference: Reference, t_s: float) -> Decision:
        """``plan`` on the belief's particles, log-weights and last input (the Policy call)."""
        plan = self.plan(belief.particles, belief.logw, belief.u_prev, reference, t_s)
        return Decision(plan.u, plan)

    def disturbance_observer(self) -> DisturbanceObserver | None:
        """None: the paper's planner knows no disturbance."""
        return None

    def _draws_kernel(self, n: int, m: int) -> tuple[np.ndarray, np.ndarray | None]:
        """du (N_P, 4, M) and xi (N_P, 6, M) or None of ``plan``, from the inline draws on
        self.rng (``pcg64_kernel``), in the numpy lines' order."""
        from offboard.model import pcg64_kernel

        du = np.empty((n, 4, m))
        stream = self._stream
        assert stream is not None
        state = stream.begin()
        pcg64_kernel.normal_scaled_pcg64_into(state, stream.jump, self._u_std_vec, du)
        xi = None
        if self._use_xi:
            xi = np.empty((n, 6, m))
            pcg64_kernel.normal_scaled_pcg64_into(state, stream.jump, self._xi_std_vec, xi)
        stream.end()
        return du, xi

    def _plan_kernel(
        self,
        particles: np.ndarray,
        xt: np.ndarray,
        u_prev: np.ndarray,
        du: np.ndarray,
        xi: np.ndarray | None,
        lw: np.ndarray,
        reference: Reference,
    ) -> Plan:
        """The horizon loop of ``plan`` in one compiled call (the same draws, the kernels' math)."""
        from offboard.control import pf_mpc_kernel
        from offboard.estimation.update_kernel import SCHEME_CODES
        from offboard.model import kernel

        p = self.params
        n, _, m = du.shape
        inputs = np.empty((n, 4, m))
        buf = np.empty((n + 1, dynamics.NX, m))
        anc = np.zeros((n, m), dtype=np.int64)
        resampled = np.zeros(n, dtype=np.int64)
        cost = np.empty(m)
        assert self._step.kernel_consts is not None
        resamples = pf_mpc_kernel.paper_plan_into(
            self.rng,
            xt,
            np.ascontiguousarray(u_prev, dtype=float),
            du,
            kernel.EMPTY_NOISE3 if xi is None else xi,
            kernel.NOISE_NONE if xi is None else kernel.NOISE_FULL,
            self._step.kernel_consts,
            kernel.pack_reference(
                reference.start_ned_m, reference.target_ned_m, reference.ts_m, reference.direction
            ),
            float(p.lam),
            1.0 / (2.0 * p.sigma_d2),
            float(p.resample_threshold * m),
            SCHEME_CODES[p.resampling],
            self._u_lo[:, 0].copy(),
            self._u_hi[:, 0].copy(),
            np.ascontiguousarray(lw, dtype=float),
            inputs,
            buf,
            anc,
            resampled,
            cost,
        )
        ancestors: list[np.ndarray | None] = [anc[j] if resampled[j] else None for j in range(n)]
        states = [particles] + [b.T for b in buf[1:]]
        return self._finish_plan(inputs, cost, states, ancestors, resamples)

    def plan(
        self,
        particles: np.ndarray,
        logw: np.ndarray,
        u_prev: np.ndarray,
        reference: Reference,
        t_s: float = 0.0,
    ) -> Plan:
        """Eq. 21-29 from filter particles (M, 12), log-weights (M,), last applied input (4,)."""
        p = self.params
        m = particles.shape[0]
        n = p.horizon
        inv_2s2 = 1.0 / (2.0 * p.sigma_d2)
        threshold = p.resample_threshold * m
        # All randomness of the horizon drawn at once: input increments (eq. 21-22) and xi (eq. 23).
        # Arrays are component-major inside the loop: states (12, M), inputs (N_P, 4, M).
        if self._step.kernel_consts is not None:  # the same draws, by the compiled kernel
            du, xi = self._draws_kernel(n, m)
        else:
            du = self.rng.standard_normal((n, 4, m))
            du *= self._u_std
            xi = None
            if self._use_xi:
                xi = self.rng.standard_normal((n, 6, m))
                xi *= self._xi_std
        xt = np.ascontiguousarray(particles.T)
        lw = logw - np.max(logw)
        if self._step.kernel_consts is not None:
            return self._plan_kernel(particles, xt, u_prev, du, xi, lw, reference)
        path_cost = PathCost(reference, p.lam, xt[:3], self.backend)
        u_last = np.broadcast_to(np.asarray(u_prev, dtype=float)[:, None], (4, m))
        inputs = np.empty((n, 4, m))
        states = [particles]
        ancestors: list[np.ndarray | None] = []
        resamples = 0
        for j in range(n):
            u = inputs[j]
            np.add(u_last, du[j], out=u)
            np.maximum(u, self._u_lo, out=u)
            np.minimum(u, self._u_hi, out=u)
            xt = self._step(xt, u, None if xi is None else xi[j])
            states.append(xt.T)
            d = path_cost.add_step(xt)  # eq. 29, first term, accumulated along each path
            lw -= d * inv_2s2  # eq. 24 with h_p of eq. 28, in log space
            w = np.exp(lw - lw.max())  # eq. 25, normalized below only when resampling
            total = w.sum()
            if total * total < threshold * np.dot(w, w):  # eq. 20: N_eff < N-bar_T
                idx = self._resample(w / total, self.rng)
                xt = xt[:, idx]
                u_last = u[:, idx]
                path_cost.select(idx)
                lw = np.zeros(m)
                ancestors.append(idx)
                resamples += 1
            else:
                u_last = u
                ancestors.append(None)
        cost = path_cost.finish(xt)
        return self._finish_plan(inputs, cost, states, ancestors, resamples)

    def _finish_plan(
        self,
        inputs: np.ndarray,
        cost: np.ndarray,
        states: list[np.ndarray],
        ancestors: list[np.ndarray | None],
        resamples: int,
    ) -> Plan:
        """The Plan of the best final path: its ancestry's inputs (N_P, 4) from inputs
        (N_P, 4, M)."""
        n = inputs.shape[0]
        best = int(np.argmin(cost))
        inputs_m = inputs.transpose(0, 2, 1)  # (N_P, M, 4) view
        slots = path_slots(ancestors, np.array([best]))[:, 0]
        sequence = inputs_m[np.arange(n), slots[:n]]
        return Plan(
            u=sequence[0].copy(),
            sequence=sequence,
            cost=cost,
            best=best,
            states=states,
            ancestors=ancestors,
            inputs=inputs_m,
            resamples=resamples,
        )
