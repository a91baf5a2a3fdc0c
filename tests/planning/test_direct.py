"""The direct Clarabel path (planning.conic) against the CVXPY reference formulation (planning.scp).

Both hand Clarabel the same convex subproblem (written twice, independently), so from the same
reference they must reach the same optimum. Tolerances: both solves stop at Clarabel's 1e-8 gap and
feasibility tolerances; along directions where the optimum is flat the primal point is only fixed
to about sqrt(1e-8) = 1e-4 relative, i.e. ~1e-4..5e-4 N on thrusts of up to 5 N; 1e-3 (m, m/s,
rad/s, N) leaves that margin and is still 10x below the SCP's own stopping rule (eps_tr = 1e-2 on
the summed state change). Measured on paper-1..4: at most 6e-5.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from planning.conic import DirectScpProblem
from planning.lossless import DirectLosslessProblem, LosslessProblem, find_flight_time
from planning.planner import Planner
from planning.scenario import Scenario, load_scenario, scenario_from_dict
from planning.scp import Reference, ScpProblem, ScpResult, init_from_lc, init_straight
from tests.planning.test_scenario import paper1_dict

PAPER = ("paper-1", "paper-2", "paper-3", "paper-4")
TOL = 1e-3


def _lc_reference(sc: Scenario, planner: Planner) -> Reference:
    assert sc.t_l_guess_s is not None and sc.t_f_guess_s is not None
    x0 = sc.start_state
    lc = planner.lc.solve(x0[0:3], x0[3:6], sc.t_l_guess_s, sc.t_f_guess_s)
    assert lc.status == "optimal"
    return init_from_lc(lc, sc)


def _cost(sc: Scenario, res: ScpResult, ref: Reference) -> float:
    """Problem 2's objective (paper_sum) of an iterate, up to the constant node-1 trust-region term."""
    tr = float(np.sum(np.linalg.norm(res.x[1:] - ref.x[1:], axis=1)))
    tr += abs(res.t_l_s - ref.t_l_s) + abs(res.t_f_s - ref.t_f_s)
    sigma = float(np.sum(np.linalg.norm(res.u, axis=1)))
    return sigma + sc.scp.w_tr * tr + sc.scp.w_vc * res.virtual_control_l1


@pytest.fixture(scope="module", params=PAPER)
def pair(request: pytest.FixtureRequest) -> tuple[Scenario, ScpProblem, DirectScpProblem, Planner]:
    sc = load_scenario(request.param)
    return sc, ScpProblem(sc), DirectScpProblem(sc), Planner(sc, backend="cvxpy")


def test_one_subproblem_has_the_same_optimum(
    pair: tuple[Scenario, ScpProblem, DirectScpProblem, Planner],
) -> None:
    sc, ref_problem, direct, planner = pair
    ref = _lc_reference(sc, planner)
    a = ref_problem.iterate(ref, sc.start_state, max_iterations=1)
    b = direct.iterate(ref, sc.start_state, max_iterations=1)
    assert np.all(np.isfinite(b.x))
    assert np.abs(a.x - b.x).max() < TOL
    assert np.abs(a.u - b.u).max() < TOL
    assert abs(a.t_l_s - b.t_l_s) < TOL and abs(a.t_f_s - b.t_f_s) < TOL
    assert abs(_cost(sc, a, ref) - _cost(sc, b, ref)) < 1e-6 * _cost(sc, a, ref)


def test_whole_scp_gives_the_same_plan(pair: tuple[Scenario, ScpProblem, DirectScpProblem, Planner]) -> None:
    sc, ref_problem, direct, planner = pair
    ref = _lc_reference(sc, planner)
    a = ref_problem.iterate(ref, sc.start_state)
    b = direct.iterate(ref, sc.start_state)
    assert a.status == b.status == "converged"
    assert a.iterations == b.iterations
    assert np.abs(a.x - b.x).max() < TOL
    assert np.abs(a.u - b.u).max() < TOL
    assert abs(a.t_f_s - b.t_f_s) < TOL
    assert b.virtual_control_l1 <= sc.scp.eps_vc


def test_descent_variant_reaches_the_same_cost(
    pair: tuple[Scenario, ScpProblem, DirectScpProblem, Planner],
) -> None:
    """Inside the cone the optimum is flat in the rotor split (equal costs, thrusts differing by
    ~4e-3 N measured), so the costs are compared, and the states."""
    sc, _, _, planner = pair
    x_mid = sc.start_state.copy()
    x_mid[0:3] = sc.pad_position_m(0.0) + np.array([0.0, 0.0, 0.5 * sc.safe_height_m])
    ref = init_straight(sc, x_mid, 0.5, 1.0, sc.carrier)
    a = planner.scp_descent.iterate(ref, x_mid, max_iterations=1)
    b = DirectScpProblem(sc, descent=True).iterate(ref, x_mid, max_iterations=1)
    assert abs(_cost(sc, a, ref) - _cost(sc, b, ref)) < 1e-6 * _cost(sc, a, ref)
    assert np.abs(a.x[:, 0:6] - b.x[:, 0:6]).max() < TOL


