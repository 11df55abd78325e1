"""The paper's PF-MPC planner (eq. 21-29): the chosen input is the first input of the lowest-cost
surviving path, with the input sequences carried along the resampling ancestry."""

from __future__ import annotations

import dataclasses

import numpy as np

from offboard.config import Config, PlannerParams
from offboard.control.pf_mpc import PfMpcPlanner, input_std
from offboard.control.reference import Reference
from offboard.model import dynamics

CFG = Config()
V = CFG.vehicle


def _planner(**changes: object) -> PfMpcPlanner:
    params = dataclasses.replace(PlannerParams(), **changes)
    return PfMpcPlanner(
        V, params, CFG.dt_s, np.asarray(CFG.filter.process_var), np.random.default_rng(7)
    )


def _cost(path_pos: np.ndarray, ref: Reference, lam: float) -> float:
    """Eq. 29 recomputed independently for one path's positions (N_P + 1, 3)."""
    d = ref.distance(path_pos)
    return lam * float(d.sum()) + (1 - lam) * float(np.linalg.norm(ref.target_ned_m - path_pos[-1]))


def test_chosen_input_is_first_input_of_lowest_cost_surviving_path() -> None:
    # Resampling at every horizon step (threshold 1) makes the ancestry matter; no process noise
    # so that each surviving path can be re-flown from its root with its own inputs.
    planner = _planner(resample_threshold=1.0, process_noise=False, horizon=15)
    m = 16
    rng = np.random.default_rng(0)
    x0 = np.repeat(dynamics.hover_state(np.array([0.0, 0.0, -1.0])), m, axis=0)
    x0[:, :3] += rng.normal(0, 0.05, (m, 3))
    ref = Reference.build(np.array([0.0, 0.0, -1.0]), np.array([20.0, 0.0, -5.0]), 3.0)
    u_prev = np.array([V.hover_thrust, 0.0, 0.0, 0.0])
    plan = planner.plan(x0, np.zeros(m), u_prev, ref)
    assert plan.resamples == 15

    n = planner.params.horizon
    slots = plan.path_slots(np.arange(m))
    costs = []
    for k in range(m):
        seq = plan.inputs[np.arange(n), slots[:n, k]]
        x = x0[slots[0, k] : slots[0, k] + 1]
        pos = [x[0, :3]]
        for j in range(n):
            x = dynamics.step(x, seq[j : j + 1], V, CFG.dt_s)
            pos.append(x[0, :3])
        # Re-flying the registered inputs from the root lands on the planner's final particle.
        np.testing.assert_allclose(x[0], plan.states[-1][slots[n - 1, k]], atol=1e-12)
        costs.append(_cost(np.array(pos), ref, planner.params.lam))
        # The stored predictions, followed along the ancestry, are this path's positions.
        np.testing.assert_allclose(plan.trajectories()[k], np.array(pos), atol=1e-12)
    np.testing.assert_allclose(costs, plan.cost, rtol=1e-10)
    best = int(np.argmin(costs))
    assert plan.best == best
    best_seq = plan.inputs[np.arange(n), slots[:n, best]]
    np.testing.assert_array_equal(plan.sequence, best_seq)
    np.testing.assert_array_equal(plan.u, best_seq[0])
    # The first input is a random-walk step from the last applied input (eq. 21), clipped.
    step = (plan.u - u_prev) / np.where(
        input_std(V, planner.params) > 0, input_std(V, planner.params), 1
    )
    assert np.all(np.abs(step) < 6)


def test_planner_prefers_the_particle_on_the_reference() -> None:
    # Zero input noise: every path flies hover from its own start, so the best path is the one
    # starting on the reference curve, whatever the ancestry did.
    planner = _planner(input_var=(0.0,) * 6, process_noise=False, horizon=10)
    x0 = np.repeat(dynamics.hover_state(), 5, axis=0)
    x0[:, 2] = [-3.0, -1.0, 0.0, 1.0, 2.0]  # only slot 2 is at the measured altitude
    ref = Reference.build(np.zeros(3), np.array([20.0, 0.0, 0.0]), 3.0)
    plan = planner.plan(x0, np.zeros(5), np.array([V.hover_thrust, 0, 0, 0]), ref)
    root = plan.path_slots(np.array([plan.best]))[0, 0]
    assert root == 2


def test_reference_reduces_to_paper_eq27_in_the_xz_plane() -> None:
    y = np.array([1.0, 0.0, -2.0])
    r = np.array([20.0, 0.0, -5.0])
    ref = Reference.build(y, r, 3.0)
    pos = np.array([[4.0, 0.0, -3.5], [1.0, 0.0, -2.0]])
    # Paper (z up): s(x) = (r_z - y_z)(1 - exp(-(x - y_x)/T_s)) + y_z; d = |z - s(x)|.
    s_up = (5.0 - 2.0) * (1 - np.exp(-(4.0 - 1.0) / 3.0)) + 2.0
    np.testing.assert_allclose(ref.distance(pos), [abs(3.5 - s_up), 0.0], atol=1e-12)
    # Lateral offset from the line counts in d; the line points from y to r in 3-D.
    r3 = np.array([0.0, 10.0, -2.0])
    ref3 = Reference.build(np.zeros(3), r3, 3.0)
    s_d = -2.0 * (1 - np.exp(-2.0 / 3.0))  # NED down-coordinate of the curve at 2 m progress
    np.testing.assert_allclose(
        ref3.distance(np.array([[0.5, 2.0, 0.0]])), [np.hypot(0.0 - s_d, 0.5)], atol=1e-12
    )
    assert ref3.distance(np.array([[0.0, 2.0, s_d]]))[0] < 1e-12
    # Behind the start, the distance back to it counts too.
    assert ref3.distance(np.array([[0.0, -1.0, 0.0]]))[0] == 1.0


def test_reference_without_a_horizontal_leg_is_the_target_point() -> None:
    # Straight up, or within min_horizontal_m of the target: d is the distance to the target.
    r = np.array([0.3, 0.0, -5.0])
    ref = Reference.build(np.zeros(3), r, 3.0, 1 / 3, min_horizontal_m=1.0)
    pos = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, -5.0], [1.3, 0.0, -5.0]])
    np.testing.assert_allclose(ref.distance(pos), np.linalg.norm(pos - r, axis=1), atol=1e-12)


def test_reference_points_lie_on_the_curve_from_start_to_target() -> None:
    ref = Reference.build(np.array([1.0, -2.0, 0.0]), np.array([21.0, 8.0, -5.0]), 3.0)
    pts = ref.points(50)
    np.testing.assert_allclose(pts[0], [1.0, -2.0, 0.0])
    # eq. 27 only tends to the target's altitude: 5 m exp(-leg / T_s) short of it at the end
    leg = np.hypot(20.0, 10.0)
    np.testing.assert_allclose(pts[-1], [21.0, 8.0, -5.0 + 5.0 * np.exp(-leg / 3.0)])
    np.testing.assert_allclose(ref.distance(pts), 0.0, atol=1e-9)
