"""Connection strings, signing key files, and the .tlog reader/writer (corruption, truncation)."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from pymavlink import mavutil

from mav_link.codec import Decoder
from mav_link.connection import ConnectionSpec, parse_connection
from mav_link.signing import load_key, parse_key
from mav_link.testkit import Px4Packer
from mav_link.tlog import TlogWriter, iter_tlog
from planning.errors import InputError


@pytest.mark.parametrize(
    "text, spec",
    [
        ("udpin://0.0.0.0:14540", ConnectionSpec("udpin", "0.0.0.0", 14540)),
        ("udpin:0.0.0.0:14540", ConnectionSpec("udpin", "0.0.0.0", 14540)),
        ("udp://:14540", ConnectionSpec("udpin", "0.0.0.0", 14540)),
        ("udp:127.0.0.1:14550", ConnectionSpec("udpin", "127.0.0.1", 14550)),
        ("udpout://192.168.1.12:14580", ConnectionSpec("udpout", "192.168.1.12", 14580)),
        ("udpout:localhost:14580", ConnectionSpec("udpout", "localhost", 14580)),
        ("serial:///dev/ttyACM0:921600", ConnectionSpec("serial", device="/dev/ttyACM0", baud=921600)),
        ("serial:/dev/ttyUSB0:57600", ConnectionSpec("serial", device="/dev/ttyUSB0", baud=57600)),
        ("serial:///dev/serial0", ConnectionSpec("serial", device="/dev/serial0", baud=57600)),
        ("/dev/ttyTHS1,921600", ConnectionSpec("serial", device="/dev/ttyTHS1", baud=921600)),
        ("/dev/ttyTHS1:115200", ConnectionSpec("serial", device="/dev/ttyTHS1", baud=115200)),
        ("tlog:logs/flight.tlog", ConnectionSpec("tlog", path="logs/flight.tlog")),
        ("flight.tlog", ConnectionSpec("tlog", path="flight.tlog")),
        ("  UDPIN://0.0.0.0:14540 ", ConnectionSpec("udpin", "0.0.0.0", 14540)),
    ],
)
def test_parse_connection(text: str, spec: ConnectionSpec) -> None:
    assert parse_connection(text) == spec
    assert parse_connection(str(spec)) == spec  # canonical form parses back


@pytest.mark.parametrize(
    "text, words",
    [
        ("", "empty"),
        ("udpin://0.0.0.0", "HOST:PORT"),
        ("udpin://0.0.0.0:0", "1..65535"),
        ("udpin://0.0.0.0:70000", "1..65535"),
        ("udpout://:14540", "needs a host"),
        ("udpin://host:port", "not a number"),
        ("tcp://1.2.3.4:5760", "unknown scheme"),
        ("tlog:", "needs a path"),
        ("14540", "expected"),
    ],
)
def test_parse_connection_errors(text: str, words: str) -> None:
    with pytest.raises(InputError, match=words):
        parse_connection(text)


# ------------------------------------------------------------------ signing keys
def test_key_file_formats(tmp_path: Path) -> None:
    raw = bytes(range(32))
    (tmp_path / "raw.key").write_bytes(raw)
    (tmp_path / "hex.key").write_text(raw.hex() + "\n")
    assert load_key(tmp_path / "raw.key") == raw
    assert load_key(tmp_path / "hex.key") == raw
    for bad in (b"short", raw.hex()[:-1].encode(), b"z" * 64, raw + b"\x00"):
        with pytest.raises(InputError, match="32 raw bytes or 64 hex"):
            parse_key(bad)
    with pytest.raises(InputError, match="cannot read"):
        load_key(tmp_path / "missing.key")


# ------------------------------------------------------------------ tlog
def test_tlog_writer_readable_by_pymavlink(tmp_path: Path) -> None:
    p = Px4Packer()
    path = tmp_path / "out.tlog"
    w = TlogWriter(path)
    w.write(p.heartbeat(), t_s=1_700_000_000.123457)
    w.write_frames(
        b"junk" + p.local_position_ned(1, 2, 3) + p.attitude_quaternion((1, 0, 0, 0)), 1_700_000_001.0
    )
    w.close()
    recs = list(iter_tlog(path))
    assert len(recs) == 3 and not any(r.junk for r in recs)
    (t_us,) = struct.unpack(">Q", path.read_bytes()[:8])
    assert t_us & 0x3 == 0 and abs(t_us - 1_700_000_000_123_457) <= 3
    conn = mavutil.mavlink_connection(str(path))
    types = []
    while (m := conn.recv_match()) is not None:
        types.append(m.get_type())
    conn.close()
    assert types == ["HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"]


def test_tlog_reader_resyncs_past_corruption(tmp_path: Path) -> None:
    p = Px4Packer()
    pkts = [p.local_position_ned(float(i), 0, 0) for i in range(5)]
    t = 1_700_000_000_000_000
    blob = b""
    for i, pkt in enumerate(pkts):
        blob += struct.pack(">Q", t + i * 1000) + pkt
        if i == 1:
            blob += b"\x13\x37" * 9  # garbage between records
    blob += struct.pack(">Q", t + 9000) + pkts[0][:10]  # truncated tail
    path = tmp_path / "bad.tlog"
    path.write_bytes(blob)
    recs = list(iter_tlog(path))
    good = [r for r in recs if not r.junk]
    assert [r.data for r in good[:5]] == pkts
    d = Decoder()
    for r in recs:
        d.feed_datagram(r.data, r.t_s)
    c = d.counters
    assert c.decoded == 5 and c.truncated == 1 and c.bad_data >= 1
    assert d.vehicle is not None and d.vehicle.pos_enu_m is not None and d.vehicle.pos_enu_m[1] == 4.0
