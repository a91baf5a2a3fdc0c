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
import scipy.sparse as sp

from planning.carrier import CarrierMotion
from planning.model import FloatArray
from planning.scenario import Scenario
from planning.solver import solve_clarabel, solve_clarabel_plain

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
        if scenario.min_height_m is not None and l > 2:  # the approach's floor, nodes 3..l
            cons.append(p[2:l, 2] >= scenario.min_height_m)
        # (51h) landing cone on nodes l..N (the last node is the apex itself: skip it)
        d = p[l - 1 : n - 1] - self.apex[: n - l]
        cons.append(cp.norm(d[:, 0:2], axis=1) <= (1.0 / math.tan(gam)) * d[:, 2])
        self.problem = cp.Problem(cp.Minimize(self.w @ self.sigma), cons)
        assert self.problem.is_dcp(dpp=True)  # type: ignore[call-arg]
        # True: Clarabel's default settings, no retry (the benchmark's plain baseline)
        self.plain_clarabel = False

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
        s0 = np.concatenate([start_pos_m, start_vel_mps])
        pf = car.position_m(t_f_s) + pad
        vf = car.velocity_mps(t_f_s)
        apex = np.array([car.position_m(tk) + pad for tk in t[l - 1 :]])
        gp = np.zeros((n - 1, 3))
        gp[:, 2] = -0.5 * g * dt**2
        gv = np.zeros((n - 1, 3))
        gv[:, 2] = -g * dt
        if objective == "time_integral":
            w = np.zeros(n)
            w[:-1] += 0.5 * dt
            w[1:] += 0.5 * dt
        else:  # (51a): the plain sum over nodes
            w = np.ones(n)
        t0 = time.perf_counter()
        st, sol = self._solve_data(s0, pf, vf, apex, dt, gp, gv, w)
        ms = (time.perf_counter() - t0) * 1e3
        if sol is not None:
            pos, vel, thr, sig = sol
            return PointMassPlan("optimal", t, pos, vel, thr, sig, t_l_s, t_f_s, ms, float(w @ sig))
        nan3 = np.full((n, 3), np.nan)
        return PointMassPlan(st, t, nan3, nan3, nan3, np.full(n, np.nan), t_l_s, t_f_s, ms, math.inf)

    def _solve_data(
        self,
        s0: FloatArray,
        pf: FloatArray,
        vf: FloatArray,
        apex: FloatArray,
        dt: FloatArray,
        gp: FloatArray,
        gv: FloatArray,
        w: FloatArray,
    ) -> tuple[LcStatus, tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None]:
        """Solve for the start ``s0`` (6,), terminal ``pf``/``vf`` (3,), pad ``apex`` (N-l+1, 3),
        steps ``dt`` (N-1,) s, gravity terms ``gp``/``gv`` (N-1, 3), weights ``w`` (N,); returns
        ``("optimal", (p, v, u, sigma))`` or the status and None."""
        self.s0.value = s0
        self.pf.value = pf
        self.vf.value = vf
        self.apex.value = apex
        self.dt.value = np.repeat(dt[:, None], 3, axis=1)
        self.dt2.value = np.repeat(dt[:, None] ** 2, 3, axis=1)
        self.gp.value = gp
        self.gv.value = gv
        self.w.value = w
        status = solve_clarabel_plain(self.problem) if self.plain_clarabel else solve_clarabel(self.problem)
        if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and self.p.value is not None:
            assert self.v.value is not None and self.u.value is not None
            assert self.sigma.value is not None
            sol = (
                np.array(self.p.value),
                np.array(self.v.value),
                np.array(self.u.value),
                np.array(self.sigma.value),
            )
            return "optimal", sol
        return ("infeasible" if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE) else "failed"), None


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


