"""The encoder's ground-station messages (issue 15): STATUSTEXT and NAMED_VALUE_FLOAT bytes as an
independent parser (pymavlink's own) reads them, and bad input refused before anything is packed."""

from __future__ import annotations

import math
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mav_link.codec import Encoder, SetpointError


def _parse(buf: bytes) -> list[Any]:
    mav = mavlink2.MAVLink(None)
    msgs = mav.parse_buffer(buf) or []
    assert len(msgs) == 1
    return msgs


def test_statustext_bytes_from_the_companion_component() -> None:
    enc = Encoder(system_id=1)  # companion: PX4's system id, component 191
    text = "avc: ABORT carrier lost 0.6s -> GO-AROUND 1/1"
    buf = enc.pack(enc.statustext(2, text))
    (m,) = _parse(buf)
    assert m.get_type() == "STATUSTEXT"
    assert m.get_srcSystem() == 1 and m.get_srcComponent() == 191
    assert m.severity == mavlink2.MAV_SEVERITY_CRITICAL
    assert m.text == text
    assert m.id == 0 and m.chunk_seq == 0  # one message, no chunks


def test_statustext_of_exactly_50_characters_is_one_full_message() -> None:
    enc = Encoder(system_id=1)
    text = "avc: " + "x" * 45
    (m,) = _parse(enc.pack(enc.statustext(6, text)))
    assert m.text == text


@pytest.mark.parametrize(
    "severity,text",
    [(8, "avc: ok"), (-1, "avc: ok"), (6, ""), (6, "x" * 51), (6, "avc: café"), (6, "avc:\nnewline")],
)
def test_bad_statustext_is_refused(severity: int, text: str) -> None:
    with pytest.raises(SetpointError, match="STATUSTEXT"):
        Encoder(system_id=1).statustext(severity, text)


def test_named_value_float_bytes() -> None:
    enc = Encoder(system_id=1)
    (m,) = _parse(enc.pack(enc.named_value_float("avc_dpad", 2.375, time_boot_ms=12345)))
    assert m.get_type() == "NAMED_VALUE_FLOAT"
    assert m.get_srcComponent() == 191
    assert m.name == "avc_dpad" and m.value == pytest.approx(2.375) and m.time_boot_ms == 12345


@pytest.mark.parametrize(
    "name,value",
    [("avc_dpad", math.nan), ("avc_dpad", math.inf), ("", 1.0), ("a" * 11, 1.0), ("avc dpad", 1.0)],
)
def test_bad_named_value_float_is_refused(name: str, value: float) -> None:
    with pytest.raises(SetpointError, match="NAMED_VALUE_FLOAT"):
        Encoder(system_id=1).named_value_float(name, value)
