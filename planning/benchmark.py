"""Planner timing figures (the paper's Section IV and Table V), measured on this machine.

Pure measurement: no I/O. ``avc-lander bench`` and ``bench/bench_planning.py`` print these beside
the paper's figures.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planning.planner import Planner
from planning.scenario import Scenario, load_scenario
from planning.scp import ScpProblem, init_from_lc
from planning.trajectory import Plan

# NOTES.md: Intel NUC 12 (i5-1250P), CVXPY + MOSEK
PAPER: dict[str, dict[str, Any]] = {
    "paper-1": {"lc_ms": 10.02, "scp_ms": 184.60, "iterations": {"lc": 4, "zero": 5, "straight": 4}},
    "paper-2": {"lc_ms": 11.09, "scp_ms": 223.46, "iterations": {"lc": 5, "zero": 6, "straight": None}},
    "paper-3": {"lc_ms": 10.83, "scp_ms": 253.95, "iterations": {"lc": 5, "zero": 6, "straight": None}},
    "paper-4": {"lc_ms": 10.69, "scp_ms": 230.28, "iterations": {"lc": 5, "zero": 5, "straight": 5}},
}


def percentiles(samples: list[float]) -> dict[str, float]:
    """``{"p50", "p99", "mean", "n"}`` of a list of milliseconds."""
    a = np.asarray(samples, dtype=float)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "mean": float(a.mean()),
        "n": len(samples),
    }


@dataclass
class CaseFigures:
    """One paper case: ours (direct Clarabel path) and the plain CVXPY + Clarabel baseline of the
    same problem, timed in the same run, interleaved (ms lists are per solve or per iteration)."""

    lc_ms: list[float] = field(default_factory=list)
    scp_ms: list[float] = field(default_factory=list)
    scp_iteration_ms: list[float] = field(default_factory=list)
    discretize_ms: list[float] = field(default_factory=list)
    solver_ms: list[float] = field(default_factory=list)
    baseline_lc_ms: list[float] = field(default_factory=list)
    baseline_scp_ms: list[float] = field(default_factory=list)
    baseline_iteration_ms: list[float] = field(default_factory=list)
    baseline_solver_ms: list[float] = field(default_factory=list)
    # Clarabel's interior-point iterations per subproblem, ours and the baseline's
    ipm_iterations: list[int] = field(default_factory=list)
    baseline_ipm_iterations: list[int] = field(default_factory=list)
    scp_iterations: int = 0
    baseline_iterations: int = 0
    setup_ms: float = 0.0
    iterations_by_init: dict[str, int | None] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        it, bit = percentiles(self.scp_iteration_ms), percentiles(self.baseline_iteration_ms)
        return {
            "lc_ms": percentiles(self.lc_ms),
            "scp_ms": percentiles(self.scp_ms),
            "scp_iterations": self.scp_iterations,
            "scp_iteration_ms": it,
            "discretize_ms": percentiles(self.discretize_ms),
            "solver_ms": percentiles(self.solver_ms),
            "interior_point_iterations": percentiles([float(i) for i in self.ipm_iterations]),
            "baseline": {
                "what": "the CVXPY formulations (planning.lossless / planning.scp), Clarabel's defaults",
                "lc_ms": percentiles(self.baseline_lc_ms),
                "scp_ms": percentiles(self.baseline_scp_ms),
                "scp_iterations": self.baseline_iterations,
                "scp_iteration_ms": bit,
                "solver_ms": percentiles(self.baseline_solver_ms),
                "interior_point_iterations": percentiles([float(i) for i in self.baseline_ipm_iterations]),
            },
            "iteration_ratio_p50": it["p50"] / bit["p50"],
            "setup_ms": self.setup_ms,
            "iterations_by_init": self.iterations_by_init,
        }


def bench_case(name: str, repeat: int) -> CaseFigures:
    """Set-up once, then ``repeat`` LC solves and whole SCP solves from the LC guess, each followed
    by the baseline's SCP solve from the same guess (interleaved: both see the same machine load)."""
    sc = load_scenario(name)
    fig = CaseFigures()
    t0 = time.perf_counter()
    planner = Planner(sc)
    planner.warm_up()
    fig.setup_ms = (time.perf_counter() - t0) * 1e3
    baseline = Planner(sc, backend="cvxpy")
    assert isinstance(baseline.scp, ScpProblem)
    baseline.scp.plain_clarabel = True
    baseline.lc.plain_clarabel = True
    baseline.warm_up()
    x0 = sc.start_state
    for _ in range(repeat):
        r = planner.plan(x0, 0.0, init="lc")
        assert r.lc is not None
        fig.lc_ms.append(r.lc.solve_ms)
        fig.scp_ms.append(r.scp.solve_ms)
        fig.scp_iteration_ms += r.scp.iteration_ms
        fig.discretize_ms += r.scp.discretize_ms
        fig.solver_ms += r.scp.solver_ms
        fig.ipm_iterations += r.scp.interior_point_iterations
        fig.scp_iterations = r.scp.iterations
        ref = init_from_lc(r.lc, sc)
        blc = baseline.lc.solve(x0[0:3], x0[3:6], r.lc.t_l_s, r.lc.t_f_s, sc.scp.objective)
        fig.baseline_lc_ms.append(blc.solve_ms)
        b = baseline.scp.iterate(ref, x0, sc.carrier)
        fig.baseline_scp_ms.append(b.solve_ms)
        fig.baseline_iteration_ms += b.iteration_ms
        fig.baseline_solver_ms += b.solver_ms
        fig.baseline_ipm_iterations += b.interior_point_iterations
        fig.baseline_iterations = b.iterations
    for init in ("lc", "straight", "zero"):
        ri = planner.plan(x0, 0.0, init=init)
        fig.iterations_by_init[init] = ri.scp.iterations if ri.plan.status == "converged" else None
    return fig


