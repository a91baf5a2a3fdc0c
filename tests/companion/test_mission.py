"""Mission state machine: the happy path, engagement rules and every failsafe transition."""

from __future__ import annotations

from dataclasses import replace

import pytest

from companion.mission import (
    Failsafe,
    Mission,
    MissionSettings,
    Notice,
    Observation,
    RequestArm,
    RequestDisarm,
    RequestHold,
    RequestOffboard,
    StartClimbAway,
    StartGoAround,
    StartLanding,
    State,
    Stream,
    TakeBack,
)
from companion.safety import Fault

BASE = Observation(
    t_s=0.0,
    vehicle_fresh=True,
    armed=True,
    offboard=False,
    in_air=True,
    on_ground=False,
    on_pad=False,
    carrier_ready=True,
    planner_ready=True,
    has_landing_plan=False,
    inside_cone=False,
    touchdown_safe=False,
)


def kinds(actions: list) -> list[type]:
    return [type(a) for a in actions]


def to_ready(m: Mission) -> None:
    m.step(replace(BASE, t_s=0.0, carrier_ready=False))
    assert m.state == State.WAIT_CARRIER and m.stream == Stream.NONE
    m.step(replace(BASE, t_s=0.1))
    assert m.state == State.READY and m.stream == Stream.HOLD


def engaged(m: Mission, t: float = 2.0) -> None:
    to_ready(m)
    acts = m.step(replace(BASE, t_s=t, offboard=True))
    assert m.state == State.APPROACH and StartLanding in kinds(acts)


def test_happy_path_with_auto_start() -> None:
    m = Mission(MissionSettings(auto_start=True, stream_before_offboard_s=1.0))
    to_ready(m)
    # disarmed: asks to arm, retried at most once per second
    assert RequestArm in kinds(m.step(replace(BASE, t_s=0.2, armed=False)))
    assert RequestArm not in kinds(m.step(replace(BASE, t_s=0.5, armed=False)))
    assert RequestArm in kinds(m.step(replace(BASE, t_s=1.3, armed=False)))
    # armed, but the stream has not run 1 s yet since READY (t=0.1): no OFFBOARD request
    assert RequestOffboard not in kinds(m.step(replace(BASE, t_s=1.0)))
    assert RequestOffboard in kinds(m.step(replace(BASE, t_s=1.2)))
    acts = m.step(replace(BASE, t_s=1.4, offboard=True))
    assert m.state == State.APPROACH and StartLanding in kinds(acts) and m.stream == Stream.PLAN
    m.step(replace(BASE, t_s=2.0, offboard=True, has_landing_plan=True))
    assert m.state == State.APPROACH
    m.step(replace(BASE, t_s=3.0, offboard=True, has_landing_plan=True, inside_cone=True))
    assert m.state == State.DESCEND
    m.step(
        replace(
            BASE, t_s=4.0, offboard=True, has_landing_plan=True, on_ground=True, on_pad=True, in_air=False
        )
    )
    assert m.state == State.TOUCHDOWN and m.stream == Stream.IDLE
    acts = m.step(
        replace(BASE, t_s=4.5, offboard=True, on_ground=True, on_pad=True, in_air=False, touchdown_safe=True)
    )
    assert m.state == State.DISARM and RequestDisarm in kinds(acts)
    m.step(replace(BASE, t_s=5.0, offboard=True, on_ground=True, on_pad=True, in_air=False, armed=False))
    assert m.state == State.LANDED and m.final and m.final_state_name == "landed"
    assert m.stream == Stream.NONE
    assert [h[1].new for h in m.history][-3:] == [State.TOUCHDOWN, State.DISARM, State.LANDED]


def test_without_auto_start_waits_for_the_pilot() -> None:
    m = Mission(MissionSettings(auto_start=False))
    to_ready(m)
    for t in (1.0, 5.0, 20.0):
        acts = m.step(replace(BASE, t_s=t))
        assert not any(isinstance(a, RequestArm | RequestOffboard) for a in acts)
        assert m.state == State.READY and m.stream == Stream.HOLD
    m.step(replace(BASE, t_s=21.0, offboard=True))
    assert m.state == State.APPROACH


