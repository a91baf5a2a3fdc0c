"""The one quadrotor model: parameters and 6-DoF dynamics (paper eqs. 7-15).

Frames: inertial frame is z-up (the paper's; gravity is ``-g e_z``), body frame is FLU with body z the
thrust axis. State ``x`` (13,) = ``[p (m), v (m/s), q (w, x, y, z), omega (rad/s, body)]`` with
``v_inertial = R(q) @ v_body``. Control ``u`` (4,) = rotor thrusts in newtons, X layout per eq. (12).

The dynamics are written once as a CasADi function (:func:`dynamics_function`) so that the planner
(SCP discretization), the tracker (NMPC) and the simulator share exactly the same equations.
:func:`dynamics_numpy` is an independent numpy transcription used by tests and benchmarks (with
:func:`rk4_step`, their integrator), so the CasADi model is checked against equations written twice.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
import numpy.typing as npt

GRAVITY_MPS2 = 9.81
NX = 13
NU = 4

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the lander (SI units).

    Rotor thrust bounds are per rotor (NOTES: the paper's tables give collective bounds).
    ``drag_n_per_mps``: linear translational drag ``F = -k v`` (inertial velocity, still air), not
    in the paper's model (0 there); PX4 SIH's airframe has ``SIH_KDV`` = 1 N/(m/s), which at 2 m/s
    on its 1 kg vehicle is 2 m/s^2 that a drag-free tracker lags behind.
    """

    mass_kg: float = 0.68
    inertia_kgm2: tuple[float, float, float] = (0.007, 0.007, 0.012)
    arm_length_m: float = 0.17
    torque_coeff_m: float = 0.05
    rotor_thrust_min_n: float = 1.25
    rotor_thrust_max_n: float = 5.0
    body_rate_max_radps: float = 1.0
    gravity_mps2: float = GRAVITY_MPS2
    drag_n_per_mps: float = 0.0

    def drag_accel(self, v_mps: FloatArray) -> FloatArray:
        """(3,) drag acceleration (m/s^2) at inertial velocity ``v_mps``."""
        return -(self.drag_n_per_mps / self.mass_kg) * np.asarray(v_mps, dtype=float)

    @property
    def hover_rotor_thrust_n(self) -> float:
        """Per-rotor thrust (N) that holds a level hover."""
        return self.mass_kg * self.gravity_mps2 / 4.0

    @property
    def l_tau_m(self) -> float:
        """Torque lever of an X-layout rotor about body x and y: ``l_arm / sqrt(2)``."""
        return self.arm_length_m / math.sqrt(2.0)

    def allocation_matrix(self) -> FloatArray:
        """(4, 4) matrix M with ``[T_collective, tau_x, tau_y, tau_z] = M @ u`` (eqs. 11-12)."""
        lt, ct = self.l_tau_m, self.torque_coeff_m
        return np.array(
            [
                [1.0, 1.0, 1.0, 1.0],
                [lt, lt, -lt, -lt],
                [-lt, lt, lt, -lt],
                [ct, -ct, ct, -ct],
            ]
        )

    def hover_state(self, position_m: npt.ArrayLike = (0.0, 0.0, 0.0)) -> FloatArray:
        """(13,) level, motionless state at ``position_m``."""
        x = np.zeros(NX)
        x[0:3] = np.asarray(position_m, dtype=float)
        x[6] = 1.0
        return x


