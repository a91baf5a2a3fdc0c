"""Problem 2 (eq. 53): the 6-DoF landing plan by sequential convex programming.

Two phases with free durations ``T1 = t_l`` and ``T2 = t_f - t_l``; FOH discretization of the full
quadrotor dynamics (:mod:`planning.discretize`); virtual control (41)-(43); trust region (38)-(40)
on states and both times; linearized ellipsoidal no-fly zones (46) on phase-1 nodes; entry ball
(53h/56); landing cone (53i/57) that follows the carrier; terminal state on the carrier, linearized
in ``t_f`` for a moving carrier; rotor-thrust (53e) and body-rate (53f) bounds. Stops per (54)-(55).

The convex subproblem is a CVXPY problem built once per scenario shape (every reference-dependent
term is a Parameter: DPP), so each iteration only refreshes parameter values and calls Clarabel.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Literal

import cvxpy as cp
import numpy as np

from planning.carrier import CarrierMotion
from planning.discretize import discretize
from planning.lossless import PointMassPlan
from planning.model import NU, NX, FloatArray, quat_from_z_axis
from planning.scenario import Scenario
from planning.solver import solve_clarabel, solve_clarabel_plain
from planning.trajectory import PlanStatus

InitKind = Literal["lc", "straight", "zero"]

_T_MIN_S = 0.1  # lower bound on each phase duration (s)
_T_MAX_S = 120.0


@dataclass(frozen=True)
class Reference:
    """An SCP reference / initial guess: ``x`` (N, 13), ``u`` (N, 4), phase times."""

    x: FloatArray
    u: FloatArray
    t_l_s: float
    t_f_s: float


@dataclass
class ScpResult:
    """Outcome of the SCP iterations (the last iterate, and why it stopped)."""

    status: PlanStatus
    x: FloatArray
    u: FloatArray
    t_l_s: float
    t_f_s: float
    iterations: int
    iteration_ms: list[float] = field(default_factory=list)
    discretize_ms: list[float] = field(default_factory=list)
    solver_ms: list[float] = field(default_factory=list)
    interior_point_iterations: list[int] = field(default_factory=list)  # per solved subproblem
    virtual_control_l1: float = math.nan
    trust_region: float = math.nan
    message: str = ""
    deadline_hit: bool = False  # the loop stopped at its deadline (``ScpIterations.iterate``)

    @property
    def solve_ms(self) -> float:
        return float(sum(self.iteration_ms))


def node_times(n: int, l: int, t_l_s: float, t_f_s: float) -> FloatArray:
    """(N,) node times: phase 1 uniform on [0, t_l] (nodes 1..l), phase 2 on [t_l, t_f]."""
    return np.concatenate([np.linspace(0.0, t_l_s, l), np.linspace(t_l_s, t_f_s, n - l + 1)[1:]])


@dataclass(frozen=True)
class SubproblemData:
    """Every reference-dependent number of one convex subproblem (both solver paths read it).

    Shapes (K = N-1 intervals, nc cone nodes, nv landing-speed nodes, z = NFZ index): ``a``
    (K, 13, 13), ``b_minus``/``b_plus`` (K, 13, 4), ``s``/``c`` (K, 13): the FOH discretization;
    ``x0`` (13,), ``x_ref`` (N, 13); ``pf0 + vf t_f`` / ``vf0 + af t_f`` the terminal position (m) /
    velocity (m/s); ``pe0 + ve T1`` the entry-ball centre; ``cone_p0 + cone_va T1 + cone_vb T2``
    (nc, 3) the cone apexes; ``v_car`` (nv, 3) the carrier velocity; ``nfz_a[z]`` (l-1, 3),
    ``nfz_c[z]``/``nfz_b[z]`` (l-1,): ``a^T p_i - c T1 >= b``; ``w_sigma`` (N,), ``w_t`` (2,): the
    objective's weights on sigma and on (T1, T2).
    """

    a: FloatArray
    b_minus: FloatArray
    b_plus: FloatArray
    s: FloatArray
    c: FloatArray
    x0: FloatArray
    x_ref: FloatArray
    t1_ref_s: float
    tf_ref_s: float
    pf0: FloatArray
    vf: FloatArray
    vf0: FloatArray
    af: FloatArray
    pe0: FloatArray
    ve: FloatArray
    cone_p0: FloatArray
    cone_va: FloatArray
    cone_vb: FloatArray
    v_car: FloatArray
    nfz_a: list[FloatArray]
    nfz_c: list[FloatArray]
    nfz_b: list[FloatArray]
    w_sigma: FloatArray
    w_t: FloatArray
    discretize_ms: float


def cone_first_node(scenario: Scenario, descent: bool) -> int:
    """0-based first node of the landing cone (node N is the apex itself)."""
    return 1 if descent else scenario.l_node - 1


def landing_speed_first_node(scenario: Scenario, descent: bool) -> int:
    """0-based first node of the bound on the speed relative to the carrier."""
    return max(cone_first_node(scenario, descent), 2)


def subproblem_data(
    scenario: Scenario, descent: bool, ref: Reference, x0: FloatArray, carrier: CarrierMotion
) -> SubproblemData:
    """Linearize Problem 2 about ``ref``: the discretization, carrier terms, NFZ half-spaces, weights.

    Raises ``FloatingPointError`` when the linearization is not finite (a diverging reference).
    """
    sc = scenario
    n, l = sc.n_nodes, sc.l_node
    c0 = cone_first_node(sc, descent)
    v0 = landing_speed_first_node(sc, descent)
    nz = 0 if descent else len(sc.nfz)
    pad = sc.pad_offset_m
    t1, tfr = ref.t_l_s, ref.t_f_s
    t2 = tfr - t1
    phase = np.array([t1] * (l - 1) + [t2] * (n - l))
    share = np.array([1.0 / (l - 1)] * (l - 1) + [1.0 / (n - l)] * (n - l))
    t0 = time.perf_counter()
    disc = discretize(sc.params, ref.x, ref.u, phase, share)
    d_ms = (time.perf_counter() - t0) * 1e3
    for arr in (disc.a, disc.b_minus, disc.b_plus, disc.s, disc.c, ref.x, x0):
        if not np.all(np.isfinite(arr)):
            raise FloatingPointError("non-finite linearization (diverging reference or state)")

    pf, vf, af = (
        carrier.position_m(tfr) + pad,
        carrier.velocity_mps(tfr),
        carrier.acceleration_mps2(tfr),
    )
    hs_e = np.array([0.0, 0.0, sc.safe_height_m])
    pl, vl = carrier.position_m(t1) + pad, carrier.velocity_mps(t1)

    tn = node_times(n, l, t1, tfr)
    nc = n - 1 - c0
    p0 = np.zeros((nc, 3))
    va = np.zeros((nc, 3))
    vb = np.zeros((nc, 3))
    for r, i in enumerate(range(c0, n - 1)):
        # node time as an affine function of (T1, T2): t_i = alpha T1 + beta T2
        alpha, beta = (i / (l - 1), 0.0) if i < l - 1 else (1.0, (i - (l - 1)) / (n - l))
        ti = tn[i]
        pa, v = carrier.position_m(ti) + pad, carrier.velocity_mps(ti)
        p0[r] = pa - v * ti
        va[r] = v * alpha
        vb[r] = v * beta
    v_car = np.array([carrier.velocity_mps(tn[i]) for i in range(v0, n - 1)]).reshape(-1, 3)

    share1 = np.arange(1, l) / (l - 1)  # t_i = share1_i * T1 for nodes 2..l
    nfz_a: list[FloatArray] = []
    nfz_c: list[FloatArray] = []
    nfz_b: list[FloatArray] = []
    for z in sc.nfz[:nz]:
        h = np.asarray(z.h_diag, dtype=float)
        a = np.zeros((l - 1, 3))
        c = np.zeros(l - 1)
        b = np.zeros(l - 1)
        for r, i in enumerate(range(1, l)):
            ti = tn[i]
            rc, rv = z.center_m(ti, carrier), z.center_velocity_mps(ti, carrier)
            dv = h * (ref.x[i, 0:3] - rc)
            nd = float(np.linalg.norm(dv))
            e = dv / nd if nd > 1e-9 else np.array([0.0, 0.0, 1.0])
            a[r] = h * e  # gradient direction: e^T H (p - r(t)) >= 1
            # r(t_i) ≈ rc + rv (share1 T1 - ti)
            c[r] = float(a[r] @ rv) * share1[r]
            b[r] = 1.0 + float(a[r] @ (rc - rv * ti))
        nfz_a.append(a)
        nfz_c.append(c)
        nfz_b.append(b)

    if sc.scp.objective == "time_integral":
        # ∫||u|| dt ≈ Σ w_k(T) σ_k, w affine in (T1, T2); linearized about the reference
        sig = np.linalg.norm(ref.u, axis=1)
        wa = np.zeros(n)  # d w / d T1
        wb = np.zeros(n)  # d w / d T2
        h1, h2 = 1.0 / (l - 1), 1.0 / (n - l)
        for i in range(n - 1):
            if i < l - 1:
                wa[i] += 0.5 * h1
                wa[i + 1] += 0.5 * h1
            else:
                wb[i] += 0.5 * h2
                wb[i + 1] += 0.5 * h2
        w_sigma = wa * t1 + wb * t2
        w_t = np.array([float(sig @ wa), float(sig @ wb)])
    else:
        w_sigma = np.ones(n)
        w_t = np.zeros(2)
    return SubproblemData(
        a=disc.a,
        b_minus=disc.b_minus,
        b_plus=disc.b_plus,
        s=disc.s,
        c=disc.c,
        x0=np.asarray(x0, dtype=float),
        x_ref=ref.x,
        t1_ref_s=t1,
        tf_ref_s=tfr,
        pf0=pf - vf * tfr,
        vf=vf,
        vf0=vf - af * tfr,
        af=af,
        pe0=pl + hs_e - vl * t1,
        ve=vl,
        cone_p0=p0,
        cone_va=va,
        cone_vb=vb,
        v_car=v_car,
        nfz_a=nfz_a,
        nfz_c=nfz_c,
        nfz_b=nfz_b,
        w_sigma=w_sigma,
        w_t=w_t,
        discretize_ms=d_ms,
    )


@dataclass(frozen=True)
class SubproblemSolution:
    """One solved subproblem: ``x`` (N, 13), ``u`` (N, 4), phase times (s), and the virtual control's
    1-norm (virtual control plus NFZ buffers), the left side of (55)."""

    x: FloatArray
    u: FloatArray
    t_l_s: float
    t_f_s: float
    virtual_control_l1: float
    # Clarabel's interior-point iterations for this subproblem (its cost is about that many KKT
    # factorizations: what a leaner or better-scaled subproblem reduces); 0 where not reported
    interior_point_iterations: int = 0


class ScpIterations:
    """Algorithm 1's SCP loop over a convex subproblem; subclasses say how one subproblem is solved."""

    scenario: Scenario
    descent: bool
    n: int
    l: int

    def solve_subproblem(
        self, data: SubproblemData, rate_max: FloatArray, tf_anchor: tuple[float, float]
    ) -> tuple[str, SubproblemSolution | None]:
        """Solve one subproblem. ``rate_max`` (N-1, 3) rad/s bounds nodes 2..N; ``tf_anchor`` is
        ``(t_f anchor (s), weight)``. Returns ``("optimal", solution)`` or ``(status, None)`` with
        status ``"infeasible"`` or a failure description."""
        raise NotImplementedError

    def iterate(
        self,
        init: Reference,
        x0: FloatArray,
        carrier: CarrierMotion | None = None,
        max_iterations: int | None = None,
        tf_anchor: tuple[float, float] | None = None,
        start_rate_max_radps: float | None = None,
        deadline_s: float | None = None,
    ) -> ScpResult:
        """Run Algorithm 1's SCP loop from ``init``; returns the best iterate, never raises.

        ``tf_anchor = (t_f, weight)`` adds ``weight |t_f - t_f,anchor|`` to the cost: replans keep
        the touchdown time they inherited unless moving it pays (the paper's objective alone is not
        time-consistent, so receding-horizon replans would otherwise keep postponing touchdown).

        ``start_rate_max_radps`` bounds the body rates at node 2 (the end of the first interval)
        instead of the plan's ``body_rate_max_radps`` when larger: a measured start state comes from
        a vehicle whose attitude loop is not held to the plan's (gentle) bound, and from such a state
        the plan's bound can be unreachable within one interval. Then the SCP converges to a fixed
        point whose virtual control on the attitude of interval 1 never vanishes (measured on
        replans dumped by the service: 3 of 3 failed that way, all 3 converge with node 2 relaxed).

        ``deadline_s`` (a ``time.perf_counter()`` instant) makes the loop anytime: once an iterate
        meets (55), no iteration is started that the last one's duration says would end after it;
        until one does, the loop goes on to ``max_iterations`` (a failed answer at the deadline is
        worth less than a usable one after it: on genuine PX4 with a circling carrier, stopping
        after one infeasible iterate failed three replans in a row and aborted the approach).
        Unconverged, the result is the newest iterate that meets (55) (dynamically feasible:
        ``max_iterations``, usable) or else the last one (``failed``); ``ScpResult.deadline_hit``
        says whether the deadline stopped it, ``virtual_control_l1`` / ``trust_region`` are the
        feasibility / convergence figures of the returned iterate (against ``eps_vc`` / ``eps_tr``).
        """
        sc = self.scenario
        rate = sc.params.body_rate_max_radps
        rm = np.full((self.n - 1, 3), rate)
        if start_rate_max_radps is not None:
            rm[0] = max(rate, float(start_rate_max_radps))
        anchor = (0.0, 0.0) if tf_anchor is None else (float(tf_anchor[0]), float(tf_anchor[1]))
        car = sc.carrier if carrier is None else carrier
        imax = sc.scp.max_iterations if max_iterations is None else max_iterations
        ref = init
        res = ScpResult("failed", init.x, init.u, init.t_l_s, init.t_f_s, 0)
        best: tuple[SubproblemSolution, float] | None = None  # newest iterate meeting (55)
        last_ms = 0.0
        for it in range(1, imax + 1):
            t0 = time.perf_counter()
            if deadline_s is not None and best is not None and t0 + last_ms * 1e-3 > deadline_s:
                res.deadline_hit = True
                break
            try:
                data = subproblem_data(sc, self.descent, ref, x0, car)
            except (FloatingPointError, ValueError) as exc:
                res.iterations = it
                res.status = "failed"
                res.message = f"{exc} at iteration {it}"
                return self._best_or(res, best)
            ts = time.perf_counter()
            status, sol = self.solve_subproblem(data, rm, anchor)
            res.solver_ms.append((time.perf_counter() - ts) * 1e3)
            res.discretize_ms.append(data.discretize_ms)
            res.iterations = it
            if sol is None:
                res.iteration_ms.append((time.perf_counter() - t0) * 1e3)
                res.status = "infeasible" if status == "infeasible" else "failed"
                res.message = f"subproblem {status} at iteration {it}"
                return self._best_or(res, best)
            res.interior_point_iterations.append(sol.interior_point_iterations)
            x, u, t1, tf = sol.x, sol.u, sol.t_l_s, sol.t_f_s
            vc_l1 = sol.virtual_control_l1
            tr = float(np.sum(np.linalg.norm(x - ref.x, axis=1)) + abs(t1 - ref.t_l_s) + abs(tf - ref.t_f_s))
            res.x, res.u, res.t_l_s, res.t_f_s = x, u, t1, tf
            res.virtual_control_l1, res.trust_region = vc_l1, tr
            last_ms = (time.perf_counter() - t0) * 1e3
            res.iteration_ms.append(last_ms)
            if tr <= sc.scp.eps_tr and vc_l1 <= sc.scp.eps_vc:  # (54), (55)
                res.status = "converged"
                return res
            if vc_l1 <= sc.scp.eps_vc:
                best = (sol, tr)
            ref = Reference(x, u, t1, tf)
        # (55) met: dynamically feasible though not converged (paper: "safe to use")
        why = "deadline" if res.deadline_hit else "no convergence"
        res.status = "failed"
        res.message = f"{why} after {res.iterations} iterations"
        return self._best_or(res, best)

    def _best_or(self, res: ScpResult, best: tuple[SubproblemSolution, float] | None) -> ScpResult:
        """An unconverged ``res`` made usable where an iterate met (55): its own last iterate, else
        the newest earlier one. An infeasible subproblem stays ``infeasible``."""
        eps = self.scenario.scp.eps_vc
        if res.status == "infeasible":
            return res
        if res.virtual_control_l1 <= eps:  # (55) met: dynamically feasible though not converged
            res.status = "max_iterations"
            return res
        if best is None:
            return res
        sol, tr = best
        res.x, res.u, res.t_l_s, res.t_f_s = sol.x, sol.u, sol.t_l_s, sol.t_f_s
        res.virtual_control_l1, res.trust_region = sol.virtual_control_l1, tr
        res.status = "max_iterations"
        res.message += "; returned the newest iterate that met (55)"
        return res


