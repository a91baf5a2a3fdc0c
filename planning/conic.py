"""Problem 2's convex subproblem handed to Clarabel directly (no CVXPY at solve time).

The same problem as :class:`planning.scp.ScpProblem` (the readable CVXPY reference), written once
as conic data ``min q'z  s.t.  A z + s = b, s in K`` with ``K`` = zero x nonnegative x second-order
cones. The sparsity structure is built once per scenario shape with ``scipy.sparse``; an iteration
writes the reference-dependent values into fixed slots of ``A``, ``b`` and ``q`` (vectorized) and
updates the Clarabel solver in place. Two formulation choices make it smaller than what CVXPY
generates for the reference, with the same optimum:

- the virtual control is its positive and negative parts ``nu = nu+ - nu-`` (both >= 0,
  penalized by ``w_vc``: the 1-norm with no epigraph variable). Writing the dynamics as two-sided rows
  ``|defect| <= t`` instead (one variable fewer per slot, 2x the dynamics' nonzeros) was measured
  on paper-2's five subproblems (2026-12-25): 1.3x slower in Clarabel, from the KKT's fill;
- bounds are rows on the variables themselves (no epigraph variables for ``|omega| <= rate_max``).

Pure numerics: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import clarabel
import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from planning.discretize import jacobian_pattern
from planning.model import NU, NX, FloatArray
from planning.scenario import Scenario
from planning.scp import (
    _T_MAX_S,
    _T_MIN_S,
    ScpIterations,
    SubproblemData,
    SubproblemSolution,
    cone_first_node,
    landing_speed_first_node,
)

IntArray = npt.NDArray[np.int64]


def direct_settings() -> clarabel.DefaultSettings:
    """Clarabel settings of the direct path: single-threaded, quiet, no presolve (the structure is
    fixed so that data can be updated in place), one iterative-refinement step per KKT solve.

    Why one step: without refinement the KKT solves are not accurate enough on these subproblems
    (v0.1's "fast settings"): 7-16 of 72 sampled subproblems (cold paper-1..4, warm replans of
    paper-2/-4) ended InsufficientProgress / NumericalError, among them paper-4's iteration 3 that
    failed in 10 of 10 runs; rescaling the virtual control (tried 30x-1000x) made it worse. Clarabel's
    default (up to 10 steps) solved all of them; one step solved all 168 sampled subproblems too,
    with the same interior-point iterations, at 0.81x the default's time (measured here)."""
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.max_threads = 1
    s.presolve_enable = False
    s.chordal_decomposition_enable = False
    s.iterative_refinement_max_iter = 1
    return s


@dataclass(frozen=True)
class _Layout:
    """Offsets of the variable vector ``z``: ``X`` (N, 13) and ``U`` (N, 4) row-major, ``T1``,
    ``T2``, the virtual-control bounds ``t`` (K, 13), NFZ buffers (nz, l-1), ``sigma`` (N), the
    state trust-region epigraphs (N), the two time trust-region epigraphs, the anchor deviation."""

    n: int
    l: int
    nz: int
    anchor: bool

    @property
    def k(self) -> int:
        return self.n - 1

    def x(self, i: int, j: int) -> int:
        return i * NX + j

    def u(self, i: int, j: int) -> int:
        return self.n * NX + i * NU + j

    @property
    def t1(self) -> int:
        return self.n * (NX + NU)

    @property
    def t2(self) -> int:
        return self.t1 + 1

    def nu_pos(self, i: int, j: int) -> int:
        return self.t2 + 1 + i * NX + j

    def nu_neg(self, i: int, j: int) -> int:
        return self.t2 + 1 + (self.k + i) * NX + j

    def slack(self, z: int, r: int) -> int:
        return self.t2 + 1 + 2 * self.k * NX + z * (self.l - 1) + r

    def sigma(self, i: int) -> int:
        return self.slack(0, 0) + self.nz * (self.l - 1) + i

    def trx(self, i: int) -> int:
        return self.sigma(0) + self.n + i

    def trt(self, j: int) -> int:
        return self.trx(0) + self.n + j

    @property
    def dev(self) -> int:
        return self.trt(0) + 2

    @property
    def size(self) -> int:
        return self.dev + (1 if self.anchor else 0)


