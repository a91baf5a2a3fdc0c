"""Fuzzing the decoder (hypothesis, bounded so the file runs in seconds): random bytes, bit flips,
truncations, bad CRCs, NaN/inf fields, spoofed system ids. Nothing may raise, no invalid state may
appear, and the counters must say what was dropped."""

from __future__ import annotations

import math
import struct

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mav_link.codec import Decoder, DecoderConfig
from mav_link.testkit import Px4Packer, assert_counters_consistent, assert_valid_states

# derandomize: the same examples every run (a CRC collision, p ~ 2^-16 per damaged frame, cannot
# make the suite flaky); still 150 varied cases per property.
FUZZ = settings(
    max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)

any_float = st.floats(allow_nan=True, allow_infinity=True, width=32)
px4 = Px4Packer(1)
car = Px4Packer(2)


def valid_stream() -> list[bytes]:
    return [
        px4.heartbeat(),
        px4.gps_global_origin(47.3977, 8.5456, 488.0),
        px4.local_position_ned(1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
        px4.attitude_quaternion((0.9238795, 0.0, 0.0, 0.3826834), rates=(0.01, 0.02, 0.03)),
        px4.attitude(0.1, -0.1, 0.5),
        px4.odometry(pos=(1.0, 2.0, -3.0)),
        px4.global_position_int(47.39771, 8.5456, 490.0),
        px4.extended_sys_state(2),
        px4.command_ack(176, 0),
        px4.statustext(6, "hello"),
        car.global_position_int(47.39772, 8.54561, 491.0, vel_ned=(1.0, 0.0, 0.0)),
        car.attitude_quaternion((1.0, 0.0, 0.0, 0.0)),
    ]


STREAM = valid_stream()


def fresh() -> Decoder:
    return Decoder(DecoderConfig(vehicle_system_id=1, carrier_system_id=2))


def check(d: Decoder) -> None:
    assert_valid_states(d)
    assert_counters_consistent(d)
    assert d.counters.internal_errors == 0


@FUZZ
@given(st.lists(st.binary(max_size=400), max_size=8))
def test_random_datagrams(datagrams: list[bytes]) -> None:
    d = fresh()
    for dg in datagrams:
        d.feed_datagram(dg, 0.0)
        d.feed_stream(dg, 0.0)
    check(d)
    assert d.counters.bytes_in == 2 * sum(len(x) for x in datagrams)


@FUZZ
@given(st.binary(min_size=1, max_size=300), st.sampled_from([0xFD, 0xFE]))
def test_random_bytes_behind_a_magic(data: bytes, magic: int) -> None:
    d = fresh()
    d.feed_datagram(bytes([magic]) + data, 0.0)
    check(d)
    # whatever it was, it was counted as something
    c = d.counters
    assert c.frames() + c.truncated >= 1


@FUZZ
@given(st.data())
def test_bit_flips_in_valid_traffic(data: st.DataObject) -> None:
    d = fresh()
    blob = bytearray(b"".join(STREAM))
    n_flips = data.draw(st.integers(1, 8))
    flipped = []
    for _ in range(n_flips):
        i = data.draw(st.integers(0, len(blob) - 1))
        blob[i] ^= 1 << data.draw(st.integers(0, 7))
        flipped.append(i)
    d.feed_datagram(bytes(blob), 1.0)
    check(d)
    original = b"".join(STREAM)
    changed = [i for i in flipped if blob[i] != original[i]]  # two flips of one bit cancel
    c = d.counters
    if changed:
        # every packet wholly before the first changed byte still decodes ...
        ends = np.cumsum([len(p) for p in STREAM])
        assert c.decoded >= int(np.sum(ends <= min(changed)))
        # ... and the damage was counted (CRC, junk, truncation) rather than passed on
        assert c.bad_crc + c.bad_data + c.truncated + c.unknown_msgid >= 1
        assert c.decoded < len(STREAM)
    else:
        assert c.decoded == len(STREAM)
    # the next datagram decodes completely (the parser resynchronised)
    before = c.decoded
    d.feed_datagram(b"".join(STREAM), 2.0)
    assert d.counters.decoded == before + len(STREAM)
    check(d)


@FUZZ
@given(st.sampled_from(range(len(STREAM))), st.data())
def test_truncations_counted(idx: int, data: st.DataObject) -> None:
    pkt = STREAM[idx]
    cut = data.draw(st.integers(1, len(pkt) - 1))
    d = fresh()
    assert d.feed_datagram(pkt[:cut], 0.0) == []
    c = d.counters
    assert c.decoded == 0
    assert c.truncated == 1 and c.frames() == 0
    # the parser is clean afterwards
    assert len(d.feed_datagram(pkt, 0.0)) <= 1 and d.counters.decoded == 1


@FUZZ
@given(st.sampled_from(range(len(STREAM))), st.integers(1, 0xFFFF))
def test_bad_crc_counted(idx: int, delta: int) -> None:
    pkt = bytearray(STREAM[idx])
    crc_at = len(pkt) - 2
    (crc,) = struct.unpack_from("<H", pkt, crc_at)
    struct.pack_into("<H", pkt, crc_at, (crc + delta) & 0xFFFF)
    d = fresh()
    assert d.feed_datagram(bytes(pkt), 0.0) == []
    assert d.counters.bad_crc == 1 and d.counters.decoded == 0
    check(d)


@FUZZ
@given(st.lists(any_float, min_size=6, max_size=6), st.lists(any_float, min_size=4, max_size=4))
def test_nan_inf_fields(pos_vel: list[float], q: list[float]) -> None:
    d = fresh()
    d.feed_datagram(px4.local_position_ned(*pos_vel), 0.0)
    d.feed_datagram(px4.attitude_quaternion(tuple(q)), 0.0)
    d.feed_datagram(px4.odometry(pos=tuple(pos_vel[:3]), q=tuple(q), vel=tuple(pos_vel[3:])), 0.0)
    check(d)
    pos_ok = all(math.isfinite(x) and abs(x) <= 1e5 for x in pos_vel[:3]) and (
        math.isfinite(np.linalg.norm(pos_vel[3:])) and np.linalg.norm(pos_vel[3:]) <= 100
    )
    q_ok = all(math.isfinite(x) for x in q) and abs(float(np.linalg.norm(q)) - 1) <= 0.01
    c = d.counters
    assert c.decoded == 3
    expected_rejects = (not pos_ok) + (not q_ok) + (not (pos_ok and q_ok))
    assert c.rejected_values == expected_rejects
    assert (d.vehicle is not None and d.vehicle.pos_enu_m is not None) == pos_ok


@FUZZ
@given(st.integers(0, 255), st.lists(any_float, min_size=3, max_size=3))
def test_spoofed_system_ids(sysid: int, xyz: list[float]) -> None:
    d = fresh()
    d.feed_datagram(px4.local_position_ned(1.0, 2.0, -3.0), 0.0)
    before = d.vehicle
    spoof = Px4Packer(sysid)
    d.feed_datagram(spoof.local_position_ned(*xyz), 1.0)
    d.feed_datagram(spoof.heartbeat(armed=False), 1.0)
    check(d)
    if sysid not in (1, 2):
        assert d.counters.foreign_system == 2
        assert d.vehicle is before
    assert d.vehicle is not None and d.vehicle.pos_enu_m is not None
    assert np.all(np.isfinite(d.vehicle.pos_enu_m))
