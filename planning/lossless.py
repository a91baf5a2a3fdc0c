"""Problem 1 (eq. 51): the 3-DoF landing plan by lossless convexification, as one SOCP.

Point-mass dynamics with first-order-hold thrust, slack ``sigma`` with ``||u|| <= sigma``, thrust
magnitude and tilt bounds, entry ball at node ``l`` and landing cone on nodes ``l..N``.

The CVXPY problem is built once per scenario shape (DPP: start state, carrier terms and time steps
are Parameters) and re-solved with Clarabel. Two generalisations of (51), both reducing to it:
- per-phase time steps ``dt1 = t_l/(l-1)`` and ``dt2 = (t_f - t_l)/(N-l)``, so the two guesses of a
  scenario (``t_l``, ``t_f``) are both honoured (uniform grid when ``t_l = t_f (l-1)/(N-1)``);
- the cone apex and entry ball follow the carrier's predicted position at each node time (for a
  static carrier this is exactly (51h); for a moving one it is eq. (56)-(57) applied to Problem 1).

Also: :func:`find_flight_time`, choosing ``t_f`` and ``t_l`` when the scenario gives no guess.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

import cvxpy as cp
import numpy as np

from planning.carrier import CarrierMotion
from planning.model import FloatArray
from planning.scenario import Scenario
from planning.solver import solve_clarabel

LcStatus = Literal["optimal", "infeasible", "failed"]


@dataclass(frozen=True)
class PointMassPlan:
    """Solution of Problem 1. ``t_s`` (N,), ``position_m``/``velocity_mps``/``thrust_n`` (N, 3)."""

    status: LcStatus
    t_s: FloatArray
    position_m: FloatArray
    velocity_mps: FloatArray
    thrust_n: FloatArray
    sigma_n: FloatArray
    t_l_s: float
    t_f_s: float
    solve_ms: float
    cost: float

    @property
    def lossless_gap_n(self) -> float:
        """``max_k (sigma_k - ||u_k||)`` in N: ~0 when the relaxation is lossless."""
        if self.status != "optimal":
            return math.nan
        return float(np.max(self.sigma_n - np.linalg.norm(self.thrust_n, axis=1)))


class LosslessProblem:
    """Problem 1 for one scenario shape, compiled once, re-solved with new parameters."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        n, l = scenario.n_nodes, scenario.l_node
        self.n, self.l = n, l
        m = scenario.params.mass_kg
        g = scenario.params.gravity_mps2
        self._g = g
        self._m = m
        gam = math.radians(scenario.cone_angle_deg)
        hs = scenario.safe_height_m

        self.p = cp.Variable((n, 3), name="p")
        self.v = cp.Variable((n, 3), name="v")
        self.u = cp.Variable((n, 3), name="u")
        self.sigma = cp.Variable(n, name="sigma")

        self.s0 = cp.Parameter(6, name="s0")
        self.pf = cp.Parameter(3, name="pf")
        self.vf = cp.Parameter(3, name="vf")
        self.apex = cp.Parameter((n - l + 1, 3), name="apex")  # pad position at nodes l..N
        self.dt = cp.Parameter((n - 1, 3), nonneg=True, name="dt")  # per interval, repeated x3
        self.dt2 = cp.Parameter((n - 1, 3), nonneg=True, name="dt2")  # dt^2
        self.gp = cp.Parameter((n - 1, 3), name="gp")  # gravity term of the position update
        self.gv = cp.Parameter((n - 1, 3), name="gv")  # gravity term of the velocity update
        self.w = cp.Parameter(n, nonneg=True, name="w")  # objective weights on sigma

        p, v, u = self.p, self.v, self.u
        cons = [
            p[0] == self.s0[0:3],
            v[0] == self.s0[3:6],
            p[n - 1] == self.pf,
            v[n - 1] == self.vf,
            # (51b) FOH point-mass dynamics
            p[1:]
            == p[:-1]
            + cp.multiply(self.dt, v[:-1])
            + cp.multiply(self.dt2, 2 * u[:-1] + u[1:]) / (6 * m)
            + self.gp,
            v[1:] == v[:-1] + cp.multiply(self.dt, u[:-1] + u[1:]) / (2 * m) + self.gv,
            # (51d)-(51f)
            self.sigma >= scenario.lc_thrust_min_n,
            self.sigma <= scenario.lc_thrust_max_n,
            cp.norm(u, axis=1) <= self.sigma,
            cp.norm(u[:, 0:2], axis=1) <= math.tan(math.radians(scenario.lc_tilt_max_deg)) * u[:, 2],
            # operational speed limit (not in the paper; inactive in its cases), from node 2 on
            cp.norm(v[1:], axis=1) <= scenario.max_speed_mps,
            # (51g) entry ball at node l, centred h_s above the pad at t_l
            cp.norm(p[l - 1] - (self.apex[0] + np.array([0.0, 0.0, hs]))) <= hs * math.cos(gam),
        ]
        # (51h) landing cone on nodes l..N (the last node is the apex itself: skip it)
        d = p[l - 1 : n - 1] - self.apex[: n - l]
        cons.append(cp.norm(d[:, 0:2], axis=1) <= (1.0 / math.tan(gam)) * d[:, 2])
        self.problem = cp.Problem(cp.Minimize(self.w @ self.sigma), cons)
        assert self.problem.is_dcp(dpp=True)  # type: ignore[call-arg]

    def node_times(self, t_l_s: float, t_f_s: float) -> FloatArray:
        """(N,) node times: phase 1 uniform on [0, t_l], phase 2 uniform on [t_l, t_f]."""
        n, l = self.n, self.l
        t1 = np.linspace(0.0, t_l_s, l)
        t2 = np.linspace(t_l_s, t_f_s, n - l + 1)
        return np.concatenate([t1, t2[1:]])

    def solve(
        self,
        start_pos_m: FloatArray,
        start_vel_mps: FloatArray,
        t_l_s: float,
        t_f_s: float,
        objective: str = "paper_sum",
        carrier: CarrierMotion | None = None,
    ) -> PointMassPlan:
        """Solve Problem 1 from ``(start_pos_m, start_vel_mps)`` at t = 0 with node ``l`` at ``t_l_s``.

        ``carrier`` (default: the scenario's) predicts the carrier on this plan's clock (t = 0 now).
        """
        sc = self.scenario
        car = sc.carrier if carrier is None else carrier
        pad = sc.pad_offset_m
        n, l = self.n, self.l
        t = self.node_times(t_l_s, t_f_s)
        dt = np.diff(t)
        g = self._g
        self.s0.value = np.concatenate([start_pos_m, start_vel_mps])
        self.pf.value = car.position_m(t_f_s) + pad
        self.vf.value = car.velocity_mps(t_f_s)
        self.apex.value = np.array([car.position_m(tk) + pad for tk in t[l - 1 :]])
        self.dt.value = np.repeat(dt[:, None], 3, axis=1)
        self.dt2.value = np.repeat(dt[:, None] ** 2, 3, axis=1)
        gp = np.zeros((n - 1, 3))
        gp[:, 2] = -0.5 * g * dt**2
        gv = np.zeros((n - 1, 3))
        gv[:, 2] = -g * dt
        self.gp.value = gp
        self.gv.value = gv
        if objective == "time_integral":
            w = np.zeros(n)
            w[:-1] += 0.5 * dt
            w[1:] += 0.5 * dt
        else:  # (51a): the plain sum over nodes
            w = np.ones(n)
        self.w.value = w
        t0 = time.perf_counter()
        status = solve_clarabel(self.problem)
        ms = (time.perf_counter() - t0) * 1e3
        nan3 = np.full((n, 3), np.nan)
        if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and self.p.value is not None:
            assert self.v.value is not None and self.u.value is not None
            assert self.sigma.value is not None
            return PointMassPlan(
                "optimal",
                t,
                np.array(self.p.value),
                np.array(self.v.value),
                np.array(self.u.value),
                np.array(self.sigma.value),
                t_l_s,
                t_f_s,
                ms,
                float(self.problem.value),
            )
        kind: LcStatus = "infeasible" if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE) else "failed"
        return PointMassPlan(kind, t, nan3, nan3, nan3, np.full(n, np.nan), t_l_s, t_f_s, ms, math.inf)


