"""NMPC tracker: equilibrium, step response, plan switching, fallback and the setpoint gate."""

from __future__ import annotations

import dataclasses
import math
from functools import lru_cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mav_link.mock.vehicle import AttitudeThrustCommand, Disturbances, VehicleSim
from planning.model import QuadrotorParams, quat_to_rotmat, tilt_rad
from planning.trajectory import Plan, hover_plan
from tracking.nmpc import AttitudeSetpoint, NmpcConfig, NmpcTracker, SetpointLimits, validate_setpoint
from tracking.reference import vertical_plan

P = QuadrotorParams()
WEIGHT = P.mass_kg * P.gravity_mps2
HOVER_THR = 0.5


@lru_cache(maxsize=4)
def _tracker(model: str = "rate_lag") -> NmpcTracker:
    return NmpcTracker(P, NmpcConfig(model=model))  # type: ignore[arg-type]


def _fresh(model: str = "rate_lag") -> NmpcTracker:
    return NmpcTracker(P, NmpcConfig(model=model))  # type: ignore[arg-type]


def _cmd(sp: AttitudeSetpoint) -> AttitudeThrustCommand:
    thr = HOVER_THR * sp.thrust_n / WEIGHT  # linear map through hover (exact for Disturbances.none)
    return AttitudeThrustCommand(sp.q_enu_flu_wxyz, thr, sp.body_rate_flu_radps)


def _fly(tracker: NmpcTracker, x0: np.ndarray, seconds: float) -> tuple[np.ndarray, list]:
    """Closed loop on the mock's vehicle (PX4-like attitude controller), no disturbances, 50 Hz."""
    veh = VehicleSim(P, x0, np.random.default_rng(0), Disturbances.none(), HOVER_THR)
    xs, sps = [], []
    for k in range(round(seconds * 50)):
        sp = tracker.update(k * 0.02, veh.measured_state())
        veh.step(0.02, _cmd(sp))
        xs.append(veh.true_state)
        sps.append(sp)
    return np.array(xs), sps


def _assert_valid(sp: AttitudeSetpoint, limits: SetpointLimits) -> None:
    q = sp.q_enu_flu_wxyz
    assert np.all(np.isfinite(q)) and abs(float(np.linalg.norm(q)) - 1.0) < 1e-9
    assert tilt_rad(q) <= limits.max_tilt_rad + 1e-9
    assert math.isfinite(sp.thrust_n)
    assert limits.thrust_min_n <= sp.thrust_n <= limits.thrust_max_n
    assert np.all(np.isfinite(sp.body_rate_flu_radps))
    assert float(np.max(np.abs(sp.body_rate_flu_radps))) <= limits.max_rate_radps + 1e-12


@pytest.mark.parametrize("model", ["rate_lag", "rate", "full"])
def test_hover_equilibrium_holds(model: str) -> None:
    tr = _fresh(model)
    target = np.array([0.3, -0.2, 1.5])
    tr.set_plan(hover_plan(P, target, 10.0))
    xs, sps = _fly(tr, P.hover_state(target), 2.0)
    assert np.max(np.linalg.norm(xs[:, 0:3] - target, axis=1)) < 0.005
    assert max(math.degrees(tilt_rad(x[6:10])) for x in xs) < 0.5
    assert all(sp.status == "ok" for sp in sps)
    # the commanded thrust is the weight (level hover): an independent physics check
    assert sps[-1].thrust_n == pytest.approx(WEIGHT, rel=0.01)


def test_position_step_converges_without_overshoot() -> None:
    tr = _fresh()
    target = np.array([0.5, 0.0, 1.0])
    tr.set_plan(hover_plan(P, target, 10.0))
    xs, sps = _fly(tr, P.hover_state([0.0, 0.0, 1.0]), 3.0)
    assert np.max(xs[:, 0]) - 0.5 < 0.05  # overshoot below 10 % of the step
    assert np.linalg.norm(xs[-1, 0:3] - target) < 0.01
    assert np.max(np.abs(xs[:, 2] - 1.0)) < 0.05  # altitude held during the lateral move
    for sp in sps:
        _assert_valid(sp, tr.limits)
    # it did move: the tracker tilted towards +x (body z has a +x component early on)
    assert max(quat_to_rotmat(sp.q_enu_flu_wxyz)[0, 2] for sp in sps[:20]) > 0.05


def test_tracks_a_descent_plan() -> None:
    tr = _fresh()
    plan = vertical_plan(P, np.array([0.0, 0.0, 2.0]), 0.8, 3.0, end_vz_mps=-0.3)
    tr.set_plan(plan)
    xs, _ = _fly(tr, P.hover_state([0.0, 0.0, 2.0]), 3.0)
    ref = np.array([plan.sample((k + 1) * 0.02).state[0:3] for k in range(len(xs))])
    assert np.sqrt(np.mean(np.sum((xs[:, 0:3] - ref) ** 2, axis=1))) < 0.01


