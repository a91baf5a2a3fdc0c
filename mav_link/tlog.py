""".tlog recording and reading (the format of MAVProxy, QGroundControl and pymavlink's mavlogdump).

A .tlog is a sequence of records: an 8-byte big-endian Unix timestamp in microseconds (low 2 bits
cleared; pymavlink reads them as a link id) followed by one raw MAVLink packet (v1 or v2, signed or
not). :class:`TlogWriter` writes that; :func:`iter_tlog` splits a file back into records, resyncing
past corruption and handing junk bytes on as their own records so the codec counts them.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

_TS = struct.Struct(">Q")
_MAGIC_V1 = 0xFE
_MAGIC_V2 = 0xFD
_MAX_TS_JUMP_US = 3 * 24 * 3600 * 1_000_000  # pymavlink's plausibility window when resyncing


def packet_length(buf: bytes | memoryview, i: int) -> int | None:
    """Length of the MAVLink packet starting at buf[i] from its header, or None if not a magic
    byte or the header is incomplete."""
    if i + 3 > len(buf):
        return None
    magic = buf[i]
    if magic == _MAGIC_V1:
        return buf[i + 1] + 8
    if magic == _MAGIC_V2:
        return buf[i + 1] + 12 + (13 if buf[i + 2] & 0x01 else 0)
    return None


@dataclass(frozen=True, slots=True)
class TlogRecord:
    """One record: receive time (Unix s) and bytes (one packet, or junk if ``junk``)."""

    t_s: float
    data: bytes
    junk: bool = False


def iter_tlog(path: str | Path) -> Iterator[TlogRecord]:
    """Records of a .tlog. A record whose header does not parse (bad magic, implausible timestamp)
    starts a resync: bytes are skipped until a plausible record start, and the skipped bytes come
    out as one ``junk`` record. A truncated final record comes out with its partial bytes."""
    data = Path(path).read_bytes()
    n = len(data)
    i = 0
    last_us: int | None = None
    while i + 8 < n:
        (ts_us,) = _TS.unpack_from(data, i)
        plen = packet_length(data, i + 8)
        plausible = last_us is None or abs(ts_us - last_us) <= _MAX_TS_JUMP_US
        if plen is None or not plausible:
            start = i
            i += 1
            while i + 8 < n:
                (ts2,) = _TS.unpack_from(data, i)
                if packet_length(data, i + 8) is not None and (
                    last_us is None or abs(ts2 - last_us) <= _MAX_TS_JUMP_US
                ):
                    break
                i += 1
            t = (last_us or 0) * 1e-6
            yield TlogRecord(t, data[start:i], junk=True)
            continue
        last_us = ts_us
        end = min(i + 8 + plen, n)
        yield TlogRecord(ts_us * 1e-6, data[i + 8 : end])
        i = end
    if i < n:
        yield TlogRecord((last_us or 0) * 1e-6, data[i:], junk=True)


class TlogWriter:
    """Append MAVLink packets with their time to a .tlog file (flushes every ``flush_every``).

    A failing write (disk full, device gone) never reaches the link: it is counted in
    ``write_errors`` and the record is lost, the flight goes on."""

    def __init__(self, path: str | Path, flush_every: int = 64):
        self.path = Path(path)
        self._f: BinaryIO | None = open(self.path, "ab")  # noqa: SIM115 (closed in close())
        self._flush_every = max(1, flush_every)
        self._pending = 0
        self.records = 0
        self.write_errors = 0

    def write(self, packet: bytes, t_s: float | None = None) -> None:
        """One record; ``t_s`` is Unix time (default now)."""
        if self._f is None or not packet:
            return
        t_us = int((time.time() if t_s is None else t_s) * 1e6) & ~0x3
        try:
            self._f.write(_TS.pack(t_us) + bytes(packet))
            self._pending += 1
            if self._pending >= self._flush_every:
                self._pending = 0
                self._f.flush()
        except OSError:
            self.write_errors += 1
            return
        self.records += 1

    def write_frames(self, data: bytes, t_s: float | None = None) -> None:
        """Split a datagram holding one or more packets into records (junk is not written)."""
        i = 0
        n = len(data)
        while i < n:
            plen = packet_length(data, i)
            if plen is None:
                i += 1
                continue
            self.write(data[i : i + plen], t_s)
            i += plen

    def close(self) -> None:
        if self._f is not None:
            try:
                self._f.close()  # flushes what is buffered
            except OSError:
                self.write_errors += 1
            self._f = None