class ScpProblem(ScpIterations):
    """The convex subproblem of Problem 2 for one scenario shape as a CVXPY problem, compiled once.

    The readable reference formulation and the benchmark's baseline;
    :class:`planning.conic.DirectScpProblem` is the same problem handed to Clarabel directly.
    """

    def __init__(self, scenario: Scenario, *, descent: bool = False) -> None:
        """``descent=True`` builds the variant used when replanning inside the landing cone: no
        NFZ and no entry ball (the vehicle is already past node l), cone on nodes 2..N-1."""
        self.scenario = scenario
        self.descent = descent
        sc = scenario
        prm = sc.params
        n, l = sc.n_nodes, sc.l_node
        self.n, self.l = n, l
        k = n - 1
        c0 = cone_first_node(sc, descent)
        self.c0 = c0
        nc = n - 1 - c0
        gam = math.radians(sc.cone_angle_deg)
        hs = sc.safe_height_m
        nz = 0 if descent else len(sc.nfz)
        self.nz = nz

        self.X = cp.Variable((n, NX), name="X")
        self.U = cp.Variable((n, NU), name="U")
        self.T1 = cp.Variable(name="T1")
        self.T2 = cp.Variable(name="T2")
        self.nu = cp.Variable((k, NX), name="nu")

        # the K interval matrices stacked row-wise (one Parameter each: setting values is cheaper)
        self.A = cp.Parameter((k * NX, NX), name="A")
        self.Bm = cp.Parameter((k * NX, NU), name="Bm")
        self.Bp = cp.Parameter((k * NX, NU), name="Bp")
        self.S = cp.Parameter((k, NX), name="S")
        self.C = cp.Parameter((k, NX), name="C")
        self.x0 = cp.Parameter(NX, name="x0")
        # body-rate bound (53f) on nodes 2..N; node 2 may get the vehicle's own limit (``iterate``)
        self.rate_max = cp.Parameter((n - 1, 3), nonneg=True, name="rate_max")
        self.Xref = cp.Parameter((n, NX), name="Xref")
        self.T1ref = cp.Parameter(name="T1ref")
        self.TFref = cp.Parameter(name="TFref")
        # terminal state on the carrier: p_N = pf0 + vf (T1 + T2), v_N = vf0 + af (T1 + T2)
        self.pf0 = cp.Parameter(3, name="pf0")
        self.vf = cp.Parameter(3, name="vf")
        self.vf0 = cp.Parameter(3, name="vf0")
        self.af = cp.Parameter(3, name="af")
        # entry ball centre: pe0 + ve T1
        self.pe0 = cp.Parameter(3, name="pe0")
        self.ve = cp.Parameter(3, name="ve")
        # cone apex at node i: P0_i + Va_i T1 + Vb_i T2
        self.P0 = cp.Parameter((nc, 3), name="P0")
        self.Va = cp.Parameter((nc, 3), name="Va")
        self.Vb = cp.Parameter((nc, 3), name="Vb")
        # linearized NFZ half-spaces on phase-1 nodes 2..l: a^T p_i - cT T1 >= b
        self.nfz_a = [cp.Parameter((l - 1, 3), name=f"nfz_a{j}") for j in range(nz)]
        self.nfz_c = [cp.Parameter(l - 1, name=f"nfz_c{j}") for j in range(nz)]
        self.nfz_b = [cp.Parameter(l - 1, name=f"nfz_b{j}") for j in range(nz)]
        # objective weights (paper: ones; time integral: linearized trapezoid weights)
        self.w_sigma = cp.Parameter(n, nonneg=True, name="w_sigma")
        self.w_t = cp.Parameter(2, name="w_t")
        # touchdown-time anchor for receding-horizon replans: w_anchor |t_f - t_f,anchor|
        self.w_anchor = cp.Parameter(nonneg=True, name="w_anchor")
        self.tf_anchor = cp.Parameter(name="tf_anchor")
        self.anchor_dev = cp.Variable(nonneg=True, name="anchor_dev")  # >= |t_f - t_f,anchor|

        X, U, T1, T2 = self.X, self.U, self.T1, self.T2
        tf = T1 + T2
        cons: list[cp.Constraint] = []
        for i in range(k):
            tp = T1 if i < l - 1 else T2
            rows = slice(i * NX, (i + 1) * NX)
            cons.append(
                X[i + 1]
                == self.A[rows, :] @ X[i]
                + self.Bm[rows, :] @ U[i]
                + self.Bp[rows, :] @ U[i + 1]
                + self.S[i] * tp
                + self.C[i]
                + self.nu[i]
            )
        cons += [
            X[0] == self.x0,
            X[n - 1, 0:3] == self.pf0 + self.vf * tf,
            X[n - 1, 3:6] == self.vf0 + self.af * tf,
            X[n - 1, 10:13] == 0,
            prm.rotor_thrust_min_n <= U,
            prm.rotor_thrust_max_n >= U,
            # state bounds from node 2 on: a measured start state may already violate them
            cp.abs(X[1:, 10:13]) <= self.rate_max,
            cp.norm(X[1:, 3:6], axis=1) <= sc.max_speed_mps,
            T1 >= _T_MIN_S,
            T2 >= _T_MIN_S,
            T1 <= _T_MAX_S,
            T2 <= _T_MAX_S,
        ]
        if not descent:
            cons.append(cp.norm(X[l - 1, 0:3] - (self.pe0 + self.ve * T1)) <= hs * math.cos(gam))
            if sc.min_height_m is not None and l > 2:  # the approach's floor, nodes 3..l
                cons.append(X[2:l, 2] >= sc.min_height_m)
        if sc.max_attitude_tilt_deg is not None:  # tilt = 2 asin ||(q_x, q_y)||, from node 2 on
            half = math.sin(math.radians(sc.max_attitude_tilt_deg) / 2.0)
            cons.append(cp.norm(X[1:, 7:9], axis=1) <= half)
        if sc.terminal_attitude == "level":
            # level with zero heading: the vector part vanishes. The scalar part is left free: the
            # quaternion's norm is not a constraint of the convex subproblem and drifts by 1e-4 to
            # 4e-3 along a plan, so pinning q_w = 1 left that drift as virtual control on q_w at
            # the last intervals, just above (55) (measured on replans dumped by the service).
            cons.append(X[n - 1, 7:10] == 0)
        # speed relative to the carrier on the cone nodes from node 3 (node 2 may still carry the
        # measured start's speed): the carrier velocity at the reference node times (a Parameter).
        # Without it the paper's objective dives at T_min and brakes in the last node; flown, such
        # a plan reached the pad plane at 2-3.5 m/s in SITL when the terminal descent took over.
        self.v0 = landing_speed_first_node(sc, descent)
        self.vland = sc.max_landing_speed_mps
        self.Vcar = cp.Parameter((n - 1 - self.v0, 3), name="Vcar")
        if self.vland is not None and self.v0 < n - 1:
            cons.append(cp.norm(X[self.v0 : n - 1, 3:6] - self.Vcar, axis=1) <= self.vland)
        d = X[c0 : n - 1, 0:3] - self.P0 - cp.multiply(self.Va, T1) - cp.multiply(self.Vb, T2)
        cons.append(cp.norm(d[:, 0:2], axis=1) <= (1.0 / math.tan(gam)) * d[:, 2])
        # Virtual buffers on the linearized NFZ (as virtual control is to the dynamics): a poor
        # reference can make the conservative half-spaces exclude the entry ball (artificial
        # infeasibility); the buffer is penalized like virtual control and must vanish for (55).
        self.nfz_slack = cp.Variable((max(nz, 1), l - 1), nonneg=True, name="nfz_slack")
        for j in range(nz):
            lhs = cp.sum(cp.multiply(self.nfz_a[j], X[1:l, 0:3]), axis=1) - cp.multiply(self.nfz_c[j], T1)
            cons.append(lhs + self.nfz_slack[j] >= self.nfz_b[j])

        self.sigma_expr = cp.norm(U, axis=1)  # (53j): sigma_k = ||u_k|| at the optimum
        self.tr_x = cp.norm(X - self.Xref, axis=1)  # (53l)
        self.tr_t = cp.hstack([cp.abs(T1 - self.T1ref), cp.abs(tf - self.TFref)])  # (53m)
        # (53k) with the 1-norm: the exact penalty of criterion (55), which measures ||nu||_1. With
        # the 2-norm, Clarabel failed numerically on paper-2 at iteration 4 (measured).
        self.vc = cp.norm(self.nu, 1, axis=1)
        tr_cost = cp.sum(self.tr_x) + cp.sum(self.tr_t)  # (38)-(40): linear penalty on 2-norms
        cost = (
            self.w_sigma @ self.sigma_expr
            + self.w_t[0] * T1
            + self.w_t[1] * T2
            + sc.scp.w_tr * tr_cost
            + sc.scp.w_vc * (cp.sum(self.vc) + cp.sum(self.nfz_slack))
            + self.w_anchor * self.anchor_dev
        )
        cons += [self.anchor_dev >= tf - self.tf_anchor, self.anchor_dev >= self.tf_anchor - tf]
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        assert self.problem.is_dcp(dpp=True)  # type: ignore[call-arg]
        # True: Clarabel's default settings, no retry (the benchmark's plain baseline)
        self.plain_clarabel = False

    # ------------------------------------------------------------------------------------------
    def solve_subproblem(
        self, data: SubproblemData, rate_max: FloatArray, tf_anchor: tuple[float, float]
    ) -> tuple[str, SubproblemSolution | None]:
        d = data
        self.rate_max.value = rate_max
        self.tf_anchor.value, self.w_anchor.value = tf_anchor
        self.A.value = d.a.reshape(-1, NX)
        self.Bm.value = d.b_minus.reshape(-1, NU)
        self.Bp.value = d.b_plus.reshape(-1, NU)
        self.S.value = d.s
        self.C.value = d.c
        self.x0.value = d.x0
        self.Xref.value = d.x_ref
        self.T1ref.value = d.t1_ref_s
        self.TFref.value = d.tf_ref_s
        self.pf0.value, self.vf.value, self.vf0.value, self.af.value = d.pf0, d.vf, d.vf0, d.af
        self.pe0.value, self.ve.value = d.pe0, d.ve
        self.P0.value, self.Va.value, self.Vb.value = d.cone_p0, d.cone_va, d.cone_vb
        self.Vcar.value = d.v_car
        for j in range(self.nz):
            self.nfz_a[j].value, self.nfz_c[j].value, self.nfz_b[j].value = d.nfz_a[j], d.nfz_c[j], d.nfz_b[j]
        self.w_sigma.value = d.w_sigma
        self.w_t.value = d.w_t
        status = solve_clarabel_plain(self.problem) if self.plain_clarabel else solve_clarabel(self.problem)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self.X.value is None:
            infeasible = status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE)
            return ("infeasible" if infeasible else status), None
        assert self.U.value is not None and self.nu.value is not None
        assert self.T1.value is not None and self.T2.value is not None
        assert self.nfz_slack.value is not None
        t1 = float(self.T1.value)
        vc_l1 = float(np.sum(np.abs(self.nu.value)) + np.sum(self.nfz_slack.value))
        stats = self.problem.solver_stats
        ipm = int(stats.num_iters) if stats is not None and stats.num_iters is not None else 0
        sol = SubproblemSolution(
            np.array(self.X.value), np.array(self.U.value), t1, t1 + float(self.T2.value), vc_l1, ipm
        )
        return "optimal", sol


