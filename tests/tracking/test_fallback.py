"""The closed-form tracker (tracking.fallback): analytic cases, bounds, and closed loop against the
mock's PX4-like vehicle (true 6-DoF dynamics, attitude/rate controllers, motor lag, drag)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mav_link.mock.vehicle import AttitudeThrustCommand, Disturbances, VehicleSim
from planning.model import QuadrotorParams, tilt_rad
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
