"""The check's I/O adapter without sockets: real MAVLink bytes through the tapping decoder into the
monitor and the probe (PARAM_VALUE bytewise ints, TIMESYNC matching, SYSTEM_TIME, STATUSTEXT,
signed-frame counting, sequence numbers), and the codec's own states still produced."""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink2

from companion import cmd_check
from companion import preflight as pf
from mav_link.codec import Decoder, DecoderConfig
from mav_link.signing import setup_signing


def _px4(sysid: int = 1, key: bytes | None = None) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, sysid, 1)
    if key is not None:
        setup_signing(mav, key)
    return mav


def _tap(key: bytes | None = None) -> tuple[Decoder, pf.LinkMonitor, cmd_check._Probe]:
    mon = pf.LinkMonitor()
    probe = cmd_check._Probe(mon, 1)
    dec = cmd_check._make_tap_decoder(
        Decoder, DecoderConfig(vehicle_system_id=1, carrier_system_id=2), key, mon, probe
    )
    return dec, mon, probe


def test_params_timesync_statustext_through_the_tap() -> None:
    dec, mon, probe = _tap()
    px4 = _px4()
    wire_102 = struct.unpack("<f", struct.pack("<i", 102))[0]  # PX4: int32 bytewise in the float
    data = b"".join(
        m.pack(px4)
        for m in (
            px4.heartbeat_encode(2, 12, 157, 4 << 16 | 3 << 24, 4),
            px4.param_value_encode(b"MAV_1_CONFIG", wire_102, 6, 30, 12),
            px4.param_value_encode(b"MPC_THR_HOVER", 0.42, 9, 30, 20),
            px4.timesync_encode(5_000_000_000, 123),  # answer to our ts1 = 123 ns
            px4.timesync_encode(0, 999),  # PX4's own request: not a sample
            px4.system_time_encode(1_700_000_000_000_000, 5000),
            px4.statustext_encode(4, b"Preflight Fail: baro"),
            px4.attitude_encode(10, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        )
    )
    probe.pending_ts1[123] = 10.0
    dec.feed_datagram(data, 10.004)
    f32 = struct.unpack("<f", struct.pack("<f", 0.42))[0]  # real32 on the wire
    assert probe.params == {"MAV_1_CONFIG": 102.0, "MPC_THR_HOVER": f32}
    assert len(mon.timesync) == 1
    s = mon.timesync[0]
    assert abs(s.rtt_s - 0.004) < 1e-9
    assert abs(s.offset_s - (5.0 - 10.002)) < 1e-9
    assert mon.system_time is not None and mon.system_time[0] == 1_700_000_000.0
    assert mon.status_texts == [(1, 4, "Preflight Fail: baro")]
    assert mon.autopilot_heartbeat(1) is not None
    assert mon.counts[(1, "ATTITUDE")] == 1
    assert mon.seq[(1, 1)].received == 8 and mon.seq[(1, 1)].lost == 0
    # the codec still did its own job underneath the tap
    assert dec.vehicle is not None and dec.vehicle.q_enu_flu_wxyz is not None


def test_foreign_systems_do_not_answer_for_px4() -> None:
    dec, mon, probe = _tap()
    other = _px4(sysid=7)
    dec.feed_datagram(other.param_value_encode(b"MPC_THR_HOVER", 0.9, 9, 1, 0).pack(other), 1.0)
    assert probe.params == {}
    assert mon.counts[(7, "PARAM_VALUE")] == 1  # seen (and reported as a system), not trusted


def test_signed_frames_are_counted_per_system() -> None:
    key = bytes(range(32))
    dec, mon, _ = _tap(key)
    px4 = _px4(key=key)
    for k in range(3):
        dec.feed_datagram(px4.attitude_encode(k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(px4), 1.0 + k)
    assert mon.signed_frames[1] == 3 and mon.unsigned_frames[1] == 0
    unsigned = _px4()
    dec.feed_datagram(unsigned.attitude_encode(9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(unsigned), 5.0)
    assert dec.counters.bad_signature == 1  # rejected by the codec: never reaches the tap
    assert mon.unsigned_frames[1] == 0


def test_a_broken_message_in_the_tap_does_not_break_decoding() -> None:
    mon = pf.LinkMonitor()
    px4 = _px4()

    def boom(m: object, now_s: float) -> None:
        raise RuntimeError("tap failure")

    dec2 = cmd_check._make_tap_decoder(Decoder, DecoderConfig(), None, mon, boom)
    dec2.feed_datagram(px4.attitude_encode(1, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0).pack(px4), 1.0)
    assert dec2.vehicle is not None  # the codec still applied the message