def test_plan_switch_without_jump() -> None:
    """Switching to a plan 0.3 m away moves the setpoint no more than an ordinary tick does, while
    a tracker started cold on the new plan would jump."""
    tr = _fresh()
    a = hover_plan(P, np.array([0.0, 0.0, 1.0]), 10.0)
    b = hover_plan(P, np.array([0.3, 0.0, 1.0]), 10.0)
    tr.set_plan(a)
    veh = VehicleSim(P, P.hover_state([0.0, 0.0, 1.0]), np.random.default_rng(0), Disturbances.none())
    prev = None
    for k in range(50):
        prev = tr.update(k * 0.02, veh.measured_state())
        veh.step(0.02, _cmd(prev))
    assert prev is not None
    t_sw = 50 * 0.02
    tr.set_plan(b, t_sw)
    x = veh.measured_state()
    sp = tr.update(t_sw, x)
    cold = _fresh()
    cold.set_plan(b)
    sp_cold = cold.update(t_sw, x)

    def jump_of(a: AttitudeSetpoint, b: AttitudeSetpoint) -> float:
        """Setpoint change: body-rate change (rad/s) + thrust change (N) + attitude change (rad)."""
        dq = 2 * math.acos(min(1.0, abs(float(np.dot(a.q_enu_flu_wxyz, b.q_enu_flu_wxyz)))))
        dw = float(np.linalg.norm(a.body_rate_flu_radps - b.body_rate_flu_radps))
        return dw + abs(a.thrust_n - b.thrust_n) + dq

    jump_cold = jump_of(sp_cold, prev)
    jump = jump_of(sp, prev)
    assert jump_cold > 0.5  # the test has teeth: a cold switch would jump
    assert jump < 0.25 * jump_cold
    # the blend keeps every tick-to-tick change small while the vehicle gets there
    last = sp
    worst = 0.0
    for k in range(150):
        sp = tr.update(t_sw + 0.02 * (k + 1), veh.measured_state())
        worst = max(worst, jump_of(sp, last))
        last = sp
        veh.step(0.02, _cmd(sp))
    assert worst < 0.5 * jump_cold
    assert np.linalg.norm(veh.true_state[0:3] - [0.3, 0.0, 1.0]) < 0.02


def test_falls_back_to_feed_forward_on_nonfinite_state() -> None:
    tr = _tracker()
    plan = vertical_plan(P, np.array([0.0, 0.0, 2.0]), 0.8, 3.0)
    tr.set_plan(plan)
    x = P.hover_state([0.0, 0.0, 2.0])
    x[3] = float("nan")
    sp = tr.update(1.0, x)
    assert sp.status == "fallback" and "nonfinite_state" in sp.events
    ref = plan.sample(1.0)
    assert sp.thrust_n == pytest.approx(float(ref.rotor_thrust_n.sum()), rel=1e-6)
    _assert_valid(sp, tr.limits)


def test_falls_back_when_the_qp_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    tr = _fresh()
    tr.set_plan(hover_plan(P, np.array([0.0, 0.0, 1.0]), 5.0))

    def broken(*_args: object) -> None:
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(tr, "_rti", broken)
    sp = tr.update(0.0, P.hover_state([0.0, 0.0, 1.0]))
    assert sp.status == "fallback" and "qp_failed" in sp.events
    assert sp.thrust_n == pytest.approx(WEIGHT, rel=1e-6)
    assert tr.stats.fallbacks == 1


def test_infeasible_tilt_is_caught() -> None:
    """Start far beyond the tilt limit: the QP cannot satisfy it; the output is still valid."""
    tr = _fresh()
    tr.set_plan(hover_plan(P, np.array([0.0, 0.0, 1.0]), 5.0))
    x = P.hover_state([0.0, 0.0, 1.0])
    ang = math.radians(85.0)
    x[6:10] = [math.cos(ang / 2), math.sin(ang / 2), 0.0, 0.0]
    sp = tr.update(0.0, x)
    _assert_valid(sp, tr.limits)


LIM = SetpointLimits.from_params(P, 35.0, 3.0)


def test_validate_repairs_everything() -> None:
    sp = validate_setpoint(
        0.0,
        np.array([np.nan, 0, 0, 0]),
        float("inf"),
        np.array([np.nan, 1, 2]),
        LIM,
        fallback_thrust_n=WEIGHT,
    )
    assert np.allclose(sp.q_enu_flu_wxyz, [1, 0, 0, 0])
    assert sp.thrust_n == pytest.approx(WEIGHT)
    assert np.allclose(sp.body_rate_flu_radps, 0.0)
    assert {"nonfinite_attitude", "nonfinite_thrust", "nonfinite_rate"} <= set(sp.events)