def test_no_engagement_on_the_ground_or_before_the_planner() -> None:
    m = Mission(MissionSettings(auto_start=True))
    to_ready(m)
    m.step(replace(BASE, t_s=3.0, offboard=True, in_air=False, on_ground=True, on_pad=True))
    assert m.state == State.READY
    assert RequestOffboard not in kinds(m.step(replace(BASE, t_s=4.0, planner_ready=False)))
    m.step(replace(BASE, t_s=5.0, offboard=True, planner_ready=False))
    assert m.state == State.READY


def test_vehicle_stale_while_engaged_requests_hold() -> None:
    m = Mission()
    engaged(m)
    acts = m.step(
        replace(BASE, t_s=3.0, offboard=True, vehicle_fresh=False, faults=frozenset({Fault.VEHICLE_STALE}))
    )
    assert m.state == State.HOLD and m.stream == Stream.NONE and m.final_state_name == "holding"
    assert RequestHold in kinds(acts)
    assert any(isinstance(a, Failsafe) and a.fault == Fault.VEHICLE_STALE for a in acts)
    # still in OFFBOARD once the link is back: HOLD is requested again (retry), never streaming
    assert RequestHold in kinds(m.step(replace(BASE, t_s=4.5, offboard=True)))
    assert m.state == State.HOLD and m.stream == Stream.NONE


STALE = frozenset({Fault.VEHICLE_STALE})


def descending(m: Mission) -> None:
    engaged(m)
    m.step(replace(BASE, t_s=2.5, offboard=True, has_landing_plan=True, inside_cone=True))
    assert m.state == State.DESCEND


def stale_hold(m: Mission, t: float = 3.0) -> None:
    m.step(replace(BASE, t_s=t, offboard=True, vehicle_fresh=False, faults=STALE))
    assert m.state == State.HOLD and m.wants_hold


def test_telemetry_back_soon_with_px4_still_in_offboard_takes_the_vehicle_back() -> None:
    """The HOLD request went out in the link gap and never reached PX4 (still OFFBOARD when the
    telemetry is back within telemetry_resume_s): the mission takes the vehicle back with a
    go-around instead of leaving PX4 on the last setpoint; the HOLD is no longer wanted."""
    m = Mission(MissionSettings(telemetry_resume_s=0.5))
    descending(m)
    stale_hold(m)
    acts = m.step(replace(BASE, t_s=3.3, offboard=True))
    assert m.state == State.GO_AROUND and StartGoAround in kinds(acts), m.history
    assert RequestHold not in kinds(acts) and not m.wants_hold
    assert any(isinstance(a, Failsafe) and a.fault == Fault.VEHICLE_STALE for a in acts)
    assert [a for a in acts if isinstance(a, TakeBack)] == [TakeBack(State.DESCEND, pytest.approx(0.3))]


def test_px4_seen_holding_after_the_take_back_is_the_hold_it_took_not_a_pilot() -> None:
    """PX4 heartbeats its mode once a second: the take-back may come before the heartbeat that
    says PX4 took the HOLD after all. HOLD seen within RESUME_ATTRIBUTION_S: the mission ends
    in that HOLD; another mode (or HOLD later): a pilot's override, as always."""
    for mode_s, px4_hold, final in (
        (3.9, True, State.HOLD),
        (3.9, False, State.PILOT),
        (5.5, True, State.PILOT),
    ):
        m = Mission(MissionSettings(telemetry_resume_s=0.5))
        descending(m)
        stale_hold(m)
        m.step(replace(BASE, t_s=3.3, offboard=True))
        assert m.state == State.GO_AROUND
        acts = m.step(replace(BASE, t_s=mode_s, offboard=False, px4_hold=px4_hold))
        assert m.state == final, (mode_s, px4_hold, m.history[-1])
        assert (Failsafe in kinds(acts)) == (final == State.PILOT)


