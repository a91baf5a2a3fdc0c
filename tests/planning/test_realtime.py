"""Real-time SCP replans: warm replans along paper-4 with a budget that allows one SCP iteration.

The SCP iterations continue across replans (each starts from the previous, possibly unconverged,
plan shifted in time). An unconverged replan must still be usable: virtual control within (55) and
the plan's rotor thrusts fed to the true dynamics (scipy DOP853, independent of the CasADi model)
staying close to its nodes. Measured: one iteration leaves a defect of 3e-3..7e-3 (converged plans
3e-5); the bound 1e-2 is what a single trust-region step of ~0.7 is allowed to leave.
"""

from __future__ import annotations

import numpy as np

from planning.benchmark import true_dynamics_defect
from planning.planner import Planner
from planning.scenario import load_scenario
from planning.scp import Reference, ScpIterations, SubproblemData, SubproblemSolution, init_straight


def test_one_iteration_replans_are_usable_and_feasible() -> None:
    sc = load_scenario("paper-4")
    planner = Planner(sc, start_rate_max_radps=3.0)
    prev = planner.plan(sc.start_state, 0.0).plan
    assert prev.status == "converged"
    rng = np.random.default_rng(0)
    t = 0.0
    for _ in range(3):
        t += 0.1
        x = prev.sample(t - prev.t0_s).state.copy()
        x[0:3] += rng.normal(scale=0.02, size=3)
        x[3:6] += rng.normal(scale=0.05, size=3)
        r = planner.plan(x, t, warm_start=prev, budget_s=0.0)
        assert r.init == "warm" and r.scp.iterations == 1
        assert r.scp.deadline_hit or r.plan.status == "converged"
        assert r.plan.usable, r.plan.message
        assert r.scp.virtual_control_l1 <= sc.scp.eps_vc
        assert np.allclose(r.plan.state[0], x)
        assert true_dynamics_defect(r.plan) < 1e-2
        prev = r.plan


class _Scripted(ScpIterations):
    """An SCP loop over scripted subproblem outcomes (no solver): tests the anytime bookkeeping."""

    def __init__(self, outcomes: list[tuple[str, float | None]]) -> None:
        self.scenario = load_scenario("paper-1")
        self.descent = False
        self.n, self.l = self.scenario.n_nodes, self.scenario.l_node
        self.outcomes = outcomes
        self.calls = 0

    def solve_subproblem(
        self, data: SubproblemData, rate_max: np.ndarray, tf_anchor: tuple[float, float]
    ) -> tuple[str, SubproblemSolution | None]:
        status, vc = self.outcomes[self.calls]
        self.calls += 1
        if vc is None:
            return status, None
        x = data.x_ref + 0.1 * self.calls  # moves: never converges
        return "optimal", SubproblemSolution(x, np.full((self.n, 4), float(self.calls)), 1.0, 2.0, vc)


def _reference() -> Reference:
    sc = load_scenario("paper-1")
    assert sc.t_l_guess_s is not None and sc.t_f_guess_s is not None
    return init_straight(sc, sc.start_state, sc.t_l_guess_s, sc.t_f_guess_s, sc.carrier)


def test_an_infeasible_last_iterate_gives_way_to_the_newest_one_that_met_55() -> None:
    loop = _Scripted([("optimal", 0.0), ("optimal", 0.0), ("optimal", 5.0)])
    r = loop.iterate(_reference(), load_scenario("paper-1").start_state, max_iterations=3)
    assert r.iterations == 3 and r.status == "max_iterations"
    assert np.all(r.u == 2.0)  # the second iterate's thrusts
    assert r.virtual_control_l1 == 0.0
    assert "newest iterate that met (55)" in r.message


def test_a_failed_subproblem_returns_the_last_feasible_iterate_but_infeasible_stays() -> None:
    sc = load_scenario("paper-1")
    r = _Scripted([("optimal", 0.0), ("clarabel NumericalError", None)]).iterate(_reference(), sc.start_state)
    assert r.status == "max_iterations" and np.all(r.u == 1.0)
    assert "NumericalError at iteration 2" in r.message
    r = _Scripted([("optimal", 0.0), ("infeasible", None)]).iterate(_reference(), sc.start_state)
    assert r.status == "infeasible" and not r.deadline_hit
    r = _Scripted([("optimal", 1.0), ("optimal", 2.0)]).iterate(
        _reference(), sc.start_state, max_iterations=2
    )
    assert r.status == "failed" and np.all(r.u == 2.0)


def test_a_past_deadline_stops_only_once_an_iterate_met_55() -> None:
    """Anytime means answering with something usable by the deadline: while no iterate meets (55)
    the loop goes on (genuine PX4, circling carrier: stopping after one infeasible iterate failed
    three replans in a row and aborted the approach); once one does, it stops."""
    import time

    sc = load_scenario("paper-1")
    past = time.perf_counter() - 1.0
    loop = _Scripted([("optimal", 5.0), ("optimal", 3.0), ("optimal", 0.0), ("optimal", 0.0)])
    r = loop.iterate(_reference(), sc.start_state, max_iterations=4, deadline_s=past)
    assert loop.calls == 3 and r.iterations == 3 and r.deadline_hit
    assert r.status == "max_iterations" and np.all(r.u == 3.0)  # the first iterate that met (55)
    loop = _Scripted([("optimal", 0.0), ("optimal", 0.0)])
    r = loop.iterate(_reference(), sc.start_state, max_iterations=2, deadline_s=past)
    assert loop.calls == 1 and r.deadline_hit and r.status == "max_iterations"
    loop = _Scripted([("optimal", 5.0), ("optimal", 4.0)])
    r = loop.iterate(_reference(), sc.start_state, max_iterations=2, deadline_s=past)
    assert loop.calls == 2 and not r.deadline_hit and r.status == "failed"
