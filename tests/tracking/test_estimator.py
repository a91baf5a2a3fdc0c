"""State filter (p, v, external acceleration) and the latency predictor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.model import QuadrotorParams, rk4_step
from tracking.estimator import FilterConfig, StateFilter, predict_ahead

P = QuadrotorParams()
G = P.gravity_mps2


def _noisy_flight(bias: np.ndarray, seconds: float, seed: int = 0):
    """Level hover thrust plus a constant external acceleration, integrated exactly (point mass)."""
    rng = np.random.default_rng(seed)
    x = P.hover_state([0.0, 0.0, 1.0])
    dt = 0.02
    for k in range(round(seconds / dt)):
        t = (k + 1) * dt
        x = x.copy()
        x[0:3] += x[3:6] * dt + 0.5 * bias * dt * dt
        x[3:6] += bias * dt
        meas = x.copy()
        meas[0:3] += rng.normal(0, 0.02, 3)
        meas[3:6] += rng.normal(0, 0.02, 3)
        yield t, x, meas


def test_filter_estimates_a_constant_external_acceleration() -> None:
    bias = np.array([0.3, -0.2, 0.1])
    f = StateFilter(P.mass_kg, G)
    raw_err, filt_err, b_hist = [], [], []
    for t, x, meas in _noisy_flight(bias, 8.0):
        est = f.update(t, meas, P.mass_kg * G)  # thrust = weight: the model predicts no motion
        if t > 4.0:
            raw_err.append(np.linalg.norm(meas[0:3] - x[0:3]))
            filt_err.append(np.linalg.norm(est[0:3] - x[0:3]))
            b_hist.append(f.bias.copy())
    # the estimate wanders (it is a random walk), its mean over the last 4 s is the bias
    assert np.mean(b_hist, axis=0) == pytest.approx(bias, abs=0.05)
    assert np.mean(filt_err) < 0.7 * np.mean(raw_err)  # it does filter


def test_filter_without_bias_keeps_it_zero_and_passes_attitude_through() -> None:
    f = StateFilter(P.mass_kg, G, FilterConfig(estimate_bias=False))
    last = None
    for t, _x, meas in _noisy_flight(np.array([0.3, 0.0, 0.0]), 2.0):
        last = f.update(t, meas, P.mass_kg * G)
        assert np.array_equal(last[6:13], meas[6:13])
    assert np.allclose(f.bias, 0.0)


def test_filter_ignores_nonfinite_measurements() -> None:
    f = StateFilter(P.mass_kg, G)
    x = P.hover_state([0, 0, 1])
    f.update(0.0, x, P.mass_kg * G)
    bad = x.copy()
    bad[0] = math.nan
    out = f.update(0.02, bad, P.mass_kg * G)
    assert f.p is not None and np.all(np.isfinite(f.p))
    assert out is not None


def test_predict_ahead_matches_the_shared_model() -> None:
    """Tilted, rotating, thrusting: compare with an RK4 integration of the shared dynamics."""
    x = P.hover_state([0.0, 0.0, 1.0])
    ang = math.radians(15)
    x[6:10] = [math.cos(ang / 2), 0.0, math.sin(ang / 2), 0.0]
    x[3:6] = [0.5, -0.2, 0.1]
    x[10:13] = [0.0, 0.4, 0.0]
    thrust = 8.0
    # shared model with the body rate held (zero torque: equal rotors) over 30 ms
    ref = x.copy()
    for _ in range(30):
        ref = rk4_step(ref, np.full(4, thrust / 4), np.full(4, thrust / 4), 0.001, P)
    out = predict_ahead(x, 0.03, thrust, P.mass_kg, G)
    assert out[0:3] == pytest.approx(ref[0:3], abs=5e-5)  # midpoint attitude: O(dt^3) error
    assert out[3:6] == pytest.approx(ref[3:6], abs=1e-4)
    assert out[6:10] == pytest.approx(ref[6:10], abs=1e-6)


def test_predict_ahead_free_fall_and_bias() -> None:
    x = P.hover_state([0.0, 0.0, 1.0])
    out = predict_ahead(x, 0.1, 0.0, P.mass_kg, G, np.array([1.0, 0.0, 0.0]))
    assert out[2] == pytest.approx(1.0 - 0.5 * G * 0.01)
    assert out[0] == pytest.approx(0.5 * 1.0 * 0.01)
    assert out[5] == pytest.approx(-G * 0.1)


def test_with_the_models_drag_the_bias_is_only_what_the_model_lacks() -> None:
    """A dragged vehicle (SIH's airframe) climbing and sliding on hover thrust, integrated with the
    shared model: a filter that knows the drag finds no external acceleration; one that does not
    puts the drag into its bias (which a drag-aware NMPC would then count twice)."""
    from planning.scenario import load_airframe

    p = load_airframe("px4-sih-quadx")
    x = p.hover_state([0.0, 0.0, 1.0])
    x[3:6] = [1.5, 0.0, 0.8]
    u = np.full(4, p.hover_rotor_thrust_n)
    knows, ignores = (
        StateFilter(p.mass_kg, p.gravity_mps2, drag_n_per_mps=p.drag_n_per_mps),
        StateFilter(p.mass_kg, p.gravity_mps2),
    )
    dt = 0.02
    for k in range(40):  # 0.8 s: the speed decays from 1.7 to 0.8 m/s
        x = rk4_step(x, u, u, dt, p)
        knows.update((k + 1) * dt, x, float(u.sum()))
        ignores.update((k + 1) * dt, x, float(u.sum()))
    assert np.linalg.norm(knows.bias) < 0.05
    assert ignores.bias[0] < -0.3 and ignores.bias[2] < -0.15  # the drag, seen as a disturbance
    # and the latency prediction with the drag matches the model
    ref = x.copy()
    for _ in range(50):
        ref = rk4_step(ref, u, u, 0.001, p)
    out = predict_ahead(x, 0.05, float(u.sum()), p.mass_kg, p.gravity_mps2, drag_n_per_mps=p.drag_n_per_mps)
    assert out[3:6] == pytest.approx(ref[3:6], abs=2e-3)
    off = predict_ahead(x, 0.05, float(u.sum()), p.mass_kg, p.gravity_mps2)
    assert np.linalg.norm(off[3:6] - ref[3:6]) > 5 * np.linalg.norm(out[3:6] - ref[3:6])


def _hold_flight(wind_accel: np.ndarray, drag_per_s: float, seconds: float, seed: int = 0):
    """A point mass held in position by a PD loop against a gusty external acceleration (wind's
    drag) plus the model's drag on its own velocity; the attitude is that of the thrust that makes
    the commanded horizontal acceleration while carrying the weight. Yields (t, q, v, external)."""
    from planning.model import quat_from_z_axis

    rng = np.random.default_rng(seed)
    p, v = np.zeros(3), np.zeros(3)
    dt = 0.01
    for k in range(round(seconds / dt)):
        t = (k + 1) * dt
        ext = wind_accel + np.r_[0.8 * math.sin(2.0 * t) + rng.normal(0, 0.3, 2), 0.0]  # gusts
        a_cmd = -2.0 * p - 1.8 * v
        a_cmd[2] = 0.0
        q = quat_from_z_axis(np.array([a_cmd[0], a_cmd[1], G]), 0.3)
        acc = a_cmd + ext - drag_per_s * v
        acc[2] = 0.0
        p, v = p + v * dt + 0.5 * acc * dt * dt, v + acc * dt
        yield t, q, v.copy(), ext


def test_hold_disturbance_finds_the_external_acceleration_from_attitude_and_velocity() -> None:
    """PX4's hold before engagement: the window's mean acceleration minus the thrust's, plus the
    model's own drag, is the external acceleration the filter should start from (here the mean of
    a gusty one over the last second, to within what the gusts do inside the window)."""
    from tracking.estimator import HoldDisturbance

    wind = np.array([1.6, -0.7, 0.0])
    hd = HoldDisturbance(G, drag_per_s=0.4)
    ext_hist: list[tuple[float, np.ndarray]] = []
    for t, q, v, ext in _hold_flight(wind, 0.4, 6.0):
        hd.push(t, q, v)
        ext_hist.append((t, ext))
        if t < 0.45:
            assert hd.value(t) is None  # the window is not covered yet
    est = hd.value(6.0)
    assert est is not None and est[2] == 0.0
    truth = np.mean([e for tt, e in ext_hist if tt >= 5.0], axis=0)
    np.testing.assert_allclose(est[0:2], truth[0:2], atol=0.05)
    # the attitude alone (without the velocity's change and the drag) is off by ~0.3 m/s^2 here
    from tracking.estimator import hold_thrust_accel_enu

    tail = [q for t, q, _, _ in _hold_flight(wind, 0.4, 6.0) if t >= 5.0]
    attitude_only = -np.mean([hold_thrust_accel_enu(q, G) for q in tail], axis=0)
    assert np.max(np.abs(attitude_only[0:2] - truth[0:2])) > 0.2
    assert hd.value(6.6) is None  # stale: nothing pushed for 0.6 s
    hd.push(6.7, np.array([1.0, 0.0, 0.0, 0.0]), np.array([2.5, 0.0, 0.0]))  # fast: not a hold
    assert hd.value(6.7) is None
