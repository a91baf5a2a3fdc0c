"""Frame conversions between the planner's frames and PX4's. The only place these live.

Planner: inertial ENU-like z-up frame (x east, y north, z up) and body FLU (x forward, y left, z up).
PX4: local NED (x north, y east, z down) and body FRD (x forward, y right, z down).
Quaternions are [w, x, y, z] and rotate body vectors into the local frame (``v_local = R(q) v_body``).

Both the inertial and the body change of frame are fixed rotations by pi: ENU<->NED swaps x/y and
negates z (a proper rotation, det +1); FLU<->FRD negates y and z (rotation by pi about x). So
``q_ned_frd = q_ned_enu ⊗ q_enu_flu ⊗ q_flu_frd``.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from planning.geometry import quat_multiply, yaw_from_quat

FloatArray = npt.NDArray[np.float64]

_SQRT_HALF = math.sqrt(0.5)
# Rotation taking ENU coordinates to NED coordinates: v_ned = R_NED_ENU @ v_enu.
R_NED_ENU: FloatArray = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# Rotation taking FRD body coordinates to FLU body coordinates (pi about x): v_flu = R_FLU_FRD @ v_frd.
R_FLU_FRD: FloatArray = np.diag([1.0, -1.0, -1.0])
# Quaternion of R_NED_ENU: rotation by pi about the axis (1, 1, 0)/sqrt(2).
Q_NED_ENU: FloatArray = np.array([0.0, _SQRT_HALF, _SQRT_HALF, 0.0])
# Quaternion of R_FLU_FRD: rotation by pi about x.
Q_FLU_FRD: FloatArray = np.array([0.0, 1.0, 0.0, 0.0])


def _conj(q: FloatArray) -> FloatArray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def enu_to_ned(v_enu: npt.ArrayLike) -> FloatArray:
    """Position/velocity/acceleration (3,) from z-up ENU to NED (any unit)."""
    v = np.asarray(v_enu, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def ned_to_enu(v_ned: npt.ArrayLike) -> FloatArray:
    """Position/velocity/acceleration (3,) from NED to z-up ENU (the map is its own inverse)."""
    v = np.asarray(v_ned, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def flu_to_frd(w_flu: npt.ArrayLike) -> FloatArray:
    """Body vector (3,), e.g. body rates rad/s, from FLU to FRD."""
    w = np.asarray(w_flu, dtype=float)
    return np.array([w[0], -w[1], -w[2]])


def frd_to_flu(w_frd: npt.ArrayLike) -> FloatArray:
    """Body vector (3,) from FRD to FLU (the map is its own inverse)."""
    w = np.asarray(w_frd, dtype=float)
    return np.array([w[0], -w[1], -w[2]])


def _canonical(q: FloatArray) -> FloatArray:
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_enu_flu_to_ned_frd(q_enu_flu_wxyz: npt.ArrayLike) -> FloatArray:
    """Attitude FLU->ENU (planner) to FRD->NED (PX4), [w,x,y,z], normalized, w >= 0."""
    q = np.asarray(q_enu_flu_wxyz, dtype=float)
    return _canonical(quat_multiply(quat_multiply(Q_NED_ENU, q), Q_FLU_FRD))


def quat_ned_frd_to_enu_flu(q_ned_frd_wxyz: npt.ArrayLike) -> FloatArray:
    """Attitude FRD->NED (PX4) to FLU->ENU (planner), [w,x,y,z], normalized, w >= 0."""
    q = np.asarray(q_ned_frd_wxyz, dtype=float)
    return _canonical(quat_multiply(quat_multiply(_conj(Q_NED_ENU), q), _conj(Q_FLU_FRD)))


def yaw_ned_to_enu_rad(yaw_ned_rad: float) -> float:
    """PX4 heading (from north, clockwise) to planner yaw (from east, counter-clockwise), wrapped."""
    return math.remainder(math.pi / 2 - yaw_ned_rad, 2 * math.pi)


def yaw_enu_to_ned_rad(yaw_enu_rad: float) -> float:
    """Planner yaw to PX4 heading, wrapped to (-pi, pi]."""
    return math.remainder(math.pi / 2 - yaw_enu_rad, 2 * math.pi)


def quat_ned_frd_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """PX4 ATTITUDE angles (intrinsic ZYX: yaw, then pitch, then roll of FRD against NED) to the
    FRD->NED quaternion [w,x,y,z]."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def euler_from_quat_ned_frd(q_ned_frd_wxyz: npt.ArrayLike) -> tuple[float, float, float]:
    """Inverse of :func:`quat_ned_frd_from_euler`: (roll, pitch, yaw) rad, pitch in [-pi/2, pi/2]."""
    w, x, y, z = (float(v) for v in np.asarray(q_ned_frd_wxyz, dtype=float))
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return roll, pitch, yaw_from_quat((w, x, y, z))