def test_telemetry_back_late_or_px4_holding_leaves_the_hold() -> None:
    """Back after telemetry_resume_s: HOLD stays and is asked again; PX4 out of OFFBOARD (it took
    the HOLD): nothing to take back; resume off (0, the default): HOLD as before."""
    m = Mission(MissionSettings(telemetry_resume_s=0.5))
    descending(m)
    stale_hold(m)
    assert kinds(m.step(replace(BASE, t_s=3.6, offboard=True))) == []  # too late to take back
    assert RequestHold in kinds(m.step(replace(BASE, t_s=4.1, offboard=True)))  # asked again
    assert m.state == State.HOLD
    m = Mission(MissionSettings(telemetry_resume_s=0.5))
    descending(m)
    stale_hold(m)
    assert kinds(m.step(replace(BASE, t_s=3.2, offboard=False))) == []
    assert m.state == State.HOLD
    m.step(replace(BASE, t_s=3.3, offboard=True))  # PX4 back in OFFBOARD later: not ours again
    assert m.state == State.HOLD
    m = Mission()
    descending(m)
    stale_hold(m)
    m.step(replace(BASE, t_s=3.2, offboard=True))
    assert m.state == State.HOLD
    assert RequestHold in kinds(m.step(replace(BASE, t_s=4.1, offboard=True)))


def test_only_a_hold_for_lost_telemetry_in_flight_is_taken_back() -> None:
    """A HOLD for the tracker's failures (the companion cannot compute), from APPROACH (far from
    the pad the gap was ridden out to timeouts.vehicle_hold_s already) or from TOUCHDOWN (on the
    pad: a go-around would be a take-off) is never taken back; no go-around left: the HOLD is
    asked again at once, now that the link carries it."""
    m = Mission(MissionSettings(telemetry_resume_s=0.5))
    descending(m)
    m.step(replace(BASE, t_s=3.0, offboard=True, faults=frozenset({Fault.TRACKER_FAILURES})))
    assert m.state == State.HOLD
    m.step(replace(BASE, t_s=3.2, offboard=True))
    assert m.state == State.HOLD
    m = Mission(MissionSettings(telemetry_resume_s=0.5))
    engaged(m)
    stale_hold(m)
    m.step(replace(BASE, t_s=3.2, offboard=True))
    assert m.state == State.HOLD
    m = Mission(MissionSettings(telemetry_resume_s=0.5))
    engaged(m)
    m.step(replace(BASE, t_s=2.5, offboard=True, on_ground=True, on_pad=True))
    assert m.state == State.TOUCHDOWN
    stale_hold(m)
    m.step(replace(BASE, t_s=3.2, offboard=True, on_ground=True, on_pad=True))
    assert m.state == State.HOLD
    m = Mission(MissionSettings(telemetry_resume_s=0.5, go_around_attempts=0))
    descending(m)
    stale_hold(m)
    acts = m.step(replace(BASE, t_s=3.2, offboard=True))
    assert m.state == State.HOLD and RequestHold in kinds(acts) and m.wants_hold


def test_vehicle_stale_before_engagement_only_waits() -> None:
    m = Mission()
    to_ready(m)
    acts = m.step(replace(BASE, t_s=1.0, vehicle_fresh=False, faults=frozenset({Fault.VEHICLE_STALE})))
    assert m.state == State.WAIT_VEHICLE and RequestHold not in kinds(acts)


def test_leaving_offboard_stops_commanding_forever() -> None:
    m = Mission(MissionSettings(auto_start=True))
    engaged(m)
    acts = m.step(replace(BASE, t_s=3.0, offboard=False, has_landing_plan=True))
    assert m.state == State.PILOT and m.stream == Stream.NONE and m.final_state_name == "aborted"
    assert any(isinstance(a, Failsafe) and a.fault == Fault.PILOT_OVERRIDE for a in acts)
    for t in (4.0, 10.0):  # never asks for OFFBOARD (or anything) again
        assert m.step(replace(BASE, t_s=t)) == []


