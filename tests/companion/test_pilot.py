"""PilotMessenger: texts (wording, length, severity), the failsafe's outcome folded in, rate limiting
(bucket, CRITICAL before INFO, merging per key, bounded queues) and the plotted values."""

from __future__ import annotations

import itertools
import math

import pytest

from companion.mission import State
from companion.pilot import (
    MAX_TEXT_CHARS,
    NAME_DISTANCE_TO_PAD,
    NAME_RELATIVE_SPEED,
    PilotMessenger,
    PilotSettings,
    PilotText,
    PilotValue,
    Severity,
    failsafe_text,
    fit,
    transition_text,
)
from companion.safety import Fault


def texts(msgs) -> list[PilotText]:
    return [m for m in msgs if isinstance(m, PilotText)]


LANDING = [
    (State.WAIT_VEHICLE, State.WAIT_CARRIER),
    (State.WAIT_CARRIER, State.READY),
    (State.READY, State.APPROACH),
    (State.APPROACH, State.DESCEND),
    (State.DESCEND, State.TOUCHDOWN),
    (State.TOUCHDOWN, State.DISARM),
    (State.DISARM, State.LANDED),
]


def test_a_landing_reads_as_a_sequence_of_info_texts() -> None:
    pm = PilotMessenger()
    got: list[PilotText] = []
    for i, (old, new) in enumerate(LANDING):
        pm.transition(2.0 * i, old, new, "")
        got += texts(pm.drain(2.0 * i + 0.05))
    assert [m.severity for m in got] == [Severity.INFO] * len(LANDING)
    assert [m.text for m in got] == [
        "avc: vehicle seen, waiting for carrier",
        "avc: READY, OFFBOARD starts landing",
        "avc: ENGAGED, APPROACH to carrier",
        "avc: DESCEND in landing cone",
        "avc: TOUCHDOWN on pad, checking",
        "avc: touchdown safe, DISARM",
        "avc: LANDED on carrier, disarmed",
    ]
    assert pm.waiting == 0


def test_failsafe_text_carries_the_reason_and_the_outcome() -> None:
    pm = PilotMessenger()
    # the mission's order for an abort: ABORT, the failsafe, then the outcome's transition
    pm.transition(5.0, State.APPROACH, State.ABORT, "carrier_telemetry_lost")
    pm.failsafe(5.0, Fault.CARRIER_STALE, "go-around 1/1", value=0.63)
    pm.transition(5.0, State.ABORT, State.GO_AROUND, "go-around attempt 1")
    out = texts(pm.drain(5.01))
    assert out == [PilotText(5.01, Severity.CRITICAL, "avc: ABORT carrier lost 0.6s -> GO-AROUND 1/1")]
    pm.transition(9.0, State.DESCEND, State.ABORT, "carrier_left_predicted_path")
    pm.failsafe(9.0, Fault.CARRIER_DEVIATION, "hold (no go-around left)", value=0.412)
    pm.transition(9.0, State.ABORT, State.HOLD, "no go-around attempts left")
    assert [m.text for m in texts(pm.drain(9.01))] == ["avc: ABORT carrier off path 0.41m -> HOLD"]


def test_failsafe_without_a_following_transition_uses_its_decision() -> None:
    pm = PilotMessenger()
    pm.failsafe(1.0, Fault.VEHICLE_STALE, "request HOLD, stop streaming", value=0.34)
    (m,) = texts(pm.drain(1.0))
    assert m.severity == Severity.CRITICAL
    assert m.text == "avc: FAILSAFE vehicle lost 0.3s -> HOLD"


@pytest.mark.parametrize("fault", list(Fault))
@pytest.mark.parametrize("value", [None, 0.0, 0.61, 12.345, 1e9, math.nan])
@pytest.mark.parametrize(
    "decision,new",
    [
        ("go-around 1/1", State.GO_AROUND),
        ("go-around 12/99", State.GO_AROUND),
        ("hold (no go-around left)", State.HOLD),
        ("request HOLD, stop streaming", None),
        ("stop commanding, never re-engage", State.PILOT),
        ("unsafe to disarm: relative speed 0.41 m/s > 0.30", State.HOLD),
        ("hold (carrier not reacquired)", State.HOLD),
    ],
)
def test_every_failsafe_text_fits_one_statustext(fault, value, decision, new) -> None:
    t = failsafe_text(fault, value, decision, new)
    assert 1 <= len(t) <= MAX_TEXT_CHARS and t.isascii() and t.isprintable(), t
    assert t.startswith("avc: ")
    outcome = {State.GO_AROUND: "GO-AROUND", State.HOLD: "HOLD", State.PILOT: "pilot", None: "HOLD"}[new]
    assert outcome in t, t  # what the service does is never cut off
    if (
        value is not None
        and math.isfinite(value)
        and value < 10
        and fault
        in (
            Fault.CARRIER_STALE,
            Fault.VEHICLE_STALE,
        )
        and "not reacquired" not in decision
        and "unsafe" not in decision
    ):
        assert f"{value:.1f}s" in t, t


