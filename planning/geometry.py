"""Quaternion geometry in numpy only (no CasADi): what the MAVLink edge and the companion need.

Quaternions are ``[w, x, y, z]``, body -> world (``v_world = R(q) @ v_body``), Hamilton product.
Frame-agnostic: the same functions serve ENU/FLU and NED/FRD. ``planning.model`` keeps its own
copies of :func:`quat_to_rotmat` and :func:`quat_multiply` beside the CasADi model (to be made
imports of these).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def quat_to_rotmat(q_wxyz: npt.ArrayLike) -> FloatArray:
    """Rotation matrix R (3, 3) of a unit quaternion [w, x, y, z]: ``v_world = R @ v_body``."""
    w, x, y, z = (float(v) for v in np.asarray(q_wxyz, dtype=float))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_multiply(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """Hamilton product ``a (x) b`` of [w, x, y, z] quaternions."""
    aw, ax, ay, az = (float(v) for v in np.asarray(a, dtype=float))
    bw, bx, by, bz = (float(v) for v in np.asarray(b, dtype=float))
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def yaw_from_quat(q_wxyz: npt.ArrayLike) -> float:
    """Heading (rad) about the world z axis, from world x toward world y (ENU/FLU: from east toward
    north; NED/FRD: from north toward east)."""
    w, x, y, z = (float(v) for v in np.asarray(q_wxyz, dtype=float))
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
