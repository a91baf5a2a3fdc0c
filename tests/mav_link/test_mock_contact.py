"""Contact model and carrier sim: touchdown vs crash cases, pad kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mav_link.mock.carrier import CarrierSim
from mav_link.mock.contact import check_contact
from planning.carrier import CircleCarrier, StaticCarrier
from planning.model import QuadrotorParams, quat_from_z_axis, quat_to_rotmat

P = QuadrotorParams()
PAD = np.array([1.0, 2.0, 3.0])
PAD_V = np.array([1.0, 0.0, 0.0])


def _state(
    rel_p: tuple[float, float, float], rel_v: tuple[float, float, float], tilt_deg: float = 0.0
) -> np.ndarray:
    x = P.hover_state(PAD + np.array(rel_p))
    x[3:6] = PAD_V + np.array(rel_v)
    t = math.radians(tilt_deg)
    x[6:10] = quat_from_z_axis([math.sin(t), 0.0, math.cos(t)])
    return x


def test_gentle_touchdown_from_above_is_touchdown() -> None:
    r = check_contact(_state((0.05, -0.05, -0.005), (0.0, 0.0, -0.3)), PAD, PAD_V, P)
    assert r.kind == "touchdown"
    assert r.relative_speed_mps == pytest.approx(0.3)
    assert r.horizontal_error_m == pytest.approx(math.hypot(0.05, 0.05))


def test_above_the_pad_is_no_contact() -> None:
    assert check_contact(_state((0.0, 0.0, 0.2), (0.0, 0.0, -2.0)), PAD, PAD_V, P).kind == "none"
    # far to the side, at pad height: nothing to hit
    assert check_contact(_state((3.0, 0.0, -0.02), (0.0, 0.0, 0.0)), PAD, PAD_V, P).kind == "none"


def test_too_fast_is_crash() -> None:
    r = check_contact(_state((0.0, 0.0, -0.01), (0.0, 0.0, -0.9)), PAD, PAD_V, P)
    assert r.kind == "crash" and "fast" in r.reason
    assert r.reason == "touchdown too fast (0.90 m/s, 0.00 across)"  # a sink, not a slide


def test_fast_horizontal_relative_speed_is_crash() -> None:
    # vertical speed gentle, but the lander still slides 0.8 m/s relative to the carrier
    r = check_contact(_state((0.0, 0.0, -0.01), (0.8, 0.0, -0.1)), PAD, PAD_V, P)
    assert r.kind == "crash" and "fast" in r.reason
    assert r.reason == "touchdown too fast (0.81 m/s, 0.80 across)"  # the slide, said
    assert len(f"crash: {r.reason}") <= 50  # whole in one STATUSTEXT


def test_too_tilted_is_crash() -> None:
    r = check_contact(_state((0.0, 0.0, -0.01), (0.0, 0.0, -0.2), tilt_deg=30.0), PAD, PAD_V, P)
    assert r.kind == "crash" and "tilted" in r.reason


def test_from_below_is_crash() -> None:
    # lander under the carrier, its top reaching the carrier's underside, moving up
    r = check_contact(_state((0.0, 0.0, -0.2), (0.0, 0.0, 0.3)), PAD, PAD_V, P)
    assert r.kind == "crash" and "below" in r.reason


def test_from_the_side_is_crash() -> None:
    # beside the pad, level with the carrier body, moving sideways into it
    r = check_contact(_state((0.35, 0.0, -0.08), (-0.3, 0.0, 0.0)), PAD, PAD_V, P)
    assert r.kind == "crash"


def test_off_pad_on_carrier_edge_is_crash() -> None:
    r = check_contact(_state((0.35, 0.0, -0.01), (0.0, 0.0, -0.2)), PAD, PAD_V, P)
    assert r.kind == "crash" and "off the pad" in r.reason


def test_non_finite_is_crash_never_touchdown() -> None:
    x = _state((0.0, 0.0, -0.01), (0.0, 0.0, -0.2))
    x[0] = np.nan
    assert check_contact(x, PAD, PAD_V, P).kind == "crash"


def test_leg_height_moves_the_contact_plane() -> None:
    x = _state((0.0, 0.0, 0.1), (0.0, 0.0, -0.2))
    assert check_contact(x, PAD, PAD_V, P).kind == "none"
    assert check_contact(x, PAD, PAD_V, P, leg_height_m=0.12).kind == "touchdown"


def test_carrier_sim_circle_kinematics_and_attitude() -> None:
    motion = CircleCarrier((1.0, 0.0, 0.5), 1.0, 1.0, 0.3)
    c = CarrierSim(motion, (0.0, 0.0, 0.1))
    t = 2.0
    x = c.state(t)
    assert np.allclose(x[0:3], motion.position_m(t))
    assert np.allclose(x[3:6], motion.velocity_mps(t))
    assert np.linalg.norm(x[3:6]) == pytest.approx(1.0)
    # body z along a + g: the tilt makes the centripetal acceleration 1 m/s^2
    z_b = quat_to_rotmat(x[6:10])[:, 2]
    a = motion.acceleration_mps2(t) + np.array([0.0, 0.0, 9.81])
    assert np.allclose(z_b, a / np.linalg.norm(a), atol=1e-9)
    # fixed heading, thrust direction turning at 1 rad/s about z: |omega| = 1 * sin(tilt)
    tilt = math.atan2(1.0, 9.81)
    assert np.linalg.norm(x[10:13]) == pytest.approx(math.sin(tilt), rel=0.02)
    assert np.allclose(c.pad_position_m(t), motion.position_m(t) + np.array([0.0, 0.0, 0.1]))
    _, v = c.pad_state(t)
    assert np.allclose(v, motion.velocity_mps(t))


def test_static_carrier_is_level_and_still() -> None:
    c = CarrierSim(StaticCarrier((0.0, 0.0, 3.0)))
    x = c.state(5.0)
    assert np.allclose(x[0:6], [0, 0, 3, 0, 0, 0])
    assert np.allclose(x[6:10], [1, 0, 0, 0]) and np.allclose(x[10:13], 0)


def test_carrier_deviation_is_smooth_with_the_requested_rms() -> None:
    motion = CircleCarrier((1.0, 0.0, 0.5), 1.0, 1.0, 0.3)
    c = CarrierSim(motion, deviation_std_m=0.3, rng=np.random.default_rng(4))
    ts = np.arange(0.0, 3000.0, 0.5)
    dev = np.array([c.position_m(float(t)) - motion.position_m(float(t)) for t in ts])
    assert np.sqrt(np.mean(dev[:, 0:2] ** 2, axis=0)) == pytest.approx([0.3, 0.3], rel=0.15)
    assert np.all(dev[:, 2] == 0.0)  # horizontal only
    # velocity and acceleration are the exact derivatives of the position
    t, h = 12.3, 1e-5
    v_num = (c.position_m(t + h) - c.position_m(t - h)) / (2 * h)
    a_num = (c.velocity_mps(t + h) - c.velocity_mps(t - h)) / (2 * h)
    assert np.allclose(c.velocity_mps(t), v_num, atol=1e-6)
    assert np.allclose(c.acceleration_mps2(t), a_num, atol=1e-5)
    assert np.allclose(c.state(t)[3:6], c.velocity_mps(t))
    assert np.allclose(c.pad_position_m(t), c.position_m(t))
    # the same rng seed gives the same wander; no deviation = exactly the reference
    c2 = CarrierSim(motion, deviation_std_m=0.3, rng=np.random.default_rng(4))
    assert np.array_equal(c2.position_m(7.0), c.position_m(7.0))
    c0 = CarrierSim(motion)
    assert np.array_equal(c0.position_m(7.0), motion.position_m(7.0))
    with pytest.raises(ValueError):
        CarrierSim(motion, deviation_std_m=float("nan"))
