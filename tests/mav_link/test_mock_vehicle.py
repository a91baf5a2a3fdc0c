"""VehicleSim: hover, attitude steps, rotor limits, determinism and independent physics checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mav_link.mock.vehicle import (
    AttitudeThrustCommand,
    Disturbances,
    VehicleSim,
    attitude_rate_setpoint,
    mix_airmode_disabled,
)
from planning.model import QuadrotorParams, quat_from_z_axis, quat_multiply, tilt_rad

P = QuadrotorParams()
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _sim(dist: Disturbances, z: float = 2.0, seed: int = 1, hover: float = 0.5) -> VehicleSim:
    return VehicleSim(P, P.hover_state([0.0, 0.0, z]), np.random.default_rng(seed), dist, hover)


def _att_err_deg(q: np.ndarray, qd: np.ndarray) -> float:
    d = abs(float(np.dot(q, qd)))
    return math.degrees(2 * math.acos(min(1.0, d)))


def test_hover_thrust_holds_altitude_without_disturbances() -> None:
    v = _sim(Disturbances.none())
    v.step(5.0, AttitudeThrustCommand(LEVEL, 0.5))
    x = v.true_state
    assert abs(x[2] - 2.0) < 1e-3
    assert np.linalg.norm(x[0:2]) < 1e-6
    assert np.linalg.norm(x[3:6]) < 1e-3


def test_hover_holds_with_motor_lag_and_drag_but_no_wind() -> None:
    v = _sim(Disturbances())  # default: drag 0.05, motor lag 30 ms, no wind/noise
    v.step(5.0, AttitudeThrustCommand(LEVEL, 0.5))
    assert abs(v.true_state[2] - 2.0) < 0.01


@pytest.mark.parametrize("mass_error", [-0.1, 0.0, 0.08])
def test_normalized_thrust_maps_hover_value_to_true_weight(mass_error: float) -> None:
    v = _sim(Disturbances(mass_error_fraction=mass_error), hover=0.45)
    w_true = P.mass_kg * (1 + mass_error) * P.gravity_mps2
    assert v.thrust_n_from_normalized(0.45) == pytest.approx(w_true, rel=1e-12)
    grid = np.linspace(0.0, 1.0, 101)
    t = np.array([v.thrust_n_from_normalized(float(g)) for g in grid])
    assert np.all(np.diff(t) >= 0.0)
    assert t.max() <= 4 * P.rotor_thrust_max_n + 1e-12
    assert t.min() >= 4 * P.rotor_thrust_min_n - 1e-12
    assert v.thrust_n_from_normalized(float("nan")) == pytest.approx(4 * P.rotor_thrust_min_n)


def test_vertical_acceleration_matches_newton() -> None:
    """Independent check: level, thrust 0.6 with hover 0.5 -> a = (1.2 W - W) / m = 0.2 g.

    The rotor command ramps over the first step (first-order hold), so the acceleration starts
    dt/2 late: z = a (t^2/2 - dt t/2 + dt^2/6), v = a (t - dt/2).
    """
    v = _sim(Disturbances.none())
    v.step(1.0, AttitudeThrustCommand(LEVEL, 0.6))
    a, t, dt = 0.2 * P.gravity_mps2, 1.0, v.dt_s
    assert v.true_state[2] - 2.0 == pytest.approx(a * (t * t / 2 - dt * t / 2 + dt * dt / 6), rel=1e-6)
    assert v.true_state[5] == pytest.approx(a * (t - dt / 2), rel=1e-6)


def test_integrator_is_the_shared_model_rk4() -> None:
    """Without drag the mock's step equals planning.model.rk4_step (numpy transcription)."""
    from mav_link.mock.vehicle import _rk4_function
    from planning.model import rk4_step

    rng = np.random.default_rng(2)
    x = P.hover_state([1.0, 2.0, 3.0])
    x[3:6] = rng.normal(size=3)
    q = rng.normal(size=4)
    x[6:10] = q / np.linalg.norm(q)
    x[10:13] = rng.normal(size=3)
    u0, u1 = rng.uniform(1.3, 4.0, 4), rng.uniform(1.3, 4.0, 4)
    f = _rk4_function(P, 0.0)
    got = np.asarray(f(np.concatenate([x, u0, u1, np.zeros(3), [0.002]]))).reshape(-1)
    assert np.allclose(got, rk4_step(x, u0, u1, 0.002, P), rtol=1e-12, atol=1e-12)