@dataclass(frozen=True)
class FlightTime:
    """Chosen phase times and how they were found."""

    t_l_s: float
    t_f_s: float
    t_f_min_s: float
    solves: int
    search_ms: float


def find_flight_time(
    lc: LosslessProblem,
    start_pos_m: FloatArray,
    start_vel_mps: FloatArray,
    *,
    margin: float = 2.0,
    t_hi_s: float = 60.0,
    tol_s: float = 0.02,
    carrier: CarrierMotion | None = None,
) -> FlightTime | None:
    """Choose ``t_f`` (and ``t_l``) when the scenario gives no guess (beyond the paper).

    Bisection on LC feasibility finds the shortest feasible ``t_f_min`` with ``t_l`` on the uniform
    grid (``t_l = t_f (l-1)/(N-1)``); the plan then uses ``t_f = margin * t_f_min``. Why not the
    energy optimum: for a quadrotor, hovering costs ``m g`` per second, so ``∫||u||dt`` is smallest
    close to the minimum time (bang-bang, no reserve for disturbances); a margin keeps thrust
    reserve, and Lemma 1 keeps LC lossless for any ``t_f`` between the two. Returns None when no
    ``t_f`` up to ``t_hi_s`` is feasible (an unreachable carrier).
    """
    t0 = time.perf_counter()
    frac = (lc.l - 1) / (lc.n - 1)
    solves = 0

    def feasible(tf: float) -> bool:
        nonlocal solves
        solves += 1
        return lc.solve(start_pos_m, start_vel_mps, frac * tf, tf, carrier=carrier).status == "optimal"

    # grow an upper bound, then bisect
    lo, hi = 0.0, 1.0
    while not feasible(hi):
        lo, hi = hi, hi * 2.0
        if hi > t_hi_s:
            return None
    while hi - lo > tol_s:
        mid = 0.5 * (lo + hi)
        if feasible(mid):
            hi = mid
        else:
            lo = mid
    tf = max(hi * margin, hi + 0.2)
    # the chosen t_f must itself be feasible (feasible set in t_f need not be an interval)
    while not feasible(tf) and tf > hi:
        tf = max(hi, 0.5 * (tf + hi))
    return FlightTime(frac * tf, tf, hi, solves, (time.perf_counter() - t0) * 1e3)
