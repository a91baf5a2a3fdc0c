"""Sans-I/O PX4 behaviour of the mock: messages + time in, messages out (no sockets).

Expected numbers come from the recorded PX4 SITL logs (shared/data/tlogs README and a decode of
px4_sih_offboard_attitude.tlog): HEARTBEAT base_mode 29 / 157 / 145 / 17, custom_mode 50593792
(AUTO.LOITER) and 393216 (OFFBOARD), two identical DO_SET_MODE ACKs, ODOMETRY frame ids 1 / 1.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m

from mav_link import frames
from mav_link.codec import Encoder
from mav_link.mock.px4_behaviour import MockConfig, MockWorld, OutMsg
from mav_link.mock.vehicle import Disturbances
from planning.carrier import StaticCarrier
from planning.model import FloatArray, QuadrotorParams

P = QuadrotorParams()
_TX = m.MAVLink(None, srcSystem=1, srcComponent=191)


def rx(msg: Any) -> Any:
    """Round-trip a message through real MAVLink 2 bytes so it carries its source ids."""
    p = m.MAVLink(None)
    p.robust_parsing = True
    out = p.parse_buffer(msg.pack(_TX))
    assert out is not None and len(out) == 1
    return out[0]


def cmd(command: int, *params: float, target: int = 1) -> Any:
    ps = [*params, *([0.0] * (7 - len(params)))]
    return m.MAVLink_command_long_message(target, 1, command, 0, *ps)


def sat(thrust: float, q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0), mask: int = 7) -> Any:
    return m.MAVLink_set_attitude_target_message(0, 1, 1, mask, list(q), 0.0, 0.0, 0.0, thrust)


class Harness:
    """Drives a MockWorld: a setpoint stream at ``rate_hz`` while ``stream`` is set."""

    def __init__(self, cfg: MockConfig) -> None:
        self.w = MockWorld(cfg)
        self.out: list[tuple[float, OutMsg]] = []
        self.stream: Any = None
        self.rate_hz = 20.0
        self._next_sp = 0.0

    def send(self, msg: Any) -> list[OutMsg]:
        o = self.w.handle(rx(msg), self.w.t_s)
        self.out += [(self.w.t_s, x) for x in o]
        return o

    def run(self, until_s: float, chunk_s: float = 0.01) -> None:
        while self.w.t_s < until_s - 1e-9:
            t = min(until_s, self.w.t_s + chunk_s)
            if self.stream is not None and t >= self._next_sp:
                self.w.handle(rx(self.stream), t)
                self._next_sp = t + 1.0 / self.rate_hz
            self.out += [(t, x) for x in self.w.advance(t)]

    def of_type(self, mtype: str, sysid: int = 1, since: float = -1.0) -> list[Any]:
        return [
            o.msg for t, o in self.out if o.msg.get_type() == mtype and o.src_system == sysid and t >= since
        ]

    def texts(self) -> list[str]:
        return [_s(x.text) for x in self.of_type("STATUSTEXT")]

    def last_hb(self) -> Any:
        return self.of_type("HEARTBEAT")[-1]

    def params_value(self, name: str) -> float:
        return self.w.params[name]


def _s(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def quiet(**kw: Any) -> MockConfig:
    """A noiseless, windless config (exact checks)."""
    base: dict[str, Any] = dict(disturbances=Disturbances.none(), start_on_ground=True)
    base.update(kw)
    return MockConfig(**base)


def test_heartbeat_matches_recorded_px4() -> None:
    h = Harness(quiet())
    h.run(1.1)
    hb = h.last_hb()
    assert (hb.type, hb.autopilot) == (m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4)
    assert (hb.base_mode, hb.custom_mode, hb.system_status) == (29, 50593792, 3)
    assert {o.src_component for _, o in h.out if o.src_system == 1} == {1}
    h.send(cmd(400, 1))
    h.run(2.1)
    assert (h.last_hb().base_mode, h.last_hb().system_status) == (157, 4)
    h.stream = sat(0.0)
    h.run(3.5)
    h.send(cmd(176, 1, 6))
    h.run(4.1)
    assert (h.last_hb().base_mode, h.last_hb().custom_mode) == (145, 393216)
    h.stream = None
    h.send(cmd(400, 0))  # on the ground: disarm allowed, it stays in OFFBOARD
    h.run(5.1)
    assert (h.last_hb().base_mode, h.last_hb().custom_mode) == (17, 393216)


def test_telemetry_rates_like_px4_onboard_link() -> None:
    h = Harness(quiet())
    h.run(10.0)
    c = Counter((o.src_system, o.msg.get_type()) for _, o in h.out)
    expected = {
        "ATTITUDE": 100,
        "ATTITUDE_QUATERNION": 50,
        "GLOBAL_POSITION_INT": 50,
        "LOCAL_POSITION_NED": 30,
        "ODOMETRY": 30,
        "EXTENDED_SYS_STATE": 5,
        "SYS_STATUS": 5,
        "HEARTBEAT": 1,
        "HOME_POSITION": 0.5,
    }
    for name, hz in expected.items():
        assert c[(1, name)] / 10.0 == pytest.approx(hz, rel=0.05, abs=0.11), name
    for name in (
        "LOCAL_POSITION_NED",
        "ODOMETRY",
        "GLOBAL_POSITION_INT",
        "ATTITUDE_QUATERNION",
        "EXTENDED_SYS_STATE",
        "HEARTBEAT",
    ):
        assert c[(2, name)] > 0, f"carrier sends {name}"
    assert c[(1, "GPS_GLOBAL_ORIGIN")] == 1 and c[(2, "GPS_GLOBAL_ORIGIN")] == 1


def test_odometry_and_positions_follow_px4_conventions() -> None:
    x0 = P.hover_state([-1.5, 2.0, 3.0])
    x0[3:6] = [0.3, -0.2, 0.1]  # ENU velocity
    h = Harness(quiet(start_state=x0, start_on_ground=False))
    h.run(0.002)  # one physics step: every stream is due, all sampled from this state
    x = h.w.vehicle.true_state
    odo = h.of_type("ODOMETRY")[-1]
    lpn = h.of_type("LOCAL_POSITION_NED")[-1]
    aq = h.of_type("ATTITUDE_QUATERNION")[-1]
    assert (odo.frame_id, odo.child_frame_id, odo.estimator_type) == (1, 1, 8)
    # NED: x north = ENU y, y east = ENU x, z down = -ENU z; velocity likewise (child LOCAL_NED)
    assert [odo.x, odo.y, odo.z] == pytest.approx([x[1], x[0], -x[2]], abs=1e-6)
    assert [lpn.x, lpn.y, lpn.z] == pytest.approx([x[1], x[0], -x[2]], abs=1e-6)
    assert [odo.vx, odo.vy, odo.vz] == pytest.approx([x[4], x[3], -x[5]], abs=1e-6)
    assert [lpn.vx, lpn.vy, lpn.vz] == pytest.approx([x[4], x[3], -x[5]], abs=1e-6)
    q_ned = frames.quat_enu_flu_to_ned_frd(x[6:10])
    assert list(odo.q) == pytest.approx(list(q_ned), abs=1e-6)
    assert [aq.q1, aq.q2, aq.q3, aq.q4] == pytest.approx(list(q_ned), abs=1e-6)
    w_frd = [x[10], -x[11], -x[12]]
    assert [odo.rollspeed, odo.pitchspeed, odo.yawspeed] == pytest.approx(w_frd, abs=1e-6)
    # level, heading east in ENU (yaw 0) is PX4 heading 90 deg
    att = h.of_type("ATTITUDE")[-1]
    assert math.degrees(att.yaw) == pytest.approx(90.0, abs=0.5)
    gpi = h.of_type("GLOBAL_POSITION_INT")[-1]
    assert gpi.hdg == pytest.approx(9000, abs=50)
    assert gpi.relative_alt == pytest.approx(x[2] * 1000, abs=30)  # home on the ground below


def test_global_position_agrees_with_local_through_the_origin() -> None:
    import pymap3d

    off = np.array([5.0, -3.0, 0.5])
    h = Harness(quiet(carrier=StaticCarrier((2.0, 1.0, 4.0)), carrier_origin_offset_enu_m=off))
    h.run(0.1)
    for sysid, local_origin_enu in ((1, np.zeros(3)), (2, off)):
        org = h.of_type("GPS_GLOBAL_ORIGIN", sysid)[0]
        lpn = h.of_type("LOCAL_POSITION_NED", sysid)[-1]
        gpi = h.of_type("GLOBAL_POSITION_INT", sysid)[-1]
        e, n, u = pymap3d.geodetic2enu(
            gpi.lat * 1e-7,
            gpi.lon * 1e-7,
            gpi.alt * 1e-3,
            org.latitude * 1e-7,
            org.longitude * 1e-7,
            org.altitude * 1e-3,
        )
        assert [n, e, -u] == pytest.approx([lpn.x, lpn.y, lpn.z], abs=0.02)
        # and the origin itself sits where the config says, seen from the lander's origin
        o1 = h.of_type("GPS_GLOBAL_ORIGIN", 1)[0]
        oe = pymap3d.geodetic2enu(
            org.latitude * 1e-7,
            org.longitude * 1e-7,
            org.altitude * 1e-3,
            o1.latitude * 1e-7,
            o1.longitude * 1e-7,
            o1.altitude * 1e-3,
        )
        assert list(oe) == pytest.approx(list(local_origin_enu), abs=0.02)
    carrier_lpn = h.of_type("LOCAL_POSITION_NED", 2)[-1]
    assert [carrier_lpn.x, carrier_lpn.y, carrier_lpn.z] == pytest.approx([1 + 3, 2 - 5, -(4 - 0.5)])


def test_request_message_autopilot_version_and_unknown() -> None:
    h = Harness(quiet())
    o = h.send(cmd(512, 148))
    assert [x.msg.get_type() for x in o] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    caps = o[0].msg.capabilities
    assert caps & m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert caps & m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    assert caps & m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert o[1].msg.result == m.MAV_RESULT_ACCEPTED
    assert (o[1].msg.target_system, o[1].msg.target_component) == (1, 191)
    o = h.send(cmd(520, 1))
    assert [x.msg.get_type() for x in o] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    o = h.send(cmd(512, 49))
    assert o[0].msg.get_type() == "GPS_GLOBAL_ORIGIN"
    o = h.send(cmd(512, 12345))
    assert [x.msg.get_type() for x in o] == ["COMMAND_ACK"] and o[0].msg.result == m.MAV_RESULT_DENIED
    o = h.send(cmd(31337))
    assert o[0].msg.result == m.MAV_RESULT_UNSUPPORTED
    # the carrier answers for itself, from system 2
    o = h.send(cmd(512, 148, target=2))
    assert [(x.src_system, x.msg.get_type()) for x in o] == [(2, "AUTOPILOT_VERSION"), (2, "COMMAND_ACK")]


def test_offboard_needs_a_stream_above_2hz_and_acks_twice() -> None:
    h = Harness(quiet())
    h.send(cmd(400, 1))
    o = h.send(cmd(176, 1, 6))
    acks = [x.msg for x in o if x.msg.get_type() == "COMMAND_ACK"]
    assert len(acks) == 2 and acks[0].to_dict() == acks[1].to_dict()
    assert acks[0].result == m.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("Offboard" in t for t in h.texts())
    h.stream, h.rate_hz = sat(0.0), 1.5  # too slow
    h.run(3.0)
    assert h.send(cmd(176, 1, 6))[-1].msg.result == m.MAV_RESULT_TEMPORARILY_REJECTED
    h.rate_hz = 10.0
    h.run(4.0)
    o = h.send(cmd(176, 1, 6))
    acks = [x.msg for x in o if x.msg.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [m.MAV_RESULT_ACCEPTED] * 2
    assert h.w.mode == (6, 0)


def test_setpoints_apply_only_in_offboard() -> None:
    x0 = P.hover_state([0.0, 0.0, 5.0])
    h = Harness(quiet(start_state=x0, start_on_ground=False))  # armed, AUTO.LOITER holding
    h.stream = sat(0.9)
    h.run(2.0)
    assert h.w.vehicle.true_state[2] == pytest.approx(5.0, abs=0.05)  # ignored in LOITER
    h.send(cmd(176, 1, 6))
    h.run(3.0)
    assert h.w.vehicle.true_state[2] > 5.5  # 0.9 thrust applied in OFFBOARD: climbs


def test_body_rate_setpoint_variant_turns_the_vehicle() -> None:
    x0 = P.hover_state([0.0, 0.0, 5.0])
    h = Harness(quiet(start_state=x0, start_on_ground=False))
    rate_sp = m.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.5, 0.5)
    h.stream = rate_sp
    h.run(1.5)
    h.send(cmd(176, 1, 6))
    h.run(3.0)
    # FRD yaw rate +0.5 (clockwise seen from above) is FLU -0.5
    assert h.w.vehicle.true_state[12] == pytest.approx(-0.5, abs=0.05)


def test_offboard_loss_goes_to_rtl_after_com_of_loss_t_and_comes_back() -> None:
    x0 = P.hover_state([0.0, 0.0, 3.0])
    h = Harness(quiet(start_state=x0, start_on_ground=False))
    h.stream = sat(0.5)
    h.run(1.5)
    h.send(cmd(176, 1, 6))
    h.run(3.0)
    h.stream = None  # last setpoint went out just before 3.0
    t_last = h.w._stream.last()
    h.run(t_last + 0.95)
    assert h.w.mode == (6, 0)
    h.run(t_last + 1.1)
    assert h.w.mode == (4, 5)  # AUTO.RTL (no RC), as recorded
    assert "No offboard signal" in h.texts()
    h.run(t_last + 3.0)
    assert h.last_hb().system_status == m.MAV_STATE_CRITICAL
    z = h.w.vehicle.true_state[2]
    assert z < 3.0 - 0.7  # RTL descends (~0.7 m/s)
    ess = h.of_type("EXTENDED_SYS_STATE")[-1]
    assert ess.landed_state == m.MAV_LANDED_STATE_LANDING
    h.stream = sat(0.5)
    t_resume = h.w.t_s
    h.run(t_resume + 0.8)
    assert h.w.mode == (4, 5)  # not yet: the stream must flow ~1 s
    h.run(t_resume + 1.3)
    assert h.w.mode == (6, 0)  # back to OFFBOARD by itself


def test_param_com_of_loss_t_changes_the_timeout() -> None:
    x0 = P.hover_state([0.0, 0.0, 3.0])
    h = Harness(quiet(start_state=x0, start_on_ground=False))
    o = h.send(m.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.5, m.MAV_PARAM_TYPE_REAL32))
    assert _s(o[0].msg.param_id) == "COM_OF_LOSS_T" and o[0].msg.param_value == 2.5
    h.stream = sat(0.5)
    h.run(1.5)
    h.send(cmd(176, 1, 6))
    h.run(2.0)
    h.stream = None
    t_last = h.w._stream.last()
    h.run(t_last + 2.4)
    assert h.w.mode == (6, 0)
    h.run(t_last + 2.6)
    assert h.w.mode == (4, 5)


def test_params_read_list_and_bytewise_int_encoding() -> None:
    h = Harness(quiet())
    o = h.send(m.MAVLink_param_request_read_message(1, 1, b"COM_RCL_EXCEPT", -1))
    pv = o[0].msg
    assert pv.param_type == m.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 4
    o2 = h.send(m.MAVLink_param_request_read_message(1, 1, b"", pv.param_index))
    assert _s(o2[0].msg.param_id) == "COM_RCL_EXCEPT"
    o = h.send(m.MAVLink_param_request_list_message(1, 1))
    names = [_s(x.msg.param_id) for x in o]
    assert {
        "COM_OF_LOSS_T",
        "COM_OBL_RC_ACT",
        "MPC_THR_HOVER",
        "MAV_1_MODE",
        "MAV_1_CONFIG",
        "NAV_RCL_ACT",
        "MPC_XY_VEL_MAX",
        "MC_ROLLRATE_MAX",
    } <= set(names)
    assert {x.msg.param_count for x in o} == {len(o)}
    assert sorted(x.msg.param_index for x in o) == list(range(len(o)))
    values = {_s(x.msg.param_id): x.msg for x in o}
    assert values["MPC_THR_HOVER"].param_value == pytest.approx(0.5)
    mav1 = values["MAV_1_CONFIG"]
    assert struct.unpack("<i", struct.pack("<f", mav1.param_value))[0] == 102
    assert h.send(m.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1)) == []
    # out of range: refused, the answer carries the unchanged value
    o = h.send(m.MAVLink_param_set_message(1, 1, b"MPC_THR_HOVER", 5.0, m.MAV_PARAM_TYPE_REAL32))
    assert o[0].msg.param_value == pytest.approx(0.5)


def test_ping_and_timesync_answered() -> None:
    h = Harness(quiet())
    o = h.send(m.MAVLink_ping_message(123456, 7, 0, 0))
    pings = [x.msg for x in o if x.src_system == 1]
    assert pings[0].seq == 7 and pings[0].time_usec == 123456
    assert (pings[0].target_system, pings[0].target_component) == (1, 191)
    o = h.send(m.MAVLink_timesync_message(0, 987654321))
    assert o[0].msg.ts1 == 987654321 and o[0].msg.tc1 >= 0


def test_message_interval_of_a_non_message_id_or_a_huge_interval_still_packs() -> None:
    h = Harness(quiet())
    out = h.send(cmd(510, -1.0))  # GET for id -1: not a message id
    assert [o.msg.get_type() for o in out] == ["COMMAND_ACK"] and out[0].msg.result == m.MAV_RESULT_DENIED
    assert h.send(cmd(511, 30.0, 1e30))[0].msg.result == m.MAV_RESULT_ACCEPTED  # ATTITUDE every 1e24 s
    out = h.send(cmd(510, 30.0))
    iv = [o.msg for o in out if o.msg.get_type() == "MESSAGE_INTERVAL"]
    assert len(iv) == 1 and iv[0].interval_us == 2**31 - 1
    enc = Encoder(1, 1)
    for o in out:
        enc.pack(o.msg)


def test_set_message_interval_changes_and_disables_a_stream() -> None:
    h = Harness(quiet())
    assert h.send(cmd(511, 30, 100000))[-1].msg.result == m.MAV_RESULT_ACCEPTED  # ATTITUDE 10 Hz
    assert h.send(cmd(511, 32, -1))[-1].msg.result == m.MAV_RESULT_ACCEPTED  # LPN off
    h.run(5.0)
    c = Counter(o.msg.get_type() for _, o in h.out if o.src_system == 1)
    assert c["ATTITUDE"] == pytest.approx(50, abs=2)
    assert c["LOCAL_POSITION_NED"] == 0
    o = h.send(cmd(510, 30))
    assert o[0].msg.get_type() == "MESSAGE_INTERVAL" and o[0].msg.interval_us == 100000


def test_arm_refused_in_offboard_without_stream_after_disarm() -> None:
    h = Harness(quiet())
    h.send(cmd(400, 1))
    h.stream = sat(0.0)
    h.run(1.5)
    h.send(cmd(176, 1, 6))
    h.send(cmd(400, 0))
    h.stream = None
    h.run(4.0)
    assert h.w.mode == (6, 0) and not h.w.armed  # stays in its mode after disarm
    o = h.send(cmd(400, 1))
    assert o[-1].msg.result in (m.MAV_RESULT_TEMPORARILY_REJECTED, m.MAV_RESULT_DENIED)
    assert not h.w.armed
    h.stream = sat(0.0)
    h.run(5.5)
    assert h.send(cmd(400, 1))[-1].msg.result == m.MAV_RESULT_ACCEPTED


def test_auto_land_descends_and_disarms_by_landing() -> None:
    x0 = P.hover_state([1.0, 1.0, 2.0])
    h = Harness(quiet(start_state=x0, start_on_ground=False))
    h.stream = sat(0.5)
    h.run(1.5)
    h.send(cmd(176, 1, 6))
    h.run(2.0)
    h.send(cmd(176, 1, 4, 6))  # AUTO.LAND
    h.run(3.0)
    vz = h.w.vehicle.true_state[5]
    assert vz == pytest.approx(-0.7, abs=0.1)  # MPC_LAND_SPEED
    h.run(10.0)
    assert not h.w.armed
    assert "Disarmed by landing" in h.texts()
    assert h.w.vehicle.on_ground and h.w.vehicle.true_state[2] == 0.0
    assert h.of_type("EXTENDED_SYS_STATE")[-1].landed_state == m.MAV_LANDED_STATE_ON_GROUND
    assert h.last_hb().custom_mode == 393216  # back to OFFBOARD, as the recorded logs show


@dataclass(frozen=True)
class StillThenMoving:
    """Carrier static until t_go, then 1 m/s east (a CarrierMotion for the tests)."""

    p0: tuple[float, float, float]
    t_go: float

    def position_m(self, t: float) -> FloatArray:
        return np.array(self.p0) + np.array([max(0.0, t - self.t_go), 0.0, 0.0])

    def velocity_mps(self, t: float) -> FloatArray:
        return np.array([1.0 if t > self.t_go else 0.0, 0.0, 0.0])

    def acceleration_mps2(self, t: float) -> FloatArray:
        return np.zeros(3)


def _land_on_pad(max_speed: float) -> Harness:
    x0 = P.hover_state([0.0, 0.0, 2.4])
    h = Harness(
        quiet(
            start_state=x0,
            start_on_ground=False,
            carrier=StillThenMoving((0, 0, 2.0), 3.0),
            max_touchdown_speed_mps=max_speed,
        )
    )
    h.send(cmd(176, 1, 4, 6))  # AUTO.LAND straight down onto the pad at 0.7 m/s
    return h


def test_touchdown_on_pad_then_rides_with_the_carrier() -> None:
    h = _land_on_pad(max_speed=1.0)
    h.run(2.0)
    assert h.w.touchdown and h.w.vehicle.locked
    assert any(t.startswith("touchdown") for t in h.texts())
    h.run(6.0)
    assert h.of_type("EXTENDED_SYS_STATE")[-1].landed_state == m.MAV_LANDED_STATE_ON_GROUND
    x = h.w.vehicle.true_state
    pad = h.w.carrier.pad_position_m(h.w.t_s)
    assert np.allclose(x[0:3], pad, atol=1e-9) and x[3] == pytest.approx(1.0)
    assert pad[0] == pytest.approx(3.0, abs=0.01)  # the carrier moved 3 m and took the lander along
    assert not h.w.crashed


def test_too_fast_touchdown_is_a_crash_and_the_vehicle_stops() -> None:
    h = _land_on_pad(max_speed=0.5)  # PX4's 0.7 m/s land speed is too fast for this pad
    h.run(2.0)
    assert h.w.crashed and "fast" in h.w.crash_reason
    crit = [x for x in h.of_type("STATUSTEXT") if x.severity == m.MAV_SEVERITY_CRITICAL]
    assert any(_s(x.text).startswith("crash: touchdown too fast") for x in crit)
    frozen = h.w.vehicle.true_state
    h.run(4.0)
    assert np.array_equal(h.w.vehicle.true_state, frozen)
    assert h.last_hb().system_status == m.MAV_STATE_EMERGENCY
    assert h.send(cmd(400, 1))[-1].msg.result == m.MAV_RESULT_DENIED


def test_climbing_into_the_carrier_from_below_is_a_crash() -> None:
    x0 = P.hover_state([0.0, 0.0, 1.6])
    h = Harness(quiet(start_state=x0, start_on_ground=False, carrier=StaticCarrier((0, 0, 2.0))))
    h.send(cmd(22))  # NAV_TAKEOFF: climbs toward 2.5 m, straight into the carrier's underside
    h.run(4.0)
    assert h.w.crashed and "below" in h.w.crash_reason


def test_carrier_driving_into_the_hovering_lander_from_the_side_is_a_crash() -> None:
    from planning.carrier import ConstantVelocityCarrier

    x0 = P.hover_state([0.0, 0.0, 2.0])  # holding position level with the pad plane
    h = Harness(
        quiet(
            start_state=x0,
            start_on_ground=False,
            carrier=ConstantVelocityCarrier((-2.0, 0.0, 2.0), (1.0, 0.0, 0.0)),
        )
    )
    h.run(3.0)
    assert h.w.crashed and "off the pad" in h.w.crash_reason  # its edge hit the lander
    crit = [_s(x.text) for x in h.of_type("STATUSTEXT") if x.severity == m.MAV_SEVERITY_CRITICAL]
    assert any(t.startswith("crash: hit the carrier") for t in crit)
    assert not h.w.touchdown


def test_garbage_in_never_raises() -> None:
    h = Harness(quiet())
    assert h.w.handle(object(), 0.0) == []
    bad = m.MAVLink_set_attitude_target_message(0, 1, 1, 7, [math.nan, 0, 0, 0], 0, 0, 0, 0.5)
    h.w.handle(rx(bad), 0.0)
    nan_thrust = m.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, math.nan)
    h.w.handle(rx(nan_thrust), 0.0)
    assert h.w.counters.rejected_setpoints == 2 and h.w.counters.setpoints == 0
    h.send(cmd(400, math.nan, math.nan))  # NaN params: answered, not raised
    h.send(cmd(176, math.nan, math.inf))
    assert h.w.counters.ignored >= 1


def test_position_target_local_ned_is_flown_in_offboard() -> None:
    x0 = P.hover_state([0.0, 0.0, 3.0])
    h = Harness(quiet(start_state=x0, start_on_ground=False))
    # NED position north 1, east 2, 4 m up, yaw 0 (north): type_mask ignores vel/acc/yaw rate
    mask = 8 | 16 | 32 | 64 | 128 | 256 | 2048
    h.stream = m.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, m.MAV_FRAME_LOCAL_NED, mask, 1.0, 2.0, -4.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0
    )
    h.run(1.5)
    h.send(cmd(176, 1, 6))
    h.run(12.0)
    x = h.w.vehicle.true_state
    assert x[0:3] == pytest.approx([2.0, 1.0, 4.0], abs=0.1)  # ENU
    assert np.linalg.norm(x[3:6]) < 0.1
    yaw_enu = math.atan2(2 * (x[6] * x[9] + x[7] * x[8]), 1 - 2 * (x[8] ** 2 + x[9] ** 2))
    assert yaw_enu == pytest.approx(math.pi / 2, abs=0.05)  # heading north
    # velocity only: 1 m/s north
    h.stream = m.MAVLink_set_position_target_local_ned_message(
        0,
        1,
        1,
        m.MAV_FRAME_LOCAL_NED,
        1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048,
        0,
        0,
        0,
        1.0,
        0.0,
        0.0,
        0,
        0,
        0,
        0.0,
        0.0,
    )
    h.run(16.0)
    assert h.w.vehicle.true_state[4] == pytest.approx(1.0, abs=0.1)
    # other frames are not modelled: rejected and counted
    before = h.w.counters.rejected_setpoints
    h.send(
        m.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, m.MAV_FRAME_BODY_NED, mask, 1.0, 2.0, -4.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0
        )
    )
    assert h.w.counters.rejected_setpoints == before + 1


def test_carrier_telemetry_flies_the_paper4_circle() -> None:
    from planning.scenario import load_scenario

    sc = load_scenario("paper-4")
    h = Harness(
        quiet(
            params=sc.params,
            start_state=sc.start_state,
            carrier=sc.carrier,
            pad_offset_enu_m=sc.pad_offset_m,
            start_on_ground=False,
        )
    )
    h.run(6.0)
    lpn = h.of_type("LOCAL_POSITION_NED", 2)
    assert len(lpn) > 150
    for x in lpn:
        # ENU centre (1, 0, 0.5) is NED (0, 1, -0.5); radius 1 m; speed 1 m/s
        assert math.hypot(x.x - 0.0, x.y - 1.0) == pytest.approx(1.0, abs=1e-4)
        assert x.z == pytest.approx(-0.5, abs=1e-6)
        assert math.hypot(x.vx, x.vy) == pytest.approx(1.0, abs=1e-4)
    hb = h.of_type("HEARTBEAT", 2)[-1]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (2, 12, 393216)
    assert h.of_type("EXTENDED_SYS_STATE", 2)[-1].landed_state == m.MAV_LANDED_STATE_IN_AIR
    # the lander was not disturbed by the carrier passing by and still holds its start
    assert h.w.vehicle.true_state[0:3] == pytest.approx(list(sc.start_state[0:3]), abs=0.02)


def test_fuzzed_messages_never_raise_and_never_make_nan() -> None:
    """Seeded fuzz: every handled message type with random, huge, NaN and inf fields."""
    rng = np.random.default_rng(11)
    x0 = P.hover_state([0.0, 0.0, 20.0])
    h = Harness(quiet(start_state=x0, start_on_ground=False))
    specials = [math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0, 1.0, -1.0]

    def f() -> float:
        return float(rng.choice(specials)) if rng.uniform() < 0.5 else float(rng.normal(0, 100))

    def i(lo: int, hi: int) -> int:
        return int(rng.integers(lo, hi))

    makers = [
        lambda: m.MAVLink_command_long_message(
            i(0, 4),
            i(0, 3),
            int(rng.choice([400, 176, 512, 511, 510, 520, 21, 20, 22, i(0, 65535)])),
            0,
            f(),
            f(),
            f(),
            f(),
            f(),
            f(),
            f(),
        ),
        lambda: m.MAVLink_command_int_message(
            i(0, 3), i(0, 3), 0, int(rng.choice([400, 176, 512])), 0, 0, f(), f(), f(), f(), 0, 0, f()
        ),
        lambda: m.MAVLink_set_attitude_target_message(
            0, 1, 1, i(0, 256), [f(), f(), f(), f()], f(), f(), f(), f()
        ),
        lambda: m.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, i(0, 20), i(0, 4096), f(), f(), f(), f(), f(), f(), f(), f(), f(), f(), f()
        ),
        lambda: m.MAVLink_param_set_message(
            1, 1, bytes(rng.choice([b"COM_OF_LOSS_T", b"NAV_RCL_ACT", b"X" * 16])), f(), i(0, 12)
        ),
        lambda: m.MAVLink_param_request_read_message(1, 1, b"MPC_THR_HOVER", i(-5, 50)),
        lambda: m.MAVLink_ping_message(i(0, 2**31), i(0, 2**31), i(0, 3), 0),
        lambda: m.MAVLink_timesync_message(i(0, 3), i(-(2**40), 2**40)),
    ]
    for k in range(1500):
        h.send(makers[k % len(makers)]())
        if k % 10 == 0:
            h.run(h.w.t_s + 0.02)
    assert np.all(np.isfinite(h.w.vehicle.true_state))
    assert 0.0 <= h.params_value("COM_OF_LOSS_T") <= 60.0
    assert h.params_value("NAV_RCL_ACT") in (0, 1, 2, 3, 4, 5, 6)
    encoders: dict[tuple[int, int], Encoder] = {}
    for _, o in h.out:
        key = (o.src_system, o.src_component)
        encoders.setdefault(key, Encoder(*key)).pack(o.msg)  # every answer fits its wire format
        for name in o.msg.get_fieldnames():
            v = getattr(o.msg, name)
            vals = v if isinstance(v, list) else [v]
            for x in vals:
                if isinstance(x, float) and o.msg.get_type() != "ODOMETRY":
                    assert math.isfinite(x), (o.msg.get_type(), name)


def test_armed_on_the_ground_without_takeoff_disarms_after_com_disarm_prflt() -> None:
    h = Harness(quiet())
    assert "Armed by external command" in [
        _s(x.msg.text) for x in h.send(cmd(400, 1)) if x.msg.get_type() == "STATUSTEXT"
    ]
    h.run(9.9)
    assert h.w.armed
    h.run(10.1)
    assert not h.w.armed and "Disarmed by auto preflight disarming" in h.texts()


def test_attitude_target_reports_the_tracked_setpoint() -> None:
    x0 = P.hover_state([0.0, 0.0, 5.0])
    h = Harness(quiet(start_state=x0, start_on_ground=False))
    q_frd_ned = frames.quat_enu_flu_to_ned_frd(np.array([math.cos(0.1), math.sin(0.1), 0.0, 0.0]))
    h.stream = sat(0.55, tuple(float(v) for v in q_frd_ned))  # type: ignore[arg-type]
    h.run(1.5)
    h.send(cmd(176, 1, 6))
    h.run(2.0)
    at = h.of_type("ATTITUDE_TARGET")[-1]
    assert at.thrust == pytest.approx(0.55)
    assert list(at.q) == pytest.approx(list(q_frd_ned), abs=1e-6)


def test_a_heartbeat_right_after_a_mode_change_still_says_the_old_mode_as_px4s() -> None:
    """PX4 acknowledges DO_SET_MODE before its status (so its HEARTBEAT) shows the new mode: genuine
    PX4 SITL sent a heartbeat in HOLD 17 ms after the ACK of OFFBOARD. The px4-sih profiles model it
    (``mode_report_lag_s``); the ideal one reports the new mode at once."""
    from mav_link.mock.profile import load_profile

    hold, offboard = 50593792, 393216
    for name, lag in (("px4-sih", 0.017), ("px4-sih-ekf", 0.017), ("ideal", 0.0)):
        prof = load_profile(name)
        assert prof.mode_report_lag_s == lag
        h = Harness(quiet(profile=prof))
        h.send(cmd(400, 1))
        h.stream = sat(0.0)
        h.run(1.0)
        o = h.send(cmd(176, 1, 6))
        assert [x.msg.result for x in o if x.msg.get_type() == "COMMAND_ACK"] == [m.MAV_RESULT_ACCEPTED] * 2
        t = h.w.t_s
        assert h.w.mode == (6, 0)  # it flies OFFBOARD at once ...
        soon = h.w._stream_msg(1, 0, t + 0.01)  # ... and a heartbeat 10 ms on says
        later = h.w._stream_msg(1, 0, t + 0.02)
        assert soon is not None and later is not None
        assert soon.custom_mode == (hold if lag > 0.01 else offboard), name
        assert later.custom_mode == offboard, name
