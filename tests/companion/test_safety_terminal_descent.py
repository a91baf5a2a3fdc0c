"""Terminal descent (the last metres relative to the predicted pad) and the go-around climb:
checked against their definitions independently (finite differences, end conditions)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.carrier_estimator import CarrierPrediction
from companion.manoeuvres import quintic_plan, terminal_descent_plan
from planning.model import QuadrotorParams, quat_to_rotmat

P = QuadrotorParams()
CIRCLE = CarrierPrediction(2.0, (1.0, 0.0, 0.5), (0.0, 1.0, 0.0), omega_radps=1.0)


@pytest.mark.parametrize(
    ("rel_p", "rel_v"),
    [
        ((0.1, 0.1, 0.8), (0.5, -0.3, -2.0)),
        ((0.0, 0.0, 1.2), (0.0, 0.0, -0.3)),
        ((0.4, -0.2, 0.9), (-1, 0.5, -1.2)),
    ],
)
def test_terminal_descent_lands_on_the_moving_pad(rel_p: tuple, rel_v: tuple) -> None:
    t0 = 2.0
    pl, violation = terminal_descent_plan(P, np.array(rel_p), np.array(rel_v), CIRCLE, np.zeros(3), t0, 0.3)
    assert violation == 0.0
    t_abs = t0 + pl.t_s
    pad = np.array([CIRCLE.position_m(t) for t in t_abs])
    pad_v = np.array([CIRCLE.velocity_mps(t) for t in t_abs])
    rel = pl.state[:, 0:3] - pad
    # starts at the given relative state, ends on the pad centre, gently, moving with the carrier
    np.testing.assert_allclose(rel[0], rel_p, atol=1e-9)
    np.testing.assert_allclose(pl.state[0, 3:6] - pad_v[0], rel_v, atol=1e-9)
    np.testing.assert_allclose(rel[-1], 0.0, atol=1e-9)
    np.testing.assert_allclose(pl.state[-1, 3:6] - pad_v[-1], [0.0, 0.0, -0.15], atol=1e-9)
    assert np.min(rel[:-1, 2]) > -1e-6  # never below the pad plane
    assert pl.t_f_s >= rel_p[2] / 0.5 - 1e-9  # mean descent no faster than 0.5 m/s
    # velocity is the derivative of position (central differences on the node grid)
    dt = np.diff(pl.t_s)
    vmid = np.diff(pl.state[:, 0:3], axis=0) / dt[:, None]
    np.testing.assert_allclose(vmid, 0.5 * (pl.state[1:, 3:6] + pl.state[:-1, 3:6]), atol=5e-3)
    # attitude and thrust give the plan's acceleration: R e_z T / m - g = dv/dt
    acc = np.diff(pl.state[:, 3:6], axis=0) / dt[:, None]
    for k in range(5, 35, 5):
        thrust = pl.rotor_thrust_n[k].sum()
        a_model = quat_to_rotmat(pl.state[k, 6:10])[:, 2] * thrust / P.mass_kg - np.array(
            [0, 0, P.gravity_mps2]
        )
        np.testing.assert_allclose(a_model, 0.5 * (acc[k - 1] + acc[k]), atol=0.15)


def test_terminal_descent_aligns_over_the_pad_then_descends_and_keeps_the_hold_envelope() -> None:
    """Horizontally the quintic ends ALIGN_FRACTION into the descent (then at rest over the pad
    centre, relative to it); vertically it goes on to touchdown. With a hold envelope, every point
    of the chosen descent is safe to be held (and it is no shorter than without one)."""
    from companion.manoeuvres import ALIGN_FRACTION
    from companion.safety import HoldEnvelope, hold_impact_speed_mps

    t0 = 2.0
    rel_p, rel_v = np.array([0.4, -0.2, 1.0]), np.array([-0.5, 0.3, 0.5])  # climbing in, off centre
    free, _ = terminal_descent_plan(P, rel_p, rel_v, CIRCLE, np.zeros(3), t0, 0.3)
    env = HoldEnvelope(hold_s=1.2, impact_mps=1.0)
    pl, violation = terminal_descent_plan(P, rel_p, rel_v, CIRCLE, np.zeros(3), t0, 0.3, hold=env)
    assert violation == 0.0 and pl.t_f_s > free.t_f_s
    t_abs = t0 + pl.t_s
    pad = np.array([CIRCLE.position_m(t) for t in t_abs])
    pad_v = np.array([CIRCLE.velocity_mps(t) for t in t_abs])
    rel, rel_vel = pl.state[:, 0:3] - pad, pl.state[:, 3:6] - pad_v
    late = pl.t_s >= ALIGN_FRACTION * pl.t_f_s
    np.testing.assert_allclose(rel[late, 0:2], 0.0, atol=1e-9)
    np.testing.assert_allclose(rel_vel[late, 0:2], 0.0, atol=1e-9)
    assert np.all(np.diff(rel[late, 2]) < 0)  # still going down after the alignment
    # every point held: relative height, sink and acceleration (finite differences of the plan)
    acc = np.gradient(rel_vel[:, 2], pl.t_s)
    held = zip(rel[:-1, 2], rel_vel[:-1, 2], acc[:-1], strict=True)
    worst = max(hold_impact_speed_mps(float(h), float(v), float(a), env) for h, v, a in held)
    assert worst <= env.impact_mps + 0.05


def test_through_the_alignment_gate_the_descent_is_over_the_centre_before_the_gate() -> None:
    """``align_above_m``: the horizontal quintic ends ALIGN_SETTLE_S before the reference passes
    the gate's check height, so the vehicle meets the gate over the centre and at rest across
    the pad (without it, from this start, the reference itself is still off and moving there)."""
    from companion.manoeuvres import ALIGN_SETTLE_S

    t0, gate_h = 2.0, 0.3
    rel_p, rel_v = np.array([0.7, 0.1, 1.3]), np.array([0.8, 0.0, -0.6])  # moving away from the centre
    base, _ = terminal_descent_plan(P, rel_p, rel_v, CIRCLE, np.zeros(3), t0, 0.3)
    pl, violation = terminal_descent_plan(P, rel_p, rel_v, CIRCLE, np.zeros(3), t0, 0.3, align_above_m=gate_h)
    assert violation == 0.0

    def at_gate(plan):  # relative position and velocity where the reference first reaches gate_h
        t_abs = t0 + plan.t_s
        rel = plan.state[:, 0:3] - np.array([CIRCLE.position_m(t) for t in t_abs])
        rel_vel = plan.state[:, 3:6] - np.array([CIRCLE.velocity_mps(t) for t in t_abs])
        k = int(np.argmax(rel[:, 2] <= gate_h))
        return plan.t_s[k], rel[k], rel_vel[k], plan.t_s, rel

    tg, p_gate, v_gate, ts, rel = at_gate(pl)
    np.testing.assert_allclose(p_gate[0:2], 0.0, atol=1e-6)
    np.testing.assert_allclose(v_gate[0:2], 0.0, atol=1e-6)
    # over the centre already ALIGN_SETTLE_S before (up to one node of the plan's grid)
    settled = ts >= tg - ALIGN_SETTLE_S + (ts[1] - ts[0])
    np.testing.assert_allclose(rel[settled, 0:2], 0.0, atol=1e-6)
    _, p_base, v_base, _, _ = at_gate(base)
    assert np.linalg.norm(p_base[0:2]) > 0.02 and np.linalg.norm(v_base[0:2]) > 0.1
    np.testing.assert_allclose(rel[-1], 0.0, atol=1e-9)  # and it still ends on the pad centre
    # a start below the gate height keeps the usual horizontal end
    low = np.array([0.1, 0.0, 0.25])
    a, _ = terminal_descent_plan(P, low, np.zeros(3), CIRCLE, np.zeros(3), t0, 0.3, align_above_m=gate_h)
    b, _ = terminal_descent_plan(P, low, np.zeros(3), CIRCLE, np.zeros(3), t0, 0.3)
    np.testing.assert_allclose(a.state, b.state, atol=1e-12)


def test_terminal_descent_prefers_a_duration_within_the_tilt_bound() -> None:
    """1 m behind a pad that moves at 0.84 m/s: the quickest flyable quintic tilts the thrust 14
    deg (paper-4's vehicle); with ``max_tilt_deg`` = 10 the chosen one stays within it (longer)."""
    from planning.carrier import ConstantVelocityCarrier

    car = ConstantVelocityCarrier((0.0, 0.0, 2.0), (0.84, 0.0, 0.0))
    rel_p, rel_v = np.array([-1.0, 0.1, 1.2]), np.array([-0.3, 0.0, -0.6])

    def tilt_deg(pl: object) -> float:
        z = np.array([quat_to_rotmat(q)[:, 2] for q in pl.state[:, 6:10]])  # type: ignore[attr-defined]
        return float(np.degrees(np.max(np.arccos(np.clip(z[:, 2], -1.0, 1.0)))))

    free, v0 = terminal_descent_plan(P, rel_p, rel_v, car, np.zeros(3), 0.0, 0.0)
    bound, v1 = terminal_descent_plan(P, rel_p, rel_v, car, np.zeros(3), 0.0, 0.0, max_tilt_deg=10.0)
    assert v0 == 0.0 and v1 == 0.0
    assert tilt_deg(free) > 10.0 >= tilt_deg(bound) - 1e-6
    assert bound.t_f_s > free.t_f_s


def test_go_around_climbs_rest_to_rest() -> None:
    x0 = P.hover_state([0.0, 0.0, 1.0])
    x0[3:6] = [0.5, 0.0, -1.0]  # descending when the go-around starts
    pl = quintic_plan(P, x0, np.array([1.0, 2.0, 2.5]), 2.5, 10.0)
    np.testing.assert_allclose(pl.state[0, 0:6], x0[0:6], atol=1e-9)
    np.testing.assert_allclose(pl.state[-1, 0:3], [1.0, 2.0, 2.5], atol=1e-9)
    np.testing.assert_allclose(pl.state[-1, 3:6], 0.0, atol=1e-9)
    assert pl.t0_s == 10.0 and pl.usable
    assert np.all(pl.rotor_thrust_n >= P.rotor_thrust_min_n) and np.all(
        pl.rotor_thrust_n <= P.rotor_thrust_max_n
    )


@pytest.mark.parametrize("rel_v", [(0.0, 0.0, 0.8), (0.3, 0.0, -0.2), (0.0, 0.0, -1.5)])
def test_terminal_descent_needs_no_thrust_beyond_the_rotor_bounds(rel_v: tuple) -> None:
    """Rising into the cone (the paper-2 approach from below) the sink must not ask for less thrust
    than the rotors give: the needed collective thrust m |a + g| (finite differences of the plan's
    velocity) stays within 4 (T_min + margin) .. 4 (T_max - margin)."""
    margin = 0.3
    static = CarrierPrediction(0.0, (1.0, 0.0, 0.5), (0.0, 0.0, 0.0))
    pl, violation = terminal_descent_plan(
        P, np.array([0.05, 0.0, 0.85]), np.array(rel_v), static, np.zeros(3), 0.0, 0.0, rotor_margin_n=margin
    )
    assert violation == 0.0
    acc = np.diff(pl.state[:, 3:6], axis=0) / np.diff(pl.t_s)[:, None]
    need = P.mass_kg * np.linalg.norm(acc + np.array([0.0, 0.0, P.gravity_mps2]), axis=1)
    lo, hi = 4 * (P.rotor_thrust_min_n + margin), 4 * (P.rotor_thrust_max_n - margin)
    assert need.min() >= lo - 0.1 and need.max() <= hi + 0.1, (need.min(), need.max(), pl.t_f_s)
    np.testing.assert_allclose(pl.state[-1, 0:3], [1.0, 0.0, 0.5], atol=1e-9)


def test_terminal_descent_coming_in_too_fast_reports_the_violation() -> None:
    """The relative state of a crash seen in SITL (1.16 m above the pad, 3.4 m/s sideways, 2.35 m/s
    down): no quintic within the limits exists, and the violation says so (the service refuses it
    and goes around). A gentle entry has none."""
    static = CarrierPrediction(0.0, (1.0, 0.0, 0.5), (0.0, 0.0, 0.0))
    _, bad = terminal_descent_plan(
        P,
        np.array([0.86, 0.59, 1.16]),
        np.array([-2.25, -2.52, -2.35]),
        static,
        np.zeros(3),
        0.0,
        0.0,
        rotor_margin_n=0.3,
    )
    _, good = terminal_descent_plan(
        P,
        np.array([0.1, 0.0, 1.2]),
        np.array([0.2, 0.0, -0.4]),
        static,
        np.zeros(3),
        0.0,
        0.0,
        rotor_margin_n=0.3,
    )
    assert bad > 0.5 and good == 0.0


def test_the_alignment_gate_plan_ends_at_rest_above_the_pad_and_holds_there() -> None:
    """``end_height_m`` + ``dwell_s``: the quintic ends at rest at the gate over the pad centre and
    the plan then follows the (moving) pad there for the dwell, never below the pad."""
    rel_p, rel_v = np.array([0.3, -0.2, 0.5]), np.array([0.4, 0.1, -0.6])
    t0, gate, dwell = 2.0, 0.2, 2.0
    pl, violation = terminal_descent_plan(
        P, rel_p, rel_v, CIRCLE, np.zeros(3), t0, 0.3, end_height_m=gate, dwell_s=dwell
    )
    assert violation == 0.0
    rel = pl.state[:, 0:3] - np.array([CIRCLE.position_m(t0 + t) for t in pl.t_s])
    rel_vel = pl.state[:, 3:6] - np.array([CIRCLE.velocity_mps(t0 + t) for t in pl.t_s])
    np.testing.assert_allclose(rel[0], rel_p, atol=1e-9)
    np.testing.assert_allclose(rel_vel[0], rel_v, atol=1e-9)
    in_dwell = pl.t_s >= pl.t_f_s - dwell + 1e-9
    assert np.count_nonzero(in_dwell) >= 5
    np.testing.assert_allclose(
        rel[in_dwell], np.tile([0.0, 0.0, gate], (int(np.sum(in_dwell)), 1)), atol=1e-9
    )
    np.testing.assert_allclose(rel_vel[in_dwell], 0.0, atol=1e-9)
    assert float(np.min(rel[:, 2])) > 0.0
    with pytest.raises(ValueError, match="end_height_m"):
        terminal_descent_plan(P, rel_p, rel_v, CIRCLE, np.zeros(3), t0, 0.3, dwell_s=1.0)


def test_the_wind_estimate_counts_in_the_tilt_the_descent_may_ask_for() -> None:
    """3 m/s^2 of external acceleration (wind on SIH's drag) costs 17 deg of tilt before any
    manoeuvre: with it in the check the search takes a gentler (longer) descent."""
    from planning.carrier import StaticCarrier

    car = StaticCarrier((0.0, 0.0, 2.0))
    rel_p, rel_v = np.array([-0.6, 0.0, 1.2]), np.array([-0.8, 0.0, -0.6])
    calm, _ = terminal_descent_plan(P, rel_p, rel_v, car, np.zeros(3), 0.0, 0.0, max_tilt_deg=25.0)
    windy, _ = terminal_descent_plan(
        P,
        rel_p,
        rel_v,
        car,
        np.zeros(3),
        0.0,
        0.0,
        max_tilt_deg=25.0,
        external_accel_mps2=np.array([3.0, 0, 0]),
    )
    assert windy.t_f_s > calm.t_f_s


class _PointByPoint:
    """The same carrier motion without ``track``: the node-by-node path of terminal_descent_plan."""

    def __init__(self, pred: CarrierPrediction) -> None:
        self.position_m = pred.position_m
        self.velocity_mps = pred.velocity_mps
        self.acceleration_mps2 = pred.acceleration_mps2


@pytest.mark.parametrize(("end_height_m", "dwell_s", "duration_s"), [(0.0, 0.0, None), (0.5, 0.6, 1.2)])
def test_terminal_plan_is_the_same_from_a_tracked_or_a_point_by_point_carrier(
    end_height_m: float, dwell_s: float, duration_s: float | None
) -> None:
    """The vectorized carrier sampling (a re-aim runs inside a control tick) changes no number."""
    from companion.safety import HoldEnvelope

    p = QuadrotorParams(drag_n_per_mps=1.0)
    args = (p, np.array([0.3, -0.2, 1.2]), np.array([0.1, 0.0, -0.4]))
    kw = dict(
        rel_a0=np.array([0.1, 0.0, 0.0]),
        hold=HoldEnvelope(),
        max_tilt_deg=25.0,
        external_accel_mps2=np.array([0.05, -0.02, 0.1]),
        end_height_m=end_height_m,
        dwell_s=dwell_s,
        duration_s=duration_s,
    )
    a, va = terminal_descent_plan(*args, CIRCLE, np.array([0.0, 0.1, 0.05]), 3.0, 0.3, **kw)
    b, vb = terminal_descent_plan(*args, _PointByPoint(CIRCLE), np.array([0.0, 0.1, 0.05]), 3.0, 0.3, **kw)
    assert va == vb
    np.testing.assert_allclose(a.t_s, b.t_s, atol=0)
    np.testing.assert_allclose(a.state, b.state, atol=1e-12)
    np.testing.assert_allclose(a.rotor_thrust_n, b.rotor_thrust_n, atol=1e-12)