def test_virtual_control_is_the_defect_of_the_returned_iterate() -> None:
    """The reported (55) figure is recomputed from the solution, not read from a slack."""
    sc = load_scenario("paper-2")
    planner = Planner(sc)
    ref = _lc_reference(sc, planner)
    r = planner.scp.iterate(ref, sc.start_state, max_iterations=1)
    # paper-2's LC guess leaves a clearly nonzero virtual control after one iteration
    assert r.virtual_control_l1 > 1e-3
    a = ScpProblem(sc).iterate(ref, sc.start_state, max_iterations=1)
    assert abs(r.virtual_control_l1 - a.virtual_control_l1) < 1e-4 * a.virtual_control_l1


def test_structure_is_built_once_and_updated_in_place() -> None:
    sc = load_scenario("paper-3")
    direct = DirectScpProblem(sc)
    m, nvar, nnz = direct.shape
    planner = Planner(sc, backend="cvxpy")
    ref = _lc_reference(sc, planner)
    direct.iterate(ref, sc.start_state, max_iterations=1)
    solver = direct._solver
    r = direct.iterate(ref, sc.start_state)
    assert r.iterations >= 3
    assert direct._solver is solver
    assert direct.shape == (m, nvar, nnz)
    # leaner than what CVXPY generates for the reference formulation
    ref_rows = ScpProblem(sc).problem.get_problem_data("CLARABEL")[0]["A"].shape
    assert nvar < ref_rows[1] and nnz < 8066


def test_deadline_stops_after_the_first_iteration_with_a_usable_or_failed_iterate() -> None:
    sc = load_scenario("paper-4")
    planner = Planner(sc)
    ref = _lc_reference(sc, planner)
    r = planner.scp.iterate(ref, sc.start_state, deadline_s=time.perf_counter())
    assert r.iterations == 1 and r.deadline_hit
    usable = r.virtual_control_l1 <= sc.scp.eps_vc
    assert r.status == ("max_iterations" if usable else "failed")
    full = planner.scp.iterate(ref, sc.start_state)
    assert not full.deadline_hit and full.status == "converged"


def test_unknown_backend_is_an_error() -> None:
    with pytest.raises(ValueError, match="backend"):
        Planner(load_scenario("paper-1"), backend="mosek")  # type: ignore[arg-type]


@pytest.mark.parametrize("name", PAPER)
def test_direct_lc_has_the_same_optimum_and_flight_time(name: str) -> None:
    """Problem 1 both ways: same optimum (cost to 1e-6 relative; thrusts to TOL, measured 2.5e-4 N:
    the LC optimum is flat along the thrust profile), lossless, and the same bisection result."""
    sc = load_scenario(name)
    a, b = LosslessProblem(sc), DirectLosslessProblem(sc)
    x0 = sc.start_state
    assert sc.t_l_guess_s is not None and sc.t_f_guess_s is not None
    ra = a.solve(x0[0:3], x0[3:6], sc.t_l_guess_s, sc.t_f_guess_s)
    rb = b.solve(x0[0:3], x0[3:6], sc.t_l_guess_s, sc.t_f_guess_s)
    assert ra.status == rb.status == "optimal"
    assert abs(ra.cost - rb.cost) < 1e-6 * ra.cost
    assert np.abs(ra.position_m - rb.position_m).max() < TOL
    assert np.abs(ra.thrust_n - rb.thrust_n).max() < TOL
    assert rb.lossless_gap_n < 1e-6
    fa = find_flight_time(a, x0[0:3], x0[3:6])
    fb = find_flight_time(b, x0[0:3], x0[3:6])
    assert fa is not None and fb is not None
    assert fa.t_f_min_s == fb.t_f_min_s and fa.t_f_s == fb.t_f_s


def test_direct_lc_reports_an_unreachable_carrier_as_infeasible() -> None:
    d = paper1_dict()
    d["carrier"] = {
        "motion": "constant_velocity",
        "position_m": [4.0, 4.0, 2.2],
        "velocity_mps": [25.0, 0.0, 0.0],
    }
    sc = scenario_from_dict(d)
    x0 = sc.start_state
    assert sc.t_l_guess_s is not None and sc.t_f_guess_s is not None
    r = DirectLosslessProblem(sc).solve(x0[0:3], x0[3:6], sc.t_l_guess_s, sc.t_f_guess_s)
    assert r.status == "infeasible"
    assert not np.any(np.isfinite(r.position_m))
