"""The closed-form tracker (tracking.fallback): analytic cases, bounds, and closed loop against the
mock's PX4-like vehicle (true 6-DoF dynamics, attitude/rate controllers, motor lag, drag)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mav_link.mock.vehicle import AttitudeThrustCommand, Disturbances, Px4Gains, VehicleSim
from planning.model import QuadrotorParams, quat_from_z_axis, tilt_rad
from tracking.estimator import StateFilter
from tracking.fallback import ClosedFormTracker, FallbackGains
from tracking.nmpc import SetpointLimits

PARAMS = QuadrotorParams(
    mass_kg=1.0,
    inertia_kgm2=(0.025, 0.025, 0.030),
    arm_length_m=0.2,
    torque_coeff_m=0.02,
    rotor_thrust_min_n=0.2,
    rotor_thrust_max_n=5.0,
    body_rate_max_radps=1.0,
)
LIMITS = SetpointLimits.from_params(PARAMS, max_tilt_deg=35.0, max_rate_radps=3.0)
W = PARAMS.mass_kg * PARAMS.gravity_mps2


def _x(p: list[float], v: list[float] | None = None) -> np.ndarray:
    return PARAMS.hover_state(p) if v is None else np.concatenate([p, v, [1.0, 0, 0, 0], [0, 0, 0]])


def test_on_the_reference_it_commands_level_hover_at_the_weight() -> None:
    trk = ClosedFormTracker(PARAMS, LIMITS)
    sp = trk.update(0.0, _x([1.0, 2.0, 3.0]), [1.0, 2.0, 3.0], [0, 0, 0], [0, 0, 0], yaw_rad=0.0)
    assert sp.thrust_n == pytest.approx(W, rel=1e-12)
    assert np.allclose(sp.q_enu_flu_wxyz, [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    assert sp.events == ("closed_form",) and sp.status == "fallback"


def test_vertical_error_gives_the_pd_thrust_exactly() -> None:
    g = FallbackGains()
    trk = ClosedFormTracker(PARAMS, LIMITS, g)
    # 0.5 m low and sinking at 0.2 m/s: a = kp_z 0.5 + kd_z 0.2 (under max_accel)
    sp = trk.update(0.0, _x([0, 0, 1.5], [0, 0, -0.2]), [0, 0, 2.0], [0, 0, 0], [0, 0, 0], 0.0)
    assert sp.thrust_n == pytest.approx(PARAMS.mass_kg * (PARAMS.gravity_mps2 + g.kp_z * 0.5 + g.kd_z * 0.2))
    assert tilt_rad(sp.q_enu_flu_wxyz) == pytest.approx(0.0, abs=1e-12)


def test_bias_is_cancelled() -> None:
    trk = ClosedFormTracker(PARAMS, LIMITS)
    bias = np.array([0.5, 0.0, -0.3])  # wind pushing east, a heavier vehicle
    sp = trk.update(0.0, _x([0, 0, 2.0]), [0, 0, 2.0], [0, 0, 0], [0, 0, 0], 0.0, accel_bias=bias)
    f = PARAMS.mass_kg * np.array([-0.5, 0.0, PARAMS.gravity_mps2 + 0.3])
    assert sp.thrust_n == pytest.approx(float(np.linalg.norm(f)))
    z_axis = np.array(
        [2 * (sp.q_enu_flu_wxyz[1] * sp.q_enu_flu_wxyz[3] + sp.q_enu_flu_wxyz[0] * sp.q_enu_flu_wxyz[2])]
    )
    assert z_axis[0] < 0  # leans west, into the wind


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-50, 50), min_size=3, max_size=3),
    st.lists(st.floats(-20, 20), min_size=3, max_size=3),
    st.lists(st.floats(-30, 30), min_size=3, max_size=3),
    st.floats(-math.pi, math.pi),
)
def test_any_error_gives_a_setpoint_within_tilt_and_thrust_bounds(
    dp: list[float], dv: list[float], a_ref: list[float], yaw: float
) -> None:
    trk = ClosedFormTracker(PARAMS, LIMITS)
    sp = trk.update(0.0, _x([0, 0, 2.0]), np.add(dp, [0.0, 0.0, 2.0]), dv, a_ref, yaw)
    assert all(math.isfinite(v) for v in sp.q_enu_flu_wxyz) and math.isfinite(sp.thrust_n)
    assert tilt_rad(sp.q_enu_flu_wxyz) <= LIMITS.max_tilt_rad + 1e-9
    assert LIMITS.thrust_min_n <= sp.thrust_n <= LIMITS.thrust_max_n
    assert "clamped_tilt" not in sp.events  # it keeps inside the gate by construction
    # a target far below never commands less than the thrust that keeps a tenth of g: no free fall
    if dp[2] < -10:
        assert sp.thrust_n * math.cos(tilt_rad(sp.q_enu_flu_wxyz)) >= 0.1 * W - 1e-9


def _fly(
    x0: np.ndarray, target: list[float], seconds: float, dist: Disturbances, use_filter: bool, seed: int = 3
) -> tuple[np.ndarray, float]:
    """Fly the PX4-like mock vehicle to ``target`` with the closed-form tracker at 50 Hz."""
    rng = np.random.default_rng(seed)
    veh = VehicleSim(PARAMS, x0, rng, dist, hover_thrust_normalized=0.5)
    trk = ClosedFormTracker(PARAMS, LIMITS)
    filt = StateFilter(PARAMS.mass_kg, PARAMS.gravity_mps2)
    thrust_n = W
    max_tilt = 0.0
    for k in range(int(seconds * 50)):
        xm = veh.measured_state()
        xf = filt.update(k * 0.02, xm, thrust_n) if use_filter else xm
        bias = filt.bias if use_filter else None
        sp = trk.update(k * 0.02, xf, target, [0, 0, 0], [0, 0, 0], 0.0, accel_bias=bias)
        thrust_n = sp.thrust_n
        # nominal hover thrust 0.5 = nominal weight: newtons -> normalized as the service does
        veh.step(0.02, AttitudeThrustCommand(sp.q_enu_flu_wxyz, 0.5 * sp.thrust_n / W))
        max_tilt = max(max_tilt, tilt_rad(veh.true_state[6:10]))
    return veh.true_state, math.degrees(max_tilt)


def test_closed_loop_on_the_mock_vehicle_reaches_a_station_2_m_off_and_holds_it() -> None:
    x0 = np.concatenate([[0.0, 0.0, 3.0], [1.0, -0.5, -0.5], [1.0, 0, 0, 0], [0, 0, 0]])
    x, tilt = _fly(x0, [2.0, 0.0, 3.0], 10.0, Disturbances.none(), use_filter=False)
    assert np.linalg.norm(x[0:3] - [2.0, 0.0, 3.0]) < 0.05, x[0:3]
    assert np.linalg.norm(x[3:6]) < 0.05
    assert tilt <= 35.0 + 0.5


def test_with_mass_error_drag_and_wind_the_filter_bias_makes_it_offset_free() -> None:
    x0 = PARAMS.hover_state([0.0, 0.0, 3.0])
    dist = Disturbances(
        mass_error_fraction=0.10,
        drag_coeff_n_per_mps=0.6,
        wind_mean_enu_mps=(2.0, 0.0, 0.0),
        gust_std_mps=0.0,
    )
    x_pd, _ = _fly(x0, [0.0, 0.0, 3.0], 12.0, dist, use_filter=False)
    x_bias, _ = _fly(x0, [0.0, 0.0, 3.0], 12.0, dist, use_filter=True)
    err_pd = float(np.linalg.norm(x_pd[0:3] - [0.0, 0.0, 3.0]))
    err_bias = float(np.linalg.norm(x_bias[0:3] - [0.0, 0.0, 3.0]))
    assert err_pd > 0.15  # PD alone is pushed off by the wind and drag (measured 0.9 m; this can fail)
    assert err_bias < 0.08, (err_pd, err_bias)


DRAG_PARAMS = dataclasses.replace(PARAMS, drag_n_per_mps=1.0)  # PX4 SIH's SIH_KDV


def _circle_reference(t: float, radius_m: float = 1.0, omega_radps: float = 1.0) -> np.ndarray:
    """(17,) a reference on a level circle at 3 m, as the planner writes one: its thrust along its
    attitude is the specific force the motion needs under the model, drag included."""
    c, s = math.cos(omega_radps * t), math.sin(omega_radps * t)
    p = np.array([radius_m * c, radius_m * s, 3.0])
    v = radius_m * omega_radps * np.array([-s, c, 0.0])
    a = -(omega_radps**2) * np.array([p[0], p[1], 0.0])
    f = a + np.array([0.0, 0.0, DRAG_PARAMS.gravity_mps2]) - DRAG_PARAMS.drag_accel(v)
    q = quat_from_z_axis(f, 0.0)
    return np.concatenate([p, v, q, [0.0, 0.0, 0.0], np.full(4, DRAG_PARAMS.mass_kg * np.linalg.norm(f) / 4)])


def test_the_reference_acceleration_is_its_motion_not_its_thrust_and_on_it_the_setpoint_is_its_own() -> None:
    """With drag in the model a planned thrust already pushes against it: the tracker's feed-forward
    is the reference's motion (here centripetal), and on the reference it commands the reference's
    own thrust and attitude (counting the drag twice tilted it 45 deg off the circle's centre)."""
    lim = SetpointLimits.from_params(DRAG_PARAMS, max_tilt_deg=35.0, max_rate_radps=3.0)
    trk = ClosedFormTracker(DRAG_PARAMS, lim, FallbackGains(attitude_lead_s=0.0))
    r = _circle_reference(0.7)
    a = trk.reference_acceleration(r)
    assert np.allclose(a, -np.array([r[0], r[1], 0.0]), atol=1e-9)  # omega^2 r toward the centre
    sp = trk.update_on_reference(0.7, r[0:13], _circle_reference, 0.0)
    assert sp.thrust_n == pytest.approx(float(np.sum(r[13:17])), rel=1e-9)
    assert abs(float(np.dot(sp.q_enu_flu_wxyz, r[6:10]))) == pytest.approx(1.0, abs=1e-9)


def _fly_circle(lead_s: float) -> float:
    """RMS position error (m) flying the circle on the PX4-like mock vehicle with SIH's drag and
    attitude gain (MC_ROLL_P 4), closed form at 50 Hz, after a 5 s settling."""
    rng = np.random.default_rng(0)
    dist = Disturbances.none()  # the drag is the model's own (DRAG_PARAMS), as SIH's is
    x0 = _circle_reference(0.0)[0:13]
    veh = VehicleSim(
        DRAG_PARAMS, x0, rng, dist, hover_thrust_normalized=0.5, gains=Px4Gains(att_p=(4.0, 4.0, 2.8))
    )
    lim = SetpointLimits.from_params(DRAG_PARAMS, max_tilt_deg=35.0, max_rate_radps=3.0)
    trk = ClosedFormTracker(DRAG_PARAMS, lim, FallbackGains(attitude_lead_s=lead_s))
    errs = []
    for k in range(20 * 50):
        t = k * 0.02
        sp = trk.update_on_reference(t, veh.measured_state(), _circle_reference, 0.0)
        veh.step(0.02, AttitudeThrustCommand(sp.q_enu_flu_wxyz, 0.5 * sp.thrust_n / W))
        if t >= 5.0:
            errs.append(float(np.sum((veh.true_state[0:3] - _circle_reference(t + 0.02)[0:3]) ** 2)))
    return math.sqrt(float(np.mean(errs)))


def test_closed_loop_on_a_circling_reference_with_sih_drag_and_attitude_lag_it_stays_on_it() -> None:
    """The paper-4 carrier's circle (1 m, 1 m/s) on the mock vehicle with SIH's drag and attitude
    gain; the lead on PX4's attitude loop keeps it closer than none does."""
    with_lead, without = _fly_circle(0.2), _fly_circle(0.0)
    assert with_lead < 0.10, (with_lead, without)
    assert with_lead < 0.8 * without, (with_lead, without)
