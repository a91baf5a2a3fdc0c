"""Unit tests of the sans-I/O codec: decoding (frames, modes, rejections, counters), the carrier
frame logic, the encoder (setpoints, heartbeat, commands) and MAVLink 2 signing."""

from __future__ import annotations

import math
from typing import Any, TypeVar

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from scipy.spatial.transform import Rotation

from mav_link import frames
from mav_link.codec import (
    Decoder,
    DecoderConfig,
    Encoder,
    SetpointError,
    frame_header,
)
from mav_link.px4_modes import (
    Px4AutoSubMode,
    Px4MainMode,
    decode_custom_mode,
    encode_custom_mode,
    mode_name,
)
from mav_link.states import (
    CarrierState,
    CommandAck,
    Event,
    FrameSource,
    LandedState,
    StatusText,
    VehicleState,
)
from mav_link.testkit import Px4Packer, assert_counters_consistent, assert_valid_states, raw_v2_frame

S2 = math.sqrt(0.5)
LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0


T = TypeVar("T")


def one(events: list[Event], kind: type[T]) -> T:
    """The single event of a feed, checked to be of the expected type."""
    assert len(events) == 1, events
    ev = events[0]
    assert isinstance(ev, kind), ev
    return ev


def arr(a: np.ndarray | None) -> np.ndarray:
    assert a is not None
    return a


def decoder(**kw) -> Decoder:
    return Decoder(DecoderConfig(**kw))


def parse_one(data: bytes):
    m = mavlink2.MAVLink(None)
    m.robust_parsing = True
    out = m.parse_buffer(data)
    assert out is not None and len(out) == 1
    return out[0]


# ------------------------------------------------------------------ PX4 modes
def test_px4_custom_mode_encoding() -> None:
    assert encode_custom_mode(Px4MainMode.OFFBOARD) == 6 << 16 == 393216  # as in the SIH logs
    assert encode_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER) == (4 << 16) | (3 << 24)
    for main in Px4MainMode:
        for sub in [0, *Px4AutoSubMode]:
            assert decode_custom_mode(encode_custom_mode(main, sub)) == (main, sub)
    assert mode_name(6, 0) == "OFFBOARD"
    assert mode_name(4, 3) == "AUTO.LOITER"
    assert mode_name(4, 5) == "AUTO.RTL"
    assert mode_name(4, 6) == "AUTO.LAND"
    assert mode_name(3, 0) == "POSCTL"
    assert mode_name(42, 0) == "MODE(42,0)"
    with pytest.raises(ValueError):
        encode_custom_mode(256)


def test_heartbeat_mode_and_armed() -> None:
    d, px4 = decoder(), Px4Packer()
    st = one(
        d.feed_datagram(px4.heartbeat(Px4MainMode.AUTO, Px4AutoSubMode.LAND, armed=True), 5.0), VehicleState
    )
    assert isinstance(st, VehicleState)
    assert st.armed and st.mode is not None
    assert (st.mode.main, st.mode.sub, st.mode.name) == (4, 6, "AUTO.LAND")
    assert st.heartbeat_time_s == 5.0 and st.system_id == 1 and st.source_message == "HEARTBEAT"
    st = one(d.feed_datagram(px4.heartbeat(Px4MainMode.OFFBOARD, armed=False), 6.0), VehicleState)
    assert not st.armed and st.mode_name == "OFFBOARD"
    assert not st.has_kinematics and st.age_s(6.0) == math.inf


def test_learns_vehicle_id_from_autopilot_heartbeat() -> None:
    d = decoder(vehicle_system_id=None)
    gcs = mavlink2.MAVLink(None, 255, 190)
    d.feed_datagram(bytes(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs)), 0.0)
    assert d.vehicle_system_id is None and d.counters.foreign_system == 1
    d.feed_datagram(Px4Packer(7).heartbeat(), 0.1)
    assert d.vehicle_system_id == 7 and d.vehicle is not None