def test_carrier_faults_go_around_then_hold() -> None:
    m = Mission(MissionSettings(go_around_attempts=1, go_around_min_s=1.0, carrier_reacquire_s=2.0))
    engaged(m)
    m.step(replace(BASE, t_s=2.5, offboard=True, has_landing_plan=True, inside_cone=True))
    assert m.state == State.DESCEND
    acts = m.step(
        replace(
            BASE, t_s=3.0, offboard=True, has_landing_plan=True, faults=frozenset({Fault.CARRIER_DEVIATION})
        )
    )
    assert m.state == State.GO_AROUND and StartGoAround in kinds(acts) and m.stream == Stream.GO_AROUND
    assert [h[1].new for h in m.history][-2:] == [State.ABORT, State.GO_AROUND]
    # target reached too early: keeps climbing; then carrier fine: re-approach
    m.step(replace(BASE, t_s=3.5, offboard=True, near_go_around_target=True))
    assert m.state == State.GO_AROUND
    acts = m.step(replace(BASE, t_s=4.1, offboard=True, near_go_around_target=True))
    assert m.state == State.APPROACH and StartLanding in kinds(acts)
    # second fault: no attempts left -> HOLD
    acts = m.step(
        replace(BASE, t_s=5.0, offboard=True, has_landing_plan=True, faults=frozenset({Fault.CARRIER_STALE}))
    )
    assert m.state == State.HOLD and RequestHold in kinds(acts)


def test_deviation_only_matters_in_descent() -> None:
    m = Mission()
    engaged(m)
    m.step(
        replace(
            BASE, t_s=2.5, offboard=True, has_landing_plan=True, faults=frozenset({Fault.CARRIER_DEVIATION})
        )
    )
    assert m.state == State.APPROACH


def test_replan_failures_and_missing_first_plan_abort() -> None:
    m = Mission(MissionSettings(go_around_attempts=0))
    engaged(m)
    m.step(
        replace(
            BASE, t_s=2.5, offboard=True, has_landing_plan=True, faults=frozenset({Fault.REPLAN_FAILURES})
        )
    )
    assert m.state == State.HOLD
    m2 = Mission(MissionSettings(go_around_attempts=0, first_plan_s=3.0))
    engaged(m2, t=2.0)
    m2.step(replace(BASE, t_s=4.9, offboard=True))
    assert m2.state == State.APPROACH
    acts = m2.step(replace(BASE, t_s=5.1, offboard=True))
    assert m2.state == State.HOLD
    assert any(isinstance(a, Failsafe) and a.fault == Fault.FIRST_PLAN_TIMEOUT for a in acts)


def test_go_around_without_carrier_ends_in_hold() -> None:
    m = Mission(MissionSettings(go_around_attempts=2, go_around_min_s=0.5, carrier_reacquire_s=1.0))
    engaged(m)
    m.step(replace(BASE, t_s=2.5, offboard=True, faults=frozenset({Fault.CARRIER_STALE})))
    assert m.state == State.GO_AROUND
    lost = replace(
        BASE,
        offboard=True,
        carrier_ready=False,
        near_go_around_target=True,
        faults=frozenset({Fault.CARRIER_STALE}),
    )
    m.step(replace(lost, t_s=3.5))
    assert m.state == State.GO_AROUND
    m.step(replace(lost, t_s=4.6))
    assert m.state == State.HOLD