def test_every_transition_text_fits_and_abort_is_left_to_the_failsafe() -> None:
    for old, new in itertools.product(State, State):
        out = transition_text(old, new, "the vehicle reported a crash")
        if new is State.ABORT:
            assert out is None
            continue
        assert out is not None
        sev, t = out
        assert 1 <= len(t) <= MAX_TEXT_CHARS and t.isascii() and t.startswith("avc: "), t
        assert sev in (Severity.INFO, Severity.WARNING, Severity.CRITICAL)
    assert transition_text(State.APPROACH, State.DISARMED, "the vehicle reported a crash") == (
        Severity.CRITICAL,
        "avc: vehicle reports CRASH, stopped",
    )
    assert transition_text(State.DESCEND, State.OFF_PAD)[0] == Severity.WARNING  # type: ignore[index]


def test_fit_is_ascii_and_cuts_at_a_word() -> None:
    assert fit("avc: café  ok") == "avc: caf? ok"
    long = "avc: " + " ".join(["word"] * 30)
    f = fit(long)
    assert len(f) <= MAX_TEXT_CHARS and f.endswith("word")


def test_refused_and_late_plans_are_warnings_merged_per_hold_window() -> None:
    pm = PilotMessenger(PilotSettings(hold_s=2.0))
    pm.plan_refused(1.0, 7, "infeasible")
    (m,) = texts(pm.drain(1.0))
    assert m.severity == Severity.WARNING and m.text == "avc: plan 7 refused (infeasible), kept last"
    for k in range(8, 27):  # a replan storm at 10 Hz until the hold ends: one waiting text
        pm.plan_late(1.0 + 0.1 * (k - 7), k, 0.31)
        assert texts(pm.drain(1.0 + 0.1 * (k - 7))) == []
    (m,) = texts(pm.drain(3.05))
    assert m.severity == Severity.WARNING
    assert m.text == "avc: plan 26 late 0.31s, kept last (x19)"
    assert len(m.text) <= MAX_TEXT_CHARS
    assert pm.stats.texts_merged == 18