# ------------------------------------------------------------------ kinematics and frames
def test_local_position_ned_to_enu() -> None:
    d = decoder()
    st = one(
        d.feed_datagram(Px4Packer().local_position_ned(1.0, 2.0, -3.0, 0.5, -0.25, 1.0, t_ms=1234), 2.0),
        VehicleState,
    )
    assert np.allclose(arr(st.pos_enu_m), [2.0, 1.0, 3.0])
    assert np.allclose(arr(st.vel_enu_mps), [-0.25, 0.5, -1.0])
    assert st.time_boot_ms == 1234 and st.position_time_s == 2.0
    assert not arr(st.pos_enu_m).flags.writeable  # frozen state, frozen arrays


def test_attitude_quaternion_to_enu_flu() -> None:
    d = decoder()
    # PX4 level, facing north (identity in NED/FRD) -> planner yaw 90 deg
    st = one(
        d.feed_datagram(Px4Packer().attitude_quaternion((1, 0, 0, 0), rates=(0.1, 0.2, 0.3)), 1.0),
        VehicleState,
    )
    assert np.allclose(arr(st.q_enu_flu_wxyz), [S2, 0, 0, S2])
    assert np.allclose(arr(st.rates_flu_radps), [0.1, -0.2, -0.3])


def test_attitude_euler_matches_scipy_and_quaternion() -> None:
    roll, pitch, yaw = 0.1, -0.2, 2.5
    q = frames.quat_ned_frd_from_euler(roll, pitch, yaw)
    x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
    assert abs(abs(float(np.dot(q, [w, x, y, z]))) - 1) < 1e-12
    d, px4 = decoder(), Px4Packer()
    a = one(d.feed_datagram(px4.attitude(roll, pitch, yaw), 1.0), VehicleState)
    b = one(d.feed_datagram(px4.attitude_quaternion((w, x, y, z)), 1.0), VehicleState)
    assert a.q_enu_flu_wxyz is not None and b.q_enu_flu_wxyz is not None
    assert abs(abs(float(np.dot(a.q_enu_flu_wxyz, b.q_enu_flu_wxyz))) - 1) < 1e-6


def test_odometry_frames() -> None:
    d, px4 = decoder(), Px4Packer()
    # PX4's EKF2 ODOMETRY: pose LOCAL_NED, velocity LOCAL_NED
    st = one(
        d.feed_datagram(px4.odometry(pos=(1, 2, -3), vel=(1, 0, 0), rates=(0.1, 0.2, 0.3)), 1.0), VehicleState
    )
    assert np.allclose(arr(st.pos_enu_m), [2, 1, 3]) and np.allclose(arr(st.vel_enu_mps), [0, 1, 0])
    assert np.allclose(arr(st.rates_flu_radps), [0.1, -0.2, -0.3])
    assert st.position_time_s == st.attitude_time_s == 1.0
    # velocity in BODY_FRD (12): facing east (yaw 90 in NED), 1 m/s forward = east
    q_east = (S2, 0, 0, S2)
    st = one(d.feed_datagram(px4.odometry(q=q_east, vel=(1, 0, 0), child_frame_id=12), 2.0), VehicleState)
    assert np.allclose(arr(st.vel_enu_mps), [1, 0, 0], atol=1e-6)
    # LOCAL_FRD pose (20) has no known relation to north: counted, not used
    before = d.vehicle
    assert d.feed_datagram(px4.odometry(pos=(9, 9, 9), frame_id=20), 3.0) == []
    assert d.counters.unsupported_frame == 1 and d.vehicle is before
    assert_counters_consistent(d)


