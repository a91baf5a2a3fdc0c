"""Thrust map and hover-thrust estimator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracking.thrust import HoverThrustEstimator, ThrustMap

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