def test_drag_pulls_toward_wind_speed_exponentially() -> None:
    """Level hover in a steady 2 m/s east wind: v_e(t) = 2 (1 - exp(-c t / m))."""
    c = 0.2
    v = _sim(
        Disturbances(wind_mean_enu_mps=(2.0, 0.0, 0.0), drag_coeff_n_per_mps=c, motor_time_constant_s=0.0)
    )
    v.step(2.0, AttitudeThrustCommand(LEVEL, 0.5))
    expected = 2.0 * (1 - math.exp(-c * 2.0 / P.mass_kg))
    assert v.true_state[3] == pytest.approx(expected, rel=0.02)
    assert abs(v.true_state[4]) < 1e-3


def test_attitude_step_converges() -> None:
    v = _sim(Disturbances())
    qd = quat_from_z_axis([math.sin(math.radians(10)), 0.0, math.cos(math.radians(10))], 0.0)
    cmd = AttitudeThrustCommand(qd, 0.5)
    v.step(0.6, cmd)
    assert _att_err_deg(v.true_state[6:10], qd) < 1.0
    assert math.degrees(tilt_rad(v.true_state[6:10])) == pytest.approx(10.0, abs=0.5)
    v.step(0.4, cmd)
    assert np.linalg.norm(v.true_state[10:13]) < 0.05  # settled, no oscillation left


def test_yaw_step_converges_and_tilt_stays_small() -> None:
    v = _sim(Disturbances())
    qd = quat_from_z_axis([0.0, 0.0, 1.0], math.radians(45))
    cmd = AttitudeThrustCommand(qd, 0.5)
    max_tilt = 0.0
    for _ in range(100):
        v.step(0.05, cmd)
        max_tilt = max(max_tilt, tilt_rad(v.true_state[6:10]))
    assert _att_err_deg(v.true_state[6:10], qd) < 2.0
    assert math.degrees(max_tilt) < 2.0


def test_body_rate_feedforward_turns_the_vehicle() -> None:
    v = _sim(Disturbances.none())
    # desired attitude = current each step, plus a yaw rate feed-forward: the vehicle yaws
    for _ in range(50):
        v.step(0.02, AttitudeThrustCommand(v.true_state[6:10], 0.5, np.array([0.0, 0.0, 0.5])))
    assert v.true_state[12] == pytest.approx(0.5, abs=0.1)


def test_rotor_thrusts_never_exceed_limits_under_aggressive_commands() -> None:
    rng = np.random.default_rng(7)
    v = _sim(Disturbances.mild(), z=50.0)
    for _ in range(200):
        q = rng.normal(size=4)
        cmd = AttitudeThrustCommand(
            q / np.linalg.norm(q),
            float(rng.uniform(0, 1)),
            rng.normal(0, 3, 3) if rng.uniform() < 0.5 else None,
        )
        v.step(0.01, cmd)
        u = v.rotor_thrust_n
        assert np.all(u >= P.rotor_thrust_min_n - 1e-9)
        assert np.all(u <= P.rotor_thrust_max_n + 1e-9)
        assert np.all(np.isfinite(v.true_state))


def test_mixer_airmode_off_priorities() -> None:
    m_inv = np.linalg.inv(P.allocation_matrix())
    lo, hi = P.rotor_thrust_min_n, P.rotor_thrust_max_n
    w = P.mass_kg * P.gravity_mps2
    u = mix_airmode_disabled(np.array([w, 0.0, 0.0, 0.0]), m_inv, lo, hi)
    assert np.allclose(u, w / 4)
    # a wrench the rotors can make, whose roll/pitch part alone also fits (PX4 mixes yaw after
    # desaturating roll/pitch), is made exactly; any other keeps limits and never raises thrust
    rng = np.random.default_rng(5)
    exact = 0
    for _ in range(400):
        u_true = rng.uniform(lo, hi, 4)
        wrench = P.allocation_matrix() @ u_true
        u = mix_airmode_disabled(wrench, m_inv, lo, hi)
        assert np.all((u >= lo - 1e-12) & (u <= hi + 1e-12))
        assert (P.allocation_matrix() @ u)[0] <= wrench[0] + 1e-9
        u_rp = m_inv[:, 0:3] @ wrench[0:3]
        if np.all((u_rp >= lo) & (u_rp <= hi)):
            exact += 1
            assert np.allclose(u, u_true, atol=1e-9)
    assert exact > 100
    # a roll demand beyond what fits: thrust is never raised, roll keeps its sign, all in limits
    u = mix_airmode_disabled(np.array([w, 5.0, 0.0, 0.0]), m_inv, lo, hi)
    wrench = P.allocation_matrix() @ u
    assert np.all((u >= lo - 1e-12) & (u <= hi + 1e-12))
    assert wrench[0] <= w + 1e-9
    assert wrench[1] > 0.0
    # roll + yaw that cannot both fit: roll is kept, yaw gives way
    tau_roll = 0.6 * (w / 4 - lo) * 4 * P.l_tau_m
    u = mix_airmode_disabled(np.array([w, tau_roll, 0.0, 1.0]), m_inv, lo, hi)
    wrench = P.allocation_matrix() @ u
    assert wrench[1] == pytest.approx(tau_roll, rel=1e-6)
    assert 0.0 <= wrench[3] < 1.0


