"""What the pilot must read (issue 15), checked the same way on a real-UDP flight's ground station
(``test_pilot_messages.py``) and on a virtual flight's messages parsed from their bytes
(``test_failsafes_virtual.py``). ``texts``: (severity, text) in the order sent; ``report``: the
flight's REPORT dict (the same keys in both)."""

from __future__ import annotations

from typing import Any

INFO, WARNING, CRITICAL = 6, 4, 2
LANDING_TEXTS = [
    "avc: ENGAGED, APPROACH to carrier",
    "avc: DESCEND in landing cone",
    "avc: TOUCHDOWN on pad, checking",
    "avc: touchdown safe, DISARM",
    "avc: LANDED on carrier, disarmed",
]


def assert_well_formed(texts: list[tuple[int, str]]) -> None:
    """Every text is ours, fits a STATUSTEXT (50 chars) and has one of the three severities."""
    for sev, text in texts:
        assert text.startswith("avc: ") and len(text) <= 50, text
        assert sev in (INFO, WARNING, CRITICAL), (sev, text)


def failsafes_said(texts: list[tuple[int, str]]) -> int:
    """How many failsafes the CRITICAL texts tell (a repeat of one kind within 3 s is one text
    ending "(xN)")."""
    crit = [t for s, t in texts if s == CRITICAL]
    return sum(int(t.rsplit("(x", 1)[1][:-1]) if t.endswith(")") and "(x" in t else 1 for t in crit)


def assert_landing_texts(texts: list[tuple[int, str]], report: dict[str, Any]) -> None:
    """A landing: engagement to LANDED in order, each failsafe on the way said (then the landing
    again), and the touchdown figure the pilot reads is the service's own."""
    assert_well_formed(texts)
    info = [t for s, t in texts if s == INFO]
    seq = [t for t in info if t in LANDING_TEXTS]
    if not report["failsafes"]:  # the nominal landing: exactly these, nothing critical
        assert seq == LANDING_TEXTS, texts
        assert not [t for s, t in texts if s == CRITICAL], texts
    else:  # a go-around on the way (a busy computer): each failsafe said, then the landing again
        assert failsafes_said(texts) == len(report["failsafes"]), (texts, report["failsafes"])
        assert "avc: APPROACH again after go-around" in info, texts
        last = len(seq) - 1 - seq[::-1].index("avc: DESCEND in landing cone")
        assert seq[0] == LANDING_TEXTS[0] and seq[last:] == LANDING_TEXTS[1:], texts
    td = [t for t in info if t.startswith("avc: touchdown ") and "off centre" in t]
    assert len(td) == 1 and f"{report['touchdown_error_m']:.2f}m" in td[0], (td, report["touchdown_error_m"])


def assert_carrier_lost_texts(texts: list[tuple[int, str]], report: dict[str, Any]) -> None:
    """Carrier telemetry cut in the approach: one CRITICAL per failsafe, the first the carrier's
    with its age past the 0.5 s watchdog and the decision, then (landed) the approach again."""
    assert_well_formed(texts)
    assert failsafes_said(texts) == len(report["failsafes"]), (texts, report["failsafes"])
    text = next(t for s, t in texts if s == CRITICAL)
    assert text.startswith("avc: ABORT carrier lost ") and text.endswith("s -> GO-AROUND 1/1"), text
    age_s = float(text.split("carrier lost ")[1].split("s ")[0])
    assert 0.5 <= age_s < 1.5, text  # past the 0.5 s watchdog, within the cut
    if report["final_state"] == "landed":
        info = [t for s, t in texts if s == INFO]
        assert "avc: APPROACH again after go-around" in info and info[-1] == LANDING_TEXTS[-1], texts
