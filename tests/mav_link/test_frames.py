"""Property and known-value tests for mav_link/frames.py (planner ENU/FLU <-> PX4 NED/FRD).

Rotations are checked against scipy's Rotation (an implementation independent of frames.py and
planning.model), by the defining property: a body vector rotated into the local frame must be the
same physical vector whichever pair of frames is used.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mav_link import frames

finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


@st.composite
def unit_quat(draw: st.DrawFn) -> np.ndarray:
    v = np.array([draw(st.floats(-1, 1, allow_nan=False)) for _ in range(4)])
    n = float(np.linalg.norm(v))
    if n < 1e-3:
        v, n = np.array([1.0, 0.0, 0.0, 0.0]), 1.0
    return v / n


def rotmat(q_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = q_wxyz
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def quat_from_scipy(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


def same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    return abs(abs(float(np.dot(a, b))) - 1.0) < tol


SETTINGS = settings(max_examples=200, deadline=None)


# ---------------------------------------------------------------- vectors
@SETTINGS
@given(vec3)
def test_vector_round_trips(v: np.ndarray) -> None:
    assert np.allclose(frames.ned_to_enu(frames.enu_to_ned(v)), v)
    assert np.allclose(frames.enu_to_ned(frames.ned_to_enu(v)), v)
    assert np.allclose(frames.frd_to_flu(frames.flu_to_frd(v)), v)
    # norms are preserved (proper changes of frame, no scaling)
    assert math.isclose(np.linalg.norm(frames.enu_to_ned(v)), np.linalg.norm(v), rel_tol=1e-12)


def test_known_vectors() -> None:
    # 1 m east, 2 m north, 3 m up -> NED (2, 1, -3)
    assert np.allclose(frames.enu_to_ned([1, 2, 3]), [2, 1, -3])
    assert np.allclose(frames.ned_to_enu([2, 1, -3]), [1, 2, 3])
    # body: left is -right, up is -down
    assert np.allclose(frames.flu_to_frd([1, 2, 3]), [1, -2, -3])
    # the fixed matrices are proper rotations
    assert math.isclose(np.linalg.det(frames.R_NED_ENU), 1.0)
    assert math.isclose(np.linalg.det(frames.R_FLU_FRD), 1.0)


# ---------------------------------------------------------------- quaternions
@SETTINGS
@given(unit_quat())
def test_quaternion_round_trip(q: np.ndarray) -> None:
    back = frames.quat_ned_frd_to_enu_flu(frames.quat_enu_flu_to_ned_frd(q))
    assert same_rotation(back, q)
    assert back[0] >= 0 and math.isclose(np.linalg.norm(back), 1.0)


@SETTINGS
@given(unit_quat(), vec3)
def test_quaternion_maps_body_vectors_consistently(q_enu_flu: np.ndarray, v_flu: np.ndarray) -> None:
    """R_ned_frd(q') @ (v in FRD) == (R_enu_flu(q) @ v_flu) in NED, for every body vector."""
    q_ned_frd = frames.quat_enu_flu_to_ned_frd(q_enu_flu)
    lhs = rotmat(q_ned_frd) @ frames.flu_to_frd(v_flu)
    rhs = frames.enu_to_ned(rotmat(q_enu_flu) @ v_flu)
    assert np.allclose(lhs, rhs, atol=1e-7 * (1 + np.linalg.norm(v_flu)))


def test_level_facing_east() -> None:
    """Planner identity = level, nose east. PX4: nose east = heading 90 deg."""
    q_ned = frames.quat_enu_flu_to_ned_frd([1, 0, 0, 0])
    expected = quat_from_scipy(Rotation.from_euler("ZYX", [90, 0, 0], degrees=True))
    assert same_rotation(q_ned, expected)
    assert np.allclose(q_ned, [math.sqrt(0.5), 0, 0, math.sqrt(0.5)])


def test_level_facing_north() -> None:
    """PX4 identity = level, nose north = planner yaw +90 deg about up."""
    q_enu = frames.quat_ned_frd_to_enu_flu([1, 0, 0, 0])
    assert np.allclose(q_enu, [math.sqrt(0.5), 0, 0, math.sqrt(0.5)])
    # body x (nose) points north in ENU
    assert np.allclose(rotmat(q_enu) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # body z (FLU up) points up
    assert np.allclose(rotmat(q_enu) @ [0, 0, 1], [0, 0, 1], atol=1e-12)


def test_yaw_90_deg() -> None:
    """Planner yaw +90 (counter-clockwise from east: facing north) is PX4 heading 0; planner 180
    (west) is PX4 heading -90 (270)."""
    for yaw_enu_deg, yaw_ned_deg in [(90, 0), (180, -90), (0, 90), (-90, 180)]:
        q_enu = quat_from_scipy(Rotation.from_euler("z", yaw_enu_deg, degrees=True))
        q_ned = frames.quat_enu_flu_to_ned_frd(q_enu)
        expected = quat_from_scipy(Rotation.from_euler("ZYX", [yaw_ned_deg, 0, 0], degrees=True))
        assert same_rotation(q_ned, expected), (yaw_enu_deg, q_ned)
        assert math.isclose(
            math.cos(frames.yaw_enu_to_ned_rad(math.radians(yaw_enu_deg)) - math.radians(yaw_ned_deg)),
            1.0,
        )


def test_pitch_up() -> None:
    """Nose up 30 deg while facing east. In FLU that is a rotation of -30 deg about body y (left);
    PX4 reports pitch +30 deg (nose up positive) with heading 90."""
    q_enu = quat_from_scipy(Rotation.from_euler("zy", [0, -30], degrees=True))
    assert np.allclose(rotmat(q_enu) @ [1, 0, 0], [math.cos(math.radians(30)), 0, 0.5])
    q_ned = frames.quat_enu_flu_to_ned_frd(q_enu)
    w, x, y, z = q_ned
    yaw, pitch, roll = Rotation.from_quat([x, y, z, w]).as_euler("ZYX", degrees=True)
    assert math.isclose(yaw, 90, abs_tol=1e-9)
    assert math.isclose(pitch, 30, abs_tol=1e-9)
    assert math.isclose(roll, 0, abs_tol=1e-9)
    # nose points east and up: NED (0, cos30, -sin30)
    assert np.allclose(rotmat(q_ned) @ [1, 0, 0], [0, math.cos(math.radians(30)), -0.5])


def test_roll_right() -> None:
    """PX4 roll +20 deg is right wing down: in the planner frames the left wing (+y FLU) rises by
    sin(20 deg)."""
    q_ned = quat_from_scipy(Rotation.from_euler("ZYX", [0, 0, 20], degrees=True))
    q_enu = frames.quat_ned_frd_to_enu_flu(q_ned)
    left_enu = rotmat(q_enu) @ [0, 1, 0]
    assert left_enu[2] > 0.3  # left wing up
    assert math.isclose(left_enu[2], math.sin(math.radians(20)), abs_tol=1e-9)


# ---------------------------------------------------------------- yaw
@SETTINGS
@given(angle)
def test_yaw_round_trip_and_range(yaw: float) -> None:
    back = frames.yaw_ned_to_enu_rad(frames.yaw_enu_to_ned_rad(yaw))
    assert math.isclose(math.cos(back - yaw), 1.0, abs_tol=1e-12)
    assert -math.pi <= frames.yaw_enu_to_ned_rad(yaw) <= math.pi


@SETTINGS
@given(angle, st.floats(-1.4, 1.4), st.floats(-3.0, 3.0))
def test_yaw_convention_matches_quaternion(yaw_enu: float, pitch: float, roll: float) -> None:
    """The heading of the converted quaternion equals yaw_enu_to_ned_rad of the planner yaw, with
    any roll and pitch (ZYX Euler in both frames)."""
    q_enu = quat_from_scipy(Rotation.from_euler("ZYX", [yaw_enu, pitch, roll]))
    q_ned = frames.quat_enu_flu_to_ned_frd(q_enu)
    w, x, y, z = q_ned
    yaw_ned = Rotation.from_quat([x, y, z, w]).as_euler("ZYX")[0]
    # heading: direction of the nose projected on the horizontal plane
    nose_enu = rotmat(q_enu) @ [1, 0, 0]
    nose_ned = rotmat(q_ned) @ [1, 0, 0]
    assert np.allclose(frames.enu_to_ned(nose_enu), nose_ned, atol=1e-9)
    expected = frames.yaw_enu_to_ned_rad(math.atan2(nose_enu[1], nose_enu[0]))
    assert math.isclose(math.cos(yaw_ned - expected), 1.0, abs_tol=1e-7)


# ---------------------------------------------------------------- body rates
@SETTINGS
@given(unit_quat(), vec3.map(lambda v: v / (1.0 + np.linalg.norm(v)) * 3.0))
def test_body_rates_follow_attitude_kinematics(q_enu_flu: np.ndarray, w_flu: np.ndarray) -> None:
    """Integrate q_dot = q * (0, w)/2 for a small step in the planner frames, convert both
    attitudes to PX4's, recover the FRD rate from them: it must be flu_to_frd(w_flu)."""
    dt = 1e-6
    r0 = Rotation.from_quat([*q_enu_flu[1:], q_enu_flu[0]])
    r1 = r0 * Rotation.from_rotvec(w_flu * dt)  # body-frame increment
    q1 = quat_from_scipy(r1)
    a = frames.quat_enu_flu_to_ned_frd(q_enu_flu)
    b = frames.quat_enu_flu_to_ned_frd(q1)
    ra = Rotation.from_quat([*a[1:], a[0]])
    rb = Rotation.from_quat([*b[1:], b[0]])
    w_frd = (ra.inv() * rb).as_rotvec() / dt
    assert np.allclose(w_frd, frames.flu_to_frd(w_flu), atol=1e-5)


@settings(max_examples=200, deadline=None)
@given(angle, st.floats(-1.5, 1.5, allow_nan=False), angle)
def test_px4_euler_angles_round_trip_and_match_scipy(roll: float, pitch: float, yaw: float) -> None:
    """ATTITUDE's angles (intrinsic ZYX of FRD against NED) <-> the FRD->NED quaternion."""
    q = frames.quat_ned_frd_from_euler(roll, pitch, yaw)
    ref = quat_from_scipy(Rotation.from_euler("ZYX", [yaw, pitch, roll]))
    assert abs(abs(float(np.dot(q, ref))) - 1.0) < 1e-9
    r2, p2, y2 = frames.euler_from_quat_ned_frd(q)
    assert p2 == pytest.approx(pitch, abs=1e-7)
    assert math.remainder(r2 - roll, 2 * math.pi) == pytest.approx(0.0, abs=1e-7)
    assert math.remainder(y2 - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-7)
