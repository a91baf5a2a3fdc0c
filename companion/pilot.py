"""What the pilot sees: STATUSTEXT lines and NAMED_VALUE_FLOAT values for the ground station.

Pure and clock-injected (no I/O, no asyncio, no clocks: every call passes ``t_s``, the service's
monotonic clock in s). The service feeds it the guidance core's typed events
(:meth:`PilotMessenger.observe`), which calls :meth:`PilotMessenger.transition`,
:meth:`~PilotMessenger.failsafe`, :meth:`~PilotMessenger.plan_refused`,
:meth:`~PilotMessenger.plan_late`, :meth:`~PilotMessenger.touchdown`, :meth:`~PilotMessenger.values`)
and sends what :meth:`PilotMessenger.drain` returns from its companion component (191); PX4
forwards them to the ground station when forwarding is on for the companion's link
(``MAV_x_FORWARD``, see ``avc-lander check``), and QGroundControl shows them.

Texts are ASCII, at most 50 characters (one STATUSTEXT, no chunking), start with ``avc:`` and read
on their own: ``avc: ABORT carrier lost 0.6s -> GO-AROUND 1/1``. Severities (MAV_SEVERITY): INFO
for state changes, WARNING for a refused or late plan (and a bad end that is no failsafe),
CRITICAL for a failsafe, with its reason and what the service does about it.

Rate limiting, so that a failsafe storm cannot flood the link or the pilot's message list:

- one token bucket for all texts (``text_rate_hz`` long-term, ``text_burst`` at once);
- CRITICAL first, then WARNING, then INFO; WARNING and INFO may not use the last
  ``critical_reserve`` tokens, so a CRITICAL is never starved by INFO;
- every text has a key (the fault, "plan trouble", the new state): after a text with a key is
  sent, further texts with that key within ``hold_s`` are merged into one waiting text (the newest
  wording, ``(xN)`` appended), sent when the hold ends;
- bounded queues per severity (oldest dropped and counted).

Values (NAMED_VALUE_FLOAT, ``avc_dpad`` distance to the pad in m, ``avc_vrel`` speed relative to
the carrier in m/s) go at ``value_hz`` outside the token bucket, only while fresh and finite.
"""

from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING

from companion.mission import State
from companion.safety import Fault

if TYPE_CHECKING:
    from companion.guidance import GuidanceEvent

MAX_TEXT_CHARS = 50  # STATUSTEXT.text is char[50]
MAX_NAME_CHARS = 10  # NAMED_VALUE_FLOAT.name is char[10]
PREFIX = "avc: "
NAME_DISTANCE_TO_PAD = "avc_dpad"  # m, vehicle to the predicted pad centre
NAME_RELATIVE_SPEED = "avc_vrel"  # m/s, |v_vehicle - v_carrier|