def test_validate_clamps_tilt_keeping_heading_and_direction() -> None:
    yaw = 0.7
    # 60 deg tilt about an axis, heading 0.7 rad
    qz = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    qx = np.array([math.cos(math.radians(30)), math.sin(math.radians(30)), 0, 0])
    from planning.model import quat_multiply

    q = quat_multiply(qz, qx)
    sp = validate_setpoint(0.0, q, 100.0, np.array([9.0, -9.0, 0.1]), LIM, fallback_thrust_n=WEIGHT)
    assert math.degrees(tilt_rad(sp.q_enu_flu_wxyz)) == pytest.approx(35.0, abs=0.1)
    z_in, z_out = quat_to_rotmat(q)[:, 2], quat_to_rotmat(sp.q_enu_flu_wxyz)[:, 2]
    # same horizontal direction of the thrust axis
    assert np.dot(z_in[:2], z_out[:2]) / np.linalg.norm(z_in[:2]) / np.linalg.norm(z_out[:2]) > 0.999
    x_out = quat_to_rotmat(sp.q_enu_flu_wxyz)[:, 0]
    assert math.atan2(x_out[1], x_out[0]) == pytest.approx(yaw, abs=0.05)
    assert sp.thrust_n == LIM.thrust_max_n and np.allclose(sp.body_rate_flu_radps, [3, -3, 0.1])
    assert {"clamped_tilt", "clamped_thrust", "clamped_rate"} <= set(sp.events)


def _random_plan(seed: int) -> Plan:
    rng = np.random.default_rng(seed)
    start = rng.uniform(-5, 5, 3)
    if seed % 2:
        return hover_plan(P, start, float(rng.uniform(0.5, 5)))
    return vertical_plan(P, start, float(start[2] + rng.uniform(-2, 2)), float(rng.uniform(1.5, 5)))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    pos=st.lists(st.floats(-50, 50), min_size=3, max_size=3),
    vel=st.lists(st.floats(-10, 10), min_size=3, max_size=3),
    quat=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: sum(v * v for v in q) > 1e-3),
    rate=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
    t=st.floats(-2, 10),
)
def test_every_setpoint_is_valid(seed: int, pos: list, vel: list, quat: list, rate: list, t: float) -> None:
    tr = _tracker()
    tr.set_plan(_random_plan(seed))
    x = np.array([*pos, *vel, *quat, *rate])
    for k in range(3):  # also exercise the warm start
        _assert_valid(tr.update(t + 0.02 * k, x), tr.limits)


def test_benchmark_timing_function_reports_percentiles() -> None:
    from tracking.benchmark import nmpc_timing

    tm = nmpc_timing(30)
    assert tm["ticks"] == 30 and tm["fallbacks"] == 0
    assert 0.0 < tm["p50"] <= tm["p99"] <= tm["max"]


def test_use_qp_data_refuses_a_function_that_does_not_match() -> None:
    import casadi as ca

    tr = _fresh()
    good = tr.qp_data_function
    w = ca.SX.sym("w", good.size1_in(0))
    p = ca.SX.sym("p", good.size1_in(1))
    h, g, a, c = good(w, p)
    wrong = ca.Function("qp_data", [w, p], [h, g * 1.001, a, c])
    with pytest.raises(ValueError):
        tr.use_qp_data(wrong)
    tr.use_qp_data(good)  # an equivalent one is accepted and the tracker still works
    tr.set_plan(hover_plan(P, np.array([0.0, 0.0, 1.0]), 5.0))
    assert tr.update(0.0, P.hover_state([0.0, 0.0, 1.0])).status == "ok"


def test_past_the_plans_end_the_reference_moves_on_for_a_bounded_time_then_holds_at_rest() -> None:
    """A plan that ended with no successor must not lead the vehicle on for ever: its reference
    follows the final velocity (the carrier's) and the post-plan descent for ``post_plan_max_s``,
    then holds that point at rest (genuine PX4: 60 s along a circling carrier's tangent ended 28 m
    away on the ground)."""
    p = QuadrotorParams()
    plan = hover_plan(p, np.array([0.0, 0.0, 2.0]), 1.0)
    plan.state[:, 3] = 1.0  # moving east at 1 m/s with the carrier (only the end matters here)
    plan.t0_s = 10.0
    tr = NmpcTracker(p, NmpcConfig(post_plan_descent_mps=0.2, post_plan_max_s=2.0))
    tr.set_plan(plan)
    end = plan.t0_s + plan.t_f_s
    r1 = tr.reference_at(end + 1.0)
    assert np.allclose(r1[0:3], [1.0, 0.0, 1.8]) and np.allclose(r1[3:6], [1.0, 0.0, -0.2])
    for dt in (2.5, 10.0, 60.0):
        r = tr.reference_at(end + dt)
        assert np.allclose(r[0:3], [2.0, 0.0, 1.6]) and np.allclose(r[3:6], 0.0), dt


