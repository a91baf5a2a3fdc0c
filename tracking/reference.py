"""Hand-made, dynamically consistent reference plans (tests, benchmarks, fallbacks).

A vertical descent/climb with level attitude is exact in the shared model: with zero tilt and zero
rates, ``z'' = T/m - g``, so a quintic ``z(t)`` with rotor thrusts ``m (g + z'')/4`` is a plan the
model flies exactly (up to the FOH interpolation of the thrust between nodes).
"""

from __future__ import annotations

import numpy as np

from planning.model import NU, NX, FloatArray, QuadrotorParams
from planning.trajectory import Plan


def quintic_coeffs(p0: float, v0: float, p1: float, v1: float, t_f: float, a0: float = 0.0) -> FloatArray:
    """Coefficients c (6,) of p(t) = sum c_i t^i with p, v given at 0 and ``t_f``, acceleration
    ``a0`` at 0 and zero at ``t_f`` (SI units of whatever p is)."""
    a = np.array(
        [
            [1, 0, 0, 0, 0, 0],
            [0, 1, 0, 0, 0, 0],
            [0, 0, 2, 0, 0, 0],
            [1, t_f, t_f**2, t_f**3, t_f**4, t_f**5],
            [0, 1, 2 * t_f, 3 * t_f**2, 4 * t_f**3, 5 * t_f**4],
            [0, 0, 2, 6 * t_f, 12 * t_f**2, 20 * t_f**3],
        ],
        dtype=float,
    )
    return np.asarray(np.linalg.solve(a, np.array([p0, v0, a0, p1, v1, 0.0])), dtype=float)


def vertical_plan(
    params: QuadrotorParams,
    start_m: FloatArray,
    end_z_m: float,
    duration_s: float,
    *,
    end_vz_mps: float = 0.0,
    start_vz_mps: float = 0.0,
    n_nodes: int = 41,
    t0_s: float = 0.0,
) -> Plan:
    """Level vertical move from ``start_m`` (3,) to height ``end_z_m`` in ``duration_s``, ending
    with vertical speed ``end_vz_mps``, starting with ``start_vz_mps`` (zero accelerations at both
    ends). Returns a converged :class:`Plan`."""
    start = np.asarray(start_m, dtype=float)
    c = quintic_coeffs(
        float(start[2]), float(start_vz_mps), float(end_z_m), float(end_vz_mps), float(duration_s)
    )
    t = np.linspace(0.0, duration_s, n_nodes)
    powers = np.vander(t, 6, increasing=True)
    z = powers @ c
    dc = np.array([c[1], 2 * c[2], 3 * c[3], 4 * c[4], 5 * c[5], 0.0])
    ddc = np.array([2 * c[2], 6 * c[3], 12 * c[4], 20 * c[5], 0.0, 0.0])
    vz = powers @ dc
    az = powers @ ddc
    x = np.zeros((n_nodes, NX))
    x[:, 0:2] = start[0:2]
    x[:, 2] = z
    x[:, 5] = vz
    x[:, 6] = 1.0
    u = np.repeat(((params.gravity_mps2 + az) * params.mass_kg / 4.0)[:, None], NU, axis=1)
    return Plan(
        t,
        x,
        u,
        t_l_s=duration_s / 2,
        t_f_s=duration_s,
        status="converged",
        params=params,
        t0_s=t0_s,
    )
