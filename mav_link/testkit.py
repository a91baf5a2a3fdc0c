"""Helpers for tests and benchmarks: genuine PX4-like MAVLink 2 packets built with pymavlink as PX4's
system/component, raw frames with arbitrary ids, and state/counter invariants."""

from __future__ import annotations

import math
import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from mav_link.codec import Decoder
from mav_link.px4_modes import encode_custom_mode

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12


class Px4Packer:
    """Packs messages as system ``sysid``, component ``compid`` (PX4's autopilot is 1/1)."""

    def __init__(self, sysid: int = 1, compid: int = 1, signing_key: bytes | None = None):
        self.mav = mavlink2.MAVLink(None, sysid, compid)
        if signing_key is not None:
            from mav_link.signing import setup_signing

            setup_signing(self.mav, signing_key)

    def pack(self, msg: Any) -> bytes:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def heartbeat(self, main: int = 6, sub: int = 0, armed: bool = True) -> bytes:
        base = 1 | (128 if armed else 0)  # CUSTOM_MODE_ENABLED | SAFETY_ARMED
        return self.pack(
            self.mav.heartbeat_encode(
                MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base, encode_custom_mode(main, sub), 4
            )
        )

    def local_position_ned(self, x: float, y: float, z: float, vx=0.0, vy=0.0, vz=0.0, t_ms=1000) -> bytes:
        return self.pack(self.mav.local_position_ned_encode(t_ms, x, y, z, vx, vy, vz))

    def attitude_quaternion(self, q_wxyz, rates=(0.0, 0.0, 0.0), t_ms: int = 1000) -> bytes:
        return self.pack(self.mav.attitude_quaternion_encode(t_ms, *q_wxyz, *rates))

    def attitude(self, roll: float, pitch: float, yaw: float, rates=(0.0, 0.0, 0.0), t_ms=1000) -> bytes:
        return self.pack(self.mav.attitude_encode(t_ms, roll, pitch, yaw, *rates))

    def odometry(
        self,
        pos=(0.0, 0.0, 0.0),
        q=(1.0, 0.0, 0.0, 0.0),
        vel=(0.0, 0.0, 0.0),
        rates=(0.0, 0.0, 0.0),
        frame_id: int = 1,
        child_frame_id: int = 1,
        t_us: int = 1_000_000,
        pose_covariance: list[float] | None = None,
    ) -> bytes:
        nan21 = [math.nan] * 21
        pose = nan21 if pose_covariance is None else pose_covariance
        return self.pack(
            self.mav.odometry_encode(
                t_us, frame_id, child_frame_id, *pos, list(q), *vel, *rates, pose, nan21, 0, 0, 0
            )
        )

    def global_position_int(
        self, lat_deg: float, lon_deg: float, alt_m: float, vel_ned=(0.0, 0.0, 0.0), t_ms=1000
    ) -> bytes:
        return self.pack(
            self.mav.global_position_int_encode(
                t_ms,
                round(lat_deg * 1e7),
                round(lon_deg * 1e7),
                round(alt_m * 1000),
                0,
                round(vel_ned[0] * 100),
                round(vel_ned[1] * 100),
                round(vel_ned[2] * 100),
                0,
            )
        )

    def gps_global_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> bytes:
        return self.pack(
            self.mav.gps_global_origin_encode(round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000))
        )

    def home_position(self, lat_deg: float, lon_deg: float, alt_m: float, local_ned=(0.0, 0.0, 0.0)) -> bytes:
        return self.pack(
            self.mav.home_position_encode(
                round(lat_deg * 1e7),
                round(lon_deg * 1e7),
                round(alt_m * 1000),
                *local_ned,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
            )
        )

    def extended_sys_state(self, landed_state: int) -> bytes:
        return self.pack(self.mav.extended_sys_state_encode(0, landed_state))

    def command_ack(
        self, command: int, result: int, target_system: int = 1, target_component: int = 191
    ) -> bytes:
        return self.pack(self.mav.command_ack_encode(command, result, 0, 0, target_system, target_component))

    def statustext(self, severity: int, text: str) -> bytes:
        return self.pack(self.mav.statustext_encode(severity, text.encode()))


def raw_v2_frame(
    msgid: int, payload: bytes, sysid: int = 1, compid: int = 1, crc: int = 0, seq: int = 0
) -> bytes:
    """A MAVLink 2 frame with an arbitrary message id and CRC (for ids pymavlink does not know)."""
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, sysid, compid, msgid & 0xFFFF, msgid >> 16
    )
    return header + payload + struct.pack("<H", crc)


def assert_valid_states(dec: Decoder) -> None:
    """No state the decoder holds may be non-finite or absurd."""
    import numpy as np

    for st in (dec.vehicle, dec.carrier):
        if st is None:
            continue
        for name in ("pos_enu_m", "vel_enu_mps", "q_enu_flu_wxyz", "rates_flu_radps"):
            a = getattr(st, name)
            if a is None:
                continue
            assert np.all(np.isfinite(a)), (name, a)
        if st.pos_enu_m is not None:
            assert np.max(np.abs(st.pos_enu_m)) <= dec.config.max_abs_pos_m
        if st.vel_enu_mps is not None:
            assert np.linalg.norm(st.vel_enu_mps) <= dec.config.max_abs_vel_mps
        if st.q_enu_flu_wxyz is not None:
            assert abs(np.linalg.norm(st.q_enu_flu_wxyz) - 1.0) < 1e-6


def assert_counters_consistent(dec: Decoder) -> None:
    c = dec.counters
    assert c.decoded == (
        c.applied + c.ignored + c.foreign_system + c.other_component + c.rejected_values + c.unsupported_frame
    )
    for v in (c.decoded, c.unknown_msgid, c.bad_crc, c.bad_signature, c.bad_data, c.truncated):
        assert v >= 0