@pytest.mark.parametrize("drag", [0.0, 1.0])
def test_past_the_plans_end_the_reference_is_steady_flight_not_the_last_rows_acceleration(
    drag: float,
) -> None:
    """A plan that ends in a turn (here a terminal plan on a circling carrier, tilted inwards at its
    end) leaves a reference past its end that moves straight and then rests: its attitude and
    thrusts must be those of that unaccelerated motion. With the last row's held, the closed form
    (feed-forward = the reference's acceleration) pushed a turn at a resting reference."""
    from companion.carrier_estimator import CarrierPrediction
    from companion.manoeuvres import terminal_descent_plan
    from tracking.fallback import ClosedFormTracker

    p = QuadrotorParams(drag_n_per_mps=drag)
    circle = CarrierPrediction(0.0, (1.5, 0.0, 2.0), (0.0, -1.0, 0.0), -0.67)
    plan, _ = terminal_descent_plan(
        p,
        np.array([0.1, 0.0, 0.8]),
        np.zeros(3),
        circle,
        np.zeros(3),
        0.0,
        0.3,
        end_height_m=0.5,
        dwell_s=0.6,
    )
    cf = ClosedFormTracker(p, SetpointLimits.from_params(p, 35.0, 3.0))
    tr = NmpcTracker(p, NmpcConfig(post_plan_descent_mps=0.0, post_plan_max_s=2.0))
    tr.set_plan(plan)
    end = plan.t0_s + plan.t_f_s
    last = tr.reference_at(end)
    assert np.linalg.norm(cf.reference_acceleration(last)) > 0.5  # the plan ends turning with the pad
    moving, resting = tr.reference_at(end + 1.0), tr.reference_at(end + 5.0)
    np.testing.assert_allclose(moving[3:6], last[3:6], atol=1e-12)  # straight on at the last velocity
    np.testing.assert_allclose(cf.reference_acceleration(moving), 0.0, atol=1e-9)
    np.testing.assert_allclose(cf.reference_acceleration(resting), 0.0, atol=1e-9)
    assert tilt_rad(resting[6:10]) < 1e-9 and np.allclose(resting[13:17], p.hover_rotor_thrust_n)
    assert np.allclose(resting[10:13], 0.0) and np.allclose(resting[3:6], 0.0)
    # the heading is the plan's, and nothing before the end changed
    from planning.geometry import yaw_from_quat

    assert math.isclose(yaw_from_quat(resting[6:10]), yaw_from_quat(last[6:10]), abs_tol=1e-9)
    mid = plan.t0_s + 0.5 * plan.t_f_s
    np.testing.assert_allclose(tr.reference_at(mid)[0:13], plan.sample(0.5 * plan.t_f_s).state, atol=1e-3)


def test_switch_offset_is_the_new_plans_start_against_the_reference_then() -> None:
    """``switch_offset``: the new plan's start minus the reference tracked at that time (what a
    replan resets of the tracking error), at the plan's ``t0_s`` when that is later than now."""
    tr = _fresh()
    b = dataclasses.replace(hover_plan(P, np.array([0.1, -0.05, 1.2]), 10.0), t0_s=1.05)
    assert tr.switch_offset(b, 1.0) is None  # nothing tracked yet
    tr.set_plan(hover_plan(P, np.array([0.0, 0.0, 1.0]), 10.0))
    off = tr.switch_offset(b, 1.0)
    assert off is not None and np.allclose(off, [0.1, -0.05, 0.2], atol=1e-9)


def test_looking_ahead_does_not_end_a_blend_the_ticks_before_it_need() -> None:
    """Sampling the reference (``reference_at``) changes nothing: a look past the blend's end (a
    replan's start, a switch offset) must not drop the blend for the times before it."""
    tr = _fresh()
    a = hover_plan(P, np.array([0.0, 0.0, 1.0]), 10.0)
    b = hover_plan(P, np.array([0.3, 0.0, 1.0]), 10.0)
    tr.set_plan(a)
    tr.set_plan(b, 1.0)
    mid = 1.0 + 0.5 * tr.config.plan_blend_s
    before = tr.reference_at(mid)[0]
    assert 0.05 < before < 0.25  # mid-blend
    assert tr.reference_at(1.0 + 3 * tr.config.plan_blend_s)[0] == pytest.approx(0.3)
    assert tr.reference_at(mid)[0] == pytest.approx(before, abs=1e-12)