class TripletRows:
    """Triplet builder: rows are appended in cone order; values are static or filled per iteration."""

    def __init__(self) -> None:
        self.r: list[int] = []
        self.c: list[int] = []
        self.v: list[float] = []
        self.m = 0

    def new(self, count: int) -> int:
        first = self.m
        self.m += count
        return first

    def add(self, row: int, col: int, val: float = 0.0) -> int:
        self.r.append(row)
        self.c.append(col)
        self.v.append(val)
        return len(self.v) - 1

    def csc(self, n_cols: int) -> tuple[sp.csc_matrix, IntArray]:
        """The (m, n_cols) CSC matrix of the triplets' pattern, and for each of its stored entries
        the triplet it holds (``A.data[:] = values[perm]`` writes new values in place)."""
        nnz = len(self.v)
        ij = (np.array(self.r), np.array(self.c))
        order = sp.csc_matrix((np.arange(1, nnz + 1, dtype=float), ij), shape=(self.m, n_cols))
        order.sort_indices()
        if order.nnz != nnz:
            raise AssertionError("duplicate entries in the conic structure")
        return order, order.data.astype(np.int64) - 1


class DirectScpProblem(ScpIterations):
    """Problem 2's subproblem for one scenario shape as Clarabel data, structure built once."""

    def __init__(self, scenario: Scenario, *, descent: bool = False, anchor: bool = False) -> None:
        """``descent`` as for :class:`planning.scp.ScpProblem`; ``anchor`` adds the touchdown-time
        anchor's deviation variable (without it a nonzero anchor weight is an error: a cost-free
        variable would be a free ray of the problem, so it is left out when not asked for)."""
        self.scenario = scenario
        self.descent = descent
        sc = scenario
        prm = sc.params
        n, l = sc.n_nodes, sc.l_node
        self.n, self.l = n, l
        k = n - 1
        c0 = cone_first_node(sc, descent)
        self.c0 = c0
        nz = 0 if descent else len(sc.nfz)
        self.nz = nz
        self.anchor = anchor
        lay = _Layout(n, l, nz, anchor)
        self.lay = lay
        gam = math.radians(sc.cone_angle_deg)
        cot = 1.0 / math.tan(gam)
        self._cot = cot
        rows = TripletRows()
        b_static: dict[int, float] = {}
        cones: list[object] = []

        # ---- zero cone -------------------------------------------------------------------------
        nzero_first = rows.m
        self._r_x0 = rows.new(NX)  # X[0] = x0
        for j in range(NX):
            rows.add(self._r_x0 + j, lay.x(0, j), 1.0)
        # X[N-1, 0:3] - vf (T1 + T2) = pf0 ; X[N-1, 3:6] - af (T1 + T2) = vf0
        self._r_term = rows.new(6)
        term_slots = []
        for j in range(6):
            rows.add(self._r_term + j, lay.x(n - 1, j), 1.0)
            term_slots.append(rows.add(self._r_term + j, lay.t1))
            term_slots.append(rows.add(self._r_term + j, lay.t2))
        self._s_term = np.array(term_slots)
        r = rows.new(3)  # no body rates at touchdown
        for j in range(3):
            rows.add(r + j, lay.x(n - 1, 10 + j), 1.0)
        if sc.terminal_attitude == "level":  # vector part of q only (see ScpProblem)
            r = rows.new(3)
            for j in range(3):
                rows.add(r + j, lay.x(n - 1, 7 + j), 1.0)
        # dynamics: X[i+1] - A X[i] - B- U[i] - B+ U[i+1] - S T_p - (nu+ - nu-) = C, on the
        # structural nonzeros of [A | B- | B+ | s] only
        self._mask = jacobian_pattern(prm)
        self._r_dyn = rows.new(k * NX)
        dyn_slots = np.zeros((k, int(self._mask.sum())), dtype=np.int64)
        for i in range(k):
            tp = lay.t1 if i < l - 1 else lay.t2
            cols = (
                [lay.x(i, m) for m in range(NX)]
                + [lay.u(i, m) for m in range(NU)]
                + [lay.u(i + 1, m) for m in range(NU)]
                + [tp]
            )
            slot = 0
            for j in range(NX):
                row = self._r_dyn + i * NX + j
                rows.add(row, lay.x(i + 1, j), 1.0)
                rows.add(row, lay.nu_pos(i, j), -1.0)
                rows.add(row, lay.nu_neg(i, j), 1.0)
                for qm in np.flatnonzero(self._mask[j]).tolist():
                    dyn_slots[i, slot] = rows.add(row, cols[qm])
                    slot += 1
        self._s_dyn = dyn_slots
        cones.append(clarabel.ZeroConeT(rows.m - nzero_first))

        # ---- nonnegative cone (a'z <= b) ---------------------------------------------------------
        nneg_first = rows.m
        # nu+ >= 0, nu- >= 0
        r = rows.new(2 * k * NX)
        for q in range(2 * k * NX):
            rows.add(r + q, lay.nu_pos(0, 0) + q, -1.0)
        # rotor thrust bounds
        r = rows.new(2 * n * NU)
        for i in range(n):
            for j in range(NU):
                rows.add(r + i * NU + j, lay.u(i, j), 1.0)
                b_static[r + i * NU + j] = prm.rotor_thrust_max_n
                rows.add(r + n * NU + i * NU + j, lay.u(i, j), -1.0)
                b_static[r + n * NU + i * NU + j] = -prm.rotor_thrust_min_n
        # body-rate bounds on nodes 2..N (b per iteration)
        self._r_rate = rows.new(2 * (n - 1) * 3)
        for i in range(1, n):
            for j in range(3):
                q = (i - 1) * 3 + j
                rows.add(self._r_rate + q, lay.x(i, 10 + j), 1.0)
                rows.add(self._r_rate + (n - 1) * 3 + q, lay.x(i, 10 + j), -1.0)
        # phase durations
        r = rows.new(4)
        for q, (col, sgn, bound) in enumerate(
            [
                (lay.t1, -1.0, -_T_MIN_S),
                (lay.t1, 1.0, _T_MAX_S),
                (lay.t2, -1.0, -_T_MIN_S),
                (lay.t2, 1.0, _T_MAX_S),
            ]
        ):
            rows.add(r + q, col, sgn)
            b_static[r + q] = bound
        # the approach's floor: -z_i <= -min_height on nodes 3..l
        if not descent and sc.min_height_m is not None and l > 2:
            r = rows.new(l - 2)
            for rr, i in enumerate(range(2, l)):
                rows.add(r + rr, lay.x(i, 2), -1.0)
                b_static[r + rr] = -sc.min_height_m
        # NFZ half-spaces with buffers: -a'p_i + c T1 - slack <= -b ; slack >= 0
        self._r_nfz = rows.new(2 * nz * (l - 1))
        nfz_slots = np.zeros((max(nz, 1), l - 1, 4), dtype=np.int64)
        for z in range(nz):
            for rr, i in enumerate(range(1, l)):
                row = self._r_nfz + z * (l - 1) + rr
                for j in range(3):
                    nfz_slots[z, rr, j] = rows.add(row, lay.x(i, j))
                nfz_slots[z, rr, 3] = rows.add(row, lay.t1)
                rows.add(row, lay.slack(z, rr), -1.0)
                rows.add(self._r_nfz + nz * (l - 1) + z * (l - 1) + rr, lay.slack(z, rr), -1.0)
        self._s_nfz = nfz_slots
        # time trust region: |T1 - T1ref| <= trt0, |T1 + T2 - TFref| <= trt1 (b per iteration)
        self._r_trt = rows.new(4)
        trt_rows = [(1.0, False, 0), (-1.0, False, 0), (1.0, True, 1), (-1.0, True, 1)]
        for q, (sgn, both, e) in enumerate(trt_rows):
            rows.add(self._r_trt + q, lay.t1, sgn)
            if both:
                rows.add(self._r_trt + q, lay.t2, sgn)
            rows.add(self._r_trt + q, lay.trt(e), -1.0)
        if anchor:  # |T1 + T2 - tf_anchor| <= dev
            self._r_anc = rows.new(2)
            for q, sgn in enumerate((1.0, -1.0)):
                rows.add(self._r_anc + q, lay.t1, sgn)
                rows.add(self._r_anc + q, lay.t2, sgn)
                rows.add(self._r_anc + q, lay.dev, -1.0)
        cones.append(clarabel.NonnegativeConeT(rows.m - nneg_first))

        # ---- second-order cones: s = b - A z = [g'z + f; G z + h] ----------------------------------
        def soc(dim: int) -> int:
            cones.append(clarabel.SecondOrderConeT(dim))
            return rows.new(dim)

        for i in range(1, n):  # ||v_i|| <= max speed
            r = soc(4)
            b_static[r] = sc.max_speed_mps
            for j in range(3):
                rows.add(r + 1 + j, lay.x(i, 3 + j), -1.0)
        if sc.max_attitude_tilt_deg is not None:  # ||(q_x, q_y)|| <= sin(tilt / 2), from node 2 on
            half = math.sin(math.radians(sc.max_attitude_tilt_deg) / 2.0)
            for i in range(1, n):
                r = soc(3)
                b_static[r] = half
                for j in range(2):
                    rows.add(r + 1 + j, lay.x(i, 7 + j), -1.0)
        self._r_ball = -1
        ball_slots = []
        if not descent:  # ||p_l - pe0 - ve T1|| <= h_s cos(gamma)
            r = soc(4)
            self._r_ball = r
            b_static[r] = sc.safe_height_m * math.cos(gam)
            for j in range(3):
                rows.add(r + 1 + j, lay.x(l - 1, j), -1.0)
                ball_slots.append(rows.add(r + 1 + j, lay.t1))
        self._s_ball = np.array(ball_slots, dtype=np.int64)
        self.v0 = landing_speed_first_node(sc, descent)
        self.vland = sc.max_landing_speed_mps
        self._r_vland = -1
        if self.vland is not None and self.v0 < n - 1:  # ||v_i - v_carrier|| <= landing speed
            self._r_vland = rows.m
            for i in range(self.v0, n - 1):
                r = soc(4)
                b_static[r] = self.vland
                for j in range(3):
                    rows.add(r + 1 + j, lay.x(i, 3 + j), -1.0)
        # cone: ||d_xy|| <= cot(gamma) d_z, d = p_i - P0 - Va T1 - Vb T2
        self._r_cone = rows.m
        cone_slots = np.zeros((n - 1 - c0, 3, 2), dtype=np.int64)
        for rr, i in enumerate(range(c0, n - 1)):
            r = soc(3)
            for q, j in enumerate((2, 0, 1)):
                f = cot if j == 2 else 1.0
                rows.add(r + q, lay.x(i, j), -f)
                cone_slots[rr, j, 0] = rows.add(r + q, lay.t1)
                cone_slots[rr, j, 1] = rows.add(r + q, lay.t2)
        self._s_cone = cone_slots
        for i in range(n):  # ||u_i|| <= sigma_i
            r = soc(1 + NU)
            rows.add(r, lay.sigma(i), -1.0)
            for j in range(NU):
                rows.add(r + 1 + j, lay.u(i, j), -1.0)
        # ||x_i - xref_i|| <= trx_i from node 2 on: x_1 = x0 is fixed, so its term is a constant
        # of the objective; as a cone it sat at its apex with a non-unique dual (degenerate).
        self._r_trx = rows.m
        for i in range(1, n):
            r = soc(1 + NX)
            rows.add(r, lay.trx(i), -1.0)
            for j in range(NX):
                rows.add(r + 1 + j, lay.x(i, j), -1.0)

        self.m = rows.m
        # CSC with each triplet's position: build with values 1..nnz, read the permutation back
        self._a, self._perm = rows.csc(lay.size)
        self._a_vals = np.array(rows.v, dtype=float)  # triplet values (static ones filled)
        self._b = np.zeros(self.m)
        for row, val in b_static.items():
            self._b[row] = val
        self._q = np.zeros(lay.size)
        w = sc.scp
        self._q[lay.nu_pos(0, 0) : lay.nu_pos(0, 0) + 2 * k * NX] = w.w_vc
        if nz:
            self._q[lay.slack(0, 0) : lay.slack(0, 0) + nz * (l - 1)] = w.w_vc
        self._q[lay.trx(1) : lay.trx(0) + n] = w.w_tr
        self._q[lay.trt(0) : lay.trt(0) + 2] = w.w_tr
        self._cones = cones
        self._p = sp.csc_matrix((lay.size, lay.size))
        self._solver: clarabel.DefaultSolver | None = None
        self.settings = direct_settings()

    @property
    def shape(self) -> tuple[int, int, int]:
        """(rows, variables, nonzeros) of the conic data."""
        return self.m, self.lay.size, int(self._a.nnz)

    # ------------------------------------------------------------------------------------------
    def conic_data(
        self, d: SubproblemData, rate_max: FloatArray, tf_anchor: tuple[float, float]
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(A's CSC values, b, q) for one subproblem (the structure is fixed)."""
        lay, n, l, k = self.lay, self.n, self.l, self.n - 1
        v = self._a_vals.copy()
        b = self._b.copy()
        q = self._q.copy()
        # dynamics
        coef = np.concatenate([d.a, d.b_minus, d.b_plus, d.s[:, :, None]], axis=2)[:, self._mask]
        v[self._s_dyn] = -coef
        b[self._r_dyn : self._r_dyn + k * NX] = d.c.ravel()
        b[self._r_x0 : self._r_x0 + NX] = d.x0
        # terminal state on the carrier
        slope = np.concatenate([d.vf, d.af])
        v[self._s_term[0::2]] = -slope
        v[self._s_term[1::2]] = -slope
        b[self._r_term : self._r_term + 6] = np.concatenate([d.pf0, d.vf0])
        # body-rate bounds
        rm = np.asarray(rate_max, dtype=float).ravel()
        b[self._r_rate : self._r_rate + rm.size] = rm
        b[self._r_rate + rm.size : self._r_rate + 2 * rm.size] = rm
        # NFZ
        nl = l - 1
        for z in range(self.nz):
            v[self._s_nfz[z, :, 0:3]] = -d.nfz_a[z]
            v[self._s_nfz[z, :, 3]] = d.nfz_c[z]
            b[self._r_nfz + z * nl : self._r_nfz + (z + 1) * nl] = -d.nfz_b[z]
        # time trust region and anchor
        b[self._r_trt : self._r_trt + 4] = [d.t1_ref_s, -d.t1_ref_s, d.tf_ref_s, -d.tf_ref_s]
        tfa, wa = tf_anchor
        if self.anchor:
            b[self._r_anc : self._r_anc + 2] = [tfa, -tfa]
            q[lay.dev] = wa
        elif wa != 0.0:
            raise ValueError("tf_anchor weight given to a DirectScpProblem built without anchor=True")
        # entry ball
        if self._r_ball >= 0:
            v[self._s_ball] = d.ve
            b[self._r_ball + 1 : self._r_ball + 4] = -d.pe0
        # landing speed relative to the carrier
        if self._r_vland >= 0:
            blk = b[self._r_vland : self._r_vland + 4 * d.v_car.shape[0]].reshape(-1, 4)
            blk[:, 1:4] = -d.v_car
        # landing cone: rows (z, x, y), z scaled by cot(gamma)
        f = np.array([1.0, 1.0, self._cot])
        v[self._s_cone[:, :, 0]] = d.cone_va * f
        v[self._s_cone[:, :, 1]] = d.cone_vb * f
        nc = n - 1 - self.c0
        blk = b[self._r_cone : self._r_cone + 3 * nc].reshape(nc, 3)
        blk[:, 0] = -self._cot * d.cone_p0[:, 2]
        blk[:, 1] = -d.cone_p0[:, 0]
        blk[:, 2] = -d.cone_p0[:, 1]
        # state trust region
        blk = b[self._r_trx : self._r_trx + (1 + NX) * (n - 1)].reshape(n - 1, 1 + NX)
        blk[:, 1:] = -d.x_ref[1:]
        # objective
        q[lay.sigma(0) : lay.sigma(0) + n] = d.w_sigma
        q[lay.t1] += d.w_t[0]
        q[lay.t2] += d.w_t[1]
        return v[self._perm], b, q

    def solve_subproblem(
        self, data: SubproblemData, rate_max: FloatArray, tf_anchor: tuple[float, float]
    ) -> tuple[str, SubproblemSolution | None]:
        a_data, b, q = self.conic_data(data, rate_max, tf_anchor)
        if self._solver is None:
            self._a.data[:] = a_data
            self._solver = clarabel.DefaultSolver(self._p, q, self._a, b, self._cones, self.settings)
        else:
            self._solver.update(q=q, b=b, A=a_data)
        sol = self._solver.solve()
        status = str(sol.status)
        if status == "PrimalInfeasible":
            return "infeasible", None
        if status not in ("Solved", "AlmostSolved"):
            return f"clarabel {status}", None
        z = np.asarray(sol.x)
        return "optimal", self._unpack(z, data, int(sol.iterations))

    def _unpack(self, z: FloatArray, d: SubproblemData, ipm_iterations: int) -> SubproblemSolution:
        lay, n, l = self.lay, self.n, self.l
        x = z[: n * NX].reshape(n, NX).copy()
        u = z[lay.u(0, 0) : lay.u(0, 0) + n * NU].reshape(n, NU).copy()
        t1, t2 = float(z[lay.t1]), float(z[lay.t2])
        # virtual control = the defect of the linearized dynamics at the solution (exactly nu)
        tp = np.where(np.arange(n - 1) < l - 1, t1, t2)
        pred = (
            np.einsum("kij,kj->ki", d.a, x[:-1])
            + np.einsum("kij,kj->ki", d.b_minus, u[:-1])
            + np.einsum("kij,kj->ki", d.b_plus, u[1:])
            + d.s * tp[:, None]
            + d.c
        )
        vc = float(np.sum(np.abs(x[1:] - pred)))
        if self.nz:
            vc += float(np.sum(np.maximum(z[lay.slack(0, 0) : lay.slack(0, 0) + self.nz * (l - 1)], 0.0)))
        return SubproblemSolution(x, u, t1, t1 + t2, vc, ipm_iterations)