def test_odometry_position_std_and_vehicle_stamp() -> None:
    """EKF2's own position variance (pose_covariance x, y, z in NED) becomes a 1-sigma in ENU; NaN
    (MAVLink's 'unknown') or a negative variance gives None; the vehicle's stamp is kept."""
    d, px4 = decoder(), Px4Packer()
    cov = [0.0] * 21
    cov[0], cov[6], cov[11] = 0.04, 0.09, 0.25  # N 0.2 m, E 0.3 m, D 0.5 m
    st = one(d.feed_datagram(px4.odometry(pose_covariance=cov, t_us=7_250_000), 1.0), VehicleState)
    assert np.allclose(arr(st.pos_std_enu_m), [0.3, 0.2, 0.5])
    assert st.position_time_boot_ms == 7250
    st = one(d.feed_datagram(px4.odometry(t_us=7_300_000), 1.1), VehicleState)
    assert st.pos_std_enu_m is None
    cov[6] = -1.0
    st = one(d.feed_datagram(px4.odometry(pose_covariance=cov), 1.2), VehicleState)
    assert st.pos_std_enu_m is None
    st = one(d.feed_datagram(px4.local_position_ned(0.0, 0.0, -1.0, t_ms=8000), 1.3), VehicleState)
    assert st.position_time_boot_ms == 8000


def test_global_position_and_origin_in_vehicle_state() -> None:
    d, px4 = decoder(), Px4Packer()
    d.feed_datagram(px4.gps_global_origin(LAT0, LON0, ALT0), 0.0)
    st = one(d.feed_datagram(px4.global_position_int(LAT0 + 1e-5, LON0, ALT0 + 2), 1.0), VehicleState)
    assert st.origin is not None and math.isclose(st.origin.lat_deg, LAT0, abs_tol=1e-7)
    assert st.global_position is not None and math.isclose(st.global_position.alt_amsl_m, ALT0 + 2)


def test_extended_sys_state_command_ack_statustext() -> None:
    d, px4 = decoder(), Px4Packer()
    st = one(d.feed_datagram(px4.extended_sys_state(LandedState.IN_AIR), 1.0), VehicleState)
    assert st.landed_state is LandedState.IN_AIR
    ack = one(d.feed_datagram(px4.command_ack(176, 0), 1.5), CommandAck)
    assert isinstance(ack, CommandAck)
    assert (ack.command, ack.result, ack.result_name, ack.accepted) == (176, 0, "ACCEPTED", True)
    ack = one(d.feed_datagram(px4.command_ack(400, 1), 1.6), CommandAck)
    assert ack.result_name == "TEMPORARILY_REJECTED" and not ack.accepted
    txt = one(d.feed_datagram(px4.statustext(4, "Failsafe: No offboard signal"), 2.0), StatusText)
    assert isinstance(txt, StatusText)
    assert txt.text == "Failsafe: No offboard signal" and txt.severity == 4 and txt.system_id == 1


def test_age_is_least_fresh_part() -> None:
    d, px4 = decoder(), Px4Packer()
    d.feed_datagram(px4.local_position_ned(0, 0, 0), 10.0)
    d.feed_datagram(px4.attitude_quaternion((1, 0, 0, 0)), 10.5)
    assert d.vehicle is not None and math.isclose(d.vehicle.age_s(11.0), 1.0)


