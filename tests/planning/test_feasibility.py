"""Independent feasibility of the 6-DoF plans of all four paper cases.

The plan's FOH rotor thrusts are fed to the TRUE dynamics integrated by scipy (DOP853, tight
tolerances) from each node; every constraint of Problem 2 is re-checked on the nodes with numpy.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from planning.benchmark import true_dynamics_defect
from planning.model import dynamics_numpy
from planning.planner import Planner, PlanResult
from planning.scenario import Scenario

TOL = 1e-5  # constraint tolerance (solver accuracy), m or N


def _foh(t: np.ndarray, u: np.ndarray, k: int, tt: float) -> np.ndarray:
    a = (tt - t[k]) / (t[k + 1] - t[k])
    return (1 - a) * u[k] + a * u[k + 1]


def test_plan_converges(paper_case: tuple[Scenario, Planner, PlanResult]) -> None:
    _, _, r = paper_case
    assert r.plan.status == "converged", r.plan.message
    assert r.lc is not None and r.lc.status == "optimal"


def test_defects_of_true_dynamics_are_small(paper_case: tuple[Scenario, Planner, PlanResult]) -> None:
    sc, _, r = paper_case
    assert r.plan.params == sc.params  # integrated on the scenario's vehicle
    assert true_dynamics_defect(r.plan, tol=1e-11) < 1e-3


def test_open_loop_flight_reaches_the_carrier(paper_case: tuple[Scenario, Planner, PlanResult]) -> None:
    """Single shooting over the whole horizon: the thrusts alone bring the vehicle to the pad."""
    sc, _, r = paper_case
    p = r.plan
    t, u = p.t_s, p.rotor_thrust_n

    def rhs(tt: float, xx: np.ndarray) -> np.ndarray:
        k = int(min(np.searchsorted(t, tt, side="right") - 1, len(t) - 2))
        return dynamics_numpy(xx, _foh(t, u, k, tt), sc.params)

    sol = solve_ivp(rhs, (0.0, t[-1]), sc.start_state, method="DOP853", rtol=1e-10, atol=1e-10, max_step=0.01)
    xf = sol.y[:, -1]
    assert np.linalg.norm(xf[0:3] - sc.pad_position_m(p.t_f_s)) < 0.05
    assert np.linalg.norm(xf[3:6] - sc.pad_velocity_mps(p.t_f_s)) < 0.05


def test_constraints_hold_at_nodes(paper_case: tuple[Scenario, Planner, PlanResult]) -> None:
    sc, _, r = paper_case
    p = r.plan
    x, u, t = p.state, p.rotor_thrust_n, p.t_s
    prm = sc.params
    n, l = sc.n_nodes, sc.l_node
    assert np.allclose(x[0], sc.start_state, atol=1e-7)
    # (53e) rotor thrusts, (53f) body rates
    assert u.min() >= prm.rotor_thrust_min_n - TOL and u.max() <= prm.rotor_thrust_max_n + TOL
    assert np.abs(x[:, 10:13]).max() <= prm.body_rate_max_radps + TOL
    # touchdown on the carrier at t_f: position, velocity, no rates (level unless free)
    assert np.linalg.norm(x[-1, 0:3] - sc.pad_position_m(t[-1])) < 1e-4
    assert np.linalg.norm(x[-1, 3:6] - sc.pad_velocity_mps(t[-1])) < 1e-4
    assert np.abs(x[-1, 10:13]).max() < 1e-6
    if sc.terminal_attitude == "level":  # level, zero heading: the attitude q/|q| is the identity
        assert np.allclose(x[-1, 6:10] / np.linalg.norm(x[-1, 6:10]), [1, 0, 0, 0], atol=1e-6)
    # the quaternion's norm is not constrained by the convex subproblem: it stays near 1 only
    # because the dynamics preserve it
    assert np.abs(np.linalg.norm(x[:, 6:10], axis=1) - 1.0).max() < 1e-3
    # NFZ on phase-1 nodes 2..l (the true ellipsoid, not its linearisation: Theorem 2)
    for z in sc.nfz:
        h = np.asarray(z.h_diag)
        for i in range(1, l):
            assert np.linalg.norm(h * (x[i, 0:3] - z.center_m(t[i], sc.carrier))) >= 1 - 1e-4
    # entry ball at node l, h_s above the pad at t_l
    gam = math.radians(sc.cone_angle_deg)
    centre = sc.pad_position_m(t[l - 1]) + np.array([0, 0, sc.safe_height_m])
    assert np.linalg.norm(x[l - 1, 0:3] - centre) <= sc.safe_height_m * math.cos(gam) + TOL
    # landing cone on nodes l..N around the carrier's position at each node time (eq. 57); the
    # carrier motion is linearised in time inside the SCP, so allow what that costs on a circle
    cone_tol = 2e-3 if sc.moving_carrier else TOL
    for i in range(l - 1, n):
        d = x[i, 0:3] - sc.pad_position_m(t[i])
        assert np.linalg.norm(d[0:2]) <= d[2] / math.tan(gam) + cone_tol
    # the plan is flyable: node l at t_l, increasing times, unit quaternions (to SCP accuracy)
    assert math.isclose(t[l - 1], p.t_l_s) and np.all(np.diff(t) > 0)
    assert np.allclose(np.linalg.norm(x[:, 6:10], axis=1), 1.0, atol=1e-3)
