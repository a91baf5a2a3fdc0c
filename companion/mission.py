"""Mission state machine (sans-I/O): typed observations in, typed actions out.

::

    WAIT_VEHICLE -> WAIT_CARRIER -> READY -(engaged: OFFBOARD)-> APPROACH -> DESCEND -> TOUCHDOWN
        -> DISARM -> LANDED
    faults while landing -> ABORT -> GO_AROUND (bounded attempts) -> APPROACH ...   or   -> HOLD
    rehearsal (``rehearsal_hold_s`` > 0): ... DESCEND -> REHEARSE (station keeping above the pad)
        -> CLIMB_AWAY -> REHEARSED (PX4 asked to HOLD)
    vehicle telemetry lost -> HOLD (request PX4 hold, stop streaming); back within
        ``telemetry_resume_s`` with PX4's last word OFFBOARD (the request maybe lost in the same
        gap) -> ABORT -> GO_AROUND ... (PX4 then seen in HOLD: the HOLD it took after all)
    PX4 leaves OFFBOARD while engaged -> PILOT (stop commanding at once, never re-engage)

Final states: LANDED ("landed"), HOLD ("holding"), PILOT ("aborted"), REHEARSED ("rehearsed").

The service calls :meth:`Mission.step` once per control tick with an :class:`Observation` (facts it
measured: ages, modes, relative state, watchdog results) and executes the returned actions; what to
stream (:attr:`Mission.stream`) follows from the state. Engagement: with ``auto_start`` the mission
asks to arm and to switch to OFFBOARD once the setpoint stream has run long enough; without it, it
streams a hold-here setpoint while armed and airborne and starts when PX4 switches to OFFBOARD
(a switch seen by this process: PX4 already in OFFBOARD at start-up does not engage).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from companion.safety import Fault
from planning.model import FloatArray


class State(Enum):
    WAIT_VEHICLE = "WAIT_VEHICLE"
    WAIT_CARRIER = "WAIT_CARRIER"
    READY = "READY"
    APPROACH = "APPROACH"
    DESCEND = "DESCEND"
    TOUCHDOWN = "TOUCHDOWN"
    DISARM = "DISARM"
    LANDED = "LANDED"
    ABORT = "ABORT"
    GO_AROUND = "GO_AROUND"
    HOLD = "HOLD"
    PILOT = "PILOT"
    OFF_PAD = "OFF_PAD"
    DISARMED = "DISARMED"  # disarmed while engaged, not on the pad (crash, kill switch)
    REHEARSE = "REHEARSE"  # rehearsal: holding the point above the pad
    CLIMB_AWAY = "CLIMB_AWAY"  # rehearsal done: climbing to the go-around point
    REHEARSED = "REHEARSED"  # rehearsal done, PX4 asked to HOLD


FINAL_STATE_NAMES = {
    State.LANDED: "landed",
    State.HOLD: "holding",
    State.PILOT: "aborted",
    State.OFF_PAD: "aborted",
    State.DISARMED: "aborted",
    State.REHEARSED: "rehearsed",
}
ENGAGED = frozenset(
    {
        State.APPROACH,
        State.DESCEND,
        State.TOUCHDOWN,
        State.GO_AROUND,
        State.ABORT,
        State.REHEARSE,
        State.CLIMB_AWAY,
    }
)
LANDING = frozenset({State.APPROACH, State.DESCEND})
# after taking the vehicle back from a HOLD for lost telemetry, PX4 seen in HOLD within this long
# (s) is the HOLD we asked for in the gap, taken after all (PX4 sends its mode at 1 Hz), not a pilot
RESUME_ATTRIBUTION_S = 2.0
# states near the pad from which a HOLD for lost telemetry may be taken back
# (Mission._resume_after_gap): there the HOLD is asked at timeouts.vehicle_s. Not APPROACH or
# GO_AROUND: far from the pad the gap is ridden out to timeouts.vehicle_hold_s already, and a
# HOLD after that is for a gap too long to take back (PX4's own offboard-loss failsafe is 1 s);
# not TOUCHDOWN: on the pad a go-around would be a take-off
RESUMABLE = frozenset({State.DESCEND, State.REHEARSE, State.CLIMB_AWAY})


class Stream(Enum):
    """What the setpoint stream carries in a state."""

    NONE = "none"  # nothing (not streaming)
    HOLD = "hold"  # hold the current position (NMPC on a hover plan)
    PLAN = "plan"  # NMPC on the latest landing plan
    GO_AROUND = "go_around"  # NMPC on the go-around plan
    IDLE = "idle"  # level attitude, minimum thrust (on the pad or on the ground)


@dataclass(frozen=True)
class Observation:
    """What the service knows at ``t_s`` (its clock). Relative state = vehicle - pad (ENU)."""

    t_s: float
    vehicle_fresh: bool
    armed: bool
    offboard: bool
    in_air: bool
    on_ground: bool
    on_pad: bool
    carrier_ready: bool
    planner_ready: bool
    has_landing_plan: bool
    inside_cone: bool
    touchdown_safe: bool
    touchdown_reason: str = ""
    near_go_around_target: bool = False
    committed: bool = False  # in the last part of the descent: replan faults no longer abort
    crashed: bool = False  # the vehicle reported a crash
    faults: frozenset[Fault] = frozenset()
    rel_pos_m: FloatArray | None = None
    supported: bool = False  # the pad carries the vehicle (companion.touchdown.SupportWitness)
    at_rehearsal_point: bool = False  # rehearsal: the vehicle holds the point above the pad
    px4_hold: bool = False  # PX4's last heartbeat says HOLD (AUTO.LOITER)


# ----------------------------------------------------------------------------- actions
@dataclass(frozen=True)
class RequestArm:
    pass


@dataclass(frozen=True)
class RequestOffboard:
    pass


@dataclass(frozen=True)
class RequestHold:
    pass


@dataclass(frozen=True)
class RequestDisarm:
    """``force``: param2 21196, past PX4's "not landed" check (only with the pad's support shown)."""

    force: bool = False


@dataclass(frozen=True)
class StartLanding:
    """Plan afresh from the current state (no warm start) and track it when it arrives."""


@dataclass(frozen=True)
class StartGoAround:
    """Climb to a safe point above the carrier's predicted position."""

    attempt: int


