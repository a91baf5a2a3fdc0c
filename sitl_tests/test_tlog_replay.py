"""Replay every recorded log (sitl_tests/data, see ORIGIN.md) through the codec.

Not closed-loop (no ``sitl`` marker): pure decoding of real recorded bytes, a few seconds in all.
Checks: every record decoded or counted, states finite, ATTITUDE vs ATTITUDE_QUATERNION agree,
LOCAL_POSITION_NED vs GLOBAL_POSITION_INT agree (independent flat-earth conversion here), and the
two-vehicle log yields a carrier track for sysid 2 in sysid 1's local frame through global positions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from mav_link.codec import Decoder, DecoderConfig, DecoderCounters
from mav_link.states import CarrierState, FrameSource, GeoPoint, VehicleState
from mav_link.tlog import iter_tlog

DATA = Path(__file__).parent / "data"
PX4_LOGS = [
    "px4_sih_offboard_attitude.tlog",
    "px4_sih_carrier_and_lander.tlog",
    "px4_sih_link_loss.tlog",
]
ARDU_LOG = "dronekit_arducopter_flight.tlog"
ALL_LOGS = [*PX4_LOGS, ARDU_LOG]

# WGS84
_A = 6378137.0
_E2 = 6.69437999014e-3


def flat_earth_enu(g: GeoPoint, o: GeoPoint) -> np.ndarray:
    """Local tangent-plane approximation (radii of curvature at the origin): independent of pymap3d,
    accurate to millimetres over the hundred metres these flights span."""
    lat0 = math.radians(o.lat_deg)
    s2 = math.sin(lat0) ** 2
    r_n = _A / math.sqrt(1 - _E2 * s2)
    r_m = r_n * (1 - _E2) / (1 - _E2 * s2)
    return np.array(
        [
            math.radians(g.lon_deg - o.lon_deg) * r_n * math.cos(lat0),
            math.radians(g.lat_deg - o.lat_deg) * r_m,
            g.alt_amsl_m - o.alt_amsl_m,
        ]
    )


@dataclass
class Replay:
    records: int
    junk_records: int
    counters: DecoderCounters
    vehicle: list[VehicleState] = field(default_factory=list)
    carrier: list[CarrierState] = field(default_factory=list)
    other_events: int = 0


def replay(name: str, vehicle_id: int = 1, carrier_id: int | None = None) -> Replay:
    """Decode a log once per configuration (the two-vehicle log always with its carrier, sysid 2)."""
    if vehicle_id == 1 and carrier_id is None and name == "px4_sih_carrier_and_lander.tlog":
        carrier_id = 2
    return _replay(name, vehicle_id, carrier_id)


@cache
def _replay(name: str, vehicle_id: int, carrier_id: int | None) -> Replay:
    dec = Decoder(DecoderConfig(vehicle_system_id=vehicle_id, carrier_system_id=carrier_id))
    records = junk = 0
    out = Replay(0, 0, dec.counters)
    for rec in iter_tlog(DATA / name):
        records += 1
        junk += rec.junk
        for ev in dec.feed_datagram(rec.data, rec.t_s):
            if isinstance(ev, VehicleState):
                out.vehicle.append(ev)
            elif isinstance(ev, CarrierState):
                out.carrier.append(ev)
            else:
                out.other_events += 1
    out.records, out.junk_records = records, junk
    return out


def mavutil_counts(name: str) -> tuple[int, int]:
    """(messages, BAD_DATA) as pymavlink's own tlog reader sees the file: an independent count."""
    conn = mavutil.mavlink_connection(str(DATA / name))
    n = bad = 0
    try:
        while (m := conn.recv_match()) is not None:
            n += 1
            bad += m.get_type() == "BAD_DATA"
    finally:
        conn.close()
    return n, bad


