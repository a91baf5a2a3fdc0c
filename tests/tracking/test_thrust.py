"""Thrust map and hover-thrust estimator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tracking.thrust import HoverEstimatorConfig, HoverThrustEstimator, ThrustMap, VerticalAccelEstimator

W = 0.68 * 9.81


def test_linear_map_goes_through_zero_and_hover() -> None:
    m = ThrustMap(hover_thrust_normalized=0.4, weight_n=W)
    assert m.normalized_from_newtons(W) == pytest.approx(0.4)
    assert m.normalized_from_newtons(0.0) == 0.0
    assert m.normalized_from_newtons(W / 2) == pytest.approx(0.2)
    assert m.newtons_from_normalized(1.0) == pytest.approx(W / 0.4)


def test_clipped_to_unit_interval_and_nonfinite_goes_to_hover() -> None:
    m = ThrustMap(hover_thrust_normalized=0.5, weight_n=W)
    assert m.normalized_from_newtons(10 * W) == 1.0
    assert m.normalized_from_newtons(-3.0) == 0.0
    assert m.normalized_from_newtons(float("nan")) == 0.5
    assert m.normalized_from_newtons(float("inf")) == 0.5


def test_quadratic_curve_matches_px4_formula() -> None:
    k = 0.3
    m = ThrustMap(hover_thrust_normalized=0.45, weight_n=W, motor_curve_k=k)
    t_full = W / ((1 - k) * 0.45 + k * 0.45**2)
    for thr in (0.0, 0.1, 0.45, 0.7, 1.0):
        expected = t_full * ((1 - k) * thr + k * thr**2)
        assert m.newtons_from_normalized(thr) == pytest.approx(expected)
    assert m.normalized_from_newtons(W) == pytest.approx(0.45)


@settings(max_examples=60, deadline=None)
@given(
    hover=st.floats(0.1, 0.9),
    k=st.floats(0.0, 1.0),
    thr=st.floats(0.0, 1.0),
)
@example(hover=0.5, k=1.0, thr=0.0)  # found by CI: the quadratic curve's inverse at zero was 0 / 0
def test_round_trip_and_monotone(hover: float, k: float, thr: float) -> None:
    m = ThrustMap(hover_thrust_normalized=hover, weight_n=W, motor_curve_k=k)
    assert m.normalized_from_newtons(m.newtons_from_normalized(thr)) == pytest.approx(thr, abs=1e-9)
    assert m.newtons_from_normalized(min(thr + 0.01, 1.0)) >= m.newtons_from_normalized(thr)


def test_rejects_bad_config() -> None:
    with pytest.raises(ValueError):
        ThrustMap(hover_thrust_normalized=1.2, weight_n=W)
    with pytest.raises(ValueError):
        ThrustMap(hover_thrust_normalized=0.5, weight_n=-1.0)
    with pytest.raises(ValueError):
        ThrustMap(hover_thrust_normalized=0.5, weight_n=W, motor_curve_k=2.0)


@pytest.mark.parametrize("k", [0.0, 0.4])
def test_estimator_converges_to_true_hover_from_noisy_acceleration(k: float) -> None:
    """Simulate a vehicle whose true hover thrust is 0.55 while the estimate starts at 0.5."""
    rng = np.random.default_rng(3)
    true_hover = 0.55
    truth = ThrustMap(hover_thrust_normalized=true_hover, weight_n=W, motor_curve_k=k)
    est = HoverThrustEstimator(ThrustMap(0.5, W, motor_curve_k=k))
    g, mass = 9.81, 0.68
    for _ in range(1500):  # 30 s at 50 Hz
        thr = float(rng.uniform(0.4, 0.7))
        tilt = float(rng.uniform(0.0, 0.3))
        az = truth.newtons_from_normalized(thr) * math.cos(tilt) / mass - g
        est.update(thr, az + float(rng.normal(0.0, 0.3)), tilt, 0.02)
    assert est.hover_thrust_normalized == pytest.approx(true_hover, abs=0.01)
    assert est.updates > 1000


def test_estimator_on_a_dragged_vehicle_is_right_only_when_told_the_drag() -> None:
    """A 1 kg vehicle with 1 N/(m/s) drag (PX4 SIH) and true hover thrust 0.5, descending and
    climbing at up to 1.8 m/s: told the drag, the estimate stays at 0.5; left out, steady descents
    read as a low hover thrust (the 0.42 the px4-sih mock showed)."""
    rng = np.random.default_rng(4)
    truth = ThrustMap(0.5, 9.81)
    told, blind = HoverThrustEstimator(ThrustMap(0.5, 9.81)), HoverThrustEstimator(ThrustMap(0.5, 9.81))
    g, mass, k = 9.81, 1.0, 1.0
    for i in range(1500):
        vz = -1.8 if i < 1000 else 1.0 * math.sin(i / 50.0)  # a long descent, then some of both
        thr = float(rng.uniform(0.35, 0.6))
        drag = -k * vz / mass
        az = truth.newtons_from_normalized(thr) / mass - g + drag
        told.update(thr, az, 0.0, 0.02, drag_accel_mps2=drag)
        blind.update(thr, az, 0.0, 0.02)
        if i == 999:
            assert blind.hover_thrust_normalized < 0.45  # biased low by the descent's drag
    assert told.hover_thrust_normalized == pytest.approx(0.5, abs=0.005)


def test_estimator_ignores_garbage_and_stays_bounded() -> None:
    est = HoverThrustEstimator(ThrustMap(0.5, W))
    for az in (float("nan"), float("inf"), -9.81, -30.0):
        assert not est.update(0.5, az, 0.0, 0.02)
    assert not est.update(0.5, 0.0, math.radians(80), 0.02)  # too tilted
    assert est.hover_thrust_normalized == 0.5
    # a long run of measurements implying a huge hover thrust is clamped to the bounds
    for _ in range(5000):
        est.update(0.95, -5.0, 0.0, 0.02)
    assert 0.1 <= est.hover_thrust_normalized <= 0.9
    assert est.thrust_map.hover_thrust_normalized == est.hover_thrust_normalized


def test_estimate_never_leaves_the_band_around_the_nominal_hover_thrust() -> None:
    """Starved-CPU samples saying 'hover is 0.25' (as seen on a loaded machine) cannot drag the
    estimate below nominal - band: the vehicle keeps enough thrust to hold its height."""
    est = HoverThrustEstimator(ThrustMap(0.5, W), config=HoverEstimatorConfig(band=0.12, gate_sigma=1e9))
    assert est.bounds == pytest.approx((0.38, 0.62))
    for _ in range(5000):  # thrust 0.5 with +9.8 m/s^2 upward: implies hover 0.25
        est.update(0.5, 9.81, 0.0, 0.02)
    assert est.hover_thrust_normalized == pytest.approx(0.38)
    assert est.updates > 0


def test_frozen_estimator_ignores_samples() -> None:
    est = HoverThrustEstimator(ThrustMap(0.5, W))
    est.frozen = True
    assert not est.update(0.6, 0.0, 0.0, 0.02)  # would say hover = 0.6
    assert est.hover_thrust_normalized == 0.5 and est.updates == 0
    est.frozen = False
    assert est.update(0.55, 0.0, 0.0, 0.02)
    assert est.hover_thrust_normalized > 0.5


def test_vertical_accel_on_the_vehicle_clock_is_exact_under_receive_jitter() -> None:
    """A constant 1.5 m/s^2 climb sampled by PX4 every 20 ms, received with 0-60 ms of jitter, in
    bursts, duplicated and reordered: on the vehicle's clock the slope is exact; on the receive
    clock (what v0.1 did) it is far off."""
    rng = np.random.default_rng(5)
    a_true = 1.5
    t_px4 = np.arange(200) * 0.02
    vz = a_true * t_px4
    rx = t_px4 + rng.uniform(0.0, 0.06, t_px4.size)  # when the busy companion got to each one
    order = np.argsort(rx)
    est_px4 = VerticalAccelEstimator()
    est_rx = VerticalAccelEstimator()
    got_px4, got_rx = [], []
    for i in order:
        for _ in range(1 + (i % 7 == 0)):  # every 7th sample arrives twice
            s1 = est_px4.push(float(t_px4[i]), float(vz[i]), 0.5)
            if s1 is not None:
                got_px4.append(s1.accel_z_mps2)
            s2 = est_rx.push(float(rx[i]), float(vz[i]), 0.5)
            if s2 is not None:
                got_rx.append(s2.accel_z_mps2)
    assert est_px4.dropped > 0  # duplicates and late (reordered) samples were dropped
    assert np.allclose(got_px4, a_true, atol=1e-9)
    assert float(np.max(np.abs(np.asarray(got_rx) - a_true))) > 0.5  # the receive clock misleads


def test_vertical_accel_restarts_after_a_gap_and_rejects_nonfinite() -> None:
    est = VerticalAccelEstimator(window=3, min_span_s=0.01, max_gap_s=0.5)
    assert est.push(0.0, 0.0, 0.5) is None
    assert est.push(0.02, 0.02, 0.5) is None
    s = est.push(0.04, 0.04, 0.5)
    assert s is not None and s.accel_z_mps2 == pytest.approx(1.0)
    assert est.push(2.0, 5.0, 0.5) is None  # 2 s gap: the window starts again
    assert est.push(float("nan"), 0.0, 0.5) is None and est.dropped == 1
