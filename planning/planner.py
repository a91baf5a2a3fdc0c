"""Algorithm 1 as a reusable planner: LC 3-DoF -> SCP 6-DoF, built once per scenario, re-solved.

``Planner(scenario)`` compiles the convex problems once (seconds). ``plan(start_state, t_now)``
plans from any state at any time on the scenario's clock (the carrier's motion is evaluated on that
clock), optionally warm-started from the previous plan shifted in time, which is what a replanning
service needs. Pure numerics: no I/O, no threads.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from planning.carrier import CarrierMotion, ShiftedCarrier
from planning.conic import DirectScpProblem
from planning.lossless import (
    DirectLosslessProblem,
    FlightTime,
    LosslessProblem,
    PointMassPlan,
    find_flight_time,
)
from planning.model import FloatArray
from planning.scenario import Scenario
from planning.scp import (
    InitKind,
    Reference,
    ScpIterations,
    ScpProblem,
    ScpResult,
    init_from_lc,
    init_straight,
    init_zero,
    node_times,
)
from planning.trajectory import Plan

_MIN_REMAINING_S = 0.3  # below this a warm start has nothing left to re-plan
_MIN_PHASE1_S = 0.3  # with less of phase 1 left than this, replan as a descent
# Touchdown-time anchor for warm replans (``tf_anchor_weight``, per second of t_f change), off by
# default. The paper's objective keeps gaining from a later touchdown on a shorter horizon
# (paper-3 replanned 0.1 s in: weight 0 -> t_f 3.97 s, 50 -> 3.45 s, 1000 -> 3.09 s = the plan's),
# but pinning t_f (1000) made warm replans from the service's live states miss (55) after 10
# iterations in 1-4 of ~20 replans per demo landing (0 of ~45 without it, measured): callers that
# need a fixed arrival ask for it; the sim and the service reject replans that postpone touchdown.
TF_ANCHOR_DEFAULT = 0.0
# SCP iterations a warm replan may take unless the caller says otherwise. Along planned flights it
# converges in 2-4; from the service's live states a cap of 3 left the virtual control above (55)
# in 2-5 of ~20 replans per landing ("failed", and three in a row abort the approach: measured in
# the demo), while the in-process sim's cap of 10 never did. A capped result that meets (55) is
# dynamically feasible ("max_iterations", usable).
WARM_MAX_ITERATIONS = 10

Backend = Literal["direct", "cvxpy"]


@dataclass
class PlanResult:
    """A plan and how it was made. ``plan.t0_s`` is the start time on the scenario clock."""

    plan: Plan
    lc: PointMassPlan | None
    scp: ScpResult
    init: str
    flight_time: FlightTime | None
    total_ms: float
    phase: str  # "approach" (two phases, NFZ) or "descent" (already inside the cone)


class Planner:
    """LC + SCP for one scenario shape (vehicle, nodes, constraints), reusable across replans."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        start_rate_max_radps: float | None = None,
        backend: Backend = "direct",
    ) -> None:
        """``start_rate_max_radps``: the body-rate bound at node 2 of every plan (see
        :meth:`planning.scp.ScpIterations.iterate`): a service or simulation that plans from measured
        states passes its tracker's rate limit; None keeps the scenario's bound on every node (the
        paper's problem, used for plans from the scenario's start).

        ``backend``: ``"direct"`` (default) hands the SCP subproblem to Clarabel directly
        (:mod:`planning.conic`); ``"cvxpy"`` solves the readable CVXPY formulation
        (:class:`planning.scp.ScpProblem`, the benchmark's baseline). Same problem, same optimum."""
        t0 = time.perf_counter()
        self.scenario = scenario
        self.start_rate_max_radps = start_rate_max_radps
        self.backend = backend
        self.lc = LosslessProblem(scenario) if backend == "cvxpy" else DirectLosslessProblem(scenario)
        self.scp: ScpIterations
        self.scp_descent: ScpIterations
        if backend == "cvxpy":
            self.scp = ScpProblem(scenario)
            self.scp_descent = ScpProblem(scenario, descent=True)
        elif backend == "direct":
            self.scp = DirectScpProblem(scenario)
            self.scp_descent = DirectScpProblem(scenario, descent=True)
        else:
            raise ValueError(f"backend = {backend!r}: must be 'direct' or 'cvxpy'")
        self._anchored: dict[bool, ScpIterations] = {}  # direct problems with the t_f anchor (lazy)
        self.setup_ms = (time.perf_counter() - t0) * 1e3

    def _problem(self, descent: bool, anchored: bool) -> ScpIterations:
        """The subproblem to iterate: the direct path builds the anchor's variable only when asked
        (without a weight it would be a cost-free ray of the problem)."""
        if not anchored or self.backend == "cvxpy":
            return self.scp_descent if descent else self.scp
        if descent not in self._anchored:
            self._anchored[descent] = DirectScpProblem(self.scenario, descent=descent, anchor=True)
        return self._anchored[descent]

    def warm_up(self) -> float:
        """Solve the scenario once so that CVXPY/Clarabel/CasADi first-call costs are paid (ms)."""
        t0 = time.perf_counter()
        sc = self.scenario
        self.plan(sc.start_state, 0.0, max_iterations=1)
        x_mid = sc.start_state.copy()
        x_mid[0:3] = sc.pad_position_m(0.0) + np.array([0.0, 0.0, 0.5 * sc.safe_height_m])
        ref = init_straight(sc, x_mid, 0.5, 1.0, sc.carrier)
        self.scp_descent.iterate(ref, x_mid, max_iterations=1)
        return (time.perf_counter() - t0) * 1e3

    def _times(
        self, x0: FloatArray, carrier: CarrierMotion, at_scenario_start: bool
    ) -> tuple[float, float, FlightTime | None]:
        sc = self.scenario
        if at_scenario_start and sc.t_l_guess_s is not None and sc.t_f_guess_s is not None:
            return sc.t_l_guess_s, sc.t_f_guess_s, None
        ft = find_flight_time(self.lc, x0[0:3], x0[3:6], margin=sc.time_margin, carrier=carrier)
        if ft is None:
            return math.nan, math.nan, None
        return ft.t_l_s, ft.t_f_s, ft

    def plan(
        self,
        start_state: FloatArray,
        t_now_s: float = 0.0,
        *,
        init: InitKind = "lc",
        carrier: CarrierMotion | None = None,
        warm_start: Plan | None = None,
        max_iterations: int | None = None,
        tf_anchor_weight: float = TF_ANCHOR_DEFAULT,
        cold_fallback: bool = True,
        budget_s: float | None = None,
    ) -> PlanResult:
        """Plan from ``start_state`` (13,) at ``t_now_s`` (scenario clock).

        ``carrier`` predicts the carrier on the scenario clock (default: the scenario's own motion);
        ``warm_start`` is the previous plan: shifted to ``t_now_s`` it becomes the SCP reference
        (no LC solve, at most ``WARM_MAX_ITERATIONS`` iterations unless ``max_iterations`` is given;
        ``tf_anchor_weight > 0`` penalizes moving the touchdown time), and once past its entry node
        the descent variant is used. When a warm approach replan is not usable and ``cold_fallback``,
        the plan is made again as a cold one from ``start_state`` (``PlanResult.init`` says so).

        ``budget_s`` (s, from this call) makes the SCP anytime (real-time SCP): once an iterate
        meets (55), no iteration is started that would end after it (before that it iterates on,
        see :meth:`planning.scp.ScpIterations.iterate`); the result is the newest iterate that meets (55)
        (``max_iterations``, usable) when it did not converge, ``scp.deadline_hit`` says so, and
        ``scp.virtual_control_l1`` / ``scp.trust_region`` are its feasibility / convergence figures.
        """
        t_start = time.perf_counter()
        deadline = None if budget_s is None else t_start + float(budget_s)
        sc = self.scenario
        x0 = np.asarray(start_state, dtype=float)
        if x0.shape != (13,) or not np.all(np.isfinite(x0)) or not math.isfinite(t_now_s):
            x_safe = np.nan_to_num(x0.reshape(-1)[:13] if x0.size >= 13 else np.zeros(13))
            return self._failed(
                x_safe,
                0.0 if not math.isfinite(t_now_s) else t_now_s,
                "failed",
                "start state or time not finite",
                t_start,
            )
        car: CarrierMotion = ShiftedCarrier(sc.carrier if carrier is None else carrier, t_now_s)
        warm_failed = False
        if warm_start is not None and warm_start.usable:
            ref, phase = self._shifted_reference(warm_start, x0, t_now_s)
            if ref is not None:
                problem = self._problem(phase == "descent", tf_anchor_weight > 0)
                res = problem.iterate(
                    ref,
                    x0,
                    car,
                    WARM_MAX_ITERATIONS if max_iterations is None else max_iterations,
                    tf_anchor=(ref.t_f_s, tf_anchor_weight) if tf_anchor_weight > 0 else None,
                    start_rate_max_radps=self.start_rate_max_radps,
                    deadline_s=deadline,
                )
                out = self._result(res, ref, t_now_s, None, "warm", None, phase, t_start)
                if out.plan.usable or not cold_fallback or phase == "descent":
                    return out  # (no cold fallback inside the cone: it would climb back to the ball)
                warm_failed = True
                # The shifted plan can be a reference the SCP cannot leave: from a state far off it
                # (a gust, a late plan) it stalls at a fixed point whose virtual control on the
                # first interval never vanishes, or diverges. A cold plan from the same state
                # (LC guess, searched time of flight) converged on all 21 such replans dumped
                # by the service (measured); it costs one more solve, ~150 ms.
        t_l, t_f, ft = self._times(x0, car, at_scenario_start=(t_now_s == 0.0))
        if not math.isfinite(t_f):
            return self._failed(x0, t_now_s, "infeasible", "no feasible time of flight (LC)", t_start)
        # The searched time comes from the point-mass model, which knows neither the attitude
        # dynamics nor the body-rate bound: when the 6-DoF problem fails there, longer times are
        # tried (paper-2 from a live state needed ~2x the 3-DoF minimum; measured).
        # A cold fallback after a failed warm start tries the searched time only: a replan is due
        # within ~0.5 s, and the longer times cost up to 1.4 s more (measured in SITL).
        stretches = (1.0, 1.5, 2.25) if ft is not None and not warm_failed else (1.0,)
        for k, stretch in enumerate(stretches):
            lc_plan: PointMassPlan | None = None
            tl_k, tf_k = t_l * stretch, t_f * stretch
            if init == "lc":
                lc_plan = self.lc.solve(x0[0:3], x0[3:6], tl_k, tf_k, sc.scp.objective, carrier=car)
                if lc_plan.status != "optimal":
                    status = "infeasible" if lc_plan.status == "infeasible" else "failed"
                    return self._failed(x0, t_now_s, status, f"LC problem {lc_plan.status}", t_start, lc_plan)
                ref = init_from_lc(lc_plan, sc)
            elif init == "straight":
                ref = init_straight(sc, x0, tl_k, tf_k, car)
            else:
                ref = init_zero(sc, tl_k, tf_k)
            res = self.scp.iterate(
                ref,
                x0,
                car,
                max_iterations,
                start_rate_max_radps=self.start_rate_max_radps,
                deadline_s=deadline,
            )
            how = f"{init} after a failed warm start" if warm_failed else init
            out = self._result(res, ref, t_now_s, lc_plan, how, ft, "approach", t_start)
            if out.plan.usable or k == len(stretches) - 1:
                return out
        raise AssertionError("unreachable")

    def _result(
        self,
        res: ScpResult,
        ref: Reference,
        t_now_s: float,
        lc_plan: PointMassPlan | None,
        init: str,
        ft: FlightTime | None,
        phase: str,
        t_start: float,
    ) -> PlanResult:
        sc = self.scenario
        t = node_times(sc.n_nodes, sc.l_node, res.t_l_s, res.t_f_s)
        finite = bool(np.all(np.isfinite(res.x)) and np.all(np.isfinite(t)))
        if not finite or np.any(np.diff(t) <= 0):
            t = node_times(sc.n_nodes, sc.l_node, ref.t_l_s, ref.t_f_s)
        plan = Plan(
            t_s=t,
            state=res.x,
            rotor_thrust_n=res.u,
            t_l_s=res.t_l_s,
            t_f_s=res.t_f_s,
            status=res.status,
            params=sc.params,
            t0_s=t_now_s,
            message=res.message,
            phase=phase,
        )
        return PlanResult(plan, lc_plan, res, init, ft, (time.perf_counter() - t_start) * 1e3, phase)

    def _shifted_reference(self, prev: Plan, x0: FloatArray, t_now_s: float) -> tuple[Reference | None, str]:
        """The previous plan seen from ``t_now_s``: same end time, node grid re-spread."""
        sc = self.scenario
        dt = t_now_s - prev.t0_s
        remaining = prev.t_f_s - dt
        if remaining < _MIN_REMAINING_S:
            return None, "approach"
        n, l = sc.n_nodes, sc.l_node
        if prev.phase == "approach" and prev.t_l_s - dt >= _MIN_PHASE1_S:
            phase = "approach"
            t_l = prev.t_l_s - dt
        else:
            phase = "descent"
            t_l = remaining * (l - 1) / (n - 1)
        tn = node_times(n, l, t_l, remaining)
        x, u = prev.sample_many(dt + np.asarray(tn, dtype=float))
        x[0] = x0
        return Reference(x, u, t_l, remaining), phase

    def _failed(
        self,
        x0: FloatArray,
        t_now_s: float,
        status: str,
        message: str,
        t_start: float,
        lc_plan: PointMassPlan | None = None,
    ) -> PlanResult:
        sc = self.scenario
        n = sc.n_nodes
        t = np.linspace(0.0, 1.0, n)
        x = np.tile(x0, (n, 1))
        u = np.full((n, 4), sc.params.hover_rotor_thrust_n)
        st = "infeasible" if status == "infeasible" else "failed"
        plan = Plan(t, x, u, 0.5, 1.0, st, sc.params, t0_s=t_now_s, message=message)  # type: ignore[arg-type]
        res = ScpResult(st, x, u, 0.5, 1.0, 0, message=message)  # type: ignore[arg-type]
        return PlanResult(plan, lc_plan, res, "none", None, (time.perf_counter() - t_start) * 1e3, "approach")
