"""One way to call Clarabel through CVXPY, shared by Problem 1 and Problem 2."""

from __future__ import annotations

import warnings

import cvxpy as cp

# Clarabel's iterative refinement of each KKT solve costs more than half of its time on these
# problems and, when the solve succeeds, changes neither the iteration count nor the optimum beyond
# solver tolerance (measured on paper-1: 33.6 -> 14.2 ms per SCP subproblem). Without it Clarabel
# occasionally fails numerically on replans from perturbed states (measured: 9 of 45 replans along
# paper-4), so a solve that does not end OPTIMAL is repeated with refinement on. The fast path is
# capped at 40 interior-point iterations: near convergence on paper-2/-3 it could stall for 52-174
# iterations before reporting "almost solved" (reduced tolerances, ~1e-4, too coarse for the
# 1e-4 virtual-control test (55)), so a stall now costs 40 iterations plus one robust solve.
FAST_SETTINGS: dict[str, object] = {"iterative_refinement_enable": False, "max_iter": 40}
# explicit, since CVXPY keeps the Clarabel instance (and its settings) between solves
ROBUST_SETTINGS: dict[str, object] = {"iterative_refinement_enable": True, "max_iter": 200}


def _solve(problem: cp.Problem, settings: dict[str, object]) -> str:
    try:
        with warnings.catch_warnings():  # inaccurate solutions are reported through the status
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=cp.CLARABEL, **settings)
    except cp.error.SolverError as exc:
        return f"solver_error: {exc}"
    return str(problem.status)


def solve_clarabel(problem: cp.Problem) -> str:
    """Solve ``problem`` with Clarabel (fast settings, then defaults if needed); return the status."""
    status = _solve(problem, FAST_SETTINGS)
    if status != cp.OPTIMAL:
        status = _solve(problem, ROBUST_SETTINGS)
    return status


def solve_clarabel_plain(problem: cp.Problem) -> str:
    """Solve ``problem`` with Clarabel's default settings, once (the benchmarks' plain baseline)."""
    return _solve(problem, ROBUST_SETTINGS)
