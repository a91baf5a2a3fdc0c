"""GuidanceCore pieces that need no flight: the plan-acceptance policy and the hover-thrust
estimate timed by PX4's timestamps, bounded to its band and frozen while falling back."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import config_from_dict
from companion.guidance import AcceptancePolicy, GuidanceCore, Rejection, judge_plan
from companion.mission import State
from companion.replanner import PlanReply
from mav_link.states import VehicleState, frozen_array
from planning.scenario import load_scenario
from planning.trajectory import hover_plan


def _reply(plan, ok: bool = True) -> PlanReply:
    return PlanReply(1, ok, plan if ok else None, "converged" if ok else "failed", "", 100.0, "approach")


def _plan(z_m: float = 1.0, t_f_s: float = 2.0, t0_s: float = 0.0):
    p = hover_plan(load_scenario("paper-1").params, np.array([0.0, 0.0, z_m]), t_f_s)
    p.t0_s = t0_s
    return p


def test_the_touchdown_slip_allowance_still_ends_every_approach() -> None:
    """A replan each 0.1 s that lands as late as the policy allows: the time to go shrinks by
    1 - max_slip_per_s per second flown, so the approach ends (a receding horizon never would)."""
    pol = AcceptancePolicy()
    t0, first_end = 0.0, 8.0
    t = 0.0
    while True:
        t += 0.1
        end = first_end + pol.max_total_delay_s + pol.max_slip_per_s * (t - t0) - 1e-9
        if end - t <= 0.1:
            break
        assert judge_plan(_reply(_plan(t0_s=t, t_f_s=end - t)), None, first_end, pol, t0) == (None, "")
        late = _plan(t0_s=t, t_f_s=end - t + 0.01)
        assert judge_plan(_reply(late), None, first_end, pol, t0)[0] == Rejection.POSTPONES_TOUCHDOWN
        assert t < 60.0, "the time to go never reached zero"
    bound = (first_end - t0 + pol.max_total_delay_s) / (1.0 - pol.max_slip_per_s)
    assert t <= bound + 0.1


def test_one_policy_rejects_failed_low_postponing_and_unflyable_plans() -> None:
    pol = AcceptancePolicy(min_plan_height_m=0.15, max_rate_radps=1.5, max_tilt_deg=35.0)
    cur = _plan(t_f_s=2.0)
    assert judge_plan(_reply(_plan()), cur, 2.0, pol) == (None, "")
    assert judge_plan(_reply(None, ok=False), cur, 2.0, pol)[0] == Rejection.FAILED
    dips = _plan(z_m=1.0)
    dips.state[1:3, 2] = 0.1  # down to 0.1 m on the way to a pad at 1.0 m: into the ground
    assert judge_plan(_reply(dips), cur, 2.0, pol)[0] == Rejection.TOO_LOW
    # a pad on the ground that PX4's EKF puts at z = -0.22 m (its origin is not the ground, issue 9):
    # a plan that lands on it, never below it, is flown; one that dips 0.1 m below its pad is not
    on_low_pad = _plan(z_m=-0.22)
    assert judge_plan(_reply(on_low_pad), cur, 2.0, pol) == (None, "")
    on_low_pad.state[1:3, 2] = -0.32
    assert judge_plan(_reply(on_low_pad), cur, 2.0, pol)[0] == Rejection.TOO_LOW
    # lands 0.6 s later than the plan it replaces (> 0.5 s): postponing
    assert judge_plan(_reply(_plan(t_f_s=2.6)), cur, None, pol)[0] == Rejection.POSTPONES_TOUCHDOWN
    # 0.4 s later than the current plan but 0.8 s after the approach's first plan (> 0.75 s)
    assert judge_plan(_reply(_plan(t_f_s=2.4)), cur, 1.6, pol)[0] == Rejection.POSTPONES_TOUCHDOWN
    # a vehicle that lags its plans: 0.9 s after the first plan's touchdown is too much 0.2 s
    # into the approach, and allowed 4 s into it (0.75 + 0.25 * 4 = 1.75 s)
    lagging = _plan(t0_s=4.0, t_f_s=2.0)
    assert judge_plan(_reply(lagging), None, 5.1, pol, 3.8)[0] == Rejection.POSTPONES_TOUCHDOWN
    assert judge_plan(_reply(lagging), None, 5.1, pol, 0.0) == (None, "")
    spin = _plan()
    spin.state[3:, 10] = 2.0  # 2 rad/s roll rate from node 3 on (limit 1.5)
    assert judge_plan(_reply(spin), cur, 2.0, pol)[0] == Rejection.UNFLYABLE
    tilted = _plan()
    a = math.radians(40.0)
    tilted.state[:, 6:10] = [math.cos(a / 2), math.sin(a / 2), 0.0, 0.0]
    assert judge_plan(_reply(tilted), cur, 2.0, pol)[0] == Rejection.UNFLYABLE
    # tilted only at the measured start (nodes 1-2: a gust), level from node 3: the tracker's to
    # correct, not a reason to refuse the plan (refusals in a row abort the approach)
    gust = _plan()
    gust.state[0:2, 6:10] = [math.cos(a / 2), math.sin(a / 2), 0.0, 0.0]
    assert judge_plan(_reply(gust), cur, 2.0, pol) == (None, "")
    gust.state[2, 6:10] = [math.cos(a / 2), math.sin(a / 2), 0.0, 0.0]
    assert judge_plan(_reply(gust), cur, 2.0, pol)[0] == Rejection.UNFLYABLE


@pytest.fixture(scope="module")
def core_factory():
    def make(band: float = 0.1) -> GuidanceCore:
        cfg = config_from_dict(
            {"scenario": "paper-1", "vehicle": {"hover_thrust": 0.5, "hover_thrust_band": band}}
        )
        core = GuidanceCore(cfg, auto_start=True, t0_s=0.0, compile_nmpc=False)
        core.mission.state = State.APPROACH  # engaged: the estimate may learn
        return core

    return make


def _feed(
    core: GuidanceCore, hover_true: float, thr_cmd: float, *, jitter_s: float, ok: bool, n: int = 300
) -> None:
    """PX4 samples every 33 ms of its own clock (time_boot_ms) of a vehicle holding ``thr_cmd`` whose
    true hover thrust is ``hover_true`` (so it accelerates vertically at g (thr / hover - 1));
    received with a jitter of up to ``jitter_s``."""
    rng = np.random.default_rng(4)
    g = core.params.gravity_mps2
    az = g * (thr_cmd / hover_true - 1.0)
    q = frozen_array([1.0, 0.0, 0.0, 0.0])
    for k in range(n):
        t_px4 = 0.033 * k
        core._hover_ok = ok
        core._last_thr = thr_cmd
        vz = az * t_px4 + rng.normal(0.0, 0.01)
        core.on_vehicle(
            VehicleState(
                system_id=1,
                source_message="LOCAL_POSITION_NED",
                time_s=t_px4 + float(rng.uniform(0.0, jitter_s)),  # when it arrived: jittered
                time_boot_ms=round(t_px4 * 1000),
                pos_enu_m=frozen_array([0.0, 0.0, 2.0]),
                vel_enu_mps=frozen_array([0.0, 0.0, vz]),
                q_enu_flu_wxyz=q,
                rates_flu_radps=frozen_array([0.0, 0.0, 0.0]),
            )
        )


def test_hover_estimate_learns_from_px4_timestamps_despite_receive_jitter(core_factory) -> None:
    core = core_factory()
    _feed(core, hover_true=0.55, thr_cmd=0.5, jitter_s=0.05, ok=True)
    assert abs(core.hover_est.hover_thrust_normalized - 0.55) < 0.02


def test_hover_estimate_stays_in_its_band(core_factory) -> None:
    core = core_factory(band=0.1)
    _feed(core, hover_true=0.8, thr_cmd=0.5, jitter_s=0.0, ok=True)  # would say 0.8
    assert core.hover_est.hover_thrust_normalized == pytest.approx(0.6, abs=1e-9)


def test_hover_estimate_is_frozen_while_the_nmpc_falls_back(core_factory) -> None:
    core = core_factory()
    _feed(core, hover_true=0.55, thr_cmd=0.5, jitter_s=0.0, ok=False)
    assert core.hover_est.hover_thrust_normalized == 0.5


@pytest.mark.parametrize("gain", [4.0, 6.5])
def test_the_attitude_setpoint_leads_by_one_over_pxs_attitude_gain(gain: float) -> None:
    """SET_ATTITUDE_TARGET carries no rate feed-forward: the NMPC's attitude is sent 1 / P ahead
    (vehicle.attitude_p_gain, PX4's MC_ROLL_P), so that PX4's P loop asks for the planned rate."""
    cfg = config_from_dict({"scenario": "paper-1", "vehicle": {"attitude_p_gain": gain}})
    core = GuidanceCore(cfg, auto_start=True, t0_s=0.0, compile_nmpc=False)
    assert core.tracker.config.attitude_lookahead_s == pytest.approx(1.0 / gain)


def test_the_carrier_filter_noise_comes_from_the_config() -> None:
    cfg = config_from_dict({"scenario": "paper-1", "carrier": {"pos_std_m": 0.3, "vel_std_mps": 0.2}})
    core = GuidanceCore(cfg, auto_start=True, t0_s=0.0, compile_nmpc=False)
    c = core.carrier_est.config
    assert (c.pos_std_m, c.vel_std_mps, c.model) == (0.3, 0.2, "auto")


def test_waiting_too_long_for_the_vehicle_gives_up(core_factory) -> None:
    cfg = config_from_dict({"scenario": "paper-1", "timeouts": {"wait_vehicle_s": 2.0}})
    core = GuidanceCore(cfg, auto_start=True, t0_s=10.0, compile_nmpc=False)
    for k in range(100):  # 1.9 s of ticks without any telemetry: still waiting
        assert core.tick(10.0 + 0.019 * k).setpoint is None
    assert core.gave_up is None
    out = core.tick(12.1)
    assert core.gave_up is not None and "vehicle telemetry" in core.gave_up
    assert any(e.kind.value == "notice" and "giving up" in e.message for e in out.events)


def test_the_setpoint_tilt_limit_bounds_both_the_plans_and_their_acceptance() -> None:
    from companion.closed_loop import PLAN_TILT_MARGIN_DEG
    from companion.config import flight_scenario
    from companion.replanner import flight_planner

    cfg = config_from_dict({"scenario": "paper-4", "limits": {"max_tilt_deg": 20.0}})
    core = GuidanceCore(cfg, auto_start=True, t0_s=0.0, compile_nmpc=False)
    assert core.policy.max_tilt_deg == 20.0
    planner = flight_planner(flight_scenario(cfg), cfg.limits, cfg.mission.min_plan_height_m)
    assert planner.scenario.max_attitude_tilt_deg == pytest.approx(20.0 - PLAN_TILT_MARGIN_DEG)


def _core_with_carrier_at(pad_enu_m: np.ndarray) -> GuidanceCore:
    """A paper-4 core whose carrier filter has a second of samples of a carrier at rest whose pad
    centre is at ``pad_enu_m`` (ENU, m)."""
    cfg = config_from_dict({"scenario": "paper-4"})
    core = GuidanceCore(cfg, auto_start=True, t0_s=0.0, compile_nmpc=False)
    carrier = pad_enu_m - core.pad_offset
    for k in range(31):
        core.carrier_est.update(k / 30.0, carrier, np.zeros(3), time_boot_ms=1000 + round(k * 1000 / 30))
    return core


@pytest.mark.parametrize(("above_m", "climbs"), [(0.26, True), (-0.3, False)])
def test_a_go_around_climbs_from_just_above_the_pad_and_steps_out_only_from_below_it(
    above_m: float, climbs: bool
) -> None:
    """From 0.26 m above the pad plane, 0.45 m off its centre and sinking at 0.6 m/s, the
    go-around climbs and its plan never meets the pad plane (it was sent sideways at its height
    and its quintic dipped onto the pad: a crash). From below the pad plane (under the carrier)
    it steps out sideways at its height first."""
    pad = np.array([1.0, -2.0, 2.0])
    core = _core_with_carrier_at(pad)
    now = 1.0
    x = np.zeros(13)
    x[0:3] = pad + np.array([0.45, 0.0, above_m])
    x[5] = -0.6
    x[6] = 1.0
    core._start_go_around(now, x, core.carrier_est.prediction())
    target = core.plans.go_around_target
    plan = core.plans.go_around
    assert target is not None and plan is not None
    if climbs:
        assert target[2] >= x[2] + 0.3
        assert float(np.min(plan.state[:, 2])) > pad[2] + 0.1  # the dip never reaches the pad
    else:
        assert target[2] == pytest.approx(x[2])
        assert np.linalg.norm(target[0:2] - pad[0:2]) >= core.cfg.mission.go_around_clearance_m - 1e-9


@pytest.mark.parametrize(
    ("rel_v_xy", "fires"), [((0.0, 0.0), True), ((0.3, 0.0), True), ((-1.2, 0.0), False)]
)
def test_low_beside_the_pad_goes_around_unless_it_is_closing_on_the_centre(
    rel_v_xy: tuple[float, float], fires: bool
) -> None:
    """0.49 m off the pad centre 0.25 m above it in the terminal descent: off_pad_low (a go-around)
    when staying there or drifting away, not when closing at 1.2 m/s (where the drift takes it in
    ALIGN_PREDICT_S is over the pad: it was sent round from there and the go-around met the pad)."""
    from companion.safety import Fault
    from companion.touchdown import ContactPhase

    core = _core_with_carrier_at(np.array([0.0, 0.0, 2.0]))
    core.mission.state = State.DESCEND
    core._terminal = True
    faults: set[Fault] = set()
    rel_p, rel_v = np.array([0.49, 0.0, 0.25]), np.array([*rel_v_xy, -0.1])
    core._off_pad_low(5.0, rel_p, rel_v, ContactPhase.AIRBORNE, faults)
    assert (Fault.OFF_PAD_LOW in faults) is fires
    assert (core._descent_fault == Fault.OFF_PAD_LOW) is fires


def _touchdown_core(rel_p: np.ndarray, rel_v: np.ndarray) -> tuple[GuidanceCore, tuple[np.ndarray, float]]:
    """A paper-4 core in its terminal descent over a carrier at rest, and the state predicted to
    when the next setpoint acts (``rel_p``, ``rel_v`` relative to the pad centre, level)."""
    pad = np.array([0.0, 0.0, 2.0])
    core = _core_with_carrier_at(pad)
    core._pred_now = core.carrier_est.prediction()
    core._terminal = True
    x = np.zeros(13)
    x[0:3], x[3:6], x[6] = pad + rel_p, rel_v, 1.0
    return core, (x, 1.0)


def test_sliding_across_the_pad_leaves_less_of_the_contact_speed_to_the_sink() -> None:
    """The touchdown guard over the pad: a 0.4 m/s sink 0.1 m above the pad at hover thrust meets
    it at ~0.2 m/s should the loop stall (within touchdown_impact_mps, 0.35: left alone); sliding
    across it at 0.42 m/s as well, only sqrt(0.45^2 - 0.42^2) = 0.16 m/s is left: the thrust is
    raised (gusts in the sink touched down at 0.51-0.53 m/s, 0.42 of it across)."""
    level = np.array([1.0, 0.0, 0.0, 0.0])
    core, predicted = _touchdown_core(np.array([0.0, 0.0, 0.1]), np.array([0.0, 0.0, -0.4]))
    hover = core.params.mass_kg * core.params.gravity_mps2
    hi = 4.0 * core.params.rotor_thrust_max_n
    assert core._touchdown_guard(predicted, level, hover, hi, 0.0) is None
    core, predicted = _touchdown_core(np.array([0.0, 0.0, 0.1]), np.array([0.42, 0.0, -0.4]))
    out = core._touchdown_guard(predicted, level, hover, hi, 0.0)
    assert out is not None
    off_pad, (_, thrust) = out
    assert not off_pad and thrust > hover


def test_a_slide_growing_towards_the_contact_limit_keeps_the_vehicle_off_the_pad() -> None:
    """Sliding across the pad at 0.36 m/s 5 cm above it, sinking at 0.25 m/s: alone that leaves
    sqrt(0.45^2 - 0.36^2) = 0.27 m/s to the sink, and the guard lets a hover-thrust setpoint be
    (held limits.touchdown_react_s it meets the pad at 0.25 m/s).
    The same slide grown from 0.2 m/s over the last 0.1 s (a gust) is taken
    limits.touchdown_react_s ahead on that trend: 0.68 m/s, nothing of the contact speed left, so
    the vehicle must not meet the pad at all and the thrust is raised above the weight (slides of
    0.2 -> 0.6 m/s in the last 0.1 m ended in four crashes at 0.42-0.60 m/s across)."""
    level = np.array([1.0, 0.0, 0.0, 0.0])
    rel_p, rel_v = np.array([0.0, 0.0, 0.05]), np.array([0.36, 0.0, -0.25])
    core, predicted = _touchdown_core(rel_p, rel_v)
    hover = core.params.mass_kg * core.params.gravity_mps2
    hi = 4.0 * core.params.rotor_thrust_max_n
    assert core._touchdown_guard(predicted, level, hover, hi, 0.0) is None  # steady: left alone
    core, predicted = _touchdown_core(rel_p, rel_v)
    for k in range(6):  # the slide's history: 0.2 -> 0.36 m/s over the last 0.1 s
        core._slide_trend(predicted[1] - 0.1 + 0.02 * k - 1e-9, 0.2 + 0.032 * k)
    out = core._touchdown_guard(predicted, level, hover, hi, 0.0)
    assert out is not None
    off_pad, (_, thrust) = out
    assert not off_pad and thrust > hover


def test_just_above_the_pad_the_setpoint_tilts_at_most_the_touchdown_cap() -> None:
    """Over the pad within TOUCHDOWN_TILT_CAP_HEIGHT_M: a 22 deg setpoint is tilted back to
    TOUCHDOWN_TILT_CAP_DEG in the same vertical plane, its vertical thrust kept; higher up, off
    the pad, or within the cap, it is left alone."""
    from companion.guidance import TOUCHDOWN_TILT_CAP_DEG
    from planning.geometry import quat_to_rotmat
    from planning.model import quat_from_z_axis

    tilt = math.radians(22.0)
    q = quat_from_z_axis(np.array([-math.sin(tilt) * 0.6, math.sin(tilt) * 0.8, math.cos(tilt)]), 0.4)
    core, predicted = _touchdown_core(np.array([0.05, 0.0, 0.05]), np.zeros(3))
    out = core._touchdown_tilt_cap(predicted, q, 10.0, 40.0)
    assert out is not None
    q2, thrust2 = out
    z2 = quat_to_rotmat(q2)[:, 2]
    assert math.degrees(math.acos(z2[2])) == pytest.approx(TOUCHDOWN_TILT_CAP_DEG, abs=1e-6)
    np.testing.assert_allclose(z2[0:2] / np.linalg.norm(z2[0:2]), [-0.6, 0.8], atol=1e-9)  # same plane
    assert thrust2 * z2[2] == pytest.approx(10.0 * math.cos(tilt), rel=1e-9)  # vertical thrust kept
    for rel_p in ([0.05, 0.0, 0.3], [0.4, 0.0, 0.05]):  # too high; off the pad
        core, predicted = _touchdown_core(np.array(rel_p), np.zeros(3))
        assert core._touchdown_tilt_cap(predicted, q, 10.0, 40.0) is None
    small = quat_from_z_axis(np.array([math.sin(0.2), 0.0, math.cos(0.2)]), 0.0)
    core, predicted = _touchdown_core(np.array([0.05, 0.0, 0.05]), np.zeros(3))
    assert core._touchdown_tilt_cap(predicted, small, 10.0, 40.0) is None


def test_in_contact_with_the_pad_the_setpoint_tilts_at_most_the_touchdown_cap() -> None:
    """Held by the pad, wherever its estimate puts the vehicle (here 0.4 m off centre, at the pad
    plane): the cap holds until the settle takes over (held by a circling pad, the tracker tilted
    it 20-24 deg and the vehicle rocked back too fast for PX4's land detector to confirm)."""
    from companion.guidance import TOUCHDOWN_TILT_CAP_DEG
    from planning.geometry import quat_to_rotmat
    from planning.model import quat_from_z_axis

    tilt = math.radians(24.0)
    q = quat_from_z_axis(np.array([math.sin(tilt), 0.0, math.cos(tilt)]), 0.0)
    core, predicted = _touchdown_core(np.array([0.4, 0.0, 0.0]), np.zeros(3))
    assert core._touchdown_tilt_cap(predicted, q, 10.0, 40.0) is None  # airborne there: left alone
    core._pad_contact = True
    out = core._touchdown_tilt_cap(predicted, q, 10.0, 40.0)
    assert out is not None
    z2 = quat_to_rotmat(out[0])[:, 2]
    assert math.degrees(math.acos(z2[2])) == pytest.approx(TOUCHDOWN_TILT_CAP_DEG, abs=1e-6)


def test_the_tilt_needed_to_hold_station_over_the_pad() -> None:
    """_tilt_needed_deg: over a carrier at rest it is the tilt that cancels the estimated external
    acceleration (wind); over a circling carrier it adds the centripetal acceleration and the
    model's drag at the carrier's velocity (constant around the circle: |a_c| and |drag| are)."""
    from companion.carrier_estimator import CarrierPrediction

    core, _ = _touchdown_core(np.array([0.0, 0.0, 0.2]), np.zeros(3))
    g = core.params.gravity_mps2
    core.filter.bias = np.array([-2.0, 0.5, 0.0])
    assert core._tilt_needed_deg(1.0, core._pred_now) == pytest.approx(
        math.degrees(math.atan2(math.hypot(2.0, 0.5), g)), abs=1e-9
    )
    core.filter.bias = np.zeros(3)
    circle = CarrierPrediction(1.0, (0.0, 0.0, 2.0), (1.2, 0.0, 0.0), omega_radps=0.6)
    a_c = 1.2 * 0.6  # centripetal, perpendicular to the velocity
    drag = core.params.drag_n_per_mps / core.params.mass_kg * 1.2  # against the velocity
    expected = math.degrees(math.atan2(math.hypot(a_c, drag), g))
    assert core._tilt_needed_deg(1.0, circle) == pytest.approx(expected, abs=1e-6)
