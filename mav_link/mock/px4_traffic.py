"""PX4's other onboard-link traffic: messages PX4 sends that pymavlink's ``common`` dialect does not
know (LINK_NODE_STATUS 8, TIME_ESTIMATE_TO_TARGET 380, EVENT 410, CURRENT_EVENT_SEQUENCE 411,
CURRENT_MODE 436), at the rates recorded on PX4 SITL (``sitl_tests/data/ORIGIN.md``).

pymavlink 2.4.50 bundles CURRENT_MODE (in its ``development`` dialect) but none of the other four,
so :class:`RawMessage` packs them itself from the field lists of MAVLink's ``common.xml`` (the
CRC_EXTRA seed computed as the MAVLink generator defines it, checked in the tests against PX4's
recorded packets). A decoder pinned to ``common`` sees them as unknown ids: valid traffic that a
client must count apart from malformed bytes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import development
from pymavlink.generator.mavcrc import x25crc

_SIZES = {"uint64_t": 8, "int32_t": 4, "uint32_t": 4, "uint16_t": 2, "uint8_t": 1}
_FMT = {"uint64_t": "Q", "int32_t": "i", "uint32_t": "I", "uint16_t": "H", "uint8_t": "B"}


@dataclass(frozen=True)
class MessageDef:
    """A MAVLink message definition: id, name and fields ``(type, name, array length or 0)`` in the
    XML's order (the wire order sorts them by type size, stably)."""

    msgid: int
    name: str
    fields: tuple[tuple[str, str, int], ...]

    @property
    def wire_fields(self) -> list[tuple[str, str, int]]:
        return sorted(self.fields, key=lambda f: -_SIZES[f[0]])

    @property
    def crc_extra(self) -> int:
        """MAVLink's CRC_EXTRA: x25 over the name and the wire-ordered field types and names."""
        crc = x25crc()
        crc.accumulate_str(self.name + " ")
        for ftype, fname, n in self.wire_fields:
            crc.accumulate_str(ftype + " ")
            crc.accumulate_str(fname + " ")
            if n:
                crc.accumulate([n])
        return (crc.crc & 0xFF) ^ (crc.crc >> 8)

    def payload(self, values: dict[str, Any]) -> bytes:
        out = b""
        for ftype, fname, n in self.wire_fields:
            v = values.get(fname, [0] * n if n else 0)
            if n:
                vals = list(v)[:n] + [0] * max(0, n - len(list(v)))
                out += struct.pack(f"<{n}{_FMT[ftype]}", *vals)
            else:
                out += struct.pack(f"<{_FMT[ftype]}", v)
        return out


LINK_NODE_STATUS = MessageDef(
    8,
    "LINK_NODE_STATUS",
    (
        ("uint64_t", "timestamp", 0),
        ("uint8_t", "tx_buf", 0),
        ("uint8_t", "rx_buf", 0),
        ("uint32_t", "tx_rate", 0),
        ("uint32_t", "rx_rate", 0),
        ("uint16_t", "rx_parse_err", 0),
        ("uint16_t", "tx_overflows", 0),
        ("uint16_t", "rx_overflows", 0),
        ("uint32_t", "messages_sent", 0),
        ("uint32_t", "messages_received", 0),
        ("uint32_t", "messages_lost", 0),
    ),
)
TIME_ESTIMATE_TO_TARGET = MessageDef(
    380,
    "TIME_ESTIMATE_TO_TARGET",
    tuple(
        ("int32_t", n, 0)
        for n in ("safe_return", "land", "mission_next_item", "mission_end", "commanded_action")
    ),
)
EVENT = MessageDef(
    410,
    "EVENT",
    (
        ("uint8_t", "destination_component", 0),
        ("uint8_t", "destination_system", 0),
        ("uint32_t", "id", 0),
        ("uint32_t", "event_time_boot_ms", 0),
        ("uint16_t", "sequence", 0),
        ("uint8_t", "log_levels", 0),
        ("uint8_t", "arguments", 40),
    ),
)
CURRENT_EVENT_SEQUENCE = MessageDef(
    411, "CURRENT_EVENT_SEQUENCE", (("uint16_t", "sequence", 0), ("uint8_t", "flags", 0))
)


class RawMessage:
    """A message of a :class:`MessageDef`, packable like a pymavlink message (``pack(mav)``)."""

    def __init__(self, definition: MessageDef, **values: Any) -> None:
        self.definition = definition
        self.values = values

    def get_type(self) -> str:
        return self.definition.name

    def get_msgId(self) -> int:
        return self.definition.msgid

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        """MAVLink 2 frame with ``mav``'s system, component and sequence (trailing zeros of the
        payload truncated, as MAVLink 2 does). No signature: PX4 does not sign."""
        d = self.definition
        body = self.definition.payload(self.values).rstrip(b"\x00") or b"\x00"
        hdr = struct.pack(
            "<BBBBBBBHB",
            0xFD,
            len(body),
            0,
            0,
            mav.seq,
            mav.srcSystem,
            mav.srcComponent,
            d.msgid & 0xFFFF,
            d.msgid >> 16,
        )
        crc = x25crc(hdr[1:] + body)
        crc.accumulate([d.crc_extra])
        return hdr + body + struct.pack("<H", crc.crc)


def event_id(name: str) -> int:
    """A 24-bit event id from a name (FNV-1a), in the autopilot's component namespace (PX4 derives
    its ids from a hash of the event name; the mock's are its own)."""
    h = 0x811C9DC5
    for b in name.encode():
        h = ((h ^ b) * 0x01000193) & 0xFFFFFFFF
    return (h & 0xFFFFFF) | (1 << 24)


def current_mode(custom_mode: int, intended_custom_mode: int, standard_mode: int = 0) -> Any:
    """CURRENT_MODE (436) from pymavlink's ``development`` dialect."""
    return development.MAVLink_current_mode_message(standard_mode, custom_mode, intended_custom_mode)


# rates on PX4's onboard link (Hz), as recorded (EVENT is sent on change)
STREAMS_HZ: dict[int, float] = {8: 1.0, 380: 0.5, 411: 1.0 / 3.0, 436: 0.5}