class DirectLosslessProblem(LosslessProblem):
    """Problem 1 handed to Clarabel directly: the same SOCP as :class:`LosslessProblem` (the CVXPY
    reference), structure built once with ``scipy.sparse``; a solve writes the time steps into fixed
    slots of ``A``, the start, terminal and carrier terms into ``b``, and updates Clarabel in place.
    Variables ``z = [p (N, 3), v (N, 3), u (N, 3), sigma (N)]`` row-major."""

    def __init__(self, scenario: Scenario) -> None:
        import clarabel

        from planning.conic import TripletRows, direct_settings

        self.scenario = scenario
        n, l = scenario.n_nodes, scenario.l_node
        self.n, self.l = n, l
        self._m = scenario.params.mass_kg
        self._g = scenario.params.gravity_mps2
        gam = math.radians(scenario.cone_angle_deg)
        hs = scenario.safe_height_m
        self._hs = hs
        self._cot = cot = 1.0 / math.tan(gam)
        k = n - 1

        def p(i: int, j: int) -> int:
            return i * 3 + j

        def v(i: int, j: int) -> int:
            return 3 * n + i * 3 + j

        def u(i: int, j: int) -> int:
            return 6 * n + i * 3 + j

        def sg(i: int) -> int:
            return 9 * n + i

        self._nvar = 10 * n
        self._ioff = (0, 3 * n, 6 * n, 9 * n)
        rows = TripletRows()
        b = {}
        cones: list[object] = []
        # zero cone: start, terminal, dynamics (51b)
        for col in (p, v):
            r = rows.new(3)
            for j in range(3):
                rows.add(r + j, col(0, j), 1.0)
        self._r_start = 0
        self._r_end = rows.m
        for col in (p, v):
            r = rows.new(3)
            for j in range(3):
                rows.add(r + j, col(n - 1, j), 1.0)
        # p[i+1] - p[i] - dt v[i] - dt^2/(6m) (2 u[i] + u[i+1]) = gp
        # v[i+1] - v[i] - dt/(2m) (u[i] + u[i+1]) = gv
        self._r_dyn = rows.new(6 * k)
        sp_v = np.zeros((k, 3), dtype=np.int64)
        sp_u0 = np.zeros((k, 3), dtype=np.int64)
        sp_u1 = np.zeros((k, 3), dtype=np.int64)
        sv_u0 = np.zeros((k, 3), dtype=np.int64)
        sv_u1 = np.zeros((k, 3), dtype=np.int64)
        for i in range(k):
            for j in range(3):
                r = self._r_dyn + i * 3 + j
                rows.add(r, p(i + 1, j), 1.0)
                rows.add(r, p(i, j), -1.0)
                sp_v[i, j] = rows.add(r, v(i, j))
                sp_u0[i, j] = rows.add(r, u(i, j))
                sp_u1[i, j] = rows.add(r, u(i + 1, j))
                r = self._r_dyn + 3 * k + i * 3 + j
                rows.add(r, v(i + 1, j), 1.0)
                rows.add(r, v(i, j), -1.0)
                sv_u0[i, j] = rows.add(r, u(i, j))
                sv_u1[i, j] = rows.add(r, u(i + 1, j))
        self._slots = (sp_v, sp_u0, sp_u1, sv_u0, sv_u1)
        cones.append(clarabel.ZeroConeT(rows.m))
        # (51d) thrust magnitude bounds on sigma
        r0 = rows.m
        r = rows.new(2 * n)
        for i in range(n):
            rows.add(r + i, sg(i), -1.0)
            b[r + i] = -scenario.lc_thrust_min_n
            rows.add(r + n + i, sg(i), 1.0)
            b[r + n + i] = scenario.lc_thrust_max_n
        if scenario.min_height_m is not None and l > 2:  # the approach's floor, nodes 3..l
            r = rows.new(l - 2)
            for q, i in enumerate(range(2, l)):
                rows.add(r + q, p(i, 2), -1.0)
                b[r + q] = -scenario.min_height_m
        cones.append(clarabel.NonnegativeConeT(rows.m - r0))

        def soc(dim: int) -> int:
            cones.append(clarabel.SecondOrderConeT(dim))
            return rows.new(dim)

        tan_tilt = math.tan(math.radians(scenario.lc_tilt_max_deg))
        for i in range(n):  # (51e) ||u|| <= sigma ; (51f) tilt
            r = soc(4)
            rows.add(r, sg(i), -1.0)
            for j in range(3):
                rows.add(r + 1 + j, u(i, j), -1.0)
            r = soc(3)
            rows.add(r, u(i, 2), -tan_tilt)
            rows.add(r + 1, u(i, 0), -1.0)
            rows.add(r + 2, u(i, 1), -1.0)
        for i in range(1, n):  # speed limit from node 2 on
            r = soc(4)
            b[r] = scenario.max_speed_mps
            for j in range(3):
                rows.add(r + 1 + j, v(i, j), -1.0)
        self._r_ball = soc(4)  # (51g) entry ball
        b[self._r_ball] = hs * math.cos(gam)
        for j in range(3):
            rows.add(self._r_ball + 1 + j, p(l - 1, j), -1.0)
        self._r_cone = rows.m  # (51h) cone on nodes l..N-1
        for i in range(l - 1, n - 1):
            r = soc(3)
            rows.add(r, p(i, 2), -cot)
            rows.add(r + 1, p(i, 0), -1.0)
            rows.add(r + 2, p(i, 1), -1.0)
        self._a, self._perm = rows.csc(self._nvar)
        self._a_vals = np.array(rows.v, dtype=float)
        self._b = np.zeros(rows.m)
        for row, val in b.items():
            self._b[row] = val
        self._cones = cones
        self._pmat = sp.csc_matrix((self._nvar, self._nvar))
        self.settings = direct_settings()
        self._solver: clarabel.DefaultSolver | None = None

    def _solve_data(
        self,
        s0: FloatArray,
        pf: FloatArray,
        vf: FloatArray,
        apex: FloatArray,
        dt: FloatArray,
        gp: FloatArray,
        gv: FloatArray,
        w: FloatArray,
    ) -> tuple[LcStatus, tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None]:
        import clarabel

        n, l, m = self.n, self.l, self._m
        k = n - 1
        vals = self._a_vals.copy()
        d3 = np.repeat(dt[:, None], 3, axis=1)
        sp_v, sp_u0, sp_u1, sv_u0, sv_u1 = self._slots
        vals[sp_v] = -d3
        vals[sp_u0] = -2.0 * d3**2 / (6.0 * m)
        vals[sp_u1] = -(d3**2) / (6.0 * m)
        vals[sv_u0] = -d3 / (2.0 * m)
        vals[sv_u1] = -d3 / (2.0 * m)
        b = self._b.copy()
        b[0:6] = s0
        b[self._r_end : self._r_end + 6] = np.concatenate([pf, vf])
        b[self._r_dyn : self._r_dyn + 3 * k] = gp.ravel()
        b[self._r_dyn + 3 * k : self._r_dyn + 6 * k] = gv.ravel()
        b[self._r_ball + 1 : self._r_ball + 4] = -(apex[0] + np.array([0.0, 0.0, self._hs]))
        nc = n - l
        blk = b[self._r_cone : self._r_cone + 3 * nc].reshape(nc, 3)
        blk[:, 0] = -self._cot * apex[:nc, 2]
        blk[:, 1] = -apex[:nc, 0]
        blk[:, 2] = -apex[:nc, 1]
        q = np.zeros(self._nvar)
        q[9 * n :] = w
        a_data = vals[self._perm]
        if self._solver is None:
            self._a.data[:] = a_data
            self._solver = clarabel.DefaultSolver(self._pmat, q, self._a, b, self._cones, self.settings)
        else:
            self._solver.update(q=q, b=b, A=a_data)
        sol = self._solver.solve()
        status = str(sol.status)
        if status in ("Solved", "AlmostSolved"):
            z = np.asarray(sol.x)
            o = self._ioff
            return "optimal", (
                z[o[0] : o[1]].reshape(n, 3).copy(),
                z[o[1] : o[2]].reshape(n, 3).copy(),
                z[o[2] : o[3]].reshape(n, 3).copy(),
                z[o[3] :].copy(),
            )
        return ("infeasible" if "Infeasible" in status else "failed"), None
