"""Problem 1: losslessness on the paper cases, FOH exactness, analytic anchors, time search."""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from planning.lossless import LosslessProblem, find_flight_time
from planning.planner import Planner, PlanResult
from planning.scenario import Scenario, load_scenario, scenario_from_dict
from tests.planning.test_scenario import paper1_dict


def test_lossless_gap_is_zero(paper_case: tuple[Scenario, Planner, PlanResult]) -> None:
    _, _, r = paper_case
    assert r.lc is not None
    assert abs(r.lc.lossless_gap_n) < 1e-5
    # the relaxation is tight AND the thrust magnitudes honour the non-convex lower bound
    mags = np.linalg.norm(r.lc.thrust_n, axis=1)
    sc = paper_case[0]
    assert mags.min() >= sc.lc_thrust_min_n - 1e-5 and mags.max() <= sc.lc_thrust_max_n + 1e-5


def test_foh_point_mass_update_is_exact(paper_case: tuple[Scenario, Planner, PlanResult]) -> None:
    """(51b) is the exact solution of p'' = u/m - g e_z with linearly ramping u: re-integrate."""
    sc, _, r = paper_case
    lc = r.lc
    assert lc is not None
    m, g = sc.params.mass_kg, sc.params.gravity_mps2
    for k in range(len(lc.t_s) - 1):
        t0, t1 = lc.t_s[k], lc.t_s[k + 1]

        def rhs(t: float, s: np.ndarray, k: int = k, t0: float = t0, t1: float = t1) -> np.ndarray:
            a = (t - t0) / (t1 - t0)
            u = (1 - a) * lc.thrust_n[k] + a * lc.thrust_n[k + 1]
            return np.concatenate([s[3:6], u / m - np.array([0, 0, g])])

        s0 = np.concatenate([lc.position_m[k], lc.velocity_mps[k]])
        sol = solve_ivp(rhs, (t0, t1), s0, rtol=1e-11, atol=1e-11)
        assert np.allclose(sol.y[0:3, -1], lc.position_m[k + 1], atol=1e-6)
        assert np.allclose(sol.y[3:6, -1], lc.velocity_mps[k + 1], atol=1e-6)


def _vertical_descent() -> Scenario:
    d = paper1_dict()
    d["start"]["position_m"] = [4.0, 4.0, 5.2]  # 3 m straight above the pad at [4, 4, 2.2]
    d["nfz"] = []
    return scenario_from_dict(d)


def test_vertical_descent_stays_on_the_axis() -> None:
    """Symmetry: the problem is invariant under rotations about the pad's vertical axis, so the
    optimum the interior-point method returns has no horizontal motion or thrust at all."""
    sc = _vertical_descent()
    lc = LosslessProblem(sc)
    r = lc.solve(sc.start_state[0:3], sc.start_state[3:6], 2.0, 4.0)
    assert r.status == "optimal"
    assert np.abs(r.position_m[:, 0:2] - 4.0).max() < 1e-6
    assert np.abs(r.thrust_n[:, 0:2]).max() < 1e-6
    assert abs(r.lossless_gap_n) < 1e-6


def test_vertical_descent_sum_objective_has_the_derived_optimum() -> None:
    """With (51a) the objective is Σσ_k = Σu_z,k. The velocity update sums to
    Σ_k (u_k + u_{k+1}) dt/(2m) = g T, i.e. Σ_k u_k = m g (N-1) + (u_1 + u_N)/2 on a uniform grid,
    so the optimum puts both end thrusts on u_min and the optimal cost is m g (N-1) + u_min."""
    sc = _vertical_descent()
    lc = LosslessProblem(sc)
    n = sc.n_nodes
    t_f = 4.0
    r = lc.solve(sc.start_state[0:3], sc.start_state[3:6], t_f * (sc.l_node - 1) / (n - 1), t_f)
    assert r.status == "optimal"
    mg = sc.params.mass_kg * sc.params.gravity_mps2
    assert math.isclose(r.cost, mg * (n - 1) + sc.lc_thrust_min_n, rel_tol=1e-6)
    assert math.isclose(r.thrust_n[0, 2], sc.lc_thrust_min_n, rel_tol=1e-5)
    assert math.isclose(r.thrust_n[-1, 2], sc.lc_thrust_min_n, rel_tol=1e-5)


def test_flight_time_search_finds_the_shortest_feasible_time() -> None:
    sc = load_scenario("paper-1")
    lc = LosslessProblem(sc)
    x0 = sc.start_state
    ft = find_flight_time(lc, x0[0:3], x0[3:6], margin=1.5)
    assert ft is not None
    frac = (sc.l_node - 1) / (sc.n_nodes - 1)
    t_min = ft.t_f_min_s
    assert lc.solve(x0[0:3], x0[3:6], frac * t_min, t_min).status == "optimal"
    short = 0.9 * t_min
    assert lc.solve(x0[0:3], x0[3:6], frac * short, short).status == "infeasible"
    assert math.isclose(ft.t_f_s, max(1.5 * t_min, t_min + 0.2))
    assert lc.solve(x0[0:3], x0[3:6], ft.t_l_s, ft.t_f_s).status == "optimal"


def test_unreachable_carrier_has_no_flight_time() -> None:
    d = paper1_dict()
    d["carrier"] = {
        "motion": "constant_velocity",
        "position_m": [4.0, 4.0, 2.2],
        "velocity_mps": [25.0, 0.0, 0.0],
    }
    del d["time"]
    sc = scenario_from_dict(d)
    lc = LosslessProblem(sc)
    assert find_flight_time(lc, sc.start_state[0:3], sc.start_state[3:6]) is None
    r = Planner(sc).plan(sc.start_state)
    assert r.plan.status == "infeasible" and not r.plan.usable
    assert "no feasible time of flight" in r.plan.message
