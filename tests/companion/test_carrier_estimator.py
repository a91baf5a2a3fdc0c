"""Carrier estimator: CV and CT tracks, latency compensation via timestamps, gating, pickling."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from companion.carrier_estimator import CarrierEstimator, CarrierFilterConfig, CarrierPrediction
from planning.carrier import CircleCarrier, ConstantVelocityCarrier


def feed(
    est: CarrierEstimator,
    motion,
    t_end: float,
    rng: np.random.Generator,
    *,
    hz: float = 30.0,
    delay=lambda rng: 0.0,
    pos_noise: float = 0.01,
    vel_noise: float = 0.02,
    boot0_s: float = 100.0,
) -> None:
    """Samples taken at t on the carrier (boot clock t + boot0), received at t + delay."""
    for k in range(int(t_end * hz) + 1):
        t = k / hz
        p = motion.position_m(t) + rng.normal(0, pos_noise, 3)
        v = motion.velocity_mps(t) + rng.normal(0, vel_noise, 3)
        est.update(t + delay(rng), p, v, time_boot_ms=round((t + boot0_s) * 1000))


def test_prediction_equals_the_circle_it_describes() -> None:
    c = CircleCarrier((1.0, 0.0, 0.5), 1.0, 1.0, 0.3, 1)
    t0 = 2.0
    pred = CarrierPrediction(t0, tuple(c.position_m(t0)), tuple(c.velocity_mps(t0)), omega_radps=1.0)
    for t in (2.0, 2.7, 4.0, 6.5):
        np.testing.assert_allclose(pred.position_m(t), c.position_m(t), atol=1e-12)
        np.testing.assert_allclose(pred.velocity_mps(t), c.velocity_mps(t), atol=1e-12)
        np.testing.assert_allclose(pred.acceleration_mps2(t), c.acceleration_mps2(t), atol=1e-12)
    cv = CarrierPrediction(0.0, (1.0, 2.0, 3.0), (0.5, -0.5, 0.1))
    np.testing.assert_allclose(cv.position_m(2.0), [2.0, 1.0, 3.2])
    np.testing.assert_allclose(cv.acceleration_mps2(2.0), 0.0)


@pytest.mark.parametrize("omega", [0.0, 1e-7, 0.67, -1.3])
def test_the_prediction_tracked_in_one_pass_is_the_prediction_point_by_point(omega: float) -> None:
    """``track`` (a terminal plan's 41 nodes in one call, inside a control tick) gives what
    position_m / velocity_mps / acceleration_mps2 give one time at a time, turning or straight."""
    pred = CarrierPrediction(3.0, (1.0, -2.0, 0.5), (0.4, -1.0, 0.2), omega)
    t = np.concatenate([np.linspace(-1.0, 6.0, 41), [3.0]])
    pos, vel, acc = pred.track(t)
    assert pos.shape == vel.shape == acc.shape == (len(t), 3)
    np.testing.assert_allclose(pos, [pred.position_m(tk) for tk in t], atol=1e-12)
    np.testing.assert_allclose(vel, [pred.velocity_mps(tk) for tk in t], atol=1e-12)
    np.testing.assert_allclose(acc, [pred.acceleration_mps2(tk) for tk in t], atol=1e-12)


def test_constant_velocity_track() -> None:
    motion = ConstantVelocityCarrier((0.0, 0.0, 2.0), (1.5, -0.5, 0.0))
    est = CarrierEstimator()
    feed(est, motion, 3.0, np.random.default_rng(1))
    pred = est.prediction()
    assert not est.turn_used()  # a straight line is not mistaken for a turn
    for dt in (0.0, 1.0, 3.0):
        t = 3.0 + dt
        assert np.linalg.norm(pred.position_m(t) - motion.position_m(t)) < 0.03 + 0.02 * dt
    assert np.sqrt(np.mean(np.square(est.stats.residual_pos_m))) < 0.05


def test_coordinated_turn_beats_constant_velocity_on_the_circle() -> None:
    motion = CircleCarrier((1.0, 0.0, 0.5), 1.0, 1.0, 0.0, 1)  # paper-4: 1 m/s on a 1 m circle
    rng = np.random.default_rng(2)
    auto = CarrierEstimator()
    cv = CarrierEstimator(CarrierFilterConfig(model="cv"))
    feed(auto, motion, 4.0, rng)
    feed(cv, motion, 4.0, np.random.default_rng(2))
    assert auto.turn_used() and auto.turn_rate_radps == pytest.approx(1.0, abs=0.1)
    t = 4.0 + 2.0
    err_ct = np.linalg.norm(auto.prediction().position_m(t) - motion.position_m(t))
    err_cv = np.linalg.norm(cv.prediction().position_m(t) - motion.position_m(t))
    assert err_ct < 0.25, err_ct
    assert err_cv > 1.0  # 2 s ahead on a 1 m circle a straight line is far off
    assert err_ct < 0.2 * err_cv


def test_a_slow_circle_is_flown_as_a_turn_once_its_turn_rate_has_held() -> None:
    """1 m/s on a 2.8 m circle (0.36 rad/s): the filter's own sigma of omega stays ~0.2 (its random
    walk), so 2 sigma never passes; a turn rate beyond min_turn_radps on one side for
    turn_confirm_s does, and the prediction then carries the centripetal acceleration."""
    motion = CircleCarrier((0.0, 0.0, 1.0), 2.8, 1.0, 0.0, -1)  # clockwise
    est = CarrierEstimator()
    feed(est, motion, 0.3, np.random.default_rng(5))
    assert not est.turn_used()  # not yet held long enough
    feed_from = 0.3
    rng = np.random.default_rng(6)
    for k in range(int(feed_from * 30) + 1, int(6.0 * 30) + 1):  # go on to 6 s
        t = k / 30.0
        est.update(
            t,
            motion.position_m(t) + rng.normal(0, 0.01, 3),
            motion.velocity_mps(t) + rng.normal(0, 0.02, 3),
            time_boot_ms=round((t + 100.0) * 1000),
        )
    sd = math.sqrt(est.cov[6, 6])
    assert abs(est.turn_rate_radps) < 2.0 * sd  # the old test alone would not use it
    assert est.turn_used() and est.turn_rate_radps == pytest.approx(-1.0 / 2.8, abs=0.05)
    pred = est.prediction()
    np.testing.assert_allclose(pred.acceleration_mps2(6.0), motion.acceleration_mps2(6.0), atol=0.06)
    # the same filter on a straight track at the same speed never holds a turn
    straight = CarrierEstimator()
    feed(straight, ConstantVelocityCarrier((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)), 6.0, np.random.default_rng(7))
    assert not straight.turn_used()


def test_latency_compensated_with_timestamps() -> None:
    """Samples received 80-120 ms late (jitter): the track is placed at the send times."""
    motion = ConstantVelocityCarrier((0.0, 0.0, 1.0), (2.0, 0.0, 0.0))
    est = CarrierEstimator()
    feed(
        est,
        motion,
        3.0,
        np.random.default_rng(3),
        delay=lambda r: 0.08 + r.uniform(0.0, 0.04),
        pos_noise=0.0,
        vel_noise=0.0,
    )
    # the filter time is the send time on our clock, offset by the smallest delay seen (~0.08 s)
    assert est.t_s == pytest.approx(3.0 + 0.08, abs=0.01)
    pred = est.prediction()
    # at "now" on our clock the prediction is where the carrier was ~the minimum delay ago, and
    # crucially it is not shifted by the jitter: error well below 2 m/s * 40 ms
    now = 3.0 + 0.12
    err = float(np.linalg.norm(pred.position_m(now) - motion.position_m(now - 0.08)))
    assert err < 0.04
    # without timestamps the jitter shows up in the residuals
    est2 = CarrierEstimator()
    rng = np.random.default_rng(3)
    for k in range(91):
        t = k / 30
        est2.update(t + 0.08 + rng.uniform(0, 0.04), motion.position_m(t), motion.velocity_mps(t), 0)
    assert np.mean(est2.stats.residual_pos_m[10:]) > 2.0 * np.mean(est.stats.residual_pos_m[10:])


@pytest.mark.parametrize("rate", [0.97, 1.0, 1.02])
def test_a_carrier_clock_slower_or_faster_than_ours_does_not_shift_the_track(rate: float) -> None:
    """PX4 SITL on a loaded host keeps time 1-3.5 % slower than the wall clock: the carrier's boot
    clock here runs at ``rate`` x ours, messages 20-40 ms late. The filter places samples at their
    send times on our clock all the same (the plain minimum of receive - boot over the 2 s window
    was then up to 60 ms old: a 3 % slow clock put the prediction 9 cm ahead at 1.5 m/s)."""
    motion = ConstantVelocityCarrier((0.0, 0.0, 1.0), (1.5, 0.0, 0.0))
    est = CarrierEstimator()
    rng = np.random.default_rng(7)
    hz, t_end = 30.0, 6.0
    for k in range(int(t_end * hz) + 1):
        t = k / hz
        boot_ms = round((100.0 + rate * t) * 1000)
        est.update(t + 0.02 + rng.uniform(0.0, 0.02), motion.position_m(t), motion.velocity_mps(t), boot_ms)
    assert est.clock_drift == pytest.approx(1.0 - rate, abs=0.005)
    now = t_end + 0.03
    # where the carrier was the least delay (20 ms) ago: within 2 cm, whichever the clock's rate
    err = float(np.linalg.norm(est.prediction().position_m(now) - motion.position_m(now - 0.02)))
    assert err < 0.02, err


def test_outliers_duplicates_stale_and_reset() -> None:
    motion = ConstantVelocityCarrier((0.0, 0.0, 1.0), (1.0, 0.0, 0.0))
    est = CarrierEstimator(CarrierFilterConfig(reset_after_rejects=4))
    feed(est, motion, 1.0, np.random.default_rng(4), boot0_s=0.0)
    n = est.stats.updates
    # one wild sample is gated out
    assert not est.update(1.05, np.array([10.0, 0, 1]), np.array([1.0, 0, 0]), 1050)
    assert est.stats.rejected_outliers == 1 and est.stats.updates == n
    # a repeated boot time (same sample via another message) is a duplicate
    assert not est.update(1.06, motion.position_m(1.0), motion.velocity_mps(1.0), 1000)
    assert est.stats.duplicates == 1
    # older than the filter: stale
    assert not est.update(1.07, motion.position_m(0.5), motion.velocity_mps(0.5), 500)
    assert est.stats.rejected_stale == 1
    # non-finite never enters
    assert not est.update(1.08, np.array([np.nan, 0, 0]), np.zeros(3), 1080)
    assert np.all(np.isfinite(est.s))
    # the carrier really moved (frame change): after 4 consistent rejections the filter restarts there
    for k in range(4):
        est.update(1.1 + 0.03 * k, np.array([20.0, 0, 1]), np.array([1.0, 0, 0]), 1100 + 30 * k)
    assert est.stats.resets == 1
    assert est.prediction().position_m(est.t_s)[0] == pytest.approx(20.0, abs=0.05)


def test_prediction_pickles_and_estimator_ages() -> None:
    est = CarrierEstimator()
    with pytest.raises(RuntimeError):
        est.prediction()
    assert est.age_s(5.0) == math.inf
    est.update(1.0, np.array([1.0, 2, 3]), np.zeros(3), 0)
    assert est.age_s(1.4) == pytest.approx(0.4)
    pred = est.prediction()
    back = pickle.loads(pickle.dumps(pred))
    assert back == pred
    np.testing.assert_allclose(back.position_m(3.0), [1.0, 2.0, 3.0])


def test_the_filters_measurement_noise_is_its_config() -> None:
    """0.3 m of white position noise: with the default 0.02 m the filter rejects and resets on it;
    configured to 0.3 m it takes the samples and its estimate is the better for it."""
    rng = np.random.default_rng(11)
    truth = ConstantVelocityCarrier((0.0, 0.0, 2.0), (1.0, 0.0, 0.0))
    t = np.arange(0.0, 20.0, 0.05)
    noise = rng.normal(0.0, 0.3, (len(t), 3))

    def fly(est: CarrierEstimator) -> float:
        errs = []
        for k, tk in enumerate(t):
            est.update(tk, truth.position_m(tk) + noise[k], truth.velocity_mps(tk))
            if tk > 5.0:
                errs.append(np.linalg.norm(est.prediction().position_m(tk) - truth.position_m(tk)))
        return float(np.sqrt(np.mean(np.square(errs))))

    tight = CarrierEstimator(CarrierFilterConfig(model="cv"))
    e_tight = fly(tight)
    assert tight.stats.rejected_outliers + tight.stats.resets > 20, tight.stats
    wide = CarrierEstimator(CarrierFilterConfig(model="cv", pos_std_m=0.3))
    e_wide = fly(wide)
    assert wide.stats.rejected_outliers + wide.stats.resets <= 2, wide.stats
    assert e_wide < 0.5 * e_tight, (e_tight, e_wide)