def test_touchdown_waits_for_safe_then_disarms_with_retries() -> None:
    m = Mission(MissionSettings(touchdown_unsafe_s=5.0))
    engaged(m)
    m.step(replace(BASE, t_s=3.0, offboard=True, on_ground=True, on_pad=True, in_air=False))
    assert m.state == State.TOUCHDOWN
    m.step(
        replace(
            BASE, t_s=3.5, offboard=True, on_ground=True, on_pad=True, in_air=False, touchdown_reason="fast"
        )
    )
    assert m.state == State.TOUCHDOWN  # not safe yet: no disarm
    acts = m.step(
        replace(BASE, t_s=4.0, offboard=True, on_ground=True, on_pad=True, in_air=False, touchdown_safe=True)
    )
    assert RequestDisarm in kinds(acts)
    assert RequestDisarm not in kinds(
        m.step(replace(BASE, t_s=4.5, offboard=True, on_ground=True, on_pad=True))
    )
    assert RequestDisarm in kinds(m.step(replace(BASE, t_s=5.1, offboard=True, on_ground=True, on_pad=True)))
    assert m.state == State.DISARM


def test_on_the_ground_off_the_pad_is_not_a_landing() -> None:
    m = Mission()
    engaged(m)
    acts = m.step(replace(BASE, t_s=3.0, offboard=True, on_ground=True, on_pad=False, in_air=False))
    assert m.state == State.OFF_PAD and m.final_state_name == "aborted"
    assert RequestDisarm in kinds(acts) and m.stream == Stream.IDLE
    m.step(replace(BASE, t_s=4.5, offboard=True, on_ground=True, armed=False))
    assert m.state == State.OFF_PAD  # never "landed"


def test_touchdown_then_lifted_off_the_pad_aborts() -> None:
    m = Mission(MissionSettings(go_around_attempts=1))
    engaged(m)
    m.step(replace(BASE, t_s=3.0, offboard=True, on_ground=True, on_pad=True, in_air=False))
    assert m.state == State.TOUCHDOWN
    m.step(replace(BASE, t_s=3.2, offboard=True, on_ground=False, on_pad=False))
    assert m.state == State.GO_AROUND


def test_committed_descent_ignores_replan_faults_but_not_carrier_loss() -> None:
    m = Mission(MissionSettings(go_around_attempts=1))
    engaged(m)
    m.step(replace(BASE, t_s=2.5, offboard=True, has_landing_plan=True, inside_cone=True))
    assert m.state == State.DESCEND
    rf = frozenset({Fault.REPLAN_FAILURES})
    m.step(replace(BASE, t_s=3.0, offboard=True, has_landing_plan=True, committed=True, faults=rf))
    assert m.state == State.DESCEND
    m.step(
        replace(
            BASE,
            t_s=3.1,
            offboard=True,
            has_landing_plan=True,
            committed=True,
            faults=frozenset({Fault.CARRIER_STALE}),
        )
    )
    assert m.state == State.GO_AROUND


def test_disarmed_in_flight_ends_the_mission() -> None:
    m = Mission()
    engaged(m)
    m.step(replace(BASE, t_s=3.0, offboard=True, armed=False))
    assert m.state == State.DISARMED and m.final_state_name == "aborted" and m.stream == Stream.NONE


def test_a_reported_crash_is_never_a_landing() -> None:
    m = Mission()
    engaged(m)
    m.step(replace(BASE, t_s=3.0, offboard=True, on_ground=True, on_pad=True, in_air=False))
    assert m.state == State.TOUCHDOWN
    m.step(replace(BASE, t_s=3.1, offboard=True, on_ground=True, on_pad=True, armed=False, crashed=True))
    assert m.state == State.DISARMED and m.final_state_name == "aborted"


def test_already_in_offboard_at_start_up_does_not_engage_without_auto_start() -> None:
    """A service (re)started while PX4 is still in OFFBOARD (another controller, or a restart
    faster than PX4's offboard-loss timeout) waits for the pilot to select OFFBOARD: out, then in."""
    m = Mission(MissionSettings(auto_start=False))
    m.step(replace(BASE, t_s=0.0, offboard=True, carrier_ready=False))
    acts = []
    for t in (0.1, 0.5, 3.0, 10.0):
        acts += m.step(replace(BASE, t_s=t, offboard=True))
        assert m.state == State.READY
    notices = [a for a in acts if isinstance(a, Notice)]
    assert len(notices) == 1 and "already in OFFBOARD" in notices[0].text  # said once
    assert StartLanding not in kinds(acts)
    m.step(replace(BASE, t_s=11.0, offboard=False))
    assert m.state == State.READY
    acts = m.step(replace(BASE, t_s=12.0, offboard=True))
    assert m.state == State.APPROACH and StartLanding in kinds(acts)


