"""FOH discretization of the 6-DoF dynamics over all intervals at once (eqs. 31-37).

For interval k (duration ``T_p h_k``, with ``T_p`` the phase duration and ``h_k = 1/n_p``), the exact
discrete map of the nonlinear dynamics with first-order-hold thrust is approximated by an accurate
fixed-step RK4 integrator ``phi(x_k, u_k, u_{k+1}, T_p)``; its exact sensitivities (CasADi AD)
give the linearization

    x_{k+1} ≈ A_k x_k + B-_k u_k + B+_k u_{k+1} + s_k T_p + c_k

with ``c_k = phi~ - A_k x~_k - B-_k u~_k - B+_k u~_{k+1} - s_k T~_p``. This is the "exact
sensitivities of an accurate integrator" form of (37): it equals the state-transition-matrix
integrals up to the integrator's error and needs no matrix inverse. All N-1 intervals are
evaluated in one call of a mapped CasADi function.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
import numpy.typing as npt

from planning.model import NU, NX, FloatArray, QuadrotorParams, dynamics_function, rk4_foh_substeps

SUBSTEPS = 6  # RK4 steps per node interval


@dataclass(frozen=True)
class Discretization:
    """Linearized discrete dynamics for every interval. Shapes: ``a`` (K, 13, 13), ``b_minus`` and
    ``b_plus`` (K, 13, 4), ``s`` (K, 13), ``c`` (K, 13), ``x_next`` (K, 13) = phi at the reference
    (the nonlinear propagation of each node: defect = x~_{k+1} - x_next_k)."""

    a: FloatArray
    b_minus: FloatArray
    b_plus: FloatArray
    s: FloatArray
    c: FloatArray
    x_next: FloatArray


def _interval_map(params: QuadrotorParams, substeps: int) -> ca.Function:
    f = dynamics_function(params)
    x = ca.SX.sym("x", NX)
    u0 = ca.SX.sym("u0", NU)
    u1 = ca.SX.sym("u1", NU)
    tp = ca.SX.sym("T")  # phase duration (s)
    h = ca.SX.sym("h")  # interval's share of the phase (1/n_p)
    dt = tp * h / substeps
    xk = rk4_foh_substeps(f, x, u0, u1, dt, substeps)[-1]
    jac_x = ca.jacobian(xk, x)
    jac_u0 = ca.jacobian(xk, u0)
    jac_u1 = ca.jacobian(xk, u1)
    jac_t = ca.jacobian(xk, tp)
    fun = ca.Function(
        "foh_interval",
        [x, u0, u1, tp, h],
        [
            xk,
            ca.reshape(jac_x, NX * NX, 1),
            ca.reshape(jac_u0, NX * NU, 1),
            ca.reshape(jac_u1, NX * NU, 1),
            jac_t,
        ],
    )
    return fun


# compiled twins of ``_interval_map`` (planning.codegen registers them), by vehicle and substeps
_COMPILED: dict[tuple[QuadrotorParams, int], ca.Function] = {}


def symbolic_interval_function(params: QuadrotorParams, substeps: int = SUBSTEPS) -> ca.Function:
    """One interval's ``(x, u0, u1, T, h) -> (phi, vec A, vec B-, vec B+, s)`` (CasADi SX)."""
    return _interval_map(params, substeps)


def use_compiled_interval(params: QuadrotorParams, fun: ca.Function, substeps: int = SUBSTEPS) -> None:
    """Evaluate the discretization of ``params`` with ``fun`` (a compiled twin of
    :func:`symbolic_interval_function`, checked by the caller) from now on, in this process."""
    _COMPILED[(params, substeps)] = fun
    interval_function.cache_clear()


@lru_cache(maxsize=16)
def interval_function(params: QuadrotorParams, n_intervals: int, substeps: int = SUBSTEPS) -> ca.Function:
    """Mapped CasADi function over ``n_intervals`` columns (built once per vehicle and shape); the
    compiled interval when one is registered (``use_compiled_interval``), else CasADi's VM."""
    base = _COMPILED.get((params, substeps))
    return (base if base is not None else _interval_map(params, substeps)).map(n_intervals)


@lru_cache(maxsize=16)
def jacobian_pattern(params: QuadrotorParams, substeps: int = SUBSTEPS) -> npt.NDArray[np.bool_]:
    """(13, 22) structural nonzeros of one interval's ``[A | B- | B+ | s]`` (CasADi's sparsity of
    the symbolic sensitivities): e.g. only 88 of A's 169 entries can be nonzero (no state depends on
    the position but the position itself). Entries outside the pattern are exactly zero."""
    fun = _interval_map(params, substeps)
    mask = np.zeros((NX, NX + 2 * NU + 1), dtype=bool)
    col = 0
    for out, ncols in ((1, NX), (2, NU), (3, NU), (4, 1)):
        rows = np.asarray(fun.sparsity_out(out).row(), dtype=int)  # column-major (i, j) -> j*13+i
        mask[rows % NX, col + rows // NX] = True
        col += ncols
    return mask


def discretize(
    params: QuadrotorParams,
    x_ref: FloatArray,
    u_ref: FloatArray,
    phase_duration_s: FloatArray,
    interval_share: FloatArray,
) -> Discretization:
    """Linearize about ``x_ref`` (N, 13), ``u_ref`` (N, 4).

    ``phase_duration_s`` (N-1,) is the duration of the phase each interval belongs to and
    ``interval_share`` (N-1,) the interval's share of it, so interval k spans
    ``phase_duration_s[k] * interval_share[k]`` seconds.
    """
    k = x_ref.shape[0] - 1
    fun = interval_function(params, k)
    out = fun(x_ref[:-1].T, u_ref[:-1].T, u_ref[1:].T, phase_duration_s[None, :], interval_share[None, :])
    x_next = np.asarray(out[0]).T
    # CasADi reshapes column-major: element (i, j) of the jacobian sits at j * rows + i
    a = np.asarray(out[1]).T.reshape(k, NX, NX).transpose(0, 2, 1)
    bm = np.asarray(out[2]).T.reshape(k, NU, NX).transpose(0, 2, 1)
    bp = np.asarray(out[3]).T.reshape(k, NU, NX).transpose(0, 2, 1)
    s = np.asarray(out[4]).T
    c = (
        x_next
        - np.einsum("kij,kj->ki", a, x_ref[:-1])
        - np.einsum("kij,kj->ki", bm, u_ref[:-1])
        - np.einsum("kij,kj->ki", bp, u_ref[1:])
        - s * phase_duration_s[:, None]
    )
    return Discretization(a, bm, bp, s, c, x_next)