# ------------------------------------------------------------------ rejections and counters
@pytest.mark.parametrize(
    "packet, reason",
    [
        (Px4Packer().local_position_ned(math.nan, 0, 0), "position"),
        (Px4Packer().local_position_ned(0, math.inf, 0), "position"),
        (Px4Packer().local_position_ned(2e5, 0, 0), "position"),
        (Px4Packer().local_position_ned(0, 0, 0, 150.0, 0, 0), "velocity"),
        (Px4Packer().attitude_quaternion((0.9, 0, 0, 0)), "norm"),
        (Px4Packer().attitude_quaternion((math.nan, 0, 0, 1)), "finite"),
        (Px4Packer().attitude_quaternion((1, 0, 0, 0), rates=(1e3, 0, 0)), "rates"),
        (Px4Packer().attitude(math.nan, 0, 0), "ATTITUDE"),
        (Px4Packer().odometry(pos=(0, 0, math.nan)), "position"),
        (Px4Packer().global_position_int(95.0, 0.0, 10.0), "out of range"),
        (Px4Packer().global_position_int(0.0, 0.0, 10.0), "no position fix"),
        (Px4Packer().extended_sys_state(9), "landed_state"),
    ],
)
def test_absurd_values_rejected_and_counted(packet: bytes, reason: str) -> None:
    d, px4 = decoder(), Px4Packer()
    d.feed_datagram(px4.local_position_ned(1, 2, -3), 0.0)
    d.feed_datagram(px4.attitude_quaternion((1, 0, 0, 0)), 0.0)
    before = d.vehicle
    assert d.feed_datagram(packet, 1.0) == []
    assert d.counters.rejected_values == 1 and reason in d.counters.last_reject_reason
    assert d.vehicle is before  # nothing of it reached the state
    assert_valid_states(d)
    assert_counters_consistent(d)


def test_foreign_and_other_component_counted() -> None:
    d = decoder()
    d.feed_datagram(Px4Packer(sysid=42).local_position_ned(1, 1, 1), 0.0)
    d.feed_datagram(Px4Packer(sysid=1, compid=191).heartbeat(), 0.0)  # our own companion's
    assert d.vehicle is None
    assert d.counters.foreign_system == 1 and d.counters.other_component == 1
    assert d.counters.decoded == 2 and d.counters.applied == 0


def test_unknown_msgid_counted_and_parsing_continues() -> None:
    d = decoder()
    event_410 = raw_v2_frame(410, bytes(range(20)))
    data = event_410 + Px4Packer().local_position_ned(1, 2, 3)
    st = one(d.feed_datagram(data, 0.0), VehicleState)
    assert d.counters.unknown_msgid == 1 and np.allclose(arr(st.pos_enu_m), [2, 1, -3])


def test_unknown_msgid_frames_show_their_header_to_the_tap() -> None:
    """pymavlink keeps no header for an id it does not know; ``on_unknown`` + ``frame_header``
    still give its sender and sequence (PX4's EVENT, CURRENT_MODE: the check counts them, so they
    are not taken for lost packets)."""
    d = decoder()
    seen: list[tuple[int, int, int] | None] = []
    d.on_unknown = lambda m: seen.append(frame_header(bytes(m.data)))
    d.feed_datagram(raw_v2_frame(436, bytes(10), sysid=2, compid=1, seq=77), 0.0)
    assert seen == [(2, 1, 77)] and d.counters.unknown_msgid == 1
    v1 = bytes([0xFE, 9, 33, 5, 6, 0]) + bytes(11)
    assert frame_header(v1) == (5, 6, 33)
    assert frame_header(b"\x00\x01") is None


def test_check_counts_unknown_frames_in_the_packet_sequence() -> None:
    from companion.cmd_check import _make_tap_decoder
    from companion.preflight import LinkMonitor

    mon = LinkMonitor()
    dec = _make_tap_decoder(Decoder, DecoderConfig(), None, mon, lambda m, t: None)
    pk = Px4Packer()
    a = pk.local_position_ned(1, 2, 3)  # seq 0
    pk.mav.seq = 2  # the frame PX4 sent in between (seq 1) is one this dialect does not define
    b = pk.local_position_ned(1, 2, 3)  # seq 2
    dec.feed_datagram(a + raw_v2_frame(410, bytes(20), seq=1) + b, 0.0)
    st = mon.seq[(1, 1)]
    assert (st.received, st.lost, st.duplicates, st.backwards) == (3, 0, 0, 0)


