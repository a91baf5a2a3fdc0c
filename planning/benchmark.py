"""Planner timing figures (the paper's Section IV and Table V), measured on this machine.

Pure measurement: no I/O. ``avc-lander bench`` and ``bench/bench_planning.py`` print these beside
the paper's figures.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planning.planner import Planner
from planning.scenario import load_scenario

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
    lc_ms: list[float] = field(default_factory=list)
    scp_ms: list[float] = field(default_factory=list)
    scp_iteration_ms: list[float] = field(default_factory=list)
    discretize_ms: list[float] = field(default_factory=list)
    solver_ms: list[float] = field(default_factory=list)
    scp_iterations: int = 0
    setup_ms: float = 0.0
    iterations_by_init: dict[str, int | None] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "lc_ms": percentiles(self.lc_ms),
            "scp_ms": percentiles(self.scp_ms),
            "scp_iterations": self.scp_iterations,
            "scp_iteration_ms": percentiles(self.scp_iteration_ms),
            "discretize_ms": percentiles(self.discretize_ms),
            "solver_ms": percentiles(self.solver_ms),
            "setup_ms": self.setup_ms,
            "iterations_by_init": self.iterations_by_init,
        }


def bench_case(name: str, repeat: int) -> CaseFigures:
    """Set-up once, then ``repeat`` LC solves and whole SCP solves from the LC guess."""
    sc = load_scenario(name)
    fig = CaseFigures()
    t0 = time.perf_counter()
    planner = Planner(sc)
    planner.warm_up()
    fig.setup_ms = (time.perf_counter() - t0) * 1e3
    x0 = sc.start_state
    for _ in range(repeat):
        r = planner.plan(x0, 0.0, init="lc")
        assert r.lc is not None
        fig.lc_ms.append(r.lc.solve_ms)
        fig.scp_ms.append(r.scp.solve_ms)
        fig.scp_iteration_ms += r.scp.iteration_ms
        fig.discretize_ms += r.scp.discretize_ms
        fig.solver_ms += r.scp.solver_ms
        fig.scp_iterations = r.scp.iterations
    for init in ("lc", "straight", "zero"):
        ri = planner.plan(x0, 0.0, init=init)
        fig.iterations_by_init[init] = ri.scp.iterations if ri.plan.status == "converged" else None
    return fig