def quat_to_rotmat(q_wxyz: npt.ArrayLike) -> FloatArray:
    """Rotation matrix R (3, 3) of a unit quaternion [w, x, y, z]: ``v_inertial = R @ v_body``."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_multiply(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """Hamilton product ``a ⊗ b`` of [w, x, y, z] quaternions."""
    aw, ax, ay, az = np.asarray(a, dtype=float)
    bw, bx, by, bz = np.asarray(b, dtype=float)
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_from_z_axis(z_axis: npt.ArrayLike, yaw_rad: float = 0.0) -> FloatArray:
    """Unit quaternion [w,x,y,z] whose body z axis points along ``z_axis`` with heading ``yaw_rad``.

    Used for the LC initial guess (eq. 52: body z aligned with the thrust direction, zero yaw), by
    the tracker to turn a thrust vector into an attitude setpoint, and per node of every terminal
    plan. Scalar arithmetic, not numpy: with ``np.cross`` and ``np.column_stack`` one call took
    0.2 ms here and a terminal re-aim's 41 of them stalled the control loop (50-70 ms ticks on the
    loaded genuine-PX4 host, every 0.25 s).
    """
    za = np.asarray(z_axis, dtype=float)
    zx, zy, zz = float(za[0]), float(za[1]), float(za[2])
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    if not math.isfinite(n) or n < 1e-9:
        zx, zy, zz = 0.0, 0.0, 1.0
    else:
        zx, zy, zz = zx / n, zy / n, zz / n
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    # y_b = z_b x (cos yaw, sin yaw, 0)
    yx, yy, yz = -zz * sy, zz * cy, zx * sy - zy * cy
    ny = math.sqrt(yx * yx + yy * yy + yz * yz)
    if ny < 1e-9:  # thrust axis horizontal along the heading: pick any orthogonal y
        yx, yy, yz = -sy, cy, 0.0
    else:
        yx, yy, yz = yx / ny, yy / ny, yz / ny
    # x_b = y_b x z_b
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    return _quat_of_rotation(xx, yx, zx, xy, yy, zy, xz, yz, zz)


def rotmat_to_quat(r: npt.ArrayLike) -> FloatArray:
    """Unit quaternion [w, x, y, z] (w >= 0) of a rotation matrix (Shepperd's method)."""
    m = np.asarray(r, dtype=float).reshape(3, 3)
    return _quat_of_rotation(*(float(a) for a in m.reshape(9)))


def _quat_of_rotation(
    m00: float, m01: float, m02: float, m10: float, m11: float, m12: float, m20: float, m21: float, m22: float
) -> FloatArray:
    """:func:`rotmat_to_quat` on the matrix's elements (row-major), in scalar arithmetic."""
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    qn = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = 1.0 if q[0] >= 0 else -1.0
    return np.array([sign * q[0] / qn, sign * q[1] / qn, sign * q[2] / qn, sign * q[3] / qn])


def tilt_rad(q_wxyz: npt.ArrayLike) -> float:
    """Angle (rad) between body z and inertial z."""
    _, x, y, _ = np.asarray(q_wxyz, dtype=float) / np.linalg.norm(q_wxyz)
    return math.acos(float(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0)))


def _dynamics_expr(x: ca.SX, u: ca.SX, p: QuadrotorParams) -> ca.SX:
    """Symbolic right-hand side f(x, u) (13,) of eqs. (7)-(12)."""
    v = x[3:6]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    om = x[10:13]
    m_alloc = p.allocation_matrix()
    thrust = ca.sum1(u)
    tau = ca.mtimes(ca.DM(m_alloc[1:4, :]), u)
    # v_dot = R(q) [0, 0, T]/m - g e_z  (third column of R times T)
    acc = ca.vertcat(
        2 * (qx * qz + qw * qy) * thrust / p.mass_kg,
        2 * (qy * qz - qw * qx) * thrust / p.mass_kg,
        (1 - 2 * (qx * qx + qy * qy)) * thrust / p.mass_kg - p.gravity_mps2,
    )
    if p.drag_n_per_mps:  # (only then: the paper's model keeps its Jacobian's sparsity)
        acc = acc - (p.drag_n_per_mps / p.mass_kg) * v
    # q_dot = 0.5 * q ⊗ [0, omega]
    wx, wy, wz = om[0], om[1], om[2]
    qdot = 0.5 * ca.vertcat(
        -qx * wx - qy * wy - qz * wz,
        qw * wx + qy * wz - qz * wy,
        qw * wy - qx * wz + qz * wx,
        qw * wz + qx * wy - qy * wx,
    )
    jd = ca.DM(list(p.inertia_kgm2))
    j_om = jd * om
    omdot = (tau - ca.cross(om, j_om)) / jd
    return ca.vertcat(v, acc, qdot, omdot)