class Severity(IntEnum):
    """MAV_SEVERITY (0 most severe)."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


@dataclass(frozen=True)
class PilotText:
    """One STATUSTEXT: ``text`` ASCII, 1..50 characters."""

    t_s: float
    severity: Severity
    text: str


@dataclass(frozen=True)
class PilotValue:
    """One NAMED_VALUE_FLOAT: ``name`` ASCII, 1..10 characters; ``value`` finite, in the unit the
    name documents."""

    t_s: float
    name: str
    value: float


PilotMessage = PilotText | PilotValue


@dataclass(frozen=True)
class PilotSettings:
    """Rates in Hz, times in s. Defaults: 2 texts/s long-term with bursts of 6 (a landing's
    TOUCHDOWN -> DISARM -> LANDED come within a second), 2 tokens kept for CRITICAL, one text per
    key per 3 s, values at 2 Hz."""

    text_rate_hz: float = 2.0
    text_burst: int = 6
    critical_reserve: int = 2
    hold_s: float = 3.0
    queue_max: int = 8
    value_hz: float = 2.0
    value_max_age_s: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.text_rate_hz) and self.text_rate_hz > 0):
            raise ValueError(f"text_rate_hz = {self.text_rate_hz}: must be > 0")
        if not (1 <= self.text_burst <= 100):
            raise ValueError(f"text_burst = {self.text_burst}: must be in [1, 100]")
        if not (0 <= self.critical_reserve < self.text_burst):
            raise ValueError(f"critical_reserve = {self.critical_reserve}: must be in [0, text_burst)")
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0):
            raise ValueError(f"hold_s = {self.hold_s}: must be >= 0")
        if self.queue_max < 1:
            raise ValueError(f"queue_max = {self.queue_max}: must be >= 1")
        if not (math.isfinite(self.value_hz) and self.value_hz > 0):
            raise ValueError(f"value_hz = {self.value_hz}: must be > 0")


@dataclass
class PilotStats:
    texts_sent: int = 0
    texts_merged: int = 0  # merged into a waiting text with the same key
    texts_dropped: int = 0  # pushed out of a full queue
    values_sent: int = 0


@dataclass
class _Waiting:
    key: str
    severity: Severity
    text: str
    t_s: float
    repeats: int = 0


# ----------------------------------------------------------------------------- texts
def fit(text: str, limit: int = MAX_TEXT_CHARS) -> str:
    """ASCII (others as '?'), single spaces, at most ``limit`` characters (cut at a word)."""
    s = " ".join(text.encode("ascii", "replace").decode("ascii").split())
    if len(s) <= limit:
        return s
    cut = s[:limit]
    sp = cut.rfind(" ")
    return cut[:sp] if sp > limit // 2 else cut


def _num(v: float | None, fmt: str, unit: str) -> str:
    return "" if v is None or not math.isfinite(v) else f" {v:{fmt}}{unit}"


def failsafe_reason(fault: Fault, value: float | None = None, decision: str = "") -> str:
    """The reason in a few words, with the measured quantity (``value``: age in s, distance in m,
    a count, a speed in m/s, by fault) when known."""
    if decision.startswith("unsafe to disarm"):
        return "unsafe to disarm on pad"
    if "not reacquired" in decision:
        return "carrier not reacquired"
    if fault is Fault.VEHICLE_STALE:
        return "vehicle lost" + _num(value, ".1f", "s")
    if fault is Fault.CARRIER_STALE:
        return "carrier lost" + _num(value, ".1f", "s")
    if fault is Fault.CARRIER_DEVIATION:
        return "carrier off path" + _num(value, ".2f", "m")
    if fault is Fault.REPLAN_FAILURES:
        return (f"{int(value)} plans" if value is not None and math.isfinite(value) else "plans") + " failed"
    if fault is Fault.FIRST_PLAN_TIMEOUT:
        return "no plan in" + (_num(value, ".1f", "s") or " time")
    if fault is Fault.DESCENT_UNSAFE:
        return "sink too fast" + _num(value, ".1f", "m/s")
    if fault is Fault.OFF_PAD_LOW:
        return "low beside pad" + _num(value, ".2f", "m")
    if fault is Fault.PAD_UNCERTAIN:
        return "pad height unknown" + _num(value, ".2f", "m")
    if fault is Fault.PILOT_OVERRIDE:
        return "PX4 left OFFBOARD"
    return fault.value.replace("_", " ")


def _outcome(new: State | None, decision: str) -> str:
    if new is State.GO_AROUND:
        m = re.search(r"\d+/\d+", decision)
        return "GO-AROUND" + (f" {m.group(0)}" if m else "")
    if new is State.HOLD:
        return "HOLD"
    if new is State.PILOT:
        return "pilot flies"
    if new is not None:
        return new.value
    d = decision.lower()
    if d.startswith("go-around"):
        return _outcome(State.GO_AROUND, decision)
    if "hold" in d:
        return "HOLD"
    if "stop commanding" in d:
        return "pilot flies"
    return fit(decision, 20)


def failsafe_text(fault: Fault, value: float | None, decision: str, new: State | None) -> str:
    """``avc: ABORT <reason> -> <outcome>`` (STOP when PX4 left OFFBOARD, FAILSAFE for a vehicle
    telemetry loss): the reason is shortened first, the outcome always fits."""
    if fault is Fault.PILOT_OVERRIDE:
        verb = "STOP"
    elif fault is Fault.VEHICLE_STALE:
        verb = "FAILSAFE"
    else:
        verb = "ABORT"
    tail = f" -> {_outcome(new, decision)}"
    head = f"{PREFIX}{verb} "
    room = MAX_TEXT_CHARS - len(head) - len(tail)
    return fit(head + fit(failsafe_reason(fault, value, decision), room) + tail)


_STATE_TEXTS: dict[State, str] = {
    State.WAIT_VEHICLE: "waiting for vehicle telemetry",
    State.WAIT_CARRIER: "vehicle seen, waiting for carrier",
    State.READY: "READY, OFFBOARD starts landing",
    State.APPROACH: "ENGAGED, APPROACH to carrier",
    State.DESCEND: "DESCEND in landing cone",
    State.TOUCHDOWN: "TOUCHDOWN on pad, checking",
    State.DISARM: "touchdown safe, DISARM",
    State.LANDED: "LANDED on carrier, disarmed",
    State.GO_AROUND: "GO-AROUND",
    State.HOLD: "HOLD requested, service stopped",
    State.PILOT: "pilot flies, service stopped",
    State.OFF_PAD: "on ground OFF the pad, disarming",
    State.DISARMED: "disarmed while engaged, stopped",
    State.REHEARSE: "REHEARSAL holding above the pad",
    State.CLIMB_AWAY: "rehearsal done, CLIMB away",
    State.REHEARSED: "REHEARSED, HOLD requested, stopped",
}


def transition_text(old: State, new: State, why: str = "") -> tuple[Severity, str] | None:
    """The text of a state change (None: nothing for the pilot, e.g. ABORT, whose failsafe text
    says it)."""
    if new is State.ABORT:
        return None
    if new is State.APPROACH and old is State.GO_AROUND:
        return Severity.INFO, f"{PREFIX}APPROACH again after go-around"
    if new is State.WAIT_CARRIER and old is not State.WAIT_VEHICLE:
        return Severity.WARNING, f"{PREFIX}carrier estimate lost, not ready"
    if new is State.DISARMED and "crash" in why:
        return Severity.CRITICAL, f"{PREFIX}vehicle reports CRASH, stopped"
    sev = Severity.WARNING if new in (State.OFF_PAD, State.DISARMED) else Severity.INFO
    return sev, PREFIX + _STATE_TEXTS.get(new, new.value)


# ----------------------------------------------------------------------------- messenger
@dataclass
class _PendingFailsafe:
    t_s: float
    fault: Fault
    value: float | None
    decision: str


@dataclass
class PilotMessenger:
    """Collects what happened, hands out rate-limited messages (see the module docstring)."""

    settings: PilotSettings = field(default_factory=PilotSettings)
    stats: PilotStats = field(default_factory=PilotStats)

    def __post_init__(self) -> None:
        self._tokens = float(self.settings.text_burst)
        self._t_tokens: float | None = None
        self._queues: dict[Severity, deque[_Waiting]] = {
            Severity.CRITICAL: deque(),
            Severity.WARNING: deque(),
            Severity.INFO: deque(),
        }
        self._sent_at: dict[str, float] = {}  # key -> time its last text was sent
        self._pending: _PendingFailsafe | None = None
        self._values: tuple[float, float, float] | None = None  # (t, distance m, speed m/s)
        self._next_value_s = -math.inf

    # ------------------------------------------------------------------ inputs
    def transition(self, t_s: float, old: State, new: State, why: str = "") -> None:
        """A mission state change. The first one after a :meth:`failsafe` is its outcome (folded
        into the CRITICAL text)."""
        if self._pending is not None and new is not State.ABORT:
            p, self._pending = self._pending, None
            self._queue(
                f"fs:{p.fault.value}",
                Severity.CRITICAL,
                failsafe_text(p.fault, p.value, p.decision, new),
                p.t_s,
            )
            return
        out = transition_text(old, new, why)
        if out is not None:
            self._queue(f"state:{new.value}", out[0], out[1], t_s)

    def failsafe(self, t_s: float, fault: Fault, decision: str, value: float | None = None) -> None:
        """A failsafe decision; ``value``: the measured quantity behind it (carrier or vehicle
        telemetry age in s, carrier deviation in m, failed plans, sink speed onto the pad in m/s)."""
        self._flush_pending()
        self._pending = _PendingFailsafe(t_s, fault, value, decision)

    def plan_refused(self, t_s: float, seq: int, why: str = "") -> None:
        """A replan failed or was rejected: the tracker keeps the last good plan."""
        reason = f" ({fit(why, 14)})" if why else ""
        self._queue("plan", Severity.WARNING, fit(f"{PREFIX}plan {seq} refused{reason}, kept last"), t_s)

    def plan_late(self, t_s: float, seq: int, late_s: float | None = None) -> None:
        """A replan came (or will come) too late to be flown."""
        late = _num(late_s, ".2f", "s")
        self._queue("plan", Severity.WARNING, f"{PREFIX}plan {seq} late{late}, kept last", t_s)

    def touchdown(self, t_s: float, offset_m: float, relative_speed_mps: float) -> None:
        """Contact: horizontal offset from the pad centre (m) and relative speed (m/s)."""
        off, speed = _num(offset_m, ".2f", "m"), _num(relative_speed_mps, ".2f", "m/s")
        self._queue("touchdown", Severity.INFO, fit(f"{PREFIX}touchdown{off} off centre{speed}"), t_s)

    def values(self, t_s: float, distance_to_pad_m: float, relative_speed_mps: float) -> None:
        """The latest distance to the pad (m) and speed relative to the carrier (m/s)."""
        self._values = (t_s, float(distance_to_pad_m), float(relative_speed_mps))

    def observe(self, ev: GuidanceEvent) -> None:
        """Feed one of the guidance core's typed events (the others are not for the pilot)."""
        from companion.guidance import EventKind

        k = ev.kind
        if k == EventKind.TRANSITION and ev.old_state is not None and ev.state is not None:
            self.transition(ev.t_s, ev.old_state, ev.state, ev.detail or "")
        elif k == EventKind.FAILSAFE and ev.fault is not None:
            self.failsafe(ev.t_s, ev.fault, ev.detail or "", ev.measured)
        elif k == EventKind.REPLAN_REJECTED and ev.seq is not None:
            self.plan_refused(ev.t_s, ev.seq, ev.rejection.value if ev.rejection is not None else "")
        elif k == EventKind.REPLAN_LATE and ev.seq is not None:
            self.plan_late(ev.t_s, ev.seq)
        elif k == EventKind.TOUCHDOWN and ev.offset_m is not None and ev.speed_mps is not None:
            self.touchdown(ev.t_s, ev.offset_m, ev.speed_mps)

    # ------------------------------------------------------------------ output
    def drain(self, t_s: float) -> list[PilotMessage]:
        """The messages to send now, most severe first (texts within the rate limit)."""
        s = self.settings
        self._flush_pending()
        if self._t_tokens is not None:
            dt = max(t_s - self._t_tokens, 0.0)
            self._tokens = min(float(s.text_burst), self._tokens + dt * s.text_rate_hz)
        self._t_tokens = t_s if self._t_tokens is None else max(self._t_tokens, t_s)
        out: list[PilotMessage] = []
        while True:
            w = self._next_ready(t_s)
            if w is None:
                break
            self._tokens -= 1.0
            self._queues[w.severity].remove(w)
            self._sent_at[w.key] = t_s
            text = w.text
            if w.repeats:
                suffix = f" (x{w.repeats + 1})"
                text = fit(text, MAX_TEXT_CHARS - len(suffix)) + suffix
            out.append(PilotText(t_s, w.severity, text))
            self.stats.texts_sent += 1
        v = self._values
        fresh = v is not None and t_s >= self._next_value_s and t_s - v[0] <= s.value_max_age_s
        if v is not None and fresh and math.isfinite(v[1]) and math.isfinite(v[2]):
            out.append(PilotValue(t_s, NAME_DISTANCE_TO_PAD, v[1]))
            out.append(PilotValue(t_s, NAME_RELATIVE_SPEED, v[2]))
            self.stats.values_sent += 2
            self._next_value_s = t_s + 1.0 / s.value_hz
        return out

    @property
    def waiting(self) -> int:
        """Texts queued, not sent yet."""
        return sum(len(q) for q in self._queues.values()) + (self._pending is not None)

    # ------------------------------------------------------------------ internals
    def _flush_pending(self) -> None:
        """A failsafe whose outcome never came as a transition: its decision says it."""
        if self._pending is not None:
            p, self._pending = self._pending, None
            text = failsafe_text(p.fault, p.value, p.decision, None)
            self._queue(f"fs:{p.fault.value}", Severity.CRITICAL, text, p.t_s)

    def _queue(self, key: str, severity: Severity, text: str, t_s: float) -> None:
        sev = Severity.CRITICAL if severity <= Severity.CRITICAL else severity
        if sev not in self._queues:
            sev = Severity.WARNING if sev < Severity.INFO else Severity.INFO
        q = self._queues[sev]
        text = fit(text)
        for w in q:
            if w.key == key:  # same kind still waiting: one text, the newest wording, counted
                w.text, w.t_s, w.repeats = text, t_s, w.repeats + 1
                self.stats.texts_merged += 1
                return
        if len(q) >= self.settings.queue_max:
            q.popleft()
            self.stats.texts_dropped += 1
        q.append(_Waiting(key, sev, text, t_s))

    def _next_ready(self, t_s: float) -> _Waiting | None:
        s = self.settings
        for sev in (Severity.CRITICAL, Severity.WARNING, Severity.INFO):
            need = 1.0 if sev is Severity.CRITICAL else 1.0 + s.critical_reserve
            if self._tokens < need - 1e-9:
                continue
            for w in self._queues[sev]:
                if t_s - self._sent_at.get(w.key, -math.inf) >= s.hold_s:
                    return w
        return None
