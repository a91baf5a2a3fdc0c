"""The guidance core: one synchronous, sans-I/O pipeline that ``run``, ``sim`` and ``replay`` drive.

Inputs (all times in seconds of ONE clock the driver owns: ``time.monotonic()`` for the service, the
virtual clock of the in-process sim, the log's clock in a replay; the core never reads a clock):

- :meth:`GuidanceCore.on_vehicle` (every decoded :class:`~mav_link.states.VehicleState`),
- :meth:`GuidanceCore.on_carrier` (every :class:`~mav_link.states.CarrierState`),
- :meth:`GuidanceCore.on_status_text`, :meth:`GuidanceCore.on_command_result`,
  :meth:`GuidanceCore.on_planner_ready`, :meth:`GuidanceCore.on_plan_reply`,
- :meth:`GuidanceCore.tick` (the control tick) and :meth:`GuidanceCore.plan_request` (the
  replanner's turn: may be called more often than ticks).

Output per tick (:class:`TickOutput`): the setpoint to stream (or None), the PX4 commands to issue,
a plan request (or None) and typed :class:`GuidanceEvent` s.

The core owns: the vehicle state filter (with its external-acceleration estimate, given to the
NMPC, and the latency prediction :func:`tracking.estimator.predict_ahead`), the hover-thrust
estimate, the carrier estimator, the mission state machine, the ONE plan-acceptance policy
(:func:`judge_plan`: failed, too low, postponing the touchdown, unflyable; late by timing), the
terminal descent, the go-around, the NMPC (compiled linearization, ``attitude_lookahead_s`` =
1 / ``vehicle.attitude_p_gain``) and the safety gate.

Frames: ENU z-up, body FLU, quaternions ``[w, x, y, z]`` body -> ENU; normalized thrust [0, 1].
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.config import MAX_TILT_DEG, ServiceConfig, flight_scenario
from companion.ladder import DegradationLadder, LadderConfig, Rung, TickHealth
from companion.link_latency import RoundTripEstimator, ThrustHistory
from companion.manoeuvres import carrier_track, quintic_plan, terminal_descent_plan
from companion.mission import (
    LANDING,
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
    Transition,
)
from companion.relative import RelativeStateConfig, pad_uncertainty
from companion.replanner import PlanReply, PlanRequest
from companion.safety import (
    Fault,
    HoldEnvelope,
    ReplanWatch,
    SafetyLimits,
    carrier_deviation_m,
    carrier_stale,
    check_touchdown,
    gate_setpoint,
    hold_safe_thrust_n,
    inside_cone,
    vehicle_stale,
    yaw_of,
)
from companion.status import FlightRecord, rehearsal_summary
from companion.touchdown import ContactPhase, SupportWitness, TouchdownConfig, TouchdownDetector
from mav_link.px4_modes import HOLD_MODE, Px4MainMode
from mav_link.states import CarrierState, LandedState, SetpointEcho, StatusText, VehicleState
from planning.geometry import quat_to_rotmat
from planning.model import FloatArray, QuadrotorParams, quat_from_z_axis, tilt_rad
from planning.trajectory import Plan, hover_plan
from tracking.estimator import HoldDisturbance

if TYPE_CHECKING:
    from companion.carrier_estimator import CarrierPrediction

# ---- named constants (why each value: see the comment)
CARRIER_MIN_UPDATES = 10  # carrier samples before the estimate counts as ready
# the drivers' tick timing (service in wall clock, VirtualFlight and replay in virtual time alike):
CONTROL_PERIOD_MARGIN = 0.9  # the loop's period is this x 1 / control_hz (timer wake-ups come late)
CONTROL_MIN_GAP = 0.6  # ... and ticks on fresh telemetry are never closer than this x the period
CONE_HEIGHT_MARGIN_M = 0.3  # "inside the cone" up to the safe height plus this
ON_PAD_MARGIN_M = 0.1  # on the pad: within the touchdown offset bound plus this ...
ON_PAD_HEIGHT_M = 0.2  # ... and this close to the pad plane
GO_AROUND_REACHED_M = 0.35  # go-around target reached: this close ...
GO_AROUND_REACHED_MPS = 0.4  # ... and slower than this
GO_AROUND_MIN_CLIMB_M = 0.3  # a go-around never ends lower than this above the start
TERMINAL_REAIM_PERIOD_S = 0.25  # terminal descent re-aimed at the newest carrier prediction
TERMINAL_REAIM_MIN_LEFT_S = 0.6  # ... unless touchdown is this close
TOUCHDOWN_PLANE_M = 0.02  # touchdown figures: last tick with the feet this far above the pad
TERMINAL_TILT_MARGIN_DEG = 5.0  # the terminal descent's thrust tilts this much less than a setpoint may
# the alignment gate (mission.align_*): a gate plan hovers this long at the gate, re-aimed every
# TERMINAL_REAIM_PERIOD_S; aligned this long there, the descent goes on (committed: no backing up);
# the gate is checked from when the reference is this far above it
ALIGN_DWELL_S = 2.0
ALIGN_CONFIRM_S = 0.1
ALIGN_LOOKAHEAD_M = 0.1
ALIGN_PREDICT_S = 0.4  # the offset checked is where the drift across the pad takes it this much later
# ... and the vehicle itself must be on its reference vertically: this close, this slow relative
# to it (two busy processes beside the demo: the vehicle lagged 3.6 m above its reference, was
# judged aligned over the pad 1.1 m above the gate, sank at 1.7 m/s, touched down at 0.69 m/s)
ALIGN_HEIGHT_TOL_M = 0.1
ALIGN_VSPEED_MPS = 0.2
# mean sink from the gate to touchdown: the contact speed adds the drift across the pad (up to
# align_speed_mps) to the sink (campaign, 40 runs: 0.25 m/s: 5 touched down at 0.53-0.69 m/s;
# 0.2: 6; 0.15: 2-3; at 0.5 the paper-2 demo touched down at 0.53-0.65 m/s). On genuine PX4 SIH
# the static case touched down 10-19 cm off the centre at all three (the gate hover's drift)
ALIGN_DESCENT_MPS = 0.15
# ... and the vehicle tilted at most this, both measured and needed to hold station over the pad
# over the next ALIGN_NEED_HORIZON_S (the carrier's acceleration, drag and the estimated wind:
# _tilt_needed_deg): the mock's contact model, like a vehicle on its legs, tips over above 20 deg.
# Holding station in wind on SIH's drag (1 N per m/s of airspeed, 3 m/s of wind plus a 1.4 m/s
# carrier: 24 deg) it would touch down tilted; it holds at the gate instead. At 15 deg measured
# alone a circling carrier's lander passed at 14 deg and touched down at 21; 17 on both landed two
# more of the campaign's calm runs than 15, none tipping over
ALIGN_TILT_DEG = 17.0
ALIGN_NEED_HORIZON_S = 2.0
MAX_ROUND_TRIP_S = 0.2  # a measured setpoint round trip counts up to this (longer: a link to fix)
# the state filter's external acceleration at engagement starts from the wind PX4's position hold
# balanced (its attitude: tracking.estimator.HoldDisturbance) instead of zero, bounded like the
# NMPC's (NmpcConfig.max_bias_mps2)
SEED_BIAS_FROM_HOLD = True
SEED_BIAS_MAX_MPS2 = 4.0
HOLD_PAD_REACH_M = 1.5  # hold envelope: above the pad within this horizontally, the pad is the surface
HOLD_PAD_BELOW_M = 0.3  # ... and not more than this below the pad plane (on it, the estimate high)
HOLD_GROUND_PAD_M = 0.5  # ... elsewhere the ground: local z 0, or a pad below this (it stands on the ground)
# the touchdown guard off the pad (limits.deck_clearance_m): off it means the position
# limits.touchdown_react_s ahead further than mission.touchdown_max_offset_m plus this from the
# centre (surely off, the estimate's error included: at 0.05 m less, the guard's climb fought a
# touchdown 0.24 m off the centre, inside the mock's 0.25 m pad, and bounced it into a crash),
# and there the vehicle may come down onto the clearance at most this fast (not 0: at rest on it
# the guard would push at full thrust); below the clearance it must not meet the deck at all
DECK_GUARD_MARGIN_M = 0.05
DECK_GUARD_IMPACT_MPS = 0.05
# over the pad and sliding across it at v, the touchdown guard lets the vehicle meet the pad at no
# more than sqrt(SLIDE_CONTACT_MPS^2 - v^2) (within [DECK_GUARD_IMPACT_MPS, touchdown_impact_mps]):
# the contact speed is the slide and the sink together (the mock's crash: 0.5 m/s). Why: gusts in
# the sink from the gate touched down at 0.51-0.53 m/s, 0.42 of it across (campaign, gust std
# 0.5-1.0 m/s)
SLIDE_CONTACT_MPS = 0.45
# ... with the slide taken limits.touchdown_react_s ahead on its trend over the last
# SLIDE_TREND_S (a gust in the last 0.1 m grew it 0.2 -> 0.6 m/s in 0.3 s: campaign, gust std
# 0.4-0.6 m/s, four crashes at 0.42-0.60 m/s across); where that leaves no contact speed the
# vehicle must not meet the pad at all until the slide is less (the touchdown detector's bound
# still ends a descent that never calms)
SLIDE_TREND_S = 0.1
# over the pad and this close above it, a setpoint tilts at most this (the gate lets a descent
# through needing at most ALIGN_TILT_DEG; the mock's legs tip over above 20 deg). At 18 deg the cap
# kept a gust's offset from being corrected and that touchdown met the pad's edge (0.25 m:
# tests/companion/data/gusty_sliding_touchdown.toml); at 19 both land
TOUCHDOWN_TILT_CAP_HEIGHT_M = 0.1
TOUCHDOWN_TILT_CAP_DEG = 19.0
# in the terminal descent, this far beyond mission.touchdown_max_offset_m from the pad centre and
# lower than the alignment gate's look-ahead above it, no touchdown is left to fly: go around
# (without it the descent waited out the touchdown detector's bound there; once, with five busy
# processes beside it, the vehicle sank past the carrier's side onto the ground, OFF_PAD)
OFF_PAD_GO_AROUND_M = 0.15
# the touchdown guard's reaction time grows by the longest control-tick gap (over two periods) of
# the ladder's last gap_window_s (2 s), less one period (DegradationLadder.late_by_s; at most
# GUARD_GAP_MAX_S): a starved loop's
# estimate is that much staler too. Why: beside six busy processes the estimate ran behind the
# vehicle past the gate and every setpoint looked safe to a 0.2 s guard (0 guard ticks) while the
# vehicle sank onto the pad at 0.66 m/s
GUARD_GAP_MAX_S = 0.3
POST_PLAN_DESCENT_MPS = 0.2  # past a plan's end the reference presses down onto the pad at this
# SET_ATTITUDE_TARGET type_mask 7 carries no body-rate feed-forward (PX4 ignores the rates when an
# attitude is given), so the attitude setpoint must lead the state: at 0 it is the state's own
# attitude and the vehicle cannot be steered (measured in virtual time on the mock, paper-4: 0 ->
# tracking RMSE 0.9 m and no landing). The lead is 1 / PX4's attitude P gain
# (``vehicle.attitude_p_gain``, MC_ROLL_P / MC_PITCH_P): the lead that makes PX4's attitude P loop
# ask for the NMPC's rate (an explicit q (x) exp(omega / P) gave the same). It was a fixed 0.15 s,
# 1 / 6.5, the ideal mock's gain; genuine PX4 (main 02e73e3b) and the px4-sih mock run 4.0, where
# 0.15 s lagged: px4-sih, virtual time, paper-4 seeds 0-2 truth RMSE 9.2-10.3 cm at 0.15 s, 5.4-5.7
# at 0.20, 4.7-5.6 at 0.25 (1 / 4.0), 4.8-5.5 at 0.30; paper-2 6.2-6.8 -> 5.3-5.6 cm at 0.25.
# tracking/nmpc.py's "must be 0" holds for a vehicle that receives the rate feed-forward (the old
# in-process sim), not for what PX4 is sent.
# rehearsal (mission.rehearsal_clearance_m): the point above the pad counts as reached with the
# reference at rest there and the vehicle this close to it, this slow relative to the pad
REHEARSAL_REACHED_M = 0.15
REHEARSAL_REACHED_MPS = 0.2
REHEARSAL_REF_AT_REST_M = 0.03
REHEARSAL_REF_AT_REST_MPS = 0.05
HOVER_WINDOW = 6  # velocity samples differentiated for the hover-thrust estimate
HOVER_MAX_GAP_S = 0.2  # velocity samples further apart (PX4 time) restart the window
LEAD_S_COLD = 0.6  # a cold plan starts this far ahead of its request (until compute is measured)
LEAD_S_WARM = 0.2
LEAD_MAX_S_COLD = 3.0
LEAD_MAX_S_WARM = 1.0
# after PX4 accepted OFFBOARD, a heartbeat in another mode within this long (s) and before any
# heartbeat in OFFBOARD is one PX4 built before it switched, not a pilot leaving OFFBOARD. Genuine
# PX4 SITL (2026-12-25, the rehearsal): ACK 2 ms after the request, then a heartbeat in HOLD 17 ms
# later, the next (1 s on) in OFFBOARD; read as the pilot's, it ended the landing at engagement.
# PX4 heartbeats once a second: one period plus the link's jitter
OFFBOARD_SWITCH_S = 1.5
LEAD_FACTOR = 1.1  # lead = factor x slowest of the last few compute times + margin
LEAD_MARGIN_S = 0.03
LEAD_MIN_S = 0.05
LEAD_HISTORY = 5
TRACE_MAX_SAMPLES = 200_000  # trace for plots: every other tick, bounded
# a replan starts from the last tick's prediction only while it is this recent (s); an older one
# (a gap in the ticks) is not this tick's state, and the measurement is used instead
PREDICTION_MAX_AGE_S = 0.5
UNFLYABLE_RATE_FACTOR = 1.5  # plan body rates (from node 3) beyond this x the vehicle's bound
UNFLYABLE_TILT_DEG = MAX_TILT_DEG  # plan tilt beyond this at any node
PAD_FLOOR_MARGIN_M = 0.05  # a plan may dip this far below its own pad (FOH overshoot at touchdown)
PLAN_MAX_DELAY_S = 0.5  # a replan landing later than the current plan by more is rejected ...
PLAN_MAX_TOTAL_DELAY_S = 0.75  # ... or later than this approach's first plan by more, plus
PLAN_SLIP_PER_S = 0.25  # ... this much per second flown since it (time-to-go still shrinks)


class Px4Command(Enum):
    """A PX4 command the driver issues (with its COMMAND_ACK wait) and reports back."""

    ARM = "arm"
    OFFBOARD = "offboard"
    HOLD = "hold"
    DISARM = "disarm"
    FORCE_DISARM = "force_disarm"  # param2 21196: past PX4's "not landed" check


def px4_in_air(landed: LandedState, armed: bool) -> bool:
    """Airborne as PX4 says it (EXTENDED_SYS_STATE's landed state; before PX4 has said one, armed)."""
    return landed in (LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING) or (
        landed == LandedState.UNDEFINED and armed
    )


class EventKind(Enum):
    TRANSITION = "transition"
    FAILSAFE = "failsafe"
    NOTICE = "notice"
    ESTIMATE = "estimate"  # the state estimate: its external acceleration seeded at engagement
    GO_AROUND = "go_around"
    TERMINAL_DESCENT = "terminal_descent"
    DESCENT_REFUSED = "descent_refused"
    REPLAN_LATE = "replan_late"  # a request overdue (counts toward the watchdog)
    REPLAN_DISCARDED = "replan_discarded"  # a late plan that arrived after all
    REPLAN_REJECTED = "replan_rejected"  # failed or refused by the acceptance policy
    NMPC = "nmpc"  # NMPC fallback or clamp (per tick: not printed)
    SETPOINT_REPLACED = "setpoint_replaced"  # the gate replaced a setpoint (per tick: not printed)
    COMMAND = "command"  # a PX4 command's outcome
    PX4_TEXT = "px4_text"  # STATUSTEXT from PX4 or the carrier
    PLANNER = "planner"  # planner worker ready / failed
    SERVICE = "service"  # driver-level: timeout, shutdown, tick errors
    TOUCHDOWN = "touchdown"  # contact: offset_m from the pad centre, speed_mps relative to it
    # a HOLD for lost telemetry taken back: old_state where the landing was, measured s after the
    # HOLD request the telemetry was back
    TAKE_BACK = "take_back"


QUIET_KINDS = frozenset({EventKind.NMPC, EventKind.SETPOINT_REPLACED})


class Rejection(Enum):
    """Why a plan reply is not flown."""

    FAILED = "failed"
    TOO_LOW = "too_low"
    POSTPONES_TOUCHDOWN = "postpones_touchdown"
    UNFLYABLE = "unflyable"
    LATE = "late"


@dataclass(frozen=True)
class GuidanceEvent:
    """One typed event: ``kind`` plus the fields that apply; ``message`` is for humans only."""

    t_s: float
    kind: EventKind
    message: str
    fault: Fault | None = None
    state: State | None = None  # TRANSITION: the new state
    rejection: Rejection | None = None
    command: Px4Command | None = None
    accepted: bool | None = None  # COMMAND: the outcome
    seq: int | None = None  # plan request sequence number
    severity: int | None = None  # PX4_TEXT: MAV_SEVERITY
    old_state: State | None = None  # TRANSITION: the state left
    detail: str | None = None  # TRANSITION: why; FAILSAFE: the decision
    measured: float | None = None  # FAILSAFE: the quantity behind it (s, m, count or m/s)
    offset_m: float | None = None  # TOUCHDOWN, DESCENT_REFUSED (off the pad): offset from the pad centre
    speed_mps: float | None = None  # TOUCHDOWN: speed relative to the pad

    def as_json(self, t0_s: float) -> dict[str, Any]:
        d: dict[str, Any] = {
            "t_s": round(self.t_s - t0_s, 3),
            "kind": self.kind.value,
            "message": self.message,
        }
        for name in ("fault", "state", "rejection", "command", "old_state"):
            v = getattr(self, name)
            if v is not None:
                d[name] = v.value
        for name in ("accepted", "seq", "severity", "detail", "measured", "offset_m", "speed_mps"):
            v = getattr(self, name)
            if v is not None:
                d[name] = v
        return d


@dataclass(frozen=True)
class Setpoint:
    """SET_ATTITUDE_TARGET content (type_mask 7): attitude body FLU -> ENU, normalized thrust."""

    t_s: float
    q_enu_flu_wxyz: FloatArray
    thrust_norm: float
    replaced_by_gate: bool


@dataclass(frozen=True)
class TickOutput:
    setpoint: Setpoint | None
    commands: tuple[Px4Command, ...]
    plan_request: PlanRequest | None
    events: tuple[GuidanceEvent, ...]


@dataclass(frozen=True)
class AcceptancePolicy:
    """The one plan-acceptance policy (sim, service, replay). Limits in SI / degrees."""

    min_plan_height_m: float = 0.15
    max_rate_radps: float = math.inf  # from node 3 (node 2 may carry the tracker's start limit)
    max_tilt_deg: float = UNFLYABLE_TILT_DEG
    max_delay_s: float = PLAN_MAX_DELAY_S
    max_total_delay_s: float = PLAN_MAX_TOTAL_DELAY_S
    max_slip_per_s: float = PLAN_SLIP_PER_S


def judge_plan(
    reply: PlanReply,
    current: Plan | None,
    first_end_s: float | None,
    policy: AcceptancePolicy,
    first_t0_s: float | None = None,
) -> tuple[Rejection | None, str]:
    """(None, "") when the reply's plan may be flown, else why not. ``current``: the plan being
    flown; ``first_end_s`` / ``first_t0_s``: touchdown and start times of this approach's first
    plan. A receding horizon that keeps postponing the touchdown never lands, so a plan may land
    at most ``max_total_delay_s`` after the first plan's touchdown plus ``max_slip_per_s`` per
    second since its start: the time to go then shrinks by at least 1 - 0.25 s per second flown
    and the approach ends, while a vehicle that lags its plans (PX4 SIH: drag, slower attitude
    loop; paper-2 slipped 0.8-0.9 s in 4 s and went around twice) is given the time it needs."""
    plan = reply.plan
    if not reply.ok or plan is None or not bool(np.all(np.isfinite(plan.state))):
        return Rejection.FAILED, f"{reply.status} {reply.message[:80]}"
    low = float(np.min(plan.state[:, 2]))
    # the floor is relative to the pad the plan lands on, not only to the EKF's origin: PX4's local
    # z = 0 is where its EKF started, not the ground (measured -0.50 .. +0.23 m), so a pad on the
    # ground can read below zero; a plan may always go down to its own pad
    floor = min(policy.min_plan_height_m, float(plan.state[-1, 2]) - PAD_FLOOR_MARGIN_M)
    if low < floor:
        return Rejection.TOO_LOW, f"goes down to z = {low:.2f} m (< {floor:.2f} m)"
    end_new = plan.t0_s + plan.t_f_s
    if current is not None and end_new > current.t0_s + current.t_f_s + policy.max_delay_s:
        return (
            Rejection.POSTPONES_TOUCHDOWN,
            f"touchdown {end_new - current.t0_s - current.t_f_s:.2f} s later",
        )
    if first_end_s is not None:
        flown_s = 0.0 if first_t0_s is None else max(0.0, plan.t0_s - first_t0_s)
        allowed_s = policy.max_total_delay_s + policy.max_slip_per_s * flown_s
        if end_new > first_end_s + allowed_s:
            return (
                Rejection.POSTPONES_TOUCHDOWN,
                f"touchdown {end_new - first_end_s:.2f} s after the first plan's "
                f"(> {allowed_s:.2f} s after {flown_s:.1f} s)",
            )
    why = plan_unflyable(plan, policy)
    if why:
        return Rejection.UNFLYABLE, why
    return None, ""


def plan_unflyable(plan: Plan, policy: AcceptancePolicy) -> str:
    """Why ``plan`` cannot be flown ('' when it can): body rates or tilt, from node 3 (nodes 1-2
    carry the measured start, which a gust may have tilted: that is the tracker's to correct)."""
    if plan.state.shape[0] <= 2:
        return ""
    rate = float(np.max(np.abs(plan.state[2:, 10:13])))
    if rate > policy.max_rate_radps:
        return f"body rate {rate:.2f} rad/s"
    s2 = float(np.max(plan.state[2:, 7] ** 2 + plan.state[2:, 8] ** 2))
    tilt = math.degrees(2.0 * math.asin(min(1.0, math.sqrt(s2))))
    if tilt > policy.max_tilt_deg:
        return f"tilt {tilt:.0f} deg"
    return ""


def vehicle_x(v: VehicleState | None) -> FloatArray | None:
    """The 13-state of a VehicleState (None until position, velocity, attitude and rates are known)."""
    if v is None or not v.has_kinematics:
        return None
    assert v.pos_enu_m is not None and v.vel_enu_mps is not None
    assert v.q_enu_flu_wxyz is not None and v.rates_flu_radps is not None
    return np.concatenate([v.pos_enu_m, v.vel_enu_mps, v.q_enu_flu_wxyz, v.rates_flu_radps])


@dataclass
class _PlanState:
    """The plans the core knows about (all on the driver's clock)."""

    landing: Plan | None = None
    landing_carrier: Any = None  # the carrier prediction the landing plan was made for
    first_end_s: float | None = None  # touchdown time of this approach's first accepted plan
    first_t0_s: float | None = None  # and its start time
    hold: Plan | None = None
    hold_pos: FloatArray | None = None
    go_around: Plan | None = None
    go_around_target: FloatArray | None = None
    tracked: Plan | None = None


@dataclass
class _ReplanState:
    fresh_needed: bool = False
    next_s: float = 0.0
    late_marks: int = 0
    in_flight: PlanRequest | None = None
    in_flight_since_s: float = 0.0
    in_flight_cold: bool = False
    carriers: dict[int, Any] = field(default_factory=dict)
    lead_s: dict[bool, float] = field(default_factory=lambda: {True: LEAD_S_COLD, False: LEAD_S_WARM})
    compute_hist: dict[bool, list[float]] = field(default_factory=lambda: {True: [], False: []})
    seq: int = 0

    def learn_lead(self, cold: bool, compute_s: float, floor_s: float = LEAD_MIN_S) -> float:
        """Record a compute time (s) of a cold or warm plan; the next request of that kind starts
        this far ahead: the slowest of the last few times x LEAD_FACTOR plus a margin, within
        [``floor_s``, the kind's cap] (the plan then starts when it arrives, not before)."""
        hist = self.compute_hist[cold]
        hist.append(compute_s)
        del hist[:-LEAD_HISTORY]
        cap = LEAD_MAX_S_COLD if cold else LEAD_MAX_S_WARM
        self.lead_s[cold] = min(max(LEAD_FACTOR * max(hist) + LEAD_MARGIN_S, floor_s), cap)
        return self.lead_s[cold]


class GuidanceCore:
    """Build with the service config, then feed it (see the module docstring)."""

    def __init__(
        self,
        config: ServiceConfig,
        *,
        auto_start: bool,
        t0_s: float,
        compile_nmpc: bool = True,
        scenario: Any = None,
    ) -> None:
        """``t0_s``: the driver's clock at start (report times count from it); ``scenario``: a loaded
        :class:`planning.scenario.Scenario` (default: ``config.scenario`` flown by
        ``vehicle.airframe``); ``compile_nmpc``: compile the NMPC's linearization with gcc (cached),
        as ``sim`` always did."""
        from companion.carrier_estimator import CarrierEstimator, filter_config_for
        from companion.closed_loop import compile_tracker
        from tracking.estimator import StateFilter
        from tracking.nmpc import NmpcConfig, NmpcTracker
        from tracking.thrust import (
            HoverEstimatorConfig,
            HoverThrustEstimator,
            ThrustMap,
            VerticalAccelEstimator,
        )

        cfg = config
        self.cfg = cfg
        self.t0_s = t0_s
        self.scenario = scenario if scenario is not None else flight_scenario(cfg)
        self.params: QuadrotorParams = self.scenario.params
        self.pad_offset = np.asarray(self.scenario.pad_offset_m, dtype=float)
        self.tracker = NmpcTracker(
            self.params,
            NmpcConfig(
                post_plan_descent_mps=POST_PLAN_DESCENT_MPS,
                attitude_lookahead_s=1.0 / cfg.vehicle.attitude_p_gain,
                max_tilt_deg=cfg.limits.max_tilt_deg,
                max_rate_radps=cfg.limits.max_rate_radps,
            ),
        )
        self.compile_status = compile_tracker(self.tracker) if compile_nmpc else "nmpc interpreted"
        # pay the tracker's first-call costs (reference table, first QP: ~60 ms) before any
        # telemetry arrives, not in the first control ticks; READY's hold plan replaces this one
        warm = hover_plan(self.params, np.array([0.0, 0.0, 1.0]), 2.0)
        self.tracker.set_plan(warm)
        self.tracker.update(0.5, self.params.hover_state([0.0, 0.0, 1.0]))
        from tracking.fallback import ClosedFormTracker

        # the degradation ladder's rungs below the NMPC: a closed-form tracker (no solver), then PX4
        self.closed_form = ClosedFormTracker(self.params, self.tracker.limits)
        self.ladder = DegradationLadder(
            LadderConfig(state_budget_s=max(cfg.timeouts.vehicle_s, 2.0 / cfg.rates.control_hz))
        )
        weight_n = self.params.mass_kg * self.params.gravity_mps2
        h0, band = cfg.vehicle.hover_thrust, cfg.vehicle.hover_thrust_band
        self.hover_est = HoverThrustEstimator(
            ThrustMap(h0, weight_n, cfg.vehicle.motor_curve_k),
            self.params.gravity_mps2,
            HoverEstimatorConfig(band=band),  # the estimate stays within h0 +- band
        )
        self.filter = StateFilter(
            self.params.mass_kg, self.params.gravity_mps2, drag_n_per_mps=self.params.drag_n_per_mps
        )
        self.carrier_est = CarrierEstimator(filter_config_for(cfg.carrier))
        self.limits = SafetyLimits(
            vehicle_timeout_s=cfg.timeouts.vehicle_s,
            carrier_timeout_s=cfg.timeouts.carrier_s,
            carrier_deviation_m=cfg.mission.carrier_deviation_m,
            max_replan_failures=cfg.timeouts.max_replan_failures,
            max_tilt_deg=cfg.limits.max_tilt_deg,
            thrust_min_norm=0.0,
            thrust_max_norm=1.0,
            touchdown_max_offset_m=cfg.mission.touchdown_max_offset_m,
            touchdown_max_rel_speed_mps=cfg.mission.touchdown_max_rel_speed_mps,
        )
        self.hold_env = HoldEnvelope(hold_s=cfg.limits.hold_s, impact_mps=cfg.limits.hold_impact_mps)
        lim = cfg.limits
        self.touchdown_env = HoldEnvelope(
            hold_s=lim.touchdown_react_s if lim.touchdown_impact_mps > 0.0 else 0.0,
            brake_mps2=lim.touchdown_brake_mps2,
            impact_mps=lim.touchdown_impact_mps,
        )
        self.deck_env = HoldEnvelope(
            hold_s=lim.touchdown_react_s if lim.deck_clearance_m > 0.0 else 0.0,
            brake_mps2=lim.touchdown_brake_mps2,
            impact_mps=DECK_GUARD_IMPACT_MPS,
        )
        self.round_trip = RoundTripEstimator()
        self._rel_now: tuple[FloatArray | None, FloatArray | None] = (None, None)
        self._pred_now: CarrierPrediction | None = None  # this tick's carrier prediction
        m = cfg.mission
        self.mission = Mission(
            MissionSettings(
                auto_start=auto_start,
                stream_before_offboard_s=m.stream_before_offboard_s,
                go_around_attempts=m.go_around_attempts,
                go_around_min_s=m.go_around_time_s,
                carrier_reacquire_s=m.carrier_reacquire_s,
                first_plan_s=cfg.timeouts.first_plan_s,
                command_retry_s=max(cfg.timeouts.command_ack_s, 0.5),
                force_disarm_after_s=m.force_disarm_after_s,
                rehearsal_hold_s=m.rehearsal_hold_s if m.rehearsal_clearance_m > 0.0 else 0.0,
                telemetry_resume_s=max(cfg.timeouts.vehicle_hold_s - cfg.timeouts.vehicle_s, 0.0),
            )
        )
        self.policy = AcceptancePolicy(
            min_plan_height_m=m.min_plan_height_m,
            max_rate_radps=UNFLYABLE_RATE_FACTOR * self.params.body_rate_max_radps,
            max_tilt_deg=cfg.limits.max_tilt_deg,  # the setpoint limit (plans keep 5 deg under it)
        )
        self.replan_watch = ReplanWatch(cfg.timeouts.max_replan_failures)
        self.rec = FlightRecord()
        self.events: list[GuidanceEvent] = []
        self.plans = _PlanState()
        self._rp = _ReplanState()
        self.planner_ready = False
        # telemetry facts
        self.vehicle: VehicleState | None = None
        self._last_carrier_meas: tuple[float, FloatArray] | None = None
        self._offboard_ack_s = -math.inf
        self._offboard_seen_s = -math.inf  # the last heartbeat (receive time) that said OFFBOARD
        self._on_ground_since: float | None = None
        self._prev_rel: tuple[FloatArray, FloatArray] | None = None
        self._slide_hist: deque[tuple[float, float]] = deque()  # (t s, slide across the pad m/s)
        self._vz_accel = VerticalAccelEstimator(HOVER_WINDOW, min_span_s=0.01, max_gap_s=HOVER_MAX_GAP_S)
        self._hover_ok = False  # the last setpoint was an NMPC solution (the estimate may learn)
        self._pad_contact = False  # PX4 on the ground or the touchdown detector sees contact
        self._nmpc_fallbacks = 0  # in a row
        # this tick's state predicted to when its setpoint acts (engaged only), and that time
        self._last_prediction: tuple[FloatArray, float] | None = None
        self._last_stream_s: float | None = None  # the last tick that streamed a tracked setpoint
        self.carrier_state: CarrierState | None = None  # the latest (frame source, EKF 1-sigma)
        self.relative_cfg = RelativeStateConfig()
        self.touchdown = TouchdownDetector(TouchdownConfig())
        self.support = SupportWitness()  # the pad carries the vehicle: a refused disarm may be forced
        self._filter_t: float | None = None
        # the wind PX4's hold balances before engagement: the filter's first external acceleration
        self.hold_disturbance = HoldDisturbance(
            self.params.gravity_mps2, self.params.drag_n_per_mps / self.params.mass_kg
        )
        self._last_thr = cfg.vehicle.hover_thrust
        self._last_thrust_n = weight_n
        # what was sent when: the thrust acting at a measurement was sent one round trip earlier
        self._sent_thrust_n = ThrustHistory(weight_n)
        self._sent_thr = ThrustHistory(cfg.vehicle.hover_thrust)
        self._ticks = 0
        self._last_tick_s: float | None = None
        self._terminal = False  # flying the terminal descent (no more replans)
        # rehearsal: the terminal descent ends this far above the pad and holds there (0 = land)
        self.rehearsal_clearance_m = cfg.mission.rehearsal_clearance_m
        # the tick of this descent closest to counting as at the rehearsal point: (worst of the
        # four checks as a fraction of its bound, the four values); said when it is never reached
        self._rehearsal_closest: tuple[float, tuple[float, float, float, float]] | None = None
        self._descent_fault: Fault | None = None  # the terminal descent cannot be flown: go around
        self._off_pad_m: float | None = None  # Fault.OFF_PAD_LOW: how far off the pad centre (m)
        self._gap_since_s: float | None = None  # a telemetry gap ridden out since (_telemetry_lost)
        self._terminal_refresh_s = 0.0
        self._gate_hold = False  # hovering at the alignment gate
        self._gate_passed = False  # aligned at the gate once: below it, looser limits
        self._aligned_since: float | None = None
        self.crashed = False
        self.landing_started_s: float | None = None
        self.last_setpoint: Setpoint | None = None
        self.gave_up: str | None = None  # waited too long for the vehicle or the carrier: stop
        self._out_events: list[GuidanceEvent] = []

    # ================================================================== inputs
    def on_vehicle(self, state: VehicleState) -> None:
        self.vehicle = state
        hb = state.heartbeat_time_s
        if hb is not None and state.mode is not None and state.mode.main == Px4MainMode.OFFBOARD:
            self._offboard_seen_s = max(self._offboard_seen_s, hb)
        if not self.mission.engaged:
            if (
                px4_in_air(state.landed_state, state.armed)
                and state.q_enu_flu_wxyz is not None
                and state.vel_enu_mps is not None
            ):
                self.hold_disturbance.push(state.time_s, state.q_enu_flu_wxyz, state.vel_enu_mps)
            else:
                self.hold_disturbance.reset()
        if state.source_message in ("LOCAL_POSITION_NED", "ODOMETRY") and state.vel_enu_mps is not None:
            self._on_velocity_sample(state.time_boot_ms * 1e-3, float(state.vel_enu_mps[2]))

    def _on_velocity_sample(self, t_px4_s: float, vz_mps: float) -> None:
        """Hover-thrust estimate from PX4's own velocity timestamps (``time_boot_ms``; not the
        receive times, which jitter under load) and the thrust commanded then; frozen (no sample
        taken) while the last setpoint was not an NMPC solution (fallback, gate, idle)."""
        if not (
            self.cfg.vehicle.estimate_hover_thrust
            and self.mission.engaged
            and self._hover_ok
            and not self._pad_contact
        ):
            self._vz_accel.reset()
            return
        v = self.vehicle
        t_rx = v.position_time_s if v is not None and v.position_time_s is not None else None
        thr = self._last_thr if t_rx is None else self._sent_thr.acting_at(t_rx - self.actuation_lag_s)
        s = self._vz_accel.push(t_px4_s, vz_mps, thr)
        if s is not None and v is not None and v.q_enu_flu_wxyz is not None:
            self.hover_est.update(
                s.thrust_mean_normalized,
                s.accel_z_mps2,
                tilt_rad(v.q_enu_flu_wxyz),
                s.last_dt_s,
                drag_accel_mps2=float(self.params.drag_accel(np.array([0.0, 0.0, vz_mps]))[2]),
            )

    def on_setpoint_echo(self, ev: SetpointEcho) -> None:
        """PX4's ATTITUDE_TARGET: one sample of the setpoint round trip (companion.link_latency)."""
        self.round_trip.echo(ev.time_s, ev.thrust)

    @property
    def measured_round_trip_s(self) -> float:
        """The measured setpoint round trip (s) the state is also predicted over, at most
        ``MAX_ROUND_TRIP_S``; 0 before it is measured or with ``vehicle.measure_round_trip`` off."""
        rtt = self.round_trip.round_trip_s
        if rtt is None or not self.cfg.vehicle.measure_round_trip:
            return 0.0
        return min(rtt, MAX_ROUND_TRIP_S)

    @property
    def actuation_lag_s(self) -> float:
        """From a setpoint's send to its effect as the telemetry shows it: the measured round trip
        plus ``vehicle.command_latency_s`` (s)."""
        return self.cfg.vehicle.command_latency_s + self.measured_round_trip_s

    def on_carrier(self, ev: CarrierState) -> None:
        self.carrier_state = ev
        ok = self.carrier_est.update(ev.time_s, ev.pos_enu_m, ev.vel_enu_mps, ev.time_boot_ms)
        if ok or self._last_carrier_meas is None:
            t_meas = self.carrier_est.t_s if ok else ev.time_s
            self._last_carrier_meas = (t_meas, np.array(ev.pos_enu_m))

    def on_status_text(self, ev: StatusText) -> None:
        self.event(ev.time_s, EventKind.PX4_TEXT, f"PX4[{ev.system_id}] {ev.text}", severity=ev.severity)
        if ev.system_id == self.cfg.vehicle.system_id and ev.severity <= 2 and "crash" in ev.text.lower():
            self.crashed = True  # the vehicle says it crashed (the mock does; PX4 may not)

    def command_wanted(self, command: Px4Command) -> bool:
        """Whether a command issued earlier is still wanted: a driver asks before each re-send of
        one not yet acknowledged (a HOLD request lost in a link gap is not re-sent once the
        mission has taken the vehicle back, :meth:`companion.mission.Mission.wants_hold`)."""
        if command == Px4Command.HOLD:
            return self.mission.wants_hold
        return True

    def on_command_result(self, t_s: float, command: Px4Command, accepted: bool, detail: str = "") -> None:
        """The outcome of a command from :attr:`TickOutput.commands` (``t_s``: when it was known)."""
        if accepted and command == Px4Command.OFFBOARD:
            self._offboard_ack_s = t_s
        text = f"command {command.value}: " + ("accepted" if accepted else detail or "failed")
        self.event(t_s, EventKind.COMMAND, text, command=command, accepted=accepted)

    def on_planner_ready(
        self,
        t_s: float,
        setup_ms: float,
        warm_up_ms: float,
        detail: str = "",
        cold_plan_ms: float | None = None,
    ) -> None:
        """``detail``: how it plans (e.g. the SCP discretization's compile status);
        ``cold_plan_ms``: a whole cold plan timed at the planner's start, on this computer under its
        load: the first plan is then asked for that far ahead (as later ones are, from their own
        compute times), never less than ``LEAD_S_COLD``."""
        self.planner_ready = True
        extra = f"; {detail}" if detail else ""
        if cold_plan_ms is not None and math.isfinite(cold_plan_ms) and cold_plan_ms > 0:
            lead = self._rp.learn_lead(True, cold_plan_ms / 1e3, floor_s=LEAD_S_COLD)
            extra += f"; a cold plan {cold_plan_ms:.0f} ms: first plan {lead:.2f} s ahead"
        self.event(
            t_s,
            EventKind.PLANNER,
            f"planner ready (set-up {setup_ms:.0f} ms, warm-up {warm_up_ms:.0f} ms{extra})",
        )

    def on_plan_refused(self, req: PlanRequest) -> None:
        """The driver could not hand ``req`` to a planner (nothing was sent)."""
        if self._rp.in_flight is not None and self._rp.in_flight.seq == req.seq:
            self._rp.in_flight = None

    def on_plan_reply(self, t_s: float, rep: PlanReply) -> None:
        """A planner's answer, delivered when it would be available (compute time included)."""
        rp = self._rp
        cold = rp.in_flight_cold
        if rp.in_flight is not None and rp.in_flight.seq == rep.seq:
            rp.in_flight = None
        self.rec.replan_ms.append(rep.compute_ms)
        if not cold:
            self.rec.warm_replan_ms.append(rep.compute_ms)
        if rep.compute_ms > 0:
            rp.learn_lead(cold, rep.compute_ms / 1e3)
        carrier = rp.carriers.pop(rep.seq, None)
        rp.carriers.clear()
        req_late = rp.late_marks > 0
        rp.late_marks = 0
        if req_late:
            self.event(
                t_s,
                EventKind.REPLAN_DISCARDED,
                f"replan {rep.seq} arrived late ({rep.compute_ms:.0f} ms): discarded",
                seq=rep.seq,
                rejection=Rejection.LATE,
            )
            return
        if self.mission.state not in LANDING or self._terminal:
            return  # e.g. aborted meanwhile, or already in the terminal descent
        why, text = judge_plan(
            rep, self.plans.landing, self.plans.first_end_s, self.policy, self.plans.first_t0_s
        )
        if why is not None:
            self.rec.replans_failed += 1
            self.replan_watch.record("failed")
            verb = "failed" if why == Rejection.FAILED else f"rejected ({why.value})"
            self.event(
                t_s, EventKind.REPLAN_REJECTED, f"replan {rep.seq} {verb}: {text}", seq=rep.seq, rejection=why
            )
            if self.plans.landing is None:
                rp.fresh_needed = True
            return
        assert rep.plan is not None
        self.rec.replans_ok += 1
        self.replan_watch.record("ok")
        self.plans.landing = rep.plan
        self.plans.landing_carrier = carrier
        if self.plans.first_end_s is None:
            self.plans.first_end_s = rep.plan.t0_s + rep.plan.t_f_s
            self.plans.first_t0_s = rep.plan.t0_s

    # ================================================================== events
    def event(self, t_s: float, kind: EventKind, message: str, **fields: Any) -> GuidanceEvent:
        ev = GuidanceEvent(t_s, kind, message, **fields)
        self.events.append(ev)
        self._out_events.append(ev)
        return ev

    def event_lines(self) -> list[str]:
        """The event log as text (``t=`` seconds since start), for reports and logs."""
        return [f"t={e.t_s - self.t0_s:.2f} {e.message}" for e in self.events]

    # ================================================================== replanner
    def plan_request(self, now: float) -> PlanRequest | None:
        """The replanner's turn: count an overdue request as late, or make a new request (at
        ``rates.replan_hz`` while landing, from the state predicted at the plan's start)."""
        cfg = self.cfg
        rp = self._rp
        req = rp.in_flight
        if req is not None:
            if self.mission.state not in LANDING or self._terminal:
                return None  # an answer nobody needs any more: not counted
            # a request is late once, when it has not arrived ``replan_deadline_s`` after its
            # planned start; a planner that hangs (no answer for ``planner_hang_s``) counts as
            # late for every replan it blocks, so it trips the watchdog
            deadline = cfg.timeouts.replan_deadline_s
            marks = 0 if now < req.t_now_s + deadline else 1
            if now - rp.in_flight_since_s > cfg.timeouts.planner_hang_s:
                marks = cfg.timeouts.max_replan_failures
            if marks > rp.late_marks:
                rp.late_marks = marks
                self.replan_watch.record("late")
                self.rec.replans_late += 1
                self.event(
                    now, EventKind.REPLAN_LATE, f"replan {req.seq} late (> {deadline:.2f} s)", seq=req.seq
                )
            return None
        if not self.planner_ready or self.mission.state not in LANDING or now < rp.next_s or self._terminal:
            return None
        x = vehicle_x(self.vehicle)
        if x is None or not self.carrier_est.initialized:
            return None
        warm = None if rp.fresh_needed else self.plans.landing
        warm_end_s = math.inf if warm is None else warm.t0_s + warm.t_f_s
        if warm_end_s - now < cfg.mission.replan_min_remaining_s:
            if now <= warm_end_s:
                return None  # too close to touchdown: fly the last plan out
            # it ended and the terminal descent did not take over (the carrier moved on): plan
            # afresh from here. Without this no replan was ever asked for again: on genuine PX4
            # (rehearsal, circling carrier) the approach sat on an expired plan for 75 s
            warm = None
        t_plan = now + rp.lead_s[warm is None]
        x0 = self._predicted_start(now, t_plan, x)
        rp.seq += 1
        budget = cfg.rates.replan_budget_s if warm is not None and cfg.rates.replan_budget_s > 0 else None
        new = PlanRequest(rp.seq, t_plan, x0, self.carrier_est.prediction(), warm, budget)
        rp.in_flight = new
        rp.in_flight_since_s = now
        rp.in_flight_cold = warm is None
        rp.carriers[new.seq] = new.carrier
        rp.late_marks = 0
        rp.fresh_needed = False
        rp.next_s = now + 1.0 / cfg.rates.replan_hz
        return new

    def _predicted_start(self, now: float, t_plan: float, x: FloatArray) -> FloatArray:
        """The state at ``t_plan`` (when the plan will take over): the state moved along the
        reference being tracked (its change from the state's time to ``t_plan``), attitude and
        rates taken from the reference then. Planning from where the vehicle will be, not where it
        was, keeps a plan that takes 200 ms to compute from starting 200 ms in the past.

        The state is this tick's latency-compensated prediction when there is one (what the NMPC
        flew from: the measurement rolled over its age and the actuation lag), else the measured
        state as of now. From the measurement as of now, on genuine PX4 (command_latency_s 0.12)
        the replans started 7.2 cm above the reference they replaced on average over a landing
        (p50 9.6 cm from it; REPORT.json replan_offset_m), the descent's motion over the lag, which
        each replan forgave instead of the tracker closing it; from the prediction 4.3-5.8 cm
        on average (7 landings; p50 6.0-6.9 in 3 of them), and 2-2.5 cm p50 on the mock. In the
        sim (4 seeds, compute 70 ms) the truth tracking RMSE fell from 1.8 to 1.3 cm (ideal,
        paper-2), 2.6 to 2.2 (ideal, paper-4), 5.3 to 4.5 (px4-sih, paper-2), 4.6 to 4.6
        (px4-sih, paper-4)."""
        out = np.asarray(x, dtype=float).copy()
        plan = self.plans.tracked
        if plan is None:
            return out
        t_from = now
        pred = self._last_prediction
        if pred is not None and self.mission.engaged and abs(pred[1] - now) < PREDICTION_MAX_AGE_S:
            out, t_from = pred[0].copy(), pred[1]
        a = plan.sample(t_from - plan.t0_s).state
        b = plan.sample(t_plan - plan.t0_s).state
        out[0:6] += b[0:6] - a[0:6]
        if plan is self.plans.landing:
            out[6:10] = b[6:10] / max(float(np.linalg.norm(b[6:10])), 1e-9)
            out[10:13] = b[10:13]
        return out

    # ================================================================== control tick
    def tick(self, now: float) -> TickOutput:
        """One control tick at ``now``: watchdogs -> mission -> plans -> NMPC -> gate."""
        self._out_events = []
        commands: list[Px4Command] = []
        self._ticks += 1
        dt = 0.0 if self._last_tick_s is None else max(now - self._last_tick_s, 0.0)
        self._last_tick_s = now
        if self.mission.state in LANDING:
            if self._terminal:
                self.rec.terminal_time_s += dt
            else:
                self.rec.replan_active_s += dt
        cfg = self.cfg
        v = self.vehicle
        x = vehicle_x(v)
        v_age = v.age_s(now) if v is not None else math.inf
        faults: set[Fault] = set()
        vehicle_fresh = x is not None and not vehicle_stale(v_age, self.limits)
        if self._telemetry_lost(now, vehicle_fresh, v_age):
            faults.add(Fault.VEHICLE_STALE)
        c_age = self.carrier_est.age_s(now)
        c_ok = self.carrier_est.initialized and self.carrier_est.stats.updates >= CARRIER_MIN_UPDATES
        if carrier_stale(c_age, self.limits):
            faults.add(Fault.CARRIER_STALE)
            c_ok = False
        pred = self.carrier_est.prediction() if self.carrier_est.initialized else None
        rel_p = rel_v = None
        if x is not None and pred is not None:
            rel_p = x[0:3] - (pred.position_m(now) + self.pad_offset)
            rel_v = x[3:6] - pred.velocity_mps(now)
        # carrier vs the path the landing plan assumed
        if self.plans.landing_carrier is not None and self._last_carrier_meas is not None:
            t_m, p_m = self._last_carrier_meas
            if (
                carrier_deviation_m(p_m, self.plans.landing_carrier.position_m(t_m))
                > self.limits.carrier_deviation_m
            ):
                faults.add(Fault.CARRIER_DEVIATION)
        if self.replan_watch.tripped:
            faults.add(Fault.REPLAN_FAILURES)
        if self._descent_fault is not None:
            faults.add(self._descent_fault)
        if self.ladder.rung == Rung.PX4:
            faults.add(Fault.TRACKER_FAILURES)  # the ladder's last rung: PX4's HOLD
        landed = v.landed_state if v is not None else LandedState.UNDEFINED
        px4_on_ground = landed == LandedState.ON_GROUND
        armed = bool(v is not None and v.armed)
        # contact with the pad by our own detector (PX4 may never say ON_GROUND under OFFBOARD
        # attitude control while tilt or thrust is still commanded: measured 26-35 s without)
        contact = None
        # (a rehearsal holds its point, 0.3-1.0 m up, beyond any contact height: the detector's
        # bound is then the rehearsal's, to reach its point)
        if self.mission.state in (State.DESCEND, State.TOUCHDOWN) and rel_p is not None and rel_v is not None:
            hover = self.hover_est.hover_thrust_normalized
            contact = self.touchdown.update(
                now,
                float(rel_p[2]),
                float(rel_v[2]),
                self._last_thr / hover,
                self.pad_uncertainty().vertical_m,
                px4_on_ground,
            )
            if contact.timed_out and self.mission.state == State.DESCEND and self._descent_fault is None:
                what = (
                    "rehearsal point not reached"
                    if self.rehearsal_clearance_m > 0.0
                    else "no contact with the pad"
                )
                bound_s = self.touchdown.config.max_descent_s
                why = f"{what} {bound_s:.0f} s into the descent"
                if self.rehearsal_clearance_m > 0.0:
                    why += f" ({self._rehearsal_miss()})"
                self._refuse_descent(now, Fault.DESCENT_UNSAFE, why)
                faults.add(Fault.DESCENT_UNSAFE)
            self._off_pad_low(now, rel_p, rel_v, contact.phase, faults)
        elif self.mission.state not in (State.DESCEND, State.TOUCHDOWN):
            self.touchdown.reset()
        # supported by the pad or the ground, the vertical acceleration says nothing of the thrust:
        # the hover-thrust estimate learns nothing then (pressed onto the pad it read 0.4 for 0.5)
        self._pad_contact = px4_on_ground or (contact is not None and contact.phase != ContactPhase.AIRBORNE)
        on_ground = px4_on_ground or (contact is not None and contact.phase == ContactPhase.CONFIRMED)
        supported = False
        if self.mission.state == State.DISARM and rel_p is not None and rel_v is not None:
            hover = self.hover_est.hover_thrust_normalized
            supported = self.support.update(now, float(rel_p[2]), float(rel_v[2]), self._last_thr / hover)
        else:
            self.support.reset()
        in_air = px4_in_air(landed, armed)
        self._on_ground_since = (self._on_ground_since or now) if on_ground else None
        td_safe, td_reason = False, ""
        if rel_p is not None and rel_v is not None:
            confirmed = (
                self._on_ground_since is not None
                and now - self._on_ground_since >= cfg.mission.touchdown_confirm_s
            )
            td = check_touchdown(confirmed, rel_p, rel_v, self.limits)
            td_safe, td_reason = td.safe, td.reason
        near_target = False
        tgt = self.plans.go_around_target
        if tgt is not None and x is not None:
            near_target = bool(
                np.linalg.norm(x[0:3] - tgt) < GO_AROUND_REACHED_M
                and np.linalg.norm(x[3:6]) < GO_AROUND_REACHED_MPS
            )
        on_pad = bool(
            rel_p is not None
            and float(np.linalg.norm(rel_p[0:2])) <= cfg.mission.touchdown_max_offset_m + ON_PAD_MARGIN_M
            and abs(float(rel_p[2])) <= ON_PAD_HEIGHT_M
        )
        at_point = self._at_rehearsal_point(now, pred, rel_p, rel_v)
        cone = rel_p is not None and inside_cone(
            rel_p, self.scenario.cone_angle_deg, self.scenario.safe_height_m + CONE_HEIGHT_MARGIN_M
        )
        obs = Observation(
            t_s=now,
            vehicle_fresh=vehicle_fresh,
            armed=armed,
            offboard=self._offboard(),
            in_air=in_air,
            on_ground=on_ground,
            on_pad=on_pad,
            carrier_ready=c_ok,
            planner_ready=self.planner_ready,
            has_landing_plan=self.plans.landing is not None,
            inside_cone=cone,
            touchdown_safe=td_safe,
            touchdown_reason=td_reason,
            near_go_around_target=near_target,
            committed=self._committed(now, rel_p),
            crashed=self.crashed,
            faults=frozenset(faults),
            rel_pos_m=rel_p,
            supported=supported,
            at_rehearsal_point=at_point,
            px4_hold=self._px4_hold(),
        )
        prev_state = self.mission.state
        for act in self.mission.step(obs):
            cmd = self._execute(act, now, x, pred)
            if cmd is not None:
                commands.append(cmd)
        st = self.mission.state
        if (
            st == State.DESCEND
            and pred is not None
            and x is not None
            and rel_p is not None
            and rel_v is not None
        ):
            if (
                not self._terminal
                and self._descent_fault is None
                and float(rel_p[2]) <= cfg.mission.terminal_height_m
            ):
                self._enter_terminal(now, x, pred, rel_p, rel_v)
            elif self._terminal and self.rehearsal_clearance_m > 0.0:
                self._refresh_rehearsal(now, pred, x)
            elif self._terminal and not self._align_gate(now, pred, x, rel_p, rel_v):
                self._refresh_terminal(now, pred, x)
        if st == State.REHEARSE and pred is not None and x is not None and rel_p is not None:
            self._refresh_rehearsal(now, pred, x)
            self.rec.rehearsal_err_m.append(
                (rel_p - np.array([0.0, 0.0, self.rehearsal_clearance_m])).tolist()
            )
        if st == State.CLIMB_AWAY and prev_state == State.REHEARSE:
            rs = rehearsal_summary(self.rec, self.rehearsal_clearance_m)
            assert rs is not None
            self.event(
                now,
                EventKind.NOTICE,
                f"rehearsal: held {self.rehearsal_clearance_m:.2f} m above the pad for "
                f"{self.cfg.mission.rehearsal_hold_s:.1f} s, station keeping RMS {rs['rms_m']:.3f} m "
                f"(horizontal {rs['horizontal_rms_m']:.3f}, vertical {rs['vertical_rms_m']:.3f}, worst "
                f"{rs['max_m']:.3f})",
            )
        if st not in LANDING and st != State.REHEARSE:
            self._terminal = False
        # touchdown figures: horizontal offset and relative speed at the last tick before the
        # feet reached the pad plane (PX4 reports ON_GROUND up to 200 ms later)
        if st == State.TOUCHDOWN and prev_state != State.TOUCHDOWN:
            rp, rv = (rel_p, rel_v) if self._prev_rel is None else self._prev_rel
            if rp is not None and rv is not None:
                self.rec.touchdown_error_m = float(np.linalg.norm(rp[0:2]))
                self.rec.touchdown_relative_speed_mps = float(np.linalg.norm(rv))
                self.event(
                    now,
                    EventKind.TOUCHDOWN,
                    f"touchdown {self.rec.touchdown_error_m:.3f} m off the pad centre at "
                    f"{self.rec.touchdown_relative_speed_mps:.2f} m/s",
                    offset_m=self.rec.touchdown_error_m,
                    speed_mps=self.rec.touchdown_relative_speed_mps,
                )
        if rel_p is not None and rel_v is not None and not on_ground and float(rel_p[2]) > TOUCHDOWN_PLANE_M:
            self._prev_rel = (rel_p.copy(), rel_v.copy())
        if self.mission.engaged and x is not None:
            self.rec.max_tilt_deg = max(self.rec.max_tilt_deg, math.degrees(tilt_rad(x[6:10])))
        if st in LANDING:
            self.landing_started_s = self.landing_started_s or now
        self._check_waits(now)
        self._rel_now = (rel_p, rel_v)
        self._pred_now = pred
        sp = self._stream(now, x, vehicle_fresh, in_air)
        self.last_setpoint = sp
        self._trace(now, x, pred, st, sp)
        req = self.plan_request(now)
        return TickOutput(sp, tuple(commands), req, tuple(self._out_events))

    def _telemetry_lost(self, now: float, vehicle_fresh: bool, age_s: float) -> bool:
        """Whether the vehicle's telemetry is lost for the mission (``Fault.VEHICLE_STALE``: HOLD).
        Older than ``timeouts.vehicle_s`` no setpoint leaves (the estimate is not trusted); far
        from the pad (APPROACH, GO_AROUND) the gap is ridden out on the last setpoint until
        ``timeouts.vehicle_hold_s``, and the landing goes on if the telemetry comes back by then
        (events "telemetry gap"). Why: link dropouts of 0.3-0.5 s ended a quarter of the
        campaign's dropout runs in HOLD high in the approach, where nothing was near."""
        if vehicle_fresh:
            if self._gap_since_s is not None:
                self.event(
                    now,
                    EventKind.NOTICE,
                    f"telemetry gap: vehicle telemetry back after {now - self._gap_since_s:.2f} s, "
                    "the landing goes on",
                )
                self._gap_since_s = None
            return False
        far = self.mission.state in (State.APPROACH, State.GO_AROUND)
        hold_s = max(self.cfg.timeouts.vehicle_hold_s, self.cfg.timeouts.vehicle_s)
        if not far or not age_s <= hold_s:
            self._gap_since_s = None
            return True
        if self._gap_since_s is None:
            self._gap_since_s = now
            self.rec.telemetry_gaps += 1
            self.event(
                now,
                EventKind.NOTICE,
                f"telemetry gap: vehicle telemetry {age_s:.2f} s old in {self.mission.state.value}: "
                f"no setpoint until it is back, PX4 flies the last one; HOLD at {hold_s:.2f} s",
            )
        return False

    def _off_pad_low(
        self, now: float, rel_p: FloatArray, rel_v: FloatArray, phase: ContactPhase, faults: set[Fault]
    ) -> None:
        """The terminal descent low beside the pad (``OFF_PAD_GO_AROUND_M`` beyond
        ``mission.touchdown_max_offset_m``, below ``mission.align_height_m`` + ``ALIGN_LOOKAHEAD_M``,
        airborne) and not coming back (where the drift across the pad takes it in
        ``ALIGN_PREDICT_S`` is beyond too): ``Fault.OFF_PAD_LOW`` at once, a go-around, not a wait
        for the touchdown detector's bound with the deck or the carrier's side below. (A vehicle
        0.49 m off at 0.29 m but closing at 1.2 m/s was sent round, and the go-around from there
        met the pad: campaign, static carrier, 2.9 m/s wind.)"""
        m = self.cfg.mission
        off = float(np.linalg.norm(rel_p[0:2]))
        off_ahead = float(np.linalg.norm(rel_p[0:2] + ALIGN_PREDICT_S * rel_v[0:2]))
        h = float(rel_p[2])
        if (
            self.mission.state != State.DESCEND
            or not self._terminal
            or self.rehearsal_clearance_m > 0.0
            or self._descent_fault is not None
            or phase != ContactPhase.AIRBORNE
            or min(off, off_ahead) <= m.touchdown_max_offset_m + OFF_PAD_GO_AROUND_M
            or h >= m.align_height_m + ALIGN_LOOKAHEAD_M
        ):
            return
        self._off_pad_m = off
        self._refuse_descent(
            now,
            Fault.OFF_PAD_LOW,
            f"{off:.2f} m off the pad centre {h:+.2f} m above it in the terminal descent: no touchdown left",
            offset_m=off,
        )
        faults.add(Fault.OFF_PAD_LOW)

    def _refuse_descent(self, now: float, fault: Fault, text: str, **fields: Any) -> None:
        """The descent cannot be flown (``fault``, an event saying why): the mission goes around."""
        self._descent_fault = fault
        self.event(now, EventKind.DESCENT_REFUSED, text, fault=fault, **fields)

    def _check_waits(self, now: float) -> None:
        """``timeouts.wait_vehicle_s`` / ``wait_carrier_s``: waiting longer in WAIT_VEHICLE /
        WAIT_CARRIER gives up (:attr:`gave_up`; the service stops)."""
        st, t_in = self.mission.state, self.mission.entered_s
        if self.gave_up is not None or st not in (State.WAIT_VEHICLE, State.WAIT_CARRIER):
            return
        if st == State.WAIT_VEHICLE:
            limit, what = (
                self.cfg.timeouts.wait_vehicle_s,
                "vehicle telemetry (check the link and PX4's MAVLink instance)",
            )
        else:
            limit, what = (
                self.cfg.timeouts.wait_carrier_s,
                f"carrier telemetry (system {self.cfg.carrier.system_id})",
            )
        t_in = t_in if st != State.WAIT_VEHICLE or self.mission.history else self.t0_s
        if now - t_in > limit:
            self.gave_up = f"no {what} for {limit:.0f} s"
            self.event(now, EventKind.NOTICE, f"giving up: {self.gave_up}")

    def _offboard(self) -> bool:
        """Whether PX4 flies our setpoints: its last heartbeat says OFFBOARD, or our accepted request
        is newer than it, or that heartbeat is one PX4 built before it switched
        (:data:`OFFBOARD_SWITCH_S`)."""
        v = self.vehicle
        if v is None:
            return False
        hb = v.heartbeat_time_s if v.heartbeat_time_s is not None else -math.inf
        if self._offboard_ack_s > hb:
            return True  # our accepted request is newer than the last heartbeat
        if v.mode is not None and v.mode.main == Px4MainMode.OFFBOARD:
            return True
        return self._offboard_seen_s < self._offboard_ack_s and hb - self._offboard_ack_s < OFFBOARD_SWITCH_S

    def _px4_hold(self) -> bool:
        v = self.vehicle
        return v is not None and v.mode is not None and (v.mode.main, v.mode.sub) == HOLD_MODE

    def _committed(self, now: float, rel_p: FloatArray | None) -> bool:
        """In the last part of the descent (plan ends within ``commit_s`` or the feet are within
        ``commit_height_m`` of the pad) a go-around is more dangerous than the last good plan."""
        m = self.cfg.mission
        if self.mission.state != State.DESCEND:
            return False
        if self._terminal:
            return True
        p = self.plans.landing
        if p is not None and p.t0_s + p.t_f_s - now < m.commit_s:
            return True
        return rel_p is not None and float(rel_p[2]) < m.commit_height_m

    # ------------------------------------------------------------------ terminal descent
    def _enter_terminal(
        self, now: float, x: FloatArray, pred: Any, rel_p: FloatArray, rel_v: FloatArray
    ) -> None:
        cfg = self.cfg
        end_h, dwell = self._rehearsal_end()
        plan, violation = terminal_descent_plan(
            self.params,
            rel_p,
            rel_v,
            pred,
            self.pad_offset,
            now,
            yaw_of(x[6:10]),
            touchdown_speed_mps=cfg.mission.terminal_touchdown_speed_mps,
            rotor_margin_n=cfg.limits.planning_margin_n,
            hold=self.hold_env if self.hold_env.hold_s > 0.0 else None,
            max_tilt_deg=cfg.limits.max_tilt_deg - TERMINAL_TILT_MARGIN_DEG,
            external_accel_mps2=self.filter.bias if self.mission.engaged else None,
            end_height_m=end_h,
            dwell_s=dwell,
            align_above_m=self._align_above_m(end_h),
        )
        h = float(rel_p[2])
        refusal = self.pad_uncertainty().descent_refusal(self.relative_cfg)
        if refusal:
            # the pad is not known well enough relative to the vehicle: never descend blind
            self._refuse_descent(now, Fault.PAD_UNCERTAIN, f"terminal descent refused: {refusal}")
            return
        if violation > cfg.mission.terminal_violation_max:
            # coming in faster than the rotors can brake within the height left: go around
            self._refuse_descent(
                now,
                Fault.DESCENT_UNSAFE,
                f"terminal descent refused at {h:.2f} m above the pad: relative velocity "
                f"{np.round(rel_v, 2).tolist()} m/s cannot be flown (limit violation {violation:.2f})",
            )
            return
        self._terminal = True
        self._rehearsal_closest = None
        self._gate_hold = self._gate_passed = False
        self._aligned_since = None
        self.plans.landing = plan
        self.plans.landing_carrier = pred
        self._terminal_refresh_s = now
        self.touchdown.start(now)
        self.event(
            now,
            EventKind.TERMINAL_DESCENT,
            f"terminal descent from {h:.2f} m above the pad ({plan.t_f_s:.2f} s, relative to the "
            f"predicted pad; limit violation {violation:.2f})",
        )

    def _tilt_needed_deg(self, now: float, pred: Any) -> float:
        """The largest tilt (deg) of the thrust that keeps the vehicle at rest over the pad from now
        to ``ALIGN_NEED_HORIZON_S`` ahead (the sink from the gate): the carrier's predicted
        acceleration, gravity, the model's drag at the carrier's predicted velocity and the state
        filter's external acceleration (wind beyond the model, mostly). Why: the gate's tilt check
        on the measured attitude alone passed a vehicle tilted 14 deg for an instant while holding
        station needed 17 deg, and 20-22 by touchdown as the carrier circled on into the wind
        (1.5 m/s, 2.4 m/s wind, SIH's drag): it touched down at 21 deg, where the mock's legs tip
        over (20)."""
        t = now + np.linspace(0.0, ALIGN_NEED_HORIZON_S, 9)
        _, c_vel, c_acc = carrier_track(pred, t)
        g = np.array([0.0, 0.0, self.params.gravity_mps2])
        f = c_acc + g - self.filter.bias - self.params.drag_accel(c_vel)
        return float(np.degrees(np.max(np.arctan2(np.linalg.norm(f[:, 0:2], axis=1), f[:, 2]))))

    def _align_above_m(self, end_height_m: float) -> float:
        """terminal_descent_plan's ``align_above_m``: a descent to touchdown with the alignment gate
        on is aligned over the centre before its reference reaches the gate's check height (below it,
        as past the gate, the plan keeps its usual horizontal end)."""
        m = self.cfg.mission
        if end_height_m > 0.0 or m.align_height_m <= 0.0:
            return 0.0
        return m.align_height_m + ALIGN_LOOKAHEAD_M

    def _align_gate(self, now: float, pred: Any, x: FloatArray, rel_p: FloatArray, rel_v: FloatArray) -> bool:
        """The alignment gate (``mission.align_*``): below ``align_height_m`` above the pad only
        within ``align_offset_m`` of its centre and ``align_speed_mps`` across it, and on the
        reference vertically; otherwise the terminal descent hovers at the gate (relative to the
        predicted pad) until aligned for ``ALIGN_CONFIRM_S``, bounded by the touchdown detector's
        ``max_descent_s``. Why: in gusts the vehicle drifted 0.27 m off the centre in the last
        0.2 m and touched down sliding at 0.46 m/s, or on the carrier's edge (campaign, px4-sih,
        1.3 m/s wind, 0.8 m/s gusts). Returns True when it handled the tick's re-aim (the plan it
        flies is its own)."""
        m = self.cfg.mission
        tp = self.plans.landing
        if (
            m.align_height_m <= 0.0
            or tp is None
            or self._pad_contact
            or (self._gate_passed and not self._gate_hold)
        ):
            return False  # (past the gate the descent is committed: backing up flapped on PX4)
        ref = tp.sample(now - tp.t0_s).state
        pad = pred.position_m(now) + self.pad_offset
        ref_h = float(ref[2] - pad[2])
        if not self._gate_hold and ref_h > m.align_height_m + ALIGN_LOOKAHEAD_M:
            return False
        # where the drift across the pad takes the vehicle in the next ALIGN_PREDICT_S (on genuine
        # PX4 it was "aligned" 0.05 m off at 0.27 m/s and touched down 0.17 m off the centre); and
        # vertically on its reference (at the gate while hovering there)
        off = float(np.linalg.norm(rel_p[0:2] + ALIGN_PREDICT_S * rel_v[0:2]))
        spd = float(np.linalg.norm(rel_v[0:2]))
        dh = float(rel_p[2]) - ref_h
        dvz = float(rel_v[2] - (ref[5] - pred.velocity_mps(now)[2]))
        tilt = math.degrees(tilt_rad(x[6:10]))
        need = self._tilt_needed_deg(now, pred)
        aligned = (
            off <= m.align_offset_m
            and spd <= m.align_speed_mps
            and abs(dh) <= ALIGN_HEIGHT_TOL_M
            and abs(dvz) <= ALIGN_VSPEED_MPS
            and tilt <= ALIGN_TILT_DEG
            and need <= ALIGN_TILT_DEG
        )
        if self._gate_hold:
            self._aligned_since = (self._aligned_since or now) if aligned else None
            if self._aligned_since is not None and now - self._aligned_since >= ALIGN_CONFIRM_S:
                self._gate_hold = False
                self._gate_passed = True
                self._aligned_since = None
                # the descent from the gate gets the detector's whole bound: a hover that used
                # most of it timed out 0.0-0.3 s before touchdown, and the go-around then ordered
                # met the pad (campaign: three crashes, 0.62 m/s, 24 and 27 deg)
                self.touchdown.start(now)
                self._terminal_from_reference(now, pred, x, gate=False)
                self.event(
                    now,
                    EventKind.TERMINAL_DESCENT,
                    f"aligned over the pad ({off:.2f} m, {spd:.2f} m/s, {dh:+.2f} m from the gate, "
                    f"tilt {tilt:.0f} deg): "
                    "descending from the gate",
                )
            elif now - self._terminal_refresh_s >= TERMINAL_REAIM_PERIOD_S:
                self._terminal_from_reference(now, pred, x, gate=True)
            return True
        if aligned:
            self._gate_passed = True
            return False
        self._gate_hold = True
        self._aligned_since = None
        self.rec.align_holds += 1
        self._terminal_from_reference(now, pred, x, gate=True)
        self.event(
            now,
            EventKind.TERMINAL_DESCENT,
            f"alignment gate: {off:.2f} m off the pad centre at {spd:.2f} m/s across it, {dh:+.2f} m "
            f"and {dvz:+.2f} m/s off the reference vertically, tilted {tilt:.0f} deg and "
            f"{need:.0f} deg to stay over the pad (within "
            f"{m.align_offset_m:.2f} m, {m.align_speed_mps:.2f} m/s, {ALIGN_HEIGHT_TOL_M:.2f} m, "
            f"{ALIGN_VSPEED_MPS:.2f} m/s, {ALIGN_TILT_DEG:.0f} deg): "
            f"hovering {m.align_height_m:.2f} m above the pad until aligned",
        )
        return True

    def _terminal_from_reference(
        self,
        now: float,
        pred: Any,
        x: FloatArray,
        gate: bool,
        duration_s: float | None = None,
        end_height_m: float | None = None,
        dwell_s: float | None = None,
    ) -> None:
        """A new terminal plan that continues the current reference (relative position, velocity,
        acceleration) with the newest carrier prediction: to the alignment gate and hover there
        (``gate``), or to touchdown, in ``duration_s`` or the duration searched as at the terminal
        descent's start."""
        cfg = self.cfg
        tp = self.plans.landing
        assert tp is not None
        tr = now - tp.t0_s
        s0, s1 = tp.sample(tr - 0.01).state, tp.sample(tr + 0.01).state
        ref = tp.sample(tr).state
        acc_abs = (s1[3:6] - s0[3:6]) / 0.02
        self.plans.landing, _ = terminal_descent_plan(
            self.params,
            ref[0:3] - (pred.position_m(now) + self.pad_offset),
            ref[3:6] - pred.velocity_mps(now),
            pred,
            self.pad_offset,
            now,
            yaw_of(x[6:10]),
            touchdown_speed_mps=cfg.mission.terminal_touchdown_speed_mps,
            rel_a0=acc_abs - pred.acceleration_mps2(now),
            rotor_margin_n=cfg.limits.planning_margin_n,
            hold=self.hold_env if self.hold_env.hold_s > 0.0 else None,
            max_tilt_deg=cfg.limits.max_tilt_deg - TERMINAL_TILT_MARGIN_DEG,
            external_accel_mps2=self.filter.bias,
            end_height_m=end_height_m
            if end_height_m is not None
            else (cfg.mission.align_height_m if gate else 0.0),
            dwell_s=dwell_s if dwell_s is not None else (ALIGN_DWELL_S if gate else 0.0),
            mean_descent_mps=ALIGN_DESCENT_MPS,
            duration_s=duration_s,
            align_above_m=0.0 if gate else self._align_above_m(end_height_m or 0.0),
        )
        self.plans.landing_carrier = pred
        self._terminal_refresh_s = now
        self.rec.terminal_reaims += 1

    def _rehearsal_end(self) -> tuple[float, float]:
        """terminal_descent_plan's (end_height_m, dwell_s): for a rehearsal at rest
        ``rehearsal_clearance_m`` above the pad centre, held there (relative to the predicted pad)
        for ALIGN_DWELL_S, as the gate's hover (re-aimed every TERMINAL_REAIM_PERIOD_S: a plan
        of DESCENT_NODES nodes over a long hover cut the corners of a turning carrier's path,
        and the vehicle fell behind it into the ground); (0, 0) to land."""
        if self.rehearsal_clearance_m <= 0.0:
            return 0.0, 0.0
        return self.rehearsal_clearance_m, ALIGN_DWELL_S

    def _refresh_rehearsal(self, now: float, pred: Any, x: FloatArray) -> None:
        """Every TERMINAL_REAIM_PERIOD_S the rehearsal's plan is re-aimed at the newest carrier
        prediction, continuing the current reference to the point above the pad (as the gate's
        hover is): on a turning carrier the prediction made at the cone entry drifts over seconds."""
        tp = self.plans.landing
        if tp is None or now - self._terminal_refresh_s < TERMINAL_REAIM_PERIOD_S:
            return
        end_h, dwell = self._rehearsal_end()
        # on the way to the point the re-aim keeps the time it arrives (searched anew each time,
        # the arrival slid on with every re-aim: the point reached 7.2 s into the descent, or not
        # within the touchdown detector's 8 s); at the point, a fresh short hold
        t_rem = tp.t0_s + tp.t_f_s - dwell - now
        duration = t_rem if t_rem > TERMINAL_REAIM_MIN_LEFT_S else None
        self._terminal_from_reference(
            now, pred, x, gate=True, end_height_m=end_h, dwell_s=dwell, duration_s=duration
        )

    def _at_rehearsal_point(
        self, now: float, pred: Any, rel_p: FloatArray | None, rel_v: FloatArray | None
    ) -> bool:
        """Rehearsal: the reference is at rest at the point above the pad and the vehicle within
        REHEARSAL_REACHED_M of it, slower than REHEARSAL_REACHED_MPS relative to the pad. Also keeps
        the descent's closest tick so far (``_rehearsal_closest``, said by :meth:`_rehearsal_miss`)."""
        tp = self.plans.landing
        if self.rehearsal_clearance_m <= 0.0 or not self._terminal or tp is None or pred is None:
            return False
        if rel_p is None or rel_v is None:
            return False
        point = np.array([0.0, 0.0, self.rehearsal_clearance_m])
        ref = tp.sample(now - tp.t0_s).state
        ref_rel = ref[0:3] - (pred.position_m(now) + self.pad_offset) - point
        ref_rel_v = ref[3:6] - pred.velocity_mps(now)
        values = (
            float(np.linalg.norm(ref_rel)),
            float(np.linalg.norm(ref_rel_v)),
            float(np.linalg.norm(rel_p - point)),
            float(np.linalg.norm(rel_v)),
        )
        bounds = (
            REHEARSAL_REF_AT_REST_M,
            REHEARSAL_REF_AT_REST_MPS,
            REHEARSAL_REACHED_M,
            REHEARSAL_REACHED_MPS,
        )
        worst = max(v / b for v, b in zip(values, bounds, strict=True))
        if self._rehearsal_closest is None or worst < self._rehearsal_closest[0]:
            self._rehearsal_closest = (worst, values)
        return worst < 1.0

    def _rehearsal_miss(self) -> str:
        """Why the rehearsal point was not reached: the descent's closest tick, each check against
        its bound (a user tuning the rehearsal on genuine PX4 needs to know which one held it)."""
        if self._rehearsal_closest is None:
            return "never checked: the reference did not reach the point"
        ref_m, ref_mps, off_m, spd_mps = self._rehearsal_closest[1]
        return (
            f"closest: reference {ref_m:.3f} m / {ref_mps:.3f} m/s off the point at rest "
            f"(bounds {REHEARSAL_REF_AT_REST_M} / {REHEARSAL_REF_AT_REST_MPS}), vehicle {off_m:.3f} m / "
            f"{spd_mps:.3f} m/s (bounds {REHEARSAL_REACHED_M} / {REHEARSAL_REACHED_MPS})"
        )

    def _refresh_terminal(self, now: float, pred: Any, x: FloatArray) -> None:
        """Every 0.25 s re-aim the terminal descent at the newest carrier prediction, continuing
        the current reference (relative position, velocity and acceleration) to touchdown at the
        same time: the prediction made at the cone entry drifts over seconds on a turning carrier."""
        tp = self.plans.landing
        if tp is None:
            return
        t_rem = tp.t0_s + tp.t_f_s - now
        if now - self._terminal_refresh_s < TERMINAL_REAIM_PERIOD_S or t_rem < TERMINAL_REAIM_MIN_LEFT_S:
            return
        self._terminal_from_reference(now, pred, x, gate=False, duration_s=t_rem)

    def pad_uncertainty(self) -> Any:
        """1-sigma of the pad relative to the vehicle (:func:`companion.relative.pad_uncertainty`)
        from both EKFs' reported covariances and how the carrier's position reached our frame."""
        from mav_link.states import FrameSource

        c = self.carrier_state
        v = self.vehicle
        return pad_uncertainty(
            v.pos_std_enu_m if v is not None else None,
            c.pos_std_enu_m if c is not None else None,
            c.frame_source if c is not None else FrameSource.GLOBAL_VIA_ORIGIN,
            self.relative_cfg,
        )

    def _fault_value(self, fault: Fault, now: float) -> float | None:
        """The measured quantity behind a failsafe, for the pilot's text (s, m, count or m/s)."""
        cfg = self.cfg
        if fault == Fault.VEHICLE_STALE:
            return self.vehicle.age_s(now) if self.vehicle is not None else None
        if fault == Fault.CARRIER_STALE:
            return self.carrier_est.age_s(now)
        if (
            fault == Fault.CARRIER_DEVIATION
            and self.plans.landing_carrier is not None
            and self._last_carrier_meas
        ):
            t_m, p_m = self._last_carrier_meas
            return carrier_deviation_m(p_m, self.plans.landing_carrier.position_m(t_m))
        if fault == Fault.REPLAN_FAILURES:
            return float(cfg.timeouts.max_replan_failures)
        if fault == Fault.FIRST_PLAN_TIMEOUT:
            return cfg.timeouts.first_plan_s
        if fault == Fault.DESCENT_UNSAFE and self._prev_rel is not None:
            return -float(self._prev_rel[1][2])  # sink speed onto the pad
        if fault == Fault.PAD_UNCERTAIN:
            return self.pad_uncertainty().vertical_m  # 1-sigma of the pad height
        if fault == Fault.OFF_PAD_LOW:
            return self._off_pad_m  # offset from the pad centre when it went around
        return None

    # ------------------------------------------------------------------ actions
    def _execute(self, act: Any, now: float, x: FloatArray | None, pred: Any) -> Px4Command | None:
        pl = self.plans
        if isinstance(act, Transition):
            self.event(
                now,
                EventKind.TRANSITION,
                f"{act.old.value} -> {act.new.value}: {act.why}",
                state=act.new,
                old_state=act.old,
                detail=act.why,
            )
            if act.new in (State.HOLD, State.PILOT, State.LANDED, State.REHEARSED):
                pl.landing = None
                pl.landing_carrier = None
        elif isinstance(act, Failsafe):
            self.rec.failsafes.append(
                {"t_s": round(now - self.t0_s, 3), "fault": act.fault.value, "decision": act.decision}
            )
            self.event(
                now,
                EventKind.FAILSAFE,
                f"FAILSAFE {act.fault.value}: {act.decision}",
                fault=act.fault,
                detail=act.decision,
                measured=self._fault_value(act.fault, now),
            )
        elif isinstance(act, StartLanding):
            self._descent_fault = None
            pl.landing = None
            pl.landing_carrier = None
            pl.first_end_s = pl.first_t0_s = None
            self._rp.fresh_needed = True
            self._rp.next_s = now
            self.replan_watch.reset()
        elif isinstance(act, StartGoAround | StartClimbAway):  # the climb away is a go-around's climb
            self._descent_fault = None
            pl.landing = None
            pl.landing_carrier = None
            self.replan_watch.reset()
            if x is not None:
                self._start_go_around(now, x, pred)
        elif isinstance(act, Notice):
            self.event(now, EventKind.NOTICE, act.text)
        elif isinstance(act, TakeBack):
            self.rec.take_backs += 1
            self.event(
                now,
                EventKind.TAKE_BACK,
                f"telemetry gap: vehicle telemetry back {act.after_s:.2f} s after the HOLD request, "
                f"PX4's last word OFFBOARD (the request maybe lost in the gap): taking the vehicle "
                f"back from {act.from_state.value}",
                old_state=act.from_state,
                measured=act.after_s,
            )
        elif isinstance(act, RequestArm):
            return Px4Command.ARM
        elif isinstance(act, RequestOffboard):
            return Px4Command.OFFBOARD
        elif isinstance(act, RequestHold):
            return Px4Command.HOLD
        elif isinstance(act, RequestDisarm):
            if act.force:
                self.event(
                    now,
                    EventKind.NOTICE,
                    f"PX4 refuses to disarm; the pad carries the vehicle ({self.support.reason}): "
                    "disarming with force",
                )
                return Px4Command.FORCE_DISARM
            return Px4Command.DISARM
        return None

    def _start_go_around(self, now: float, x: FloatArray, pred: Any) -> None:
        """Climb to a safe point above where the carrier will be (its last known position when its
        telemetry is stale), over ``go_around_time_s``."""
        m = self.cfg.mission
        if pred is not None and not carrier_stale(self.carrier_est.age_s(now), self.limits):
            base = pred.position_m(now + m.go_around_time_s)
        elif self._last_carrier_meas is not None:
            base = self._last_carrier_meas[1]
        else:
            base = x[0:3] - np.array([0.0, 0.0, self.scenario.safe_height_m])
        base = np.asarray(base, dtype=float)
        target = (
            base + self.pad_offset + np.array([0.0, 0.0, self.scenario.safe_height_m + m.go_around_height_m])
        )
        target[2] = max(target[2], x[2] + GO_AROUND_MIN_CLIMB_M)  # never descend in a go-around
        pad_z = float(base[2] + self.pad_offset[2])
        d_xy = x[0:2] - (base[0:2] + self.pad_offset[0:2])
        dist = float(np.linalg.norm(d_xy))
        if x[2] < pad_z and dist < m.go_around_clearance_m:
            # below the carrier: a climb would hit it from below; first step out sideways, same
            # height (the re-approach then plans around it). Above the pad plane a climb is what is
            # left: a vehicle 0.26 m above the deck, 0.45 m off the centre and sinking, was sent
            # sideways at its height and its quintic dipped onto the pad (campaign, 0.83 m/s)
            away = d_xy / dist if dist > 1e-3 else np.array([1.0, 0.0])
            target = np.array([*(x[0:2] + away * (m.go_around_clearance_m - dist)), x[2]])
        self.plans.go_around_target = target
        self.plans.go_around = quintic_plan(self.params, x, target, m.go_around_time_s, now)
        self.event(now, EventKind.GO_AROUND, f"go-around to {np.round(target, 2).tolist()} (ENU m)")

    # ------------------------------------------------------------------ setpoint stream
    def _hold_here(self, now: float, x: FloatArray) -> Plan:
        pl = self.plans
        if pl.hold_pos is None:
            pl.hold_pos = x[0:3].copy()
        if pl.hold is None or now > pl.hold.t0_s + pl.hold.t_f_s - 1.0:
            p = hover_plan(self.params, pl.hold_pos, self.cfg.mission.hold_hover_s)
            p.t0_s = now
            pl.hold = p
        return pl.hold

    def _plan_for(self, stream: Stream, now: float, x: FloatArray) -> Plan:
        pl = self.plans
        if stream == Stream.PLAN and pl.landing is not None:
            pl.hold_pos = None
            return pl.landing
        if stream == Stream.GO_AROUND and pl.go_around is not None:
            gp = pl.go_around
            if now <= gp.t0_s + gp.t_f_s:
                pl.hold_pos = None
                return gp
            assert pl.go_around_target is not None
            pl.hold_pos = pl.go_around_target.copy()  # then hold at the target
        return self._hold_here(now, x)

    def _estimate(self, now: float, x: FloatArray) -> tuple[FloatArray, FloatArray, float]:
        """(state predicted to when the command acts, external-acceleration estimate, that time):
        the filter fuses each new position sample at its receive time, then the state is rolled
        over its age plus ``vehicle.command_latency_s`` with the thrust last commanded."""
        from tracking.estimator import StateFilter, predict_ahead_schedule

        if not self.mission.engaged:
            # PX4 is not flying our setpoints (not OFFBOARD yet): the filter's model, driven by the
            # thrust we command, does not hold, and its acceleration estimate would wind up to
            # explain PX4's own thrust (measured: 0.59 m/s^2 after 20 s in READY), then steer the
            # NMPC at engagement. Raw state until engaged; a fresh filter from engagement on.
            if self._filter_t is not None:
                self.filter = StateFilter(
                    self.params.mass_kg, self.params.gravity_mps2, drag_n_per_mps=self.params.drag_n_per_mps
                )
                self._filter_t = None
            self._sent_thrust_n.clear(self.params.mass_kg * self.params.gravity_mps2)
            return x.copy(), np.zeros(3), now
        v = self.vehicle
        t_meas = v.position_time_s if v is not None and v.position_time_s is not None else now
        lag = self.actuation_lag_s
        if self._filter_t is None and SEED_BIAS_FROM_HOLD:
            seed = self.hold_disturbance.value(now)
            if seed is not None:
                b = self.filter.bias = np.clip(seed, -SEED_BIAS_MAX_MPS2, SEED_BIAS_MAX_MPS2)
                self.event(
                    now,
                    EventKind.ESTIMATE,
                    f"external acceleration from PX4's hold attitude: ({b[0]:+.2f}, {b[1]:+.2f}) m/s^2",
                )
        if self._filter_t is None or t_meas > self._filter_t:
            # the thrust that acted over the filter's step (the middle of it), one lag before
            t_mid = 0.5 * (self._filter_t + t_meas) if self._filter_t is not None else t_meas
            xf = self.filter.update(t_meas, x, self._sent_thrust_n.acting_at(t_mid - lag))
            self._filter_t = t_meas
        else:
            xf = x.copy()
            if self.filter.p is not None:
                xf[0:3], xf[3:6] = self.filter.p, self.filter.v
        bias = self.filter.bias.copy()
        # from the measurement to when the next setpoint acts: the thrusts sent over the last lag
        # act first (the schedule spans [t_meas - lag, now], i.e. horizon = now - t_meas + lag)
        t_from = min(t_meas, now) - lag
        xp = predict_ahead_schedule(
            xf,
            self._sent_thrust_n.schedule(t_from, now),
            self.params.mass_kg,
            self.params.gravity_mps2,
            bias,
            drag_n_per_mps=self.params.drag_n_per_mps,
        )
        return xp, bias, now + lag  # = t_meas + its age + lag

    def _stream(self, now: float, x: FloatArray | None, vehicle_fresh: bool, in_air: bool) -> Setpoint | None:
        """The setpoint for the mission's stream (gated), or None when not streaming."""
        stream = self.mission.stream
        if stream == Stream.NONE or x is None or (not vehicle_fresh and self.mission.engaged):
            if stream == Stream.NONE:
                self.plans.hold_pos = None
            return None
        if stream == Stream.HOLD and not in_air:
            stream = Stream.IDLE  # never "hold here" on the ground: that would be a take-off
        thr_map = self.hover_est.thrust_map
        yaw = yaw_of(x[6:10])
        nmpc_ok = False
        predicted: tuple[FloatArray, float] | None = None  # (state, time) the setpoint acts at
        if stream == Stream.IDLE:
            self._nmpc_fallbacks = 0
            q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
            # level and below PX4's land-detector thrust (MPC_MANTHR_MIN + 0.01 = 0.09 under
            # OFFBOARD attitude control), so PX4 can confirm the landing and accept the disarm
            thr = min(
                thr_map.normalized_from_newtons(4.0 * self.params.rotor_thrust_min_n),
                self.touchdown.config.settle_thrust_norm,
            )
            thrust_n = thr_map.newtons_from_normalized(thr)
        else:
            plan = self._plan_for(stream, now, x)
            pl = self.plans
            if plan is not pl.tracked:
                # blend from the old reference, except into the terminal descent: it starts from
                # the measured relative state, and the old plan's last metres are what it replaces
                blend = pl.tracked is not None and not self._terminal
                if blend and plan is pl.landing and self.mission.engaged:
                    off = self.tracker.switch_offset(plan, now)
                    if off is not None and len(self.rec.switch_offsets) < TRACE_MAX_SAMPLES:
                        self.rec.switch_offsets.append([float(a) for a in off])
                self.tracker.set_plan(plan, now if blend else None)
                pl.tracked = plan
            x_est, bias, t_ctrl = self._estimate(now, x)
            predicted = (x_est, t_ctrl)
            self._last_prediction = predicted if self.mission.engaged else None
            nmpc_ran = self.ladder.rung == Rung.NMPC
            sp = self.tracker.update(t_ctrl, x_est, bias) if nmpc_ran else None
            if sp is not None and (sp.status != "ok" or sp.events):
                self.event(now, EventKind.NMPC, f"nmpc {sp.status} {','.join(sp.events)}")
            if sp is not None:
                self._nmpc_fallbacks = self._nmpc_fallbacks + 1 if sp.status != "ok" else 0
            nmpc_ok = sp is not None and sp.status == "ok"
            if sp is not None:
                self.rec.nmpc_ms.append(sp.solve_ms)
            if sp is None or not nmpc_ok:
                # the NMPC failed (its own fallback is the plan's feed-forward: open loop) or is off:
                # the closed-form tracker on the same reference, a few microseconds, no solver
                sp = self._closed_form_setpoint(t_ctrl, x_est, bias)
                self.rec.closed_form_ticks += 1
            self._step_ladder(now, x, plan, nmpc_ok if nmpc_ran else None)
            q, thrust_n = sp.q_enu_flu_wxyz, sp.thrust_n
            thr = thr_map.normalized_from_newtons(thrust_n)
            if stream == Stream.PLAN and pl.landing is not None and now - plan.t0_s <= plan.t_f_s:
                # measured position against the reference actually tracked (blended across a
                # plan switch) at the measurement's time, as the sim measures it against truth
                v = self.vehicle
                t_meas = v.position_time_s if v is not None and v.position_time_s is not None else now
                ref = self.tracker.reference_at(t_meas)[0:3]
                self.rec.sq_track_err.append(float(np.sum((x[0:3] - ref) ** 2)))
                if len(self.rec.track_t) < TRACE_MAX_SAMPLES:
                    # the reference now, for a truth of the vehicle at the same instant (the demo's
                    # mock: its true position against this clock; the sim measures it in process)
                    self.rec.track_t.append(now)
                    self.rec.track_ref_now.append([float(a) for a in self.tracker.reference_at(now)[0:3]])
        lo, hi = 4.0 * self.params.rotor_thrust_min_n, 4.0 * self.params.rotor_thrust_max_n
        if stream != Stream.IDLE and in_air:
            capped = self._touchdown_tilt_cap(predicted, q, thrust_n, hi)
            if capped is not None:
                self.rec.touchdown_tilt_cap_ticks += 1
                q, thrust_n = capped
                thr = thr_map.normalized_from_newtons(thrust_n)
            held = self._hold_floor(x, q, thrust_n, hi, yaw_of(q))
            if held is not None:
                self.rec.hold_floor_ticks += 1
                q, thrust_n = held
                thr = thr_map.normalized_from_newtons(thrust_n)
            guarded = self._touchdown_guard(predicted, q, thrust_n, hi, yaw_of(q))
            if guarded is not None:
                off_pad, (q, thrust_n) = guarded
                if off_pad:
                    self.rec.deck_guard_ticks += 1
                else:
                    self.rec.touchdown_guard_ticks += 1
                thr = thr_map.normalized_from_newtons(thrust_n)
        self.rec.thrust_violation_n = max(self.rec.thrust_violation_n, thrust_n - hi, lo - thrust_n)
        g = gate_setpoint(q, thr, self.limits, yaw_rad=yaw, hover_thrust_norm=thr_map.hover_thrust_normalized)
        if g.replaced:
            self.rec.setpoints_replaced += 1
            self.event(now, EventKind.SETPOINT_REPLACED, f"setpoint gate: {g.reason}")
        self._hover_ok = nmpc_ok and not g.replaced
        self._last_thr = g.thrust_norm
        self._last_thrust_n = thr_map.newtons_from_normalized(g.thrust_norm)
        self.round_trip.sent(now, g.thrust_norm)
        self._sent_thrust_n.sent(now, self._last_thrust_n)
        self._sent_thr.sent(now, g.thrust_norm)
        return Setpoint(now, g.q_enu_flu_wxyz, g.thrust_norm, g.replaced)

    def _hold_floor(
        self, x: FloatArray, q: FloatArray, thrust_n: float, thrust_max_n: float, yaw: float
    ) -> tuple[FloatArray, float] | None:
        """The tracker's setpoint with its vertical thrust raised where PX4 holding it (the stream
        stopping now) would bring the vehicle onto the surface below faster than the hold envelope
        allows (:meth:`_vertical_floor`). None when the setpoint is safe as it is. The surface:
        the pad when the vehicle is over it within ``HOLD_PAD_REACH_M`` (and not more than
        ``HOLD_PAD_BELOW_M`` under its plane: resting on it, with the pad's estimate a little
        high), else the ground (local z 0, or a pad standing lower: a pad that low stands on the
        ground and is the better measure of it)."""
        rel_p, rel_v = self._rel_now
        height, vz = float(x[2]), float(x[5])
        if rel_p is not None and rel_v is not None:
            pad_z = float(x[2] - rel_p[2])
            if rel_p[2] > -HOLD_PAD_BELOW_M and math.hypot(rel_p[0], rel_p[1]) <= HOLD_PAD_REACH_M:
                height, vz = float(rel_p[2]), float(rel_v[2])
            elif pad_z < HOLD_GROUND_PAD_M:
                height = float(x[2]) - min(pad_z, 0.0)
        return self._vertical_floor(height, vz, x[3:6], q, thrust_n, thrust_max_n, yaw, self.hold_env)

    def _touchdown_tilt_cap(
        self, predicted: tuple[FloatArray, float] | None, q: FloatArray, thrust_n: float, thrust_max_n: float
    ) -> tuple[FloatArray, float] | None:
        """Over the pad and less than ``TOUCHDOWN_TILT_CAP_HEIGHT_M`` above it (the state predicted
        to when the setpoint acts, relative to the pad predicted then), the setpoint's tilt at most
        ``TOUCHDOWN_TILT_CAP_DEG``: its thrust axis is tilted back in the same vertical plane and
        the thrust raised to keep its vertical part (at most ``thrust_max_n``). None when it is
        within the cap or not there. Why: a tracker correcting a gust's 0.22 m offset in the last
        0.1 m tilted the vehicle from 13 (the tilt needed) to 20 deg, and it touched down at 20.0,
        where the mock's legs tip over (campaign, gust std 0.55 m/s). In contact with the pad
        (until the settle takes over) wherever the vehicle is: held by the circling pad, the
        tracker saw its reference run on and tilted it 20-24 deg in the 0.3 s before PX4's
        ON_GROUND; rocking back from that, the vehicle turned faster than PX4's land detector
        allows (LNDMC_ROT_MAX) for another 0.6 s, and PX4 refused the disarm."""
        pred = self._pred_now
        if predicted is None or pred is None or not self._terminal:
            return None
        if not self._pad_contact:
            x_est, t_ctrl = predicted
            rel_p = x_est[0:3] - (pred.position_m(t_ctrl) + self.pad_offset)
            h = float(rel_p[2])
            over = math.hypot(float(rel_p[0]), float(rel_p[1])) <= self.cfg.mission.touchdown_max_offset_m
            if not (over and 0.0 < h < TOUCHDOWN_TILT_CAP_HEIGHT_M):
                return None
        z_axis = quat_to_rotmat(q)[:, 2]
        tilt = math.acos(min(max(float(z_axis[2]), -1.0), 1.0))
        cap = math.radians(TOUCHDOWN_TILT_CAP_DEG)
        if tilt <= cap:
            return None
        d = z_axis[0:2] / max(float(np.linalg.norm(z_axis[0:2])), 1e-9)
        z_new = np.array([d[0] * math.sin(cap), d[1] * math.sin(cap), math.cos(cap)])
        thrust = min(thrust_n * math.cos(tilt) / math.cos(cap), thrust_max_n)
        return quat_from_z_axis(z_new, yaw_of(q)), thrust

    def _touchdown_guard(
        self,
        predicted: tuple[FloatArray, float] | None,
        q: FloatArray,
        thrust_n: float,
        thrust_max_n: float,
        yaw: float,
    ) -> tuple[bool, tuple[FloatArray, float]] | None:
        """The setpoint with its vertical thrust raised where, over the pad, it would bring the
        vehicle onto the pad faster than ``limits.touchdown_impact_mps`` should the loop stall
        ``limits.touchdown_react_s`` (then brake at ``limits.touchdown_brake_mps2``); off the pad
        but over the carrier (``DECK_GUARD_MARGIN_M``), onto ``limits.deck_clearance_m`` above
        its plane faster than ``DECK_GUARD_IMPACT_MPS`` and below it onto the deck at all (the deck
        is no place to land). On the state predicted to when the setpoint acts (``predicted``: the
        thrusts already sent included, as the tracker saw it) relative to the pad predicted then;
        independent of the tracker's solution and a few closed-form evaluations. Returns (off the
        pad, (attitude, thrust N)); None when safe as it is, off, not within ``HOLD_PAD_REACH_M`` of
        the pad or at or below its plane (the contact logic's business there: a floor can do
        nothing about a speed the vehicle already has at the surface)."""
        pred = self._pred_now
        if predicted is None or self._pad_contact or pred is None:
            return None
        x_est, t_ctrl = predicted
        rel_p = x_est[0:3] - (pred.position_m(t_ctrl) + self.pad_offset)
        rel_v = x_est[3:6] - pred.velocity_mps(t_ctrl)
        h = float(rel_p[2])
        if not (h > 0.0 and math.hypot(float(rel_p[0]), float(rel_p[1])) <= HOLD_PAD_REACH_M):
            return None
        lim = self.cfg.limits
        ahead = rel_p[0:2] + lim.touchdown_react_s * rel_v[0:2]
        off_pad = float(np.linalg.norm(ahead)) > self.cfg.mission.touchdown_max_offset_m + DECK_GUARD_MARGIN_M
        across_now = float(np.linalg.norm(rel_v[0:2]))
        across = across_now + lim.touchdown_react_s * self._slide_trend(t_ctrl, across_now)
        if not off_pad:
            env = self.touchdown_env
            if across > 0.0 and env.impact_mps > 0.0:  # sliding: less of the contact speed is left
                left = math.sqrt(max(SLIDE_CONTACT_MPS**2 - across**2, 0.0))
                env = dataclasses.replace(
                    env,
                    impact_mps=0.0 if left <= 0.0 else max(min(env.impact_mps, left), DECK_GUARD_IMPACT_MPS),
                )
        elif h > lim.deck_clearance_m:
            env, h = self.deck_env, h - lim.deck_clearance_m
        else:
            env = dataclasses.replace(self.deck_env, impact_mps=0.0)
        if env.hold_s <= 0.0:
            return None
        gap = min(self.ladder.late_by_s, GUARD_GAP_MAX_S)
        if gap > 0.0:  # a starved loop: its estimate is staler, the reaction later (GUARD_GAP_*)
            env = dataclasses.replace(env, hold_s=env.hold_s + gap)
        out = self._vertical_floor(h, float(rel_v[2]), x_est[3:6], q, thrust_n, thrust_max_n, yaw, env)
        return None if out is None else (off_pad, out)

    def _slide_trend(self, t_s: float, across_mps: float) -> float:
        """How fast (m/s^2) the slide across the pad grew over the last SLIDE_TREND_S (0 when it
        shrank or there is no history yet): the slide speeds at ``t_s`` kept in ``_slide_hist``."""
        hist = self._slide_hist
        hist.append((t_s, across_mps))
        while len(hist) > 1 and hist[0][0] < t_s - SLIDE_TREND_S:
            hist.popleft()
        t0, a0 = hist[0]
        if t_s - t0 < 0.5 * SLIDE_TREND_S:
            return 0.0
        return max((across_mps - a0) / (t_s - t0), 0.0)

    def _vertical_floor(
        self,
        height_m: float,
        vz_mps: float,
        vel_enu_mps: FloatArray,
        q: FloatArray,
        thrust_n: float,
        thrust_max_n: float,
        yaw: float,
        env: HoldEnvelope,
    ) -> tuple[FloatArray, float] | None:
        """(attitude, collective thrust N) with the vertical thrust raised to the least that keeps
        ``env`` (:func:`companion.safety.hold_safe_thrust_n`) from ``height_m`` above the surface
        at ``vz_mps`` towards it; the horizontal component kept (within ``thrust_max_n``), so the
        attitude levels a little instead of the vehicle accelerating sideways harder. None when
        the setpoint keeps ``env`` as it is."""
        f_vec = quat_to_rotmat(np.asarray(q, dtype=float))[:, 2] * thrust_n
        if not np.all(np.isfinite(f_vec)) or f_vec[2] <= 0.0:
            return None
        fv = hold_safe_thrust_n(
            height_m,
            vz_mps,
            float(f_vec[2]),
            1.0,
            self.params.mass_kg,
            self.params.gravity_mps2,
            thrust_max_n,
            env,
            drag_accel_mps2=float(self.params.drag_accel(vel_enu_mps)[2]),
        )
        if fv <= f_vec[2]:
            return None
        fh = f_vec[0:2]
        room = math.sqrt(max(thrust_max_n**2 - fv**2, 0.0))
        nh = float(np.linalg.norm(fh))
        if nh > room:
            fh = fh * (room / nh)
        f_new = np.array([fh[0], fh[1], fv])
        return quat_from_z_axis(f_new, yaw), float(np.linalg.norm(f_new))

    def _closed_form_setpoint(self, t_ctrl: float, x_est: FloatArray, bias: FloatArray) -> Any:
        """The closed-form tracker's setpoint at ``t_ctrl`` on the reference the NMPC tracks (the
        plan it was just given, blended across a switch and, past its end, moving on with the
        carrier). Why the NMPC's own reference: with the plan's, frozen at its end, the closed form
        held a point while the carrier circled on (genuine PX4, rehearsal: station keeping 0.56 m
        RMS on closed form)."""
        return self.closed_form.update_on_reference(
            t_ctrl, x_est, self.tracker.reference_at, yaw_of(x_est[6:10]), bias
        )

    def _step_ladder(self, now: float, x: FloatArray, plan: Plan, nmpc_ok: bool | None) -> None:
        """One measured step of the degradation ladder (tick interval, NMPC outcome, state age, and
        the vertical envelope against the reference while landing)."""
        v = self.vehicle
        age = v.age_s(now) if v is not None else math.inf
        interval = (
            now - self._last_stream_s if self._last_stream_s is not None else 1.0 / self.cfg.rates.control_hz
        )
        self._last_stream_s = now
        sink = deficit = None
        if self.mission.state in LANDING and not self._terminal and now - plan.t0_s <= plan.t_f_s:
            # against the reference the tracker actually follows (blended across a plan switch)
            xr = self.tracker.reference_at(now)
            deficit = float(xr[2] - x[2])  # > 0: below the reference
            sink = float(xr[5] - x[5])  # > 0: sinking faster than the reference
        d = self.ladder.step(
            TickHealth(now, 1.0 / self.cfg.rates.control_hz, 0.0, interval, nmpc_ok, age, sink, deficit)
        )
        if d.changed:
            self.event(now, EventKind.NOTICE, f"degradation ladder -> {d.rung.name}: {d.reason}")

    def _trace(self, now: float, x: FloatArray | None, pred: Any, st: State, sp: Setpoint | None) -> None:
        r = self.rec
        if len(r.trace_t) >= TRACE_MAX_SAMPLES or x is None or self._ticks % 2 != 0:
            return
        r.trace_t.append(now - self.t0_s)
        r.trace_pos.append([float(a) for a in x[0:3]])
        tr = self.plans.tracked
        ref = tr.sample(now - tr.t0_s).state[0:3] if tr is not None else x[0:3]
        r.trace_ref.append([float(a) for a in ref])
        cp = pred.position_m(now) + self.pad_offset if pred is not None else [math.nan] * 3
        r.trace_carrier.append([float(a) for a in cp])
        r.trace_state.append(st.value)
        q_sp, thr_sp = (
            (sp.q_enu_flu_wxyz, sp.thrust_norm) if sp is not None else (np.array([1.0, 0, 0, 0]), math.nan)
        )
        r.trace_cmd.append([float(a) for a in q_sp] + [float(thr_sp)])

    def pad_distance(self, t_s: float) -> tuple[float, float] | None:
        """(distance to the predicted pad in m, speed relative to the carrier in m/s) at ``t_s``,
        from the latest measurement; None until the vehicle's state and the carrier are known.
        What the pilot's ground station plots (:meth:`companion.pilot.PilotMessenger.values`)."""
        x = vehicle_x(self.vehicle)
        if x is None or not self.carrier_est.initialized:
            return None
        pred = self.carrier_est.prediction()
        d = float(np.linalg.norm(x[0:3] - (pred.position_m(t_s) + self.pad_offset)))
        return d, float(np.linalg.norm(x[3:6] - pred.velocity_mps(t_s)))

    # ================================================================== report facts
    @property
    def terminal(self) -> bool:
        return self._terminal

    @property
    def last_tick_s(self) -> float | None:
        return self._last_tick_s

    @property
    def go_arounds(self) -> int:
        return self.mission.go_arounds