def test_auto_start_engages_on_an_offboard_it_finds() -> None:
    m = Mission(MissionSettings(auto_start=True))
    m.step(replace(BASE, t_s=0.0, offboard=True, carrier_ready=False))
    m.step(replace(BASE, t_s=0.1, offboard=True))
    m.step(replace(BASE, t_s=0.2, offboard=True))
    assert m.state == State.APPROACH


def test_a_descent_too_fast_to_fly_goes_around() -> None:
    m = Mission(MissionSettings(go_around_attempts=1))
    engaged(m)
    m.step(replace(BASE, t_s=2.5, offboard=True, has_landing_plan=True, inside_cone=True))
    assert m.state == State.DESCEND
    acts = m.step(
        replace(
            BASE,
            t_s=2.6,
            offboard=True,
            has_landing_plan=True,
            inside_cone=True,
            faults=frozenset({Fault.DESCENT_UNSAFE}),
        )
    )
    assert m.state == State.GO_AROUND and StartGoAround in kinds(acts)
    assert any(isinstance(a, Failsafe) and a.fault == Fault.DESCENT_UNSAFE for a in acts)


def test_nmpc_failures_in_a_row_hand_the_vehicle_to_px4_hold() -> None:
    """The ladder's last rung: no setpoint can be computed, so PX4's own HOLD takes over (no
    go-around: it would need the same failing computation)."""
    m = Mission(MissionSettings(go_around_attempts=1))
    engaged(m)
    acts = m.step(replace(BASE, t_s=3.0, offboard=True, faults=frozenset({Fault.TRACKER_FAILURES})))
    assert m.state == State.HOLD and m.stream == Stream.NONE and m.final_state_name == "holding"
    assert RequestHold in kinds(acts) and StartGoAround not in kinds(acts)
    assert any(isinstance(a, Failsafe) and a.fault == Fault.TRACKER_FAILURES for a in acts)


def _in_disarm(m: Mission) -> float:
    engaged(m)
    m.step(replace(BASE, t_s=3.0, offboard=True, on_ground=True, on_pad=True, in_air=False))
    down = replace(BASE, offboard=True, on_ground=True, on_pad=True, in_air=False)
    m.step(replace(down, t_s=3.5, touchdown_safe=True))
    assert m.state == State.DISARM
    return m.entered_s


def test_a_refused_disarm_is_forced_only_with_the_pads_support_shown() -> None:
    m = Mission(MissionSettings(force_disarm_after_s=2.0, command_retry_s=0.5))
    t0 = _in_disarm(m)
    on_pad = replace(BASE, offboard=True, on_ground=True, on_pad=True, in_air=False)

    def forced(acts: list) -> bool:
        return any(isinstance(a, RequestDisarm) and a.force for a in acts)

    # PX4 keeps refusing (still armed); before force_disarm_after_s only normal disarms
    for dt in (0.6, 1.2, 1.8):
        acts = m.step(replace(on_pad, t_s=t0 + dt, supported=True))
        assert not forced(acts)
    # past it but the support not shown (or off the pad, or stale telemetry): still never forced
    assert not forced(m.step(replace(on_pad, t_s=t0 + 2.5, supported=False)))
    assert not forced(m.step(replace(on_pad, t_s=t0 + 3.1, supported=True, on_pad=False)))
    assert not forced(m.step(replace(on_pad, t_s=t0 + 3.7, supported=True, vehicle_fresh=False)))
    assert forced(m.step(replace(on_pad, t_s=t0 + 4.3, supported=True)))
    m.step(replace(on_pad, t_s=t0 + 4.6, armed=False))
    assert m.state == State.LANDED