@dataclass(frozen=True)
class StartClimbAway:
    """Rehearsal done: climb to the go-around point above the carrier (then HOLD)."""


@dataclass(frozen=True)
class Failsafe:
    """A failsafe decision (reported in ``failsafes``)."""

    fault: Fault
    decision: str


@dataclass(frozen=True)
class TakeBack:
    """The mission takes the vehicle back from a HOLD for lost telemetry (``from_state``: where
    the landing was; ``after_s``: how long after the HOLD request the telemetry was back)."""

    from_state: State
    after_s: float


@dataclass(frozen=True)
class Notice:
    """Something the operator should read (an event in the report), no change of state."""

    text: str


@dataclass(frozen=True)
class Transition:
    old: State
    new: State
    why: str


Action = (
    RequestArm
    | RequestOffboard
    | RequestHold
    | RequestDisarm
    | StartLanding
    | StartGoAround
    | StartClimbAway
    | Failsafe
    | Transition
    | Notice
    | TakeBack
)


@dataclass(frozen=True)
class MissionSettings:
    auto_start: bool = False
    stream_before_offboard_s: float = 1.0
    go_around_attempts: int = 1
    go_around_min_s: float = 1.5
    carrier_reacquire_s: float = 3.0
    first_plan_s: float = 3.0
    command_retry_s: float = 1.0
    max_command_tries: int = 5
    touchdown_unsafe_s: float = 5.0  # on the pad but unsafe to disarm this long -> HOLD
    force_disarm_after_s: float = 2.0  # see companion.config.MissionConfig (0 = never)
    rehearsal_hold_s: float = 0.0  # > 0: a rehearsal, the point above the pad held this long
    # HOLD for lost vehicle telemetry, the telemetry back within this long and PX4's last word
    # OFFBOARD (the HOLD request maybe lost in the same link gap): the mission takes the vehicle
    # back with a go-around instead of leaving PX4 on the last setpoint (0 = never)
    telemetry_resume_s: float = 0.0