@lru_cache(maxsize=16)
def dynamics_function(params: QuadrotorParams) -> ca.Function:
    """CasADi ``f(x[13], u[4]) -> xdot[13]``, built once per parameter set (SX, fast to evaluate)."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    return ca.Function("quad_f", [x, u], [_dynamics_expr(x, u, params)], ["x", "u"], ["xdot"])


def rk4_foh_substeps(
    rhs: Callable[[ca.SX, ca.SX], ca.SX], x: ca.SX, u0: ca.SX, u1: ca.SX, dt: ca.SX, substeps: int
) -> list[ca.SX]:
    """Symbolic RK4 over ``substeps`` steps of length ``dt`` with the control ramping linearly
    from ``u0`` to ``u1`` (FOH): the ``substeps + 1`` states at the step boundaries, the first being
    ``x``. The one RK4 used symbolically (planner discretization, dense plan tables, the mock)."""
    states = [x]
    for j in range(substeps):
        ua = u0 if j == 0 else u0 + (u1 - u0) * (j / substeps)
        ub = u1 if j + 1 == substeps else u0 + (u1 - u0) * ((j + 1) / substeps)
        um = 0.5 * (ua + ub)
        k1 = rhs(x, ua)
        k2 = rhs(x + 0.5 * dt * k1, um)
        k3 = rhs(x + 0.5 * dt * k2, um)
        k4 = rhs(x + dt * k3, ub)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        states.append(x)
    return states


@lru_cache(maxsize=16)
def foh_rk4_chain_function(params: QuadrotorParams, substeps: int) -> ca.Function:
    """CasADi ``(x0[13], u0[4], u1[4], dt) -> X[13, substeps]``: the states at the start of each of
    ``substeps`` RK4 steps of length ``dt`` over one interval (FOH thrust), the arithmetic of
    :func:`rk4_step` on :func:`dynamics_function`. Mapped over a plan's intervals (``.map(n)``) it
    integrates all of them in one call (~1 ms instead of ~25 ms of Python loops: plans arrive in
    the control loop)."""
    f = dynamics_function(params)
    x0 = ca.SX.sym("x0", NX)
    u0 = ca.SX.sym("u0", NU)
    u1 = ca.SX.sym("u1", NU)
    dt = ca.SX.sym("dt")
    states = rk4_foh_substeps(f, x0, u0, u1, dt, substeps)
    return ca.Function("foh_rk4_chain", [x0, u0, u1, dt], [ca.horzcat(*states[:-1])])


def dynamics_numpy(x: npt.ArrayLike, u: npt.ArrayLike, params: QuadrotorParams) -> FloatArray:
    """Same dynamics as :func:`dynamics_function`, transcribed independently in numpy (for tests)."""
    xa = np.asarray(x, dtype=float)
    ua = np.asarray(u, dtype=float)
    q = xa[6:10]
    om = xa[10:13]
    wrench = params.allocation_matrix() @ ua
    r = quat_to_rotmat(q)
    acc = r @ np.array([0.0, 0.0, wrench[0]]) / params.mass_kg - np.array([0.0, 0.0, params.gravity_mps2])
    acc = acc - params.drag_n_per_mps / params.mass_kg * xa[3:6]
    qdot = 0.5 * quat_multiply(q, np.concatenate([[0.0], om]))
    jd = np.asarray(params.inertia_kgm2, dtype=float)
    omdot = (wrench[1:4] - np.cross(om, jd * om)) / jd
    return np.concatenate([xa[3:6], acc, qdot, omdot])


def rk4_step(
    x: FloatArray, u0: FloatArray, u1: FloatArray, dt_s: float, params: QuadrotorParams
) -> FloatArray:
    """One RK4 step of the true dynamics with the control ramping linearly from u0 to u1 (FOH)."""
    um = 0.5 * (u0 + u1)
    k1 = dynamics_numpy(x, u0, params)
    k2 = dynamics_numpy(x + 0.5 * dt_s * k1, um, params)
    k3 = dynamics_numpy(x + 0.5 * dt_s * k2, um, params)
    k4 = dynamics_numpy(x + dt_s * k3, u1, params)
    return np.asarray(x + dt_s / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), dtype=np.float64)