def test_force_disarm_off_never_forces() -> None:
    m = Mission(MissionSettings(force_disarm_after_s=0.0, command_retry_s=0.5))
    t0 = _in_disarm(m)
    on_pad = replace(BASE, offboard=True, on_ground=True, on_pad=True, in_air=False, supported=True)
    for k in range(1, 30):
        acts = m.step(replace(on_pad, t_s=t0 + 0.6 * k))
        assert not any(isinstance(a, RequestDisarm) and a.force for a in acts)


def _rehearsing(hold_s: float = 5.0) -> Mission:
    m = Mission(MissionSettings(rehearsal_hold_s=hold_s, go_around_min_s=1.5))
    engaged(m)
    fly = replace(BASE, offboard=True, has_landing_plan=True, inside_cone=True)
    m.step(replace(fly, t_s=3.0))
    assert m.state == State.DESCEND
    m.step(replace(fly, t_s=4.0))  # not at the point yet: descending to it
    assert m.state == State.DESCEND
    m.step(replace(fly, t_s=5.0, at_rehearsal_point=True))
    assert m.state == State.REHEARSE and m.stream == Stream.PLAN and m.engaged
    return m


def test_rehearsal_holds_the_point_then_climbs_away_and_holds() -> None:
    m = _rehearsing(hold_s=5.0)
    fly = replace(BASE, offboard=True, has_landing_plan=True)
    m.step(replace(fly, t_s=9.9))  # it stays even when it leaves the point: the hold is timed
    assert m.state == State.REHEARSE
    acts = m.step(replace(fly, t_s=10.0))
    assert m.state == State.CLIMB_AWAY and StartClimbAway in kinds(acts) and m.stream == Stream.GO_AROUND
    m.step(replace(fly, t_s=10.5, near_go_around_target=True))  # not before go_around_min_s
    assert m.state == State.CLIMB_AWAY
    acts = m.step(replace(fly, t_s=11.6, near_go_around_target=True))
    assert m.state == State.REHEARSED and RequestHold in kinds(acts)
    assert m.final and m.final_state_name == "rehearsed" and m.stream == Stream.NONE
    # PX4 still in OFFBOARD a second later: asked again, as after any HOLD decision
    assert RequestHold in kinds(m.step(replace(fly, t_s=12.7)))
    assert RequestHold not in kinds(m.step(replace(fly, t_s=12.8, offboard=False)))
    assert m.go_arounds == 0  # the climb away is not a go-around


def test_rehearsal_faults_go_around_like_a_landing() -> None:
    m = _rehearsing()
    acts = m.step(replace(BASE, t_s=6.0, offboard=True, faults=frozenset({Fault.CARRIER_STALE})))
    assert m.state == State.GO_AROUND and StartGoAround in kinds(acts)
    m = _rehearsing()
    m.step(replace(BASE, t_s=6.0, offboard=True, faults=frozenset({Fault.CARRIER_DEVIATION})))
    assert m.state == State.GO_AROUND
    m = _rehearsing()  # a replan fault does not matter: the rehearsal flies local plans
    m.step(replace(BASE, t_s=6.0, offboard=True, faults=frozenset({Fault.REPLAN_FAILURES})))
    assert m.state == State.REHEARSE
    m = _rehearsing()
    acts = m.step(replace(BASE, t_s=6.0, offboard=False))
    assert m.state == State.PILOT and any(isinstance(a, Failsafe) for a in acts)


def test_without_rehearsal_the_point_means_nothing() -> None:
    m = Mission(MissionSettings())
    engaged(m)
    fly = replace(BASE, offboard=True, has_landing_plan=True, inside_cone=True)
    m.step(replace(fly, t_s=3.0))
    m.step(replace(fly, t_s=4.0, at_rehearsal_point=True))
    assert m.state == State.DESCEND