def test_a_failsafe_storm_cannot_flood_the_link() -> None:
    """Failsafes of every kind at 50 Hz for 60 s: long-term at most text_rate_hz texts per second
    (plus the burst), each key at most once per hold_s, and no queue grows without bound."""
    s = PilotSettings()
    pm = PilotMessenger(s)
    sent: list[PilotText] = []
    faults = list(Fault)
    for i in range(3000):
        t = i * 0.02
        f = faults[(i // 3) % len(faults)]  # every kind, three in a row (the queue holds 8 kinds)
        pm.failsafe(t, f, "go-around 1/1", value=0.5 + 0.001 * i)
        pm.transition(t, State.ABORT, State.GO_AROUND)
        pm.transition(t, State.GO_AROUND, State.APPROACH)
        sent += texts(pm.drain(t))
        assert pm.waiting <= 3 * s.queue_max
    duration = 3000 * 0.02
    assert len(sent) <= s.text_burst + s.text_rate_hz * duration + 1
    by_key: dict[str, list[float]] = {}
    for m in sent:
        by_key.setdefault(m.text.split(" -> ")[0].rsplit(" ", 1)[0], []).append(m.t_s)
    for times in by_key.values():
        assert all(b - a >= s.hold_s - 1e-9 for a, b in itertools.pairwise(times))
    assert any("(x" in m.text for m in sent)  # merged ones say how many


def test_critical_is_never_starved_by_info() -> None:
    s = PilotSettings(text_rate_hz=1.0, text_burst=4, critical_reserve=1, hold_s=0.0)
    pm = PilotMessenger(s)
    # spend INFO's share: distinct state changes, many more than the bucket holds
    for old, new in LANDING:
        pm.transition(0.0, old, new)
    first = texts(pm.drain(0.0))
    assert len(first) == s.text_burst - s.critical_reserve
    assert all(m.severity == Severity.INFO for m in first)
    pm.failsafe(0.01, Fault.CARRIER_STALE, "hold (no go-around left)", value=0.7)
    pm.transition(0.01, State.ABORT, State.HOLD)
    out = texts(pm.drain(0.01))  # the reserved token: the CRITICAL goes out at once
    assert [m.severity for m in out] == [Severity.CRITICAL]
    # and when INFO and CRITICAL both wait, CRITICAL goes first
    pm.failsafe(0.5, Fault.DESCENT_UNSAFE, "go-around 1/1", value=1.2)
    pm.transition(0.5, State.ABORT, State.GO_AROUND)
    out = texts(pm.drain(2.0))
    assert out and out[0].severity == Severity.CRITICAL and "sink too fast 1.2m/s" in out[0].text


def test_queues_are_bounded_and_drops_counted() -> None:
    s = PilotSettings(text_rate_hz=0.01, text_burst=3, critical_reserve=2, queue_max=3)
    pm = PilotMessenger(s)
    info = [(o, n) for o, n in LANDING if transition_text(o, n)[0] == Severity.INFO]  # type: ignore[index]
    for old, new in info:  # 7 distinct INFO texts into a queue of 3: the 4 oldest are dropped
        pm.transition(0.0, old, new)
    assert pm.waiting == s.queue_max
    assert pm.stats.texts_dropped == len(info) - s.queue_max
    # one token above the reserve: the oldest survivor goes, the others wait
    assert [m.text for m in texts(pm.drain(0.0))] == ["avc: TOUCHDOWN on pad, checking"]
    assert texts(pm.drain(0.05)) == []
    assert pm.waiting == s.queue_max - 1
    # the newest survive; a CRITICAL still goes out (the reserve)
    pm.failsafe(0.1, Fault.FIRST_PLAN_TIMEOUT, "hold (no go-around left)", value=3.0)
    pm.transition(0.1, State.ABORT, State.HOLD)
    (m,) = texts(pm.drain(0.1))
    assert m.text == "avc: ABORT no plan in 3.0s -> HOLD"


def test_values_at_a_low_rate_only_while_fresh_and_finite() -> None:
    pm = PilotMessenger(PilotSettings(value_hz=2.0, value_max_age_s=1.0))
    assert pm.drain(0.0) == []
    got: list[PilotValue] = []
    for i in range(100):  # fed at 50 Hz for 2 s
        t = i * 0.02
        pm.values(t, 3.0 - t, 0.5)
        got += [m for m in pm.drain(t) if isinstance(m, PilotValue)]
    names = [m.name for m in got]
    assert names.count(NAME_DISTANCE_TO_PAD) == names.count(NAME_RELATIVE_SPEED) == 4  # 2 Hz x 2 s
    assert all(len(n) <= 10 for n in names)
    d = [m.value for m in got if m.name == NAME_DISTANCE_TO_PAD]
    assert d == pytest.approx([3.0, 2.5, 2.0, 1.5], abs=0.021)
    assert [m for m in pm.drain(5.0) if isinstance(m, PilotValue)] == []  # stale: nothing
    pm.values(6.0, math.nan, 0.2)
    assert [m for m in pm.drain(6.0) if isinstance(m, PilotValue)] == []


def test_touchdown_text() -> None:
    pm = PilotMessenger()
    pm.touchdown(1.0, 0.063, 0.214)
    (m,) = texts(pm.drain(1.0))
    assert m == PilotText(1.0, Severity.INFO, "avc: touchdown 0.06m off centre 0.21m/s")


@pytest.mark.parametrize(
    "kw",
    [
        {"text_rate_hz": 0.0},
        {"text_rate_hz": math.inf},
        {"text_burst": 0},
        {"critical_reserve": 6},
        {"hold_s": -1.0},
        {"queue_max": 0},
        {"value_hz": math.nan},
    ],
)
def test_bad_settings_are_refused(kw) -> None:
    with pytest.raises(ValueError, match=next(iter(kw))):
        PilotSettings(**kw)


@pytest.mark.parametrize("status", ["infeasible", "failed", "max_iterations", "below floor"])
def test_refused_plan_text_keeps_the_planner_status(status: str) -> None:
    pm = PilotMessenger()
    pm.plan_refused(0.0, 1234, status)
    (m,) = texts(pm.drain(0.0))
    assert m.text == f"avc: plan 1234 refused ({status}), kept last" and len(m.text) <= MAX_TEXT_CHARS