def test_bad_crc_truncated_and_junk() -> None:
    d, px4 = decoder(), Px4Packer()
    good = px4.local_position_ned(1, 2, 3)
    bad = bytearray(good)
    bad[12] ^= 0xFF  # payload byte: CRC no longer matches
    assert d.feed_datagram(bytes(bad), 0.0) == []
    assert d.counters.bad_crc == 1
    assert d.feed_datagram(good[:-3], 0.0) == []
    assert d.counters.truncated == 1
    assert d.feed_datagram(b"hello world", 0.0) == []
    assert d.counters.bad_data == 1
    # the parser recovered: a good packet after all that decodes
    assert len(d.feed_datagram(good, 0.0)) == 1
    assert d.counters.decoded == 1 and d.vehicle is not None
    assert_counters_consistent(d)


def test_stream_reassembles_split_frames() -> None:
    d, px4 = decoder(), Px4Packer()
    data = px4.heartbeat() + px4.local_position_ned(1, 2, 3) + px4.attitude_quaternion((1, 0, 0, 0))
    events = []
    for i in range(0, len(data), 7):
        events += d.feed_stream(data[i : i + 7], 0.0)
    assert [e.source_message for e in events if isinstance(e, VehicleState)] == [
        "HEARTBEAT",
        "LOCAL_POSITION_NED",
        "ATTITUDE_QUATERNION",
    ]
    assert len(events) == 3
    assert d.counters.truncated == 0


# ------------------------------------------------------------------ carrier
def _geo_offset(d_east: float, d_north: float, d_up: float) -> tuple[float, float, float]:
    return pymap3d.enu2geodetic(d_east, d_north, d_up, LAT0, LON0, ALT0)


def test_carrier_via_vehicle_origin() -> None:
    d, px4, car = decoder(carrier_system_id=2), Px4Packer(1), Px4Packer(2)
    assert d.feed_datagram(car.global_position_int(*_geo_offset(5, 10, 3)), 0.0) == []  # no origin yet
    d.feed_datagram(px4.gps_global_origin(LAT0, LON0, ALT0), 0.0)
    d.feed_datagram(car.gps_global_origin(LAT0 + 1e-5, LON0, ALT0), 0.0)  # carrier's origin differs
    lat, lon, alt = _geo_offset(5, 10, 3)
    c = one(
        d.feed_datagram(car.global_position_int(lat, lon, alt, vel_ned=(1.0, -2.0, 0.5)), 1.0), CarrierState
    )
    assert isinstance(c, CarrierState) and c.system_id == 2
    assert c.frame_source is FrameSource.GLOBAL_VIA_ORIGIN
    # 1e-7 deg quantisation ~ 1 cm; mm altitude
    assert np.allclose(arr(c.pos_enu_m), [5, 10, 3], atol=0.02)
    assert np.allclose(arr(c.vel_enu_mps), [-2.0, 1.0, -0.5])
    # carrier's own local NED is not used when the origins differ
    assert d.feed_datagram(car.local_position_ned(0, 0, 0), 1.1) == []
    assert d.vehicle is not None and d.vehicle.pos_enu_m is None  # never mixed into the lander


def test_carrier_via_vehicle_home() -> None:
    d, px4, car = decoder(carrier_system_id=2), Px4Packer(1), Px4Packer(2)
    # home at local NED (1, 2, -0.5): the vehicle's origin is that far from home
    d.feed_datagram(px4.home_position(LAT0, LON0, ALT0, local_ned=(1.0, 2.0, -0.5)), 0.0)
    c = one(d.feed_datagram(car.global_position_int(*_geo_offset(5, 10, 3)), 1.0), CarrierState)
    assert c.frame_source is FrameSource.GLOBAL_VIA_HOME
    assert np.allclose(arr(c.pos_enu_m), [5 + 2.0, 10 + 1.0, 3 + 0.5], atol=0.02)