@pytest.mark.parametrize("name", ALL_LOGS)
def test_every_record_decoded_or_counted(name: str) -> None:
    r = replay(name)
    c = r.counters
    # one frame per record, except a truncated tail record
    assert c.frames() + c.truncated == r.records
    assert r.junk_records <= c.truncated + c.bad_data
    # every decoded message went exactly one way
    assert c.decoded == (
        c.applied + c.ignored + c.foreign_system + c.other_component + c.rejected_values + c.unsupported_frame
    )
    assert c.internal_errors == 0
    assert c.applied > 1000
    n_mavutil, bad_mavutil = mavutil_counts(name)
    # pymavlink's reader drops the truncated tail; it counts CRC failures as BAD_DATA like we do
    assert c.frames() == n_mavutil
    assert c.bad_crc + c.bad_data + c.bad_signature == bad_mavutil


@pytest.mark.parametrize("name", PX4_LOGS)
def test_px4_logs_clean_and_unknown_ids_counted(name: str) -> None:
    c = replay(name).counters
    assert c.bad_crc == c.bad_data == c.truncated == 0
    assert c.unknown_msgid > 0  # EVENT 410, CURRENT_EVENT_SEQUENCE 411, LINK_NODE_STATUS 8, ...
    assert c.rejected_values == 0  # genuine PX4 telemetry is never absurd
    # our own companion's packets (component 191) were recorded too: not PX4's state
    assert c.other_component > 0


def test_arducopter_corrupt_packets_counted() -> None:
    c = replay(ARDU_LOG).counters
    assert c.bad_crc == 1314  # as the log's README and pymavlink both count them
    assert c.truncated == 1  # the file ends inside its last record
    assert c.foreign_system > 0  # the GCS (sysid 255)


@pytest.mark.parametrize("name", ALL_LOGS)
def test_states_finite_and_sane(name: str) -> None:
    r = replay(name)
    assert len(r.vehicle) > 1000
    for st in r.vehicle:
        for a in (st.pos_enu_m, st.vel_enu_mps, st.q_enu_flu_wxyz, st.rates_flu_radps):
            assert a is None or bool(np.all(np.isfinite(a)))
        if st.q_enu_flu_wxyz is not None:
            assert abs(np.linalg.norm(st.q_enu_flu_wxyz) - 1.0) < 1e-6
        if st.pos_enu_m is not None:
            assert np.max(np.abs(st.pos_enu_m)) < 1e4
    last = r.vehicle[-1]
    assert last.has_kinematics and last.mode is not None


def _pairs_by_boot_time(
    states: list[VehicleState], src_a: str, src_b: str, max_dt_ms: int
) -> list[tuple[VehicleState, VehicleState]]:
    """Stream-order pairs (a, b) of updates from two message types whose vehicle timestamps are
    within max_dt_ms (time_boot_ms restarts in the ArduCopter log, so no global sort)."""
    pairs = []
    last_b: VehicleState | None = None
    pending_a: list[VehicleState] = []
    for st in states:
        if st.source_message == src_b:
            last_b = st
            for a in pending_a:
                if abs(a.time_boot_ms - st.time_boot_ms) <= max_dt_ms:
                    pairs.append((a, st))
            pending_a = []
        elif st.source_message == src_a:
            if last_b is not None and abs(st.time_boot_ms - last_b.time_boot_ms) <= max_dt_ms:
                pairs.append((st, last_b))
            else:
                pending_a.append(st)
    return pairs


@pytest.mark.parametrize("name", PX4_LOGS)
def test_attitude_euler_and_quaternion_agree(name: str) -> None:
    """PX4 sends ATTITUDE (Euler) and ATTITUDE_QUATERNION from the same estimate: converted
    independently by the codec they must give the same FLU->ENU attitude."""
    r = replay(name)
    pairs = [(a, b) for a, b in _pairs_by_boot_time(r.vehicle, "ATTITUDE", "ATTITUDE_QUATERNION", 0)]
    assert len(pairs) > 500
    worst = 0.0
    for a, b in pairs:
        assert a.q_enu_flu_wxyz is not None and b.q_enu_flu_wxyz is not None
        dot = min(1.0, abs(float(np.dot(a.q_enu_flu_wxyz, b.q_enu_flu_wxyz))))
        worst = max(worst, math.degrees(2 * math.acos(dot)))
    assert worst < 0.01  # same sample, float32 on the wire: far below 1 deg
    # and the attitude moved during the flight, so the comparison means something
    qs = np.array([b.q_enu_flu_wxyz for _, b in pairs])
    assert np.ptp(qs, axis=0).max() > 0.05


