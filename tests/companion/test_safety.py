"""Safety gate, watchdogs and touchdown check: each rule flips exactly at its bound."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.safety import (
    ReplanWatch,
    SafetyLimits,
    carrier_deviation_m,
    carrier_stale,
    check_touchdown,
    gate_setpoint,
    inside_cone,
    setpoint_problem,
    vehicle_stale,
    yaw_of,
)

LIM = SafetyLimits(max_tilt_deg=35.0, thrust_min_norm=0.05, thrust_max_norm=0.95)


def _q_tilt(deg: float, yaw: float = 0.0) -> np.ndarray:
    """Tilt about body x after yaw (ENU/FLU, wxyz)."""
    a = math.radians(deg) / 2
    qy = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    qr = np.array([math.cos(a), math.sin(a), 0, 0])
    w1, x1, y1, z1 = qy
    w2, x2, y2, z2 = qr
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def test_valid_setpoint_passes_unchanged() -> None:
    q = _q_tilt(20.0, 0.7)
    g = gate_setpoint(q, 0.5, LIM, yaw_rad=0.7, hover_thrust_norm=0.5)
    assert not g.replaced and g.reason == ""
    np.testing.assert_allclose(g.q_enu_flu_wxyz, q, atol=1e-12)
    assert g.thrust_norm == 0.5


@pytest.mark.parametrize(
    ("q", "thr", "why"),
    [
        (np.array([np.nan, 0, 0, 1.0]), 0.5, "non-finite attitude"),
        (np.array([2.0, 0, 0, 0]), 0.5, "quaternion norm"),
        (None, 0.5, "tilt"),
        (np.array([1.0, 0, 0, 0]), float("inf"), "non-finite thrust"),
        (np.array([1.0, 0, 0, 0]), 0.99, "thrust 0.990 outside"),
        (np.array([1.0, 0, 0, 0]), 0.01, "outside"),
        (np.array([1.0, 0, 0]), 0.5, "non-finite attitude"),
    ],
)
def test_invalid_setpoints_become_level_hover(q: np.ndarray | None, thr: float, why: str) -> None:
    qq = _q_tilt(36.0, 1.0) if q is None else q
    assert why in setpoint_problem(qq, thr, LIM)
    g = gate_setpoint(qq, thr, LIM, yaw_rad=1.0, hover_thrust_norm=0.45)
    assert g.replaced and why in g.reason
    # level, heading kept, unit, hover thrust: and it passes the gate itself
    np.testing.assert_allclose(np.linalg.norm(g.q_enu_flu_wxyz), 1.0, atol=1e-12)
    assert g.q_enu_flu_wxyz[1] == 0.0 and g.q_enu_flu_wxyz[2] == 0.0
    assert yaw_of(g.q_enu_flu_wxyz) == pytest.approx(1.0)
    assert g.thrust_norm == pytest.approx(0.45)
    assert setpoint_problem(g.q_enu_flu_wxyz, g.thrust_norm, LIM) == ""


def test_tilt_bound_is_exact() -> None:
    assert setpoint_problem(_q_tilt(34.9), 0.5, LIM) == ""
    assert "tilt" in setpoint_problem(_q_tilt(35.1), 0.5, LIM)


def test_watchdogs() -> None:
    lim = SafetyLimits()
    assert not vehicle_stale(0.29, lim) and vehicle_stale(0.31, lim)
    assert vehicle_stale(math.inf, lim) and vehicle_stale(math.nan, lim)
    assert not carrier_stale(0.49, lim) and carrier_stale(0.51, lim)
    assert carrier_deviation_m(np.array([1.0, 2, 3]), np.array([1.0, 2.3, 3.4])) == pytest.approx(0.5)
    assert carrier_deviation_m(np.array([np.nan, 0, 0]), np.zeros(3)) == math.inf


def test_replan_watch_counts_in_a_row() -> None:
    w = ReplanWatch(3)
    for o in ("failed", "late", "ok", "failed", "failed"):
        w.record(o)
    assert w.streak == 2 and not w.tripped
    w.record("late")
    assert w.tripped and w.failed_total == 3 and w.late_total == 2 and w.ok_total == 1
    w.record("ok")
    assert not w.tripped


def test_touchdown_check() -> None:
    lim = SafetyLimits(touchdown_max_offset_m=0.25, touchdown_max_rel_speed_mps=0.3)
    ok = check_touchdown(True, np.array([0.1, 0.1, 0.0]), np.array([0.0, 0.1, 0.0]), lim)
    assert ok.safe and ok.horizontal_offset_m == pytest.approx(math.hypot(0.1, 0.1))
    assert not check_touchdown(False, np.zeros(3), np.zeros(3), lim).safe
    far = check_touchdown(True, np.array([0.3, 0.0, 0.0]), np.zeros(3), lim)
    assert not far.safe and "off the pad" in far.reason
    fast = check_touchdown(True, np.zeros(3), np.array([0.0, 0.0, -0.4]), lim)
    assert not fast.safe and "relative speed" in fast.reason
    assert not check_touchdown(True, np.array([np.nan, 0, 0]), np.zeros(3), lim).safe


def test_inside_cone_matches_planner_convention() -> None:
    # gamma_c = 30 deg from the pad plane: horizontal <= h / tan(30) = 1.732 h
    assert inside_cone(np.array([1.7, 0.0, 1.0]), 30.0, 1.5)
    assert not inside_cone(np.array([1.8, 0.0, 1.0]), 30.0, 1.5)
    assert not inside_cone(np.array([0.0, 0.0, -0.1]), 30.0, 1.5)  # below the pad
    assert not inside_cone(np.array([0.0, 0.0, 2.0]), 30.0, 1.5)  # above the max height