def test_carrier_shared_origin_uses_local_ned() -> None:
    d, px4, car = decoder(carrier_system_id=2), Px4Packer(1), Px4Packer(2)
    d.feed_datagram(px4.gps_global_origin(LAT0, LON0, ALT0), 0.0)
    d.feed_datagram(car.gps_global_origin(LAT0, LON0, ALT0), 0.0)
    c = one(d.feed_datagram(car.local_position_ned(3, 4, -5, 1, 0, 0), 1.0), CarrierState)
    assert c.frame_source is FrameSource.LOCAL_NED
    assert np.allclose(arr(c.pos_enu_m), [4, 3, 5]) and np.allclose(arr(c.vel_enu_mps), [0, 1, 0])
    assert d.feed_datagram(car.global_position_int(LAT0, LON0, ALT0), 1.1) == []  # not mixed
    d.feed_datagram(car.attitude_quaternion((1, 0, 0, 0)), 1.2)
    assert d.carrier is not None and np.allclose(arr(d.carrier.q_enu_flu_wxyz), [S2, 0, 0, S2])
    assert d.carrier.age_s(2.0) == pytest.approx(1.0)


def test_carrier_forced_local() -> None:
    d, car = decoder(carrier_system_id=2, carrier_frame="local"), Px4Packer(2)
    c = one(d.feed_datagram(car.odometry(pos=(1, 0, 0)), 0.0), CarrierState)
    assert c.frame_source is FrameSource.LOCAL_NED and np.allclose(arr(c.pos_enu_m), [0, 1, 0])


# ------------------------------------------------------------------ encoder
def test_attitude_target_type_mask_7_and_frames() -> None:
    enc = Encoder(system_id=1)
    m = parse_one(enc.pack(enc.attitude_target([1, 0, 0, 0], 0.55, time_boot_ms=42)))
    assert m.get_type() == "SET_ATTITUDE_TARGET"
    assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)
    assert (m.target_system, m.target_component, m.type_mask) == (1, 1, 7)
    # planner identity (level, nose east) = PX4 heading 90 deg
    assert np.allclose(m.q, [S2, 0, 0, S2], atol=1e-7)
    assert math.isclose(m.thrust, 0.55, rel_tol=1e-6) and m.time_boot_ms == 42


def test_body_rate_target() -> None:
    enc = Encoder(system_id=3)
    m = parse_one(enc.pack(enc.body_rate_target([0.1, 0.2, 0.3], 0.5, target_system=3)))
    assert m.type_mask == 128 and m.target_system == 3
    assert np.allclose([m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate], [0.1, -0.2, -0.3])


@pytest.mark.parametrize(
    "call",
    [
        lambda e: e.attitude_target([math.nan, 0, 0, 1], 0.5),
        lambda e: e.attitude_target([0.5, 0, 0, 0], 0.5),
        lambda e: e.attitude_target([1, 0, 0, 0], 1.2),
        lambda e: e.attitude_target([1, 0, 0, 0], -0.1),
        lambda e: e.attitude_target([1, 0, 0, 0], math.nan),
        lambda e: e.body_rate_target([0, 0, math.inf], 0.5),
        lambda e: e.body_rate_target([50, 0, 0], 0.5),
        lambda e: e.command_long(400, (1.0, math.nan)),
    ],
)
def test_bad_setpoints_never_encoded(call) -> None:
    with pytest.raises(SetpointError):
        call(Encoder(system_id=1))


def test_heartbeat_and_command_long() -> None:
    enc = Encoder(system_id=1)
    hb = parse_one(enc.pack(enc.heartbeat()))
    assert (hb.type, hb.autopilot, hb.get_srcComponent()) == (18, 8, 191)
    cmd = parse_one(enc.pack(enc.command_long(176, (1, 6, 0), target_system=1)))
    assert (cmd.command, cmd.param1, cmd.param2, cmd.param3, cmd.target_component) == (176, 1, 6, 0, 1)
    # sequence numbers advance
    a, b = enc.pack(enc.heartbeat()), enc.pack(enc.heartbeat())
    assert (b[4] - a[4]) % 256 == 1