@pytest.mark.parametrize("name", PX4_LOGS)
def test_local_and_global_positions_agree(name: str) -> None:
    """LOCAL_POSITION_NED (as ENU) against GLOBAL_POSITION_INT put through GPS_GLOBAL_ORIGIN by a
    flat-earth formula, linearly interpolated to the same vehicle time."""
    r = replay(name)
    lpn = [(s.time_boot_ms, s.pos_enu_m) for s in r.vehicle if s.source_message == "LOCAL_POSITION_NED"]
    t_l = np.array([t for t, _ in lpn], dtype=float)
    p_l = np.array([p for _, p in lpn])
    assert np.all(np.diff(t_l) >= 0)
    res = []
    for s in r.vehicle:
        if s.source_message != "GLOBAL_POSITION_INT" or s.origin is None:
            continue
        assert s.global_position is not None
        i = int(np.searchsorted(t_l, s.time_boot_ms))
        if i == 0 or i >= len(t_l) or t_l[i] - t_l[i - 1] > 100:
            continue
        w = (s.time_boot_ms - t_l[i - 1]) / max(t_l[i] - t_l[i - 1], 1e-9)
        p = p_l[i - 1] * (1 - w) + p_l[i] * w
        res.append(flat_earth_enu(s.global_position, s.origin) - p)
    res_a = np.array(res)
    assert len(res_a) > 1000
    # 1e-7 deg quantization is 1.1 cm; PX4's global position is its local one reprojected
    assert np.max(np.abs(res_a[:, :2])) < 0.05
    assert np.max(np.abs(res_a[:, 2])) < 0.05
    # the vehicle flew (metres), so agreement within centimetres is informative
    assert np.ptp(p_l[:, 2]) > 2.0


def test_arducopter_local_and_global_agree_within_gps_noise() -> None:
    """The ArduCopter log has no GPS_GLOBAL_ORIGIN or HOME_POSITION: compare LOCAL_POSITION_NED with
    GLOBAL_POSITION_INT relative to the first fix after removing the median offset (the unknown
    origin); within a segment of constant time_boot_ms the residual must stay within GPS noise."""
    r = replay(ARDU_LOG)
    ref: GeoPoint | None = None
    last_lpn: VehicleState | None = None
    res = []
    for s in r.vehicle:
        if s.source_message == "LOCAL_POSITION_NED":
            last_lpn = s
        elif s.source_message == "GLOBAL_POSITION_INT" and s.global_position is not None:
            ref = ref or s.global_position
            if last_lpn is not None and 0 <= s.time_boot_ms - last_lpn.time_boot_ms <= 300:
                assert last_lpn.pos_enu_m is not None and last_lpn.vel_enu_mps is not None
                dt = (s.time_boot_ms - last_lpn.time_boot_ms) * 1e-3
                p = last_lpn.pos_enu_m + last_lpn.vel_enu_mps * dt
                res.append(flat_earth_enu(s.global_position, ref) - p)
    res_a = np.array(res)
    assert len(res_a) > 500
    dev = np.abs(res_a - np.median(res_a, axis=0))
    # measured: p90 0.62 m, max 1.34 m horizontally; p90 0.18 m vertically (2015 GPS + EKF)
    assert np.percentile(dev[:, :2], 90) < 1.0
    assert np.max(dev[:, :2]) < 2.0
    assert np.percentile(dev[:, 2], 90) < 0.5