@dataclass
class Mission:
    """The state machine. ``history``: every transition with its time and reason."""

    config: MissionSettings = field(default_factory=MissionSettings)
    state: State = State.WAIT_VEHICLE
    entered_s: float = 0.0
    go_arounds: int = 0
    history: list[tuple[float, Transition]] = field(default_factory=list)
    _last_cmd_s: dict[str, float] = field(default_factory=dict)
    _cmd_tries: dict[str, int] = field(default_factory=dict)
    _ready_stream_since: float | None = None
    _reached_target_s: float | None = None
    # why the mission is in HOLD for lost telemetry, and from which state (a resume: step)
    _stale_hold_from: State | None = None
    _resumed_s: float | None = None  # when the mission last took the vehicle back (resume)
    # PX4 seen outside OFFBOARD since start-up: without auto_start only a switch *into* OFFBOARD
    # engages (a service restarted while PX4 is still in OFFBOARD must not take over by itself)
    _seen_outside_offboard: bool = False
    _told_already_offboard: bool = False

    # ------------------------------------------------------------------ outputs
    @property
    def stream(self) -> Stream:
        return _STREAM[self.state]

    @property
    def final(self) -> bool:
        return self.state in FINAL_STATE_NAMES

    @property
    def final_state_name(self) -> str | None:
        return FINAL_STATE_NAMES.get(self.state)

    @property
    def engaged(self) -> bool:
        return self.state in ENGAGED

    # ------------------------------------------------------------------ helpers
    def _go(self, new: State, t: float, why: str, out: list[Action]) -> None:
        tr = Transition(self.state, new, why)
        self.history.append((t, tr))
        out.append(tr)
        self.state = new
        self.entered_s = t
        self._last_cmd_s.clear()
        self._cmd_tries.clear()
        self._stale_hold_from = None
        if new == State.GO_AROUND:
            self._reached_target_s = None

    def _command(self, name: str, action: Action, t: float, out: list[Action]) -> None:
        """Issue ``action`` now and then every ``command_retry_s`` (bounded tries)."""
        last = self._last_cmd_s.get(name, -math.inf)
        tries = self._cmd_tries.get(name, 0)
        if t - last >= self.config.command_retry_s and tries < self.config.max_command_tries:
            self._last_cmd_s[name] = t
            self._cmd_tries[name] = tries + 1
            out.append(action)

    def _abort(self, fault: Fault, t: float, out: list[Action]) -> None:
        self._go(State.ABORT, t, fault.value, out)
        if self.go_arounds < self.config.go_around_attempts:
            self.go_arounds += 1
            out.append(Failsafe(fault, f"go-around {self.go_arounds}/{self.config.go_around_attempts}"))
            self._go(State.GO_AROUND, t, f"go-around attempt {self.go_arounds}", out)
            out.append(StartGoAround(self.go_arounds))
        else:
            out.append(Failsafe(fault, "hold (no go-around left)"))
            self._go(State.HOLD, t, "no go-around attempts left", out)
            self._request_hold(t, out)

    def _hold_now(self, fault: Fault, t: float, out: list[Action]) -> None:
        out.append(Failsafe(fault, "request HOLD, stop streaming"))
        was = self.state
        self._go(State.HOLD, t, fault.value, out)
        if fault == Fault.VEHICLE_STALE and was in RESUMABLE:
            self._stale_hold_from = was
        self._request_hold(t, out)

    @property
    def wants_hold(self) -> bool:
        """Whether PX4's HOLD is still wanted (a retry of a HOLD request still in flight is
        dropped once the mission has taken the vehicle back)."""
        return self.state in (State.HOLD, State.REHEARSED)

    def _resume_after_gap(self, obs: Observation, out: list[Action]) -> bool:
        """In HOLD for lost vehicle telemetry asked near the pad (from ``RESUMABLE``): the
        telemetry back within ``telemetry_resume_s`` and PX4's last word OFFBOARD, armed and in the
        air -- our HOLD request may never have reached it, lost in the same link gap, and PX4 then
        flies the last setpoint, the descent's -- the mission takes the vehicle back: ABORT ->
        GO_AROUND (or HOLD when no go-around is left). PX4 heartbeats its mode once a second: if
        it took the HOLD after all, its next heartbeat says so and the mission ends in that HOLD
        (``RESUME_ATTRIBUTION_S``); our setpoints meanwhile are ignored by PX4 in HOLD. Why: two
        campaign landings inside the envelope crashed on the pad after 0.46-0.50 s link cuts in
        the terminal descent, the telemetry back 0.3 s before the impact and the service
        streaming nothing."""
        t = obs.t_s
        c = self.config
        if obs.vehicle_fresh and not obs.offboard:
            self._stale_hold_from = None  # PX4 took the HOLD (or the pilot took over): never again
        if (
            self._stale_hold_from is None
            or not (t - self.entered_s <= c.telemetry_resume_s)
            or not (obs.vehicle_fresh and obs.offboard and obs.armed and obs.in_air)
            or obs.crashed
        ):
            return False
        out.append(TakeBack(self._stale_hold_from, t - self.entered_s))
        self._abort(Fault.VEHICLE_STALE, t, out)
        self._resumed_s = t
        return True

    def _request_hold(self, t: float, out: list[Action]) -> None:
        """Ask PX4 for HOLD now, counted as the first try (HOLD / REHEARSED re-ask while PX4
        stays in OFFBOARD, every ``command_retry_s``)."""
        out.append(RequestHold())
        self._last_cmd_s["hold"] = t
        self._cmd_tries["hold"] = 1

    # ------------------------------------------------------------------ step
    def step(self, obs: Observation) -> list[Action]:
        """Advance on one observation; returns the actions to carry out (in order)."""
        out: list[Action] = []
        t = obs.t_s
        s = self.state
        c = self.config
        if s in (State.LANDED, State.PILOT, State.DISARMED):
            return out
        if obs.vehicle_fresh and not obs.offboard:
            self._seen_outside_offboard = True
        if s == State.OFF_PAD:
            if obs.vehicle_fresh and obs.armed and obs.on_ground:
                self._command("disarm", RequestDisarm(), t, out)
            return out
        if s in (State.HOLD, State.REHEARSED):
            if s == State.HOLD and self._resume_after_gap(obs, out):
                return out
            if obs.vehicle_fresh and obs.offboard:
                self._command("hold", RequestHold(), t, out)  # our HOLD request not taken yet
            return out
        if s == State.DISARM:
            if obs.vehicle_fresh and not obs.armed:
                self._go(State.LANDED, t, "disarmed on the pad", out)
            elif (
                0.0 < c.force_disarm_after_s <= t - self.entered_s
                and obs.supported
                and obs.on_pad
                and obs.vehicle_fresh
            ):
                self._command("force_disarm", RequestDisarm(force=True), t, out)
            else:
                self._command("disarm", RequestDisarm(), t, out)
            return out

        # --- failsafes that take precedence in engaged states
        if s in ENGAGED:
            if Fault.VEHICLE_STALE in obs.faults:
                self._hold_now(Fault.VEHICLE_STALE, t, out)
                return out
            if Fault.TRACKER_FAILURES in obs.faults and s != State.TOUCHDOWN:
                # the last rung: the companion cannot compute a setpoint; PX4's own position
                # controller (HOLD) needs no companion CPU
                self._hold_now(Fault.TRACKER_FAILURES, t, out)
                return out
            if obs.crashed:
                self._go(State.DISARMED, t, "the vehicle reported a crash", out)
                return out
            if not obs.armed and s != State.TOUCHDOWN:
                self._go(State.DISARMED, t, "vehicle disarmed while engaged", out)
                return out
            if not obs.offboard:
                resumed = self._resumed_s is not None and t - self._resumed_s <= RESUME_ATTRIBUTION_S
                if obs.px4_hold and resumed:
                    # PX4 had taken the HOLD after all (only its acknowledgement and heartbeat were
                    # lost; PX4 says its mode once a second): the hold we asked for, not a pilot's
                    self._resumed_s = None
                    self._go(State.HOLD, t, "PX4 had taken the HOLD asked for in the telemetry gap", out)
                else:
                    out.append(Failsafe(Fault.PILOT_OVERRIDE, "stop commanding, never re-engage"))
                    self._go(State.PILOT, t, "PX4 left OFFBOARD", out)
                return out
        if s in LANDING or s == State.REHEARSE:
            for f in (Fault.CARRIER_STALE, Fault.REPLAN_FAILURES):
                if f == Fault.REPLAN_FAILURES and (obs.committed or s == State.REHEARSE):
                    continue  # too close to touchdown for a go-around: the last plan is flown out
                if f in obs.faults:
                    self._abort(f, t, out)
                    return out
            for f in (Fault.CARRIER_DEVIATION, Fault.DESCENT_UNSAFE, Fault.PAD_UNCERTAIN, Fault.OFF_PAD_LOW):
                if s in (State.DESCEND, State.REHEARSE) and f in obs.faults:
                    self._abort(f, t, out)
                    return out
            if s == State.APPROACH and not obs.has_landing_plan and t - self.entered_s > c.first_plan_s:
                self._abort(Fault.FIRST_PLAN_TIMEOUT, t, out)
                return out

        # --- progression
        if s == State.WAIT_VEHICLE:
            if obs.vehicle_fresh:
                self._go(State.WAIT_CARRIER, t, "vehicle telemetry", out)
        elif s == State.WAIT_CARRIER:
            if not obs.vehicle_fresh:
                self._go(State.WAIT_VEHICLE, t, "vehicle telemetry lost", out)
            elif obs.carrier_ready:
                self._go(State.READY, t, "carrier estimate", out)
                self._ready_stream_since = t
        elif s == State.READY:
            self._ready(obs, out)
        elif s in LANDING and obs.on_ground:
            if obs.on_pad:
                self._go(State.TOUCHDOWN, t, "landed state ON_GROUND on the pad", out)
            else:
                self._go(State.OFF_PAD, t, "on the ground, not on the pad", out)
                self._command("disarm", RequestDisarm(), t, out)
        elif s == State.APPROACH:
            if obs.inside_cone and obs.has_landing_plan:
                self._go(State.DESCEND, t, "inside the landing cone", out)
        elif s == State.DESCEND:
            if c.rehearsal_hold_s > 0.0 and obs.at_rehearsal_point:
                self._go(State.REHEARSE, t, "at the rehearsal point above the pad", out)
        elif s == State.REHEARSE:
            if t - self.entered_s >= c.rehearsal_hold_s:
                self._go(State.CLIMB_AWAY, t, f"rehearsal held {c.rehearsal_hold_s:.1f} s", out)
                out.append(StartClimbAway())
        elif s == State.CLIMB_AWAY:
            if obs.near_go_around_target and t - self.entered_s >= c.go_around_min_s:
                self._go(State.REHEARSED, t, "climbed away: rehearsal complete", out)
                self._request_hold(t, out)
        elif s == State.TOUCHDOWN:
            if obs.vehicle_fresh and not obs.armed and obs.on_ground:
                self._go(State.LANDED, t, "disarmed by PX4 on the pad", out)
            elif obs.touchdown_safe:
                self._go(State.DISARM, t, "touchdown confirmed, relative state safe", out)
                self._command("disarm", RequestDisarm(), t, out)
            elif not obs.on_ground and not obs.on_pad:
                self._abort(Fault.CARRIER_DEVIATION, t, out)  # bounced off / lost the pad
            elif t - self.entered_s > c.touchdown_unsafe_s:
                out.append(Failsafe(Fault.CARRIER_DEVIATION, f"unsafe to disarm: {obs.touchdown_reason}"))
                self._go(State.HOLD, t, "touchdown never became safe", out)
                out.append(RequestHold())
        elif s == State.GO_AROUND:
            self._go_around(obs, out)
        return out

    def _go_around(self, obs: Observation, out: list[Action]) -> None:
        t = obs.t_s
        c = self.config
        if not (obs.near_go_around_target and t - self.entered_s >= c.go_around_min_s):
            return
        if self._reached_target_s is None:
            self._reached_target_s = t
        if obs.carrier_ready and Fault.CARRIER_STALE not in obs.faults:
            self._go(State.APPROACH, t, "re-approach after go-around", out)
            out.append(StartLanding())
        elif t - self._reached_target_s > c.carrier_reacquire_s:
            out.append(Failsafe(Fault.CARRIER_STALE, "hold (carrier not reacquired)"))
            self._go(State.HOLD, t, "carrier not reacquired after go-around", out)
            out.append(RequestHold())

    def _ready(self, obs: Observation, out: list[Action]) -> None:
        t = obs.t_s
        c = self.config
        if not obs.vehicle_fresh:
            self._go(State.WAIT_VEHICLE, t, "vehicle telemetry lost", out)
            return
        if not obs.carrier_ready:
            self._go(State.WAIT_CARRIER, t, "carrier estimate lost", out)
            return
        if self._ready_stream_since is None:
            self._ready_stream_since = t
        engage_ok = obs.planner_ready and obs.armed and obs.in_air
        if obs.offboard and engage_ok and not (c.auto_start or self._seen_outside_offboard):
            if not self._told_already_offboard:
                self._told_already_offboard = True
                out.append(
                    Notice(
                        "PX4 was already in OFFBOARD when the service started: not engaging; "
                        "switch PX4 out of OFFBOARD and back to start the landing"
                    )
                )
            return
        if obs.offboard and engage_ok:
            self._go(State.APPROACH, t, "OFFBOARD: landing starts", out)
            out.append(StartLanding())
            return
        if not c.auto_start:
            return
        if not obs.armed:
            self._command("arm", RequestArm(), t, out)
        elif (
            obs.planner_ready
            and obs.in_air
            and not obs.offboard
            and t - self._ready_stream_since >= c.stream_before_offboard_s
        ):
            self._command("offboard", RequestOffboard(), t, out)


_STREAM = {
    State.WAIT_VEHICLE: Stream.NONE,
    State.WAIT_CARRIER: Stream.NONE,
    State.READY: Stream.HOLD,
    State.APPROACH: Stream.PLAN,
    State.DESCEND: Stream.PLAN,
    State.TOUCHDOWN: Stream.IDLE,
    State.DISARM: Stream.IDLE,
    State.LANDED: Stream.NONE,
    State.ABORT: Stream.HOLD,
    State.GO_AROUND: Stream.GO_AROUND,
    State.HOLD: Stream.NONE,
    State.PILOT: Stream.NONE,
    State.OFF_PAD: Stream.IDLE,
    State.DISARMED: Stream.NONE,
    State.REHEARSE: Stream.PLAN,
    State.CLIMB_AWAY: Stream.GO_AROUND,
    State.REHEARSED: Stream.NONE,
}