def test_attitude_law_zero_error_gives_zero_rate_and_sign_is_right() -> None:
    from mav_link.mock.vehicle import Px4Gains

    g = Px4Gains()
    assert np.allclose(attitude_rate_setpoint(LEVEL, LEVEL, g), 0.0)
    small_roll = np.array([math.cos(0.05), math.sin(0.05), 0.0, 0.0])  # +0.1 rad about body x
    rate = attitude_rate_setpoint(LEVEL, small_roll, g)
    assert rate[0] > 0 and abs(rate[1]) < 1e-9 and abs(rate[2]) < 1e-9
    # the same error seen from a yawed vehicle is the same body-frame rate
    yaw = np.array([math.cos(0.4), 0.0, 0.0, math.sin(0.4)])
    rate2 = attitude_rate_setpoint(yaw, quat_multiply(yaw, small_roll), g)
    assert np.allclose(rate, rate2, atol=1e-9)


def test_same_seed_same_run_and_other_seed_differs() -> None:
    def run(seed: int) -> np.ndarray:
        v = _sim(Disturbances.mild(), seed=seed)
        out = []
        for _ in range(20):
            v.step(0.05, AttitudeThrustCommand(LEVEL, 0.52))
            out.append(np.concatenate([v.true_state, v.measured_state()]))
        return np.array(out)

    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_measured_state_noise_has_configured_spread() -> None:
    v = _sim(Disturbances(pos_noise_std_m=0.1, motor_time_constant_s=0.0, drag_coeff_n_per_mps=0.0))
    samples = np.array([v.measured_state()[0:3] for _ in range(4000)])
    assert np.std(samples - v.true_state[0:3], axis=0) == pytest.approx([0.1] * 3, rel=0.08)
    q = v.measured_state()[6:10]
    assert np.linalg.norm(q) == pytest.approx(1.0)


def test_ground_holds_low_thrust_and_lifts_off_above_weight() -> None:
    v = VehicleSim(P, P.hover_state([1.0, 2.0, 0.0]), np.random.default_rng(0), Disturbances())
    assert v.on_ground
    v.step(1.0, None)
    assert v.true_state[2] == 0.0 and np.allclose(v.true_state[0:2], [1.0, 2.0])
    v.step(1.0, AttitudeThrustCommand(LEVEL, 0.4))
    assert v.true_state[2] == 0.0 and v.on_ground
    v.step(1.0, AttitudeThrustCommand(LEVEL, 0.65))
    assert not v.on_ground and v.true_state[2] > 0.3
    # falling back: motors at minimum, it lands and stays on the ground
    v.step(3.0, None)
    assert v.on_ground and v.true_state[2] == 0.0 and v.last_ground_impact_speed_mps > 0.5


def test_lock_to_moving_pad_follows_it() -> None:
    v = _sim(Disturbances())
    v.lock_to(lambda t: (np.array([t, 0.0, 3.0]), np.array([1.0, 0.0, 0.0])))
    v.step(1.0, AttitudeThrustCommand(LEVEL, 0.3))
    x = v.true_state
    assert x[0] == pytest.approx(v.t_s) and x[2] == 3.0 and x[3] == 1.0
    v.lock_to(None)
    assert not v.locked


def test_bad_inputs_are_rejected() -> None:
    with pytest.raises(ValueError):
        VehicleSim(P, np.full(13, np.nan), np.random.default_rng(0), Disturbances())
    with pytest.raises(ValueError):
        Disturbances(latency_s=-1.0)
    v = _sim(Disturbances.none())
    with pytest.raises(ValueError):
        v.step(float("inf"), None)
    v.step(0.1, AttitudeThrustCommand(np.array([np.nan, 0, 0, 0]), float("nan")))
    assert np.all(np.isfinite(v.true_state))


def test_step_advances_exactly_the_requested_time() -> None:
    """Non-multiples of dt end with a shorter step: the sim clock never drifts from the caller's."""
    v = _sim(Disturbances.none())
    for _ in range(7):
        v.step(0.0033, AttitudeThrustCommand(LEVEL, 0.6))
    assert v.t_s == pytest.approx(7 * 0.0033, abs=1e-12)
    # and the physics agrees with one fine-stepped run over the same span
    w = _sim(Disturbances.none())
    w.step(7 * 0.0033, AttitudeThrustCommand(LEVEL, 0.6))
    assert v.true_state[5] == pytest.approx(w.true_state[5], abs=1e-3)
    v.step(0.0, None)
    assert v.t_s == pytest.approx(7 * 0.0033, abs=1e-12)