@dataclass
class ReplanFigures:
    """Warm replans along a landing: compute time (ms), SCP iterations, usable share, figures."""

    total_ms: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    usable: int = 0
    converged: int = 0
    deadline_hits: int = 0
    virtual_control_l1: list[float] = field(default_factory=list)
    # per usable replan: the plan's rotor thrusts fed to the true dynamics (true_dynamics_defect);
    # empty unless bench_replans(..., true_defect=True)
    true_defect: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        n = len(self.total_ms)
        d = self.true_defect
        extra = {"true_defect": {"p50": float(np.median(d)), "max": max(d), "n": len(d)}} if d else {}
        return extra | {
            "replans": n,
            "total_ms": percentiles(self.total_ms),
            "iterations": percentiles([float(i) for i in self.iterations]),
            "usable": self.usable,
            "converged": self.converged,
            "deadline_hits": self.deadline_hits,
            "virtual_control_l1_max": float(max(self.virtual_control_l1, default=float("nan"))),
        }


def true_dynamics_defect(plan: Plan, tol: float = 1e-10) -> float:
    """The largest per-interval defect (state units: m, m/s, quaternion, rad/s) of ``plan`` under
    the true dynamics: from each node, its first-order-hold rotor thrusts integrated by scipy's
    DOP853 (rtol = atol = ``tol``) on :func:`planning.model.dynamics_numpy`, independent of the
    CasADi model and of the discretization the SCP linearized. Converged plans leave ~1e-5."""
    from scipy.integrate import solve_ivp

    from planning.model import dynamics_numpy

    t, x, u = plan.t_s, plan.state, plan.rotor_thrust_n
    worst = 0.0
    for k in range(len(t) - 1):

        def f(tt: float, xx: np.ndarray, k: int = k) -> np.ndarray:
            a = (tt - t[k]) / (t[k + 1] - t[k])
            return dynamics_numpy(xx, (1 - a) * u[k] + a * u[k + 1], plan.params)

        sol = solve_ivp(f, (t[k], t[k + 1]), x[k], method="DOP853", rtol=tol, atol=tol)
        worst = max(worst, float(np.max(np.abs(sol.y[:, -1] - x[k + 1]))))
    return worst


def bench_replans(
    scenario: Scenario,
    *,
    start_rate_max_radps: float | None = 3.0,
    period_s: float = 0.1,
    max_iterations: int | None = None,
    budget_s: float | None = None,
    landings: int = 1,
    seed: int = 0,
    true_defect: bool = False,
) -> ReplanFigures:
    """Replay the replans of a landing, planner only: a cold plan from the scenario's start, then
    every ``period_s`` a warm replan (what the service calls) from the previous plan's state at that
    time plus a tracking error (2 cm, 5 cm/s, 1 deg/s rms; seeded), until 0.6 s before touchdown.
    The timed replan includes building the previous plan's dense sampling table (pessimistic).
    ``max_iterations`` / ``budget_s`` as for :meth:`Planner.plan` (the real-time SCP settings);
    ``true_defect``: also check every usable plan on the true dynamics (untimed, ~0.1 s each)."""
    rng = np.random.default_rng(seed)
    planner = Planner(scenario, start_rate_max_radps=start_rate_max_radps)
    planner.warm_up()
    fig = ReplanFigures()
    for _ in range(landings):
        prev = planner.plan(scenario.start_state, 0.0).plan
        t = 0.0
        while prev.usable and t + period_s < prev.t0_s + prev.t_f_s - 0.6:
            t += period_s
            x = prev.sample(t - prev.t0_s).state.copy()
            x[0:3] += rng.normal(scale=0.02, size=3)
            x[3:6] += rng.normal(scale=0.05, size=3)
            x[10:13] += rng.normal(scale=np.radians(1.0), size=3)
            # the worker gets the previous plan without its dense sampling table (as after a pickle
            # of a plan nobody sampled yet): building it is part of the replan's cost
            fresh = dataclasses.replace(prev, _dense_t=None, _dense_x=None)
            r = planner.plan(x, t, warm_start=fresh, max_iterations=max_iterations, budget_s=budget_s)
            fig.total_ms.append(r.total_ms)
            fig.iterations.append(r.scp.iterations)
            fig.deadline_hits += int(r.scp.deadline_hit)
            fig.virtual_control_l1.append(r.scp.virtual_control_l1)
            if r.plan.usable:
                fig.usable += 1
                fig.converged += int(r.plan.status == "converged")
                if true_defect:
                    fig.true_defect.append(true_dynamics_defect(r.plan))
                prev = r.plan
    return fig