CARRIER_LOG = "px4_sih_carrier_and_lander.tlog"


def test_carrier_track_in_lander_frame_via_global_positions() -> None:
    """sysid 2 (carrier) expressed in sysid 1's local frame: the origins differ (each EKF took its
    own first fix), so the codec must go through GLOBAL_POSITION_INT and sysid 1's origin."""
    both = replay(CARRIER_LOG, 1, 2)
    assert len(both.carrier) > 3000
    sources = [c.frame_source for c in both.carrier]
    # HOME_POSITION until PX4's one-off GPS_GLOBAL_ORIGIN arrives, the origin from then on
    first_origin = sources.index(FrameSource.GLOBAL_VIA_ORIGIN)
    assert set(sources[:first_origin]) <= {FrameSource.GLOBAL_VIA_HOME}
    assert set(sources[first_origin:]) == {FrameSource.GLOBAL_VIA_ORIGIN}
    assert first_origin < len(sources) // 10
    assert all(c.system_id == 2 and c.source_message == "GLOBAL_POSITION_INT" for c in both.carrier)
    for c in both.carrier:
        assert np.all(np.isfinite(c.pos_enu_m)) and np.all(np.isfinite(c.vel_enu_mps))

    # Independent route: the carrier's own LOCAL_POSITION_NED, shifted by the offset between the
    # two GPS_GLOBAL_ORIGINs (flat earth), must give the same track.
    own = replay(CARRIER_LOG, 2)
    o1 = next(s.origin for s in both.vehicle if s.origin is not None)
    o2 = next(s.origin for s in own.vehicle if s.origin is not None)
    shift = flat_earth_enu(o2, o1)
    assert 0.05 < np.linalg.norm(shift) < 2.0  # origins differ, as the log's README says
    loc = [(s.time_boot_ms, s.pos_enu_m) for s in own.vehicle if s.source_message == "LOCAL_POSITION_NED"]
    t_l = np.array([t for t, _ in loc], dtype=float)
    p_l = np.array([p for _, p in loc]) + shift
    errs = []
    for c in both.carrier:
        i = int(np.searchsorted(t_l, c.time_boot_ms))
        if 0 < i < len(t_l) and t_l[i] - t_l[i - 1] <= 100:
            w = (c.time_boot_ms - t_l[i - 1]) / (t_l[i] - t_l[i - 1])
            errs.append(np.linalg.norm(c.pos_enu_m - (p_l[i - 1] * (1 - w) + p_l[i] * w)))
    assert len(errs) > 3000
    assert max(errs) < 0.06

    # What the flight did (log README): carrier circles r = 1.5 m at ~3 m from 17.9 s to 57.9 s,
    # the lander holds 5 m up, 2 m east of the circle centre.
    t0 = next(iter_tlog(DATA / CARRIER_LOG)).t_s
    circ = np.array([c.pos_enu_m for c in both.carrier if 22.0 < c.time_s - t0 < 56.0])
    centre = circ.mean(axis=0)
    radius = np.linalg.norm(circ[:, :2] - centre[:2], axis=1)
    assert abs(float(np.mean(radius)) - 1.5) < 0.4
    assert np.ptp(circ[:, 0]) > 2.0 and np.ptp(circ[:, 1]) > 2.0
    speed = np.linalg.norm(
        np.array([c.vel_enu_mps[:2] for c in both.carrier if 22.0 < c.time_s - t0 < 56.0]), axis=1
    )
    assert abs(float(np.median(speed)) - 1.0) < 0.3
    hold = np.array(
        [s.pos_enu_m for s in both.vehicle if s.pos_enu_m is not None and 22.0 < s.time_s - t0 < 56.0]
    )
    d = hold.mean(axis=0) - centre
    assert abs(d[0] - 2.0) < 0.5 and abs(d[1]) < 0.5 and abs(d[2] - 2.0) < 0.7