# ----------------------------------------------------------------------------------------------
# initial guesses (Table V)


def init_from_lc(lc: PointMassPlan, scenario: Scenario) -> Reference:
    """Eq. (52): LC positions and velocities, body z along the LC thrust (zero yaw), zero rates,
    each rotor ``||u_T||/4``."""
    n = lc.t_s.shape[0]
    x = np.zeros((n, NX))
    x[:, 0:3] = lc.position_m
    x[:, 3:6] = lc.velocity_mps
    for k in range(n):
        x[k, 6:10] = quat_from_z_axis(lc.thrust_n[k], 0.0)
    u = np.repeat(np.linalg.norm(lc.thrust_n, axis=1)[:, None] / 4.0, NU, axis=1)
    p = scenario.params
    u = np.clip(u, p.rotor_thrust_min_n, p.rotor_thrust_max_n)
    return Reference(x, u, lc.t_l_s, lc.t_f_s)


def terminal_state(scenario: Scenario, t_f_s: float, carrier: CarrierMotion) -> FloatArray:
    """(13,) target state on the pad at ``t_f_s``: carrier's position/velocity, level, no rates."""
    xf = np.zeros(NX)
    xf[0:3] = carrier.position_m(t_f_s) + scenario.pad_offset_m
    xf[3:6] = carrier.velocity_mps(t_f_s)
    xf[6] = 1.0
    return xf


def init_straight(
    scenario: Scenario, x0: FloatArray, t_l_s: float, t_f_s: float, carrier: CarrierMotion
) -> Reference:
    """Straight line in state space from x0 to the terminal state; hover thrusts."""
    n = scenario.n_nodes
    xf = terminal_state(scenario, t_f_s, carrier)
    a = np.linspace(0.0, 1.0, n)[:, None]
    x = (1 - a) * x0[None, :] + a * xf[None, :]
    x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)
    u = np.full((n, NU), scenario.params.hover_rotor_thrust_n)
    return Reference(x, u, t_l_s, t_f_s)


def init_zero(scenario: Scenario, t_l_s: float, t_f_s: float) -> Reference:
    """All variables zero (Table V's "zero initialization"); times from the guesses."""
    n = scenario.n_nodes
    return Reference(np.zeros((n, NX)), np.zeros((n, NU)), t_l_s, t_f_s)