# ------------------------------------------------------------------ signing
KEY = bytes(range(32))


def test_signed_round_trip_and_rejections() -> None:
    signed = Encoder(system_id=1, component_id=1, signing_key=KEY)
    d = Decoder(DecoderConfig(), signing_key=KEY)
    pkt = signed.pack(signed.mav.local_position_ned_encode(0, 1.0, 2.0, 3.0, 0, 0, 0))
    assert pkt[2] & 0x01  # incompat flag SIGNED
    assert len(d.feed_datagram(pkt, 0.0)) == 1
    # unsigned intruder
    assert d.feed_datagram(Px4Packer().local_position_ned(9, 9, 9), 0.1) == []
    # wrong key
    other = Encoder(system_id=1, component_id=1, signing_key=bytes(32))
    assert d.feed_datagram(other.pack(other.mav.local_position_ned_encode(0, 9, 9, 9, 0, 0, 0)), 0.2) == []
    # replayed packet (same timestamp)
    assert d.feed_datagram(pkt, 0.3) == []
    assert d.counters.bad_signature == 3
    assert d.vehicle is not None and np.allclose(arr(d.vehicle.pos_enu_m), [2, 1, -3])


def test_on_message_tap_sees_everything_and_cannot_break_decoding() -> None:
    seen: list[str] = []

    def tap(m: Any, now_s: float) -> None:
        seen.append(m.get_type())
        if m.get_type() == "HEARTBEAT":
            raise RuntimeError("tap bug")

    d = Decoder(DecoderConfig(), on_message=tap)
    p = Px4Packer()
    ping = mavlink2.MAVLink(None, 1, 1)
    data = p.heartbeat() + bytes(ping.timesync_encode(0, 5).pack(ping)) + p.local_position_ned(1, 2, 3)
    events = d.feed_datagram(data, 0.0)
    assert seen == ["HEARTBEAT", "TIMESYNC", "LOCAL_POSITION_NED"]
    assert len(events) == 2 and d.counters.ignored == 1 and d.counters.internal_errors == 1


def test_encoder_targets_its_own_system_by_default() -> None:
    enc = Encoder(system_id=4)
    for msg in (
        enc.attitude_target([1, 0, 0, 0], 0.5),
        enc.body_rate_target([0, 0, 0], 0.5),
        enc.command_long(400),
    ):
        m = parse_one(enc.pack(msg))
        assert (m.target_system, m.target_component, m.get_srcSystem()) == (4, 1, 4)
    other = Encoder(system_id=4, target_system=9)
    assert parse_one(other.pack(other.command_long(400))).target_system == 9


def test_long_statustext_reassembled_from_chunks() -> None:
    d, px4 = decoder(), Px4Packer()
    long_text = "Preflight Fail: " + "x" * 70  # 86 characters: two chunks
    a, b = long_text[:50], long_text[50:]
    assert d.feed_datagram(px4.pack(px4.mav.statustext_encode(3, a.encode(), 7, 0)), 1.0) == []
    txt = one(d.feed_datagram(px4.pack(px4.mav.statustext_encode(3, b.encode(), 7, 1)), 1.1), StatusText)
    assert txt.text == long_text and txt.severity == 3
    assert d.counters.applied == 2


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"vehicle_system_id": 0}, "vehicle_system_id"),
        ({"carrier_system_id": 256}, "carrier_system_id"),
        ({"vehicle_system_id": 3, "carrier_system_id": 3}, "must differ"),
        ({"carrier_frame": "ned"}, "carrier_frame"),
        ({"max_abs_vel_mps": math.nan}, "max_abs_vel_mps"),
        ({"autopilot_component_id": -1}, "autopilot_component_id"),
    ],
)
def test_bad_decoder_config_is_a_clear_input_error(kw: dict[str, Any], needle: str) -> None:
    from planning.errors import InputError

    with pytest.raises(InputError, match=needle):
        DecoderConfig(**kw)
