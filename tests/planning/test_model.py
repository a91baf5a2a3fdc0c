"""The shared 6-DoF model: CasADi and numpy transcriptions agree; analytic cases hold."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planning.model import (
    QuadrotorParams,
    dynamics_function,
    dynamics_numpy,
    quat_from_z_axis,
    quat_to_rotmat,
    rk4_step,
    rotmat_to_quat,
    tilt_rad,
)

P = QuadrotorParams()
finite = st.floats(-5, 5, allow_nan=False)


DRAGGED = dataclasses.replace(P, drag_n_per_mps=1.0)  # as PX4 SIH's airframe (SIH_KDV)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(finite, min_size=13, max_size=13),
    st.lists(st.floats(0, 6), min_size=4, max_size=4),
    st.sampled_from([P, DRAGGED]),
)
def test_casadi_and_numpy_dynamics_agree(x: list[float], u: list[float], p: QuadrotorParams) -> None:
    xa = np.array(x)
    n = np.linalg.norm(xa[6:10])
    xa[6:10] = [1, 0, 0, 0] if n < 1e-3 else xa[6:10] / n
    f = dynamics_function(p)
    a = np.asarray(f(xa, np.array(u))).ravel()
    b = dynamics_numpy(xa, np.array(u), p)
    assert np.allclose(a, b, atol=1e-10, rtol=1e-10)


def test_hover_is_an_equilibrium() -> None:
    x = P.hover_state([1.0, 2.0, 3.0])
    u = np.full(4, P.hover_rotor_thrust_n)
    assert np.allclose(dynamics_numpy(x, u, P), 0.0, atol=1e-12)


def test_free_fall_matches_analytic() -> None:
    # zero thrust: p(t) = p0 + v0 t - g t^2 / 2 (RK4 is exact on quadratics)
    x = P.hover_state([0.0, 0.0, 10.0])
    x[3:6] = [1.0, -0.5, 2.0]
    u = np.zeros(4)
    t, dt = 0.0, 0.01
    for _ in range(100):
        x = rk4_step(x, u, u, dt, P)
        t += dt
    expect = (
        np.array([0.0, 0.0, 10.0]) + np.array([1.0, -0.5, 2.0]) * t - [0, 0, 0.5 * P.gravity_mps2 * t * t]
    )
    assert np.allclose(x[0:3], expect, atol=1e-9)


def test_rotor_torques_follow_x_layout() -> None:
    # eq. (12): rotors 1 and 2 positive roll torque, 2 and 3 positive pitch, 1 and 3 positive yaw
    m = P.allocation_matrix()
    lt = P.arm_length_m / math.sqrt(2)
    assert np.allclose(m[1], [lt, lt, -lt, -lt])
    assert np.allclose(m[2], [-lt, lt, lt, -lt])
    assert np.allclose(m[3], [P.torque_coeff_m, -P.torque_coeff_m, P.torque_coeff_m, -P.torque_coeff_m])
    x = P.hover_state()
    u = np.full(4, P.hover_rotor_thrust_n) + np.array([0.1, 0.1, -0.1, -0.1])
    omdot = dynamics_numpy(x, u, P)[10:13]
    assert omdot[0] > 0 and abs(omdot[1]) < 1e-12 and abs(omdot[2]) < 1e-12


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=3, max_size=3), st.floats(-math.pi, math.pi))
def test_quat_from_z_axis_points_body_z(z: list[float], yaw: float) -> None:
    za = np.array(z)
    if np.linalg.norm(za) < 1e-3 or za[2] < 0.05:
        za = np.array([0.0, 0.0, 1.0])
    q = quat_from_z_axis(za, yaw)
    r = quat_to_rotmat(q)
    assert np.isclose(np.linalg.norm(q), 1.0)
    assert np.allclose(r[:, 2], za / np.linalg.norm(za), atol=1e-9)
    assert np.allclose(rotmat_to_quat(r), q, atol=1e-9)
    assert math.isclose(tilt_rad(q), math.acos(za[2] / np.linalg.norm(za)), abs_tol=1e-7)
