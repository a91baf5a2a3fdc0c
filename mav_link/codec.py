"""Sans-I/O MAVLink 2 codec: bytes in -> typed, frame-converted states and events; setpoints out.

No sockets, no asyncio, no clocks: the caller passes the receive time. Underneath is pymavlink's
generated ``common`` dialect (MAVLink 2 module, ``robust_parsing=True``) with explicit source ids.

Robustness contract of :class:`Decoder`: nothing raises out of ``feed_*``; every delimited frame is
counted exactly once (decoded / unknown_msgid / bad_crc / bad_signature / bad_data), partial frames
left at the end of a datagram count as ``truncated``; decoded messages from other systems count as
``foreign_system``; non-finite or absurd values (|pos| > 1e5 m, |vel| > 100 m/s, non-unit
quaternion, ...) count as ``rejected_values`` and never reach a state.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import pymap3d
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.dialects.v20.common import MAVLink_message as MAVLinkMessage

from mav_link import frames
from mav_link.px4_modes import decode_custom_mode, mode_name
from mav_link.signing import refresh_timestamp, setup_signing
from mav_link.states import (
    CarrierState,
    CommandAck,
    Event,
    FlightMode,
    FrameSource,
    GeoPoint,
    LandedState,
    SetpointEcho,
    StatusText,
    VehicleState,
    frozen_array,
)
from planning.errors import InputError
from planning.geometry import quat_to_rotmat

FloatArray = npt.NDArray[np.float64]


MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_TYPE_GCS = 6
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ONBOARD_COMPUTER = 191

# ODOMETRY frame ids (MAV_FRAME). NED-family pose frames share PX4's local NED axes.
_NED_POSE_FRAMES = frozenset({1, 14, 16, 18})  # LOCAL_NED, MOCAP_NED, VISION_NED, ESTIM_NED
_NED_VEL_FRAMES = frozenset({1, 14, 16, 18})
_BODY_FRD_VEL_FRAMES = frozenset({12, 8})  # BODY_FRD, BODY_NED (deprecated alias: body-fixed)

# SET_ATTITUDE_TARGET type_mask bits (ATTITUDE_TARGET_TYPEMASK).
TYPEMASK_IGNORE_BODY_RATES = 1 | 2 | 4  # = 7: attitude + thrust
TYPEMASK_IGNORE_ATTITUDE = 128  # body rates + thrust

MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
}

_HEADER_LEN_V1 = 6


@dataclass(slots=True)
class DecoderCounters:
    """What the decoder saw. Every delimited frame lands in exactly one of decoded, unknown_msgid,
    bad_crc, bad_signature, bad_data; every decoded message in exactly one of applied, ignored,
    foreign_system, other_component, rejected_values, unsupported_frame."""

    bytes_in: int = 0
    decoded: int = 0
    unknown_msgid: int = 0
    bad_crc: int = 0
    bad_signature: int = 0
    bad_data: int = 0  # junk bytes between frames (one per run), bad length/flags, internal errors
    truncated: int = 0  # partial frame at the end of a datagram
    applied: int = 0  # updated a state or produced an event
    ignored: int = 0  # valid message of a type this codec does not use (HIGHRES_IMU, ...)
    foreign_system: int = 0
    other_component: int = 0  # right system, not its autopilot (e.g. our own companion packets)
    rejected_values: int = 0
    unsupported_frame: int = 0
    internal_errors: int = 0  # exceptions caught inside the parser (also counted in bad_data)
    last_reject_reason: str = ""

    def malformed(self) -> int:
        """Malformed input: bad checksums, signatures, bytes, truncated frames, rejected values.
        Valid messages of ids this dialect does not define (``unknown_msgid``: PX4's EVENT 410,
        CURRENT_MODE 436, ...) are valid traffic, counted apart."""
        return self.bad_crc + self.bad_signature + self.bad_data + self.truncated + self.rejected_values

    def frames(self) -> int:
        """Frames delimited by the parser (good or bad)."""
        return self.decoded + self.unknown_msgid + self.bad_crc + self.bad_signature + self.bad_data

    def as_dict(self) -> dict[str, int | str]:
        return asdict(self)

    def copy(self) -> DecoderCounters:
        return DecoderCounters(**asdict(self))


@dataclass(frozen=True, slots=True)
class DecoderConfig:
    """Which systems to listen to and what counts as absurd.

    vehicle_system_id: PX4's system id; None = learn it from the first autopilot HEARTBEAT.
    carrier_system_id: the carrier's system id, or None for no carrier.
    carrier_frame: "auto" (local NED if both GPS_GLOBAL_ORIGINs match within 5 cm, else global),
    "local" (assume shared origin), "global" (always via GLOBAL_POSITION_INT).
    """

    vehicle_system_id: int | None = 1
    autopilot_component_id: int = MAV_COMP_ID_AUTOPILOT1
    carrier_system_id: int | None = None
    carrier_frame: Literal["auto", "local", "global"] = "auto"
    max_abs_pos_m: float = 1.0e5
    max_abs_vel_mps: float = 100.0
    max_abs_rate_radps: float = 100.0
    quat_norm_tol: float = 0.01
    shared_origin_tol_m: float = 0.05

    def __post_init__(self) -> None:
        """Bad configuration is an InputError naming the field (not a silent fallback)."""
        for name in ("vehicle_system_id", "carrier_system_id"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int) and 1 <= v <= 255):
                raise InputError(f"{name} = {v!r}: must be a MAVLink system id 1..255")
        if self.carrier_system_id is not None and self.carrier_system_id == self.vehicle_system_id:
            raise InputError(f"vehicle and carrier system ids must differ (both {self.carrier_system_id})")
        if not (isinstance(self.autopilot_component_id, int) and 0 <= self.autopilot_component_id <= 255):
            raise InputError(f"autopilot_component_id = {self.autopilot_component_id!r}: must be 0..255")
        if self.carrier_frame not in ("auto", "local", "global"):
            raise InputError(f"carrier_frame = {self.carrier_frame!r}: must be auto, local or global")
        for name in (
            "max_abs_pos_m",
            "max_abs_vel_mps",
            "max_abs_rate_radps",
            "quat_norm_tol",
            "shared_origin_tol_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name} = {v!r}: must be finite and > 0")


class _Reject(Exception):
    """Internal: a message failed a value check."""


class _Unsupported(Exception):
    """Internal: a message in a frame this codec cannot map to NED (e.g. ODOMETRY LOCAL_FRD)."""


def _finite(*vals: float) -> bool:
    return all(map(math.isfinite, vals))


def _pose_std_enu(cov: Any) -> FloatArray | None:
    """(3,) position 1-sigma (m) in ENU from ODOMETRY's pose_covariance (upper-triangular 6x6,
    row-major, NED: x, y, z at 0, 6, 11); None when unknown (NaN first element, by MAVLink) or not
    a valid variance."""
    try:
        var_ned = (float(cov[0]), float(cov[6]), float(cov[11]))
    except (TypeError, IndexError, ValueError):
        return None
    if not all(math.isfinite(v) and v >= 0.0 for v in var_ned):
        return None
    n, e, d = (math.sqrt(v) for v in var_ned)
    return frozen_array((e, n, d))  # ENU: x = east, y = north, z = up (a std has no sign)


@dataclass(slots=True)
class _Kin:
    """Mutable per-system kinematics (NED/FRD as received, converted on output)."""

    pos_enu_m: FloatArray | None = None
    vel_enu_mps: FloatArray | None = None
    q_enu_flu_wxyz: FloatArray | None = None
    rates_flu_radps: FloatArray | None = None
    position_time_s: float | None = None
    attitude_time_s: float | None = None
    time_boot_ms: int = 0
    position_time_boot_ms: int | None = None  # the vehicle's stamp of the latest position/velocity
    pos_std_enu_m: FloatArray | None = None  # (3,) the estimator's own 1-sigma, from ODOMETRY
    origin: GeoPoint | None = None
    home: GeoPoint | None = None
    home_local_enu_m: FloatArray | None = None
    global_position: GeoPoint | None = None
    global_vel_enu_mps: FloatArray | None = None
    armed: bool = False
    mode: FlightMode | None = None
    landed_state: LandedState = LandedState.UNDEFINED
    heartbeat_time_s: float | None = None


def frame_header(frame: bytes | bytearray) -> tuple[int, int, int] | None:
    """(system id, component id, sequence) from a raw MAVLink v1/v2 frame's header (pymavlink
    keeps no header for a message of an unknown id, only its bytes); None if it is no frame."""
    if len(frame) >= 7 and frame[0] == 0xFD:
        return frame[5], frame[6], frame[4]
    if len(frame) >= 5 and frame[0] == 0xFE:
        return frame[3], frame[4], frame[2]
    return None


class Decoder:
    """Feed raw bytes, get typed events; latest states kept in ``vehicle`` / ``carrier``.

    ``feed_datagram`` for UDP datagrams and .tlog records (leftover bytes = truncated);
    ``feed_stream`` for serial chunks (partial frames wait for more bytes).
    """

    def __init__(
        self,
        config: DecoderConfig | None = None,
        signing_key: bytes | None = None,
        on_message: Callable[[MAVLinkMessage, float], None] | None = None,
    ):
        """``on_message(msg, now_s)``: optional tap shown every CRC-valid, known message before it
        is interpreted (e.g. for PARAM_VALUE or TIMESYNC); its exceptions are swallowed."""
        self.config = config or DecoderConfig()
        self.counters = DecoderCounters()
        self.on_message = on_message
        # ``on_unknown(msg)``: optional tap shown every frame of an id this dialect does not define
        # (its header: system, component, sequence; PX4's EVENT, CURRENT_MODE, ...), not decoded
        self.on_unknown: Callable[[MAVLinkMessage], None] | None = None
        self._mav = mavlink2.MAVLink(None, 0, 0)
        self._mav.robust_parsing = True
        if signing_key is not None:
            setup_signing(self._mav, signing_key, sign_outgoing=False)
        self.vehicle_system_id = self.config.vehicle_system_id
        self.vehicle: VehicleState | None = None
        self.carrier: CarrierState | None = None
        self._veh = _Kin()
        self._car = _Kin()
        self._shared_cache: tuple[tuple[GeoPoint, GeoPoint], bool] | None = None
        self._text_chunks: dict[tuple[int, int, int], dict[int, str]] = {}
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat,
            "ODOMETRY": self._on_odometry,
            "LOCAL_POSITION_NED": self._on_local_position_ned,
            "ATTITUDE_QUATERNION": self._on_attitude_quaternion,
            "ATTITUDE": self._on_attitude,
            "GLOBAL_POSITION_INT": self._on_global_position_int,
            "HOME_POSITION": self._on_home_position,
            "GPS_GLOBAL_ORIGIN": self._on_gps_global_origin,
            "EXTENDED_SYS_STATE": self._on_extended_sys_state,
            "COMMAND_ACK": self._on_command_ack,
            "STATUSTEXT": self._on_statustext,
            "ATTITUDE_TARGET": self._on_attitude_target,
        }

    # ------------------------------------------------------------------ bytes in
    def feed_datagram(self, data: bytes, now_s: float) -> list[Event]:
        """Decode one datagram (or one .tlog record); a partial trailing frame counts truncated."""
        events = self._feed(data, now_s)
        if self._mav.buf_len() > 0:
            self.counters.truncated += 1
            self._reset_parser()
        return events

    def feed_stream(self, chunk: bytes, now_s: float) -> list[Event]:
        """Decode a chunk of a byte stream; a partial frame stays buffered for the next chunk."""
        return self._feed(chunk, now_s)

    def parse_frames(self, data: bytes) -> list[MAVLinkMessage]:
        """Split/validate a datagram into pymavlink messages without interpreting them (counted)."""
        out: list[MAVLinkMessage] = []
        self._parse(data, out)
        if self._mav.buf_len() > 0:
            self.counters.truncated += 1
            self._reset_parser()
        return out

    def _reset_parser(self) -> None:
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = _HEADER_LEN_V1 + 2

    def _parse(self, data: bytes, out: list[MAVLinkMessage], keep_unknown: bool = False) -> None:
        """Valid known messages of ``data`` into ``out`` in order (and those of unknown ids too,
        with ``keep_unknown``, for the ``on_unknown`` tap); everything else counted."""
        c = self.counters
        c.bytes_in += len(data)
        try:
            msgs = self._mav.parse_buffer(data)
        except Exception:  # pymavlink must not take the receive loop down
            c.internal_errors += 1
            c.bad_data += 1
            self._reset_parser()
            return
        if not msgs:
            return
        for m in msgs:
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                reason = str(getattr(m, "reason", ""))
                if "CRC" in reason:
                    c.bad_crc += 1
                elif "signature" in reason:
                    c.bad_signature += 1
                else:
                    c.bad_data += 1
                continue
            if isinstance(m, mavlink2.MAVLink_unknown):
                c.unknown_msgid += 1
                if keep_unknown:
                    out.append(m)
                continue
            c.decoded += 1
            out.append(m)

    def _feed(self, data: bytes, now_s: float) -> list[Event]:
        msgs: list[MAVLinkMessage] = []
        unknown_tap = self.on_unknown
        self._parse(data, msgs, keep_unknown=unknown_tap is not None)
        events: list[Event] = []
        tap = self.on_message
        for m in msgs:
            if unknown_tap is not None and isinstance(m, mavlink2.MAVLink_unknown):
                try:
                    unknown_tap(m)
                except Exception:  # a tap must never break the receive path
                    self.counters.internal_errors += 1
                continue
            if tap is not None:
                try:
                    tap(m, now_s)
                except Exception:  # a tap must never break the receive path
                    self.counters.internal_errors += 1
            ev = self._dispatch(m, now_s)
            if ev is not None:
                events.append(ev)
        return events

    # ------------------------------------------------------------------ dispatch
    def _dispatch(self, m: MAVLinkMessage, now_s: float) -> Event | None:
        c = self.counters
        mtype = m.get_type()
        sysid = m.get_srcSystem()
        compid = m.get_srcComponent()
        cfg = self.config
        if (
            self.vehicle_system_id is None
            and mtype == "HEARTBEAT"
            and self._is_autopilot_hb(m)
            and sysid != cfg.carrier_system_id
            and compid == cfg.autopilot_component_id
        ):
            self.vehicle_system_id = sysid
        if sysid == self.vehicle_system_id:
            kin, is_vehicle = self._veh, True
        elif cfg.carrier_system_id is not None and sysid == cfg.carrier_system_id:
            kin, is_vehicle = self._car, False
        else:
            c.foreign_system += 1
            return None
        if compid != cfg.autopilot_component_id:
            c.other_component += 1
            return None
        handler = self._handlers.get(mtype)
        if handler is None:
            c.ignored += 1
            return None
        try:
            ev = handler(m, kin, is_vehicle, now_s)
        except _Reject as exc:
            c.rejected_values += 1
            c.last_reject_reason = str(exc)
            return None
        except _Unsupported as exc:
            c.unsupported_frame += 1
            c.last_reject_reason = str(exc)
            return None
        except Exception as exc:  # a field value pymavlink let through that we cannot use
            c.rejected_values += 1
            c.internal_errors += 1
            c.last_reject_reason = f"{mtype}: {exc!r}"
            return None
        c.applied += 1
        return ev

    @staticmethod
    def _is_autopilot_hb(m: MAVLinkMessage) -> bool:
        return m.autopilot != MAV_AUTOPILOT_INVALID and m.type not in (
            MAV_TYPE_GCS,
            MAV_TYPE_ONBOARD_CONTROLLER,
        )

    # ------------------------------------------------------------------ checks
    def _check_pos(self, what: str, x: float, y: float, z: float) -> None:
        lim = self.config.max_abs_pos_m
        if not _finite(x, y, z) or max(abs(x), abs(y), abs(z)) > lim:
            raise _Reject(f"{what}: position ({x}, {y}, {z}) not finite or beyond {lim} m")

    def _check_vel(self, what: str, x: float, y: float, z: float) -> None:
        lim = self.config.max_abs_vel_mps
        if not _finite(x, y, z) or math.sqrt(x * x + y * y + z * z) > lim:
            raise _Reject(f"{what}: velocity ({x}, {y}, {z}) not finite or beyond {lim} m/s")

    def _check_rates(self, what: str, x: float, y: float, z: float) -> None:
        lim = self.config.max_abs_rate_radps
        if not _finite(x, y, z) or max(abs(x), abs(y), abs(z)) > lim:
            raise _Reject(f"{what}: body rates ({x}, {y}, {z}) not finite or beyond {lim} rad/s")

    def _check_quat(self, what: str, q: Any) -> FloatArray:
        try:
            w, x, y, z = (float(v) for v in q)
        except (TypeError, ValueError) as exc:
            raise _Reject(f"{what}: quaternion {q!r} malformed") from exc
        if not (math.isfinite(w) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            raise _Reject(f"{what}: quaternion {[w, x, y, z]} not finite")
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if abs(n - 1.0) > self.config.quat_norm_tol:
            raise _Reject(f"{what}: quaternion norm {n:.4f} is not 1")
        return np.array((w / n, x / n, y / n, z / n))

    @staticmethod
    def _check_geo(what: str, lat_e7: int, lon_e7: int, alt_mm: int) -> GeoPoint:
        if lat_e7 == 0 and lon_e7 == 0:
            raise _Reject(f"{what}: lat = lon = 0 (no position fix)")
        lat, lon, alt = lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and -1000.0 <= alt <= 50000.0):
            raise _Reject(f"{what}: geodetic ({lat}, {lon}, {alt}) out of range")
        return GeoPoint(lat, lon, alt)

    # ------------------------------------------------------------------ handlers
    def _on_heartbeat(self, m: Any, kin: _Kin, is_vehicle: bool, now_s: float) -> Event | None:
        custom = int(m.custom_mode)
        autopilot = int(m.autopilot)
        if autopilot == MAV_AUTOPILOT_PX4:
            main, sub = decode_custom_mode(custom)
            mode = FlightMode(autopilot, custom, main, sub, mode_name(main, sub))
        else:
            mode = FlightMode(autopilot, custom, 0, 0, f"CUSTOM({custom})")
        kin.mode = mode
        kin.armed = bool(int(m.base_mode) & MAV_MODE_FLAG_SAFETY_ARMED)
        kin.heartbeat_time_s = now_s
        return self._emit(kin, is_vehicle, "HEARTBEAT", now_s, None)

    def _on_odometry(self, m: Any, kin: _Kin, is_vehicle: bool, now_s: float) -> Event | None:
        if m.frame_id not in _NED_POSE_FRAMES or (
            m.child_frame_id not in _NED_VEL_FRAMES and m.child_frame_id not in _BODY_FRD_VEL_FRAMES
        ):
            raise _Unsupported(f"ODOMETRY frame {m.frame_id}/{m.child_frame_id}")
        self._check_pos("ODOMETRY", m.x, m.y, m.z)
        self._check_vel("ODOMETRY", m.vx, m.vy, m.vz)
        self._check_rates("ODOMETRY", m.rollspeed, m.pitchspeed, m.yawspeed)
        q_ned_frd = self._check_quat("ODOMETRY", m.q)
        if m.child_frame_id in _BODY_FRD_VEL_FRAMES:
            vel_ned = quat_to_rotmat(q_ned_frd) @ np.array([m.vx, m.vy, m.vz])
        else:
            vel_ned = np.array([m.vx, m.vy, m.vz])
        kin.pos_enu_m = frozen_array(frames.ned_to_enu((m.x, m.y, m.z)))
        kin.vel_enu_mps = frozen_array(frames.ned_to_enu(vel_ned))
        kin.q_enu_flu_wxyz = frozen_array(frames.quat_ned_frd_to_enu_flu(q_ned_frd))
        kin.rates_flu_radps = frozen_array(frames.frd_to_flu((m.rollspeed, m.pitchspeed, m.yawspeed)))
        kin.position_time_s = kin.attitude_time_s = now_s
        kin.position_time_boot_ms = int(m.time_usec // 1000)
        kin.pos_std_enu_m = _pose_std_enu(m.pose_covariance)
        return self._emit(kin, is_vehicle, "ODOMETRY", now_s, int(m.time_usec // 1000))

    def _on_local_position_ned(self, m: Any, kin: _Kin, is_vehicle: bool, now_s: float) -> Event | None:
        self._check_pos("LOCAL_POSITION_NED", m.x, m.y, m.z)
        self._check_vel("LOCAL_POSITION_NED", m.vx, m.vy, m.vz)
        kin.pos_enu_m = frozen_array(frames.ned_to_enu((m.x, m.y, m.z)))
        kin.vel_enu_mps = frozen_array(frames.ned_to_enu((m.vx, m.vy, m.vz)))
        kin.position_time_s = now_s
        kin.position_time_boot_ms = int(m.time_boot_ms)
        return self._emit(kin, is_vehicle, "LOCAL_POSITION_NED", now_s, int(m.time_boot_ms))

    def _set_attitude(
        self, kin: _Kin, q_ned_frd: FloatArray, rates_frd: tuple[float, ...], now_s: float
    ) -> None:
        kin.q_enu_flu_wxyz = frozen_array(frames.quat_ned_frd_to_enu_flu(q_ned_frd))
        kin.rates_flu_radps = frozen_array(frames.frd_to_flu(rates_frd))
        kin.attitude_time_s = now_s

    def _on_attitude_quaternion(self, m: Any, kin: _Kin, is_vehicle: bool, now_s: float) -> Event | None:
        q = self._check_quat("ATTITUDE_QUATERNION", (m.q1, m.q2, m.q3, m.q4))
        self._check_rates("ATTITUDE_QUATERNION", m.rollspeed, m.pitchspeed, m.yawspeed)
        self._set_attitude(kin, q, (m.rollspeed, m.pitchspeed, m.yawspeed), now_s)
        return self._emit(kin, is_vehicle, "ATTITUDE_QUATERNION", now_s, int(m.time_boot_ms))

    def _on_attitude(self, m: Any, kin: _Kin, is_vehicle: bool, now_s: float) -> Event | None:
        if not _finite(m.roll, m.pitch, m.yaw) or max(abs(m.roll), abs(m.pitch), abs(m.yaw)) > 7.0:
            raise _Reject(f"ATTITUDE: angles ({m.roll}, {m.pitch}, {m.yaw}) not finite or > 7 rad")
        self._check_rates("ATTITUDE", m.rollspeed, m.pitchspeed, m.yawspeed)
        q = frames.quat_ned_frd_from_euler(m.roll, m.pitch, m.yaw)
        self._set_attitude(kin, q, (m.rollspeed, m.pitchspeed, m.yawspeed), now_s)
        return self._emit(kin, is_vehicle, "ATTITUDE", now_s, int(m.time_boot_ms))

    def _on_global_position_int(self, m: Any, kin: _Kin, is_vehicle: bool, now_s: float) -> Event | None:
        geo = self._check_geo("GLOBAL_POSITION_INT", m.lat, m.lon, m.alt)
        vel_ned = (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01)
        self._check_vel("GLOBAL_POSITION_INT", *vel_ned)
        kin.global_position = geo
        kin.global_vel_enu_mps = frozen_array(frames.ned_to_enu(vel_ned))
        if is_vehicle:
            return self._emit(kin, True, "GLOBAL_POSITION_INT", now_s, int(m.time_boot_ms))
        kin.time_boot_ms = int(m.time_boot_ms)
        return self._carrier_from_global(now_s)

    def _on_home_position(self, m: Any, kin: _Kin, is_vehicle: bool, now_s: float) -> Event | None:
        geo = self._check_geo("HOME_POSITION", m.latitude, m.longitude, m.altitude)
        self._check_pos("HOME_POSITION", m.x, m.y, m.z)
        kin.home = geo
        kin.home_local_enu_m = frozen_array(frames.ned_to_enu((m.x, m.y, m.z)))
        return self._emit(kin, is_vehicle, "HOME_POSITION", now_s, None) if is_vehicle else None

    def _on_gps_global_origin(self, m: Any, kin: _Kin, is_vehicle: bool, now_s: float) -> Event | None:
        kin.origin = self._check_geo("GPS_GLOBAL_ORIGIN", m.latitude, m.longitude, m.altitude)
        return self._emit(kin, is_vehicle, "GPS_GLOBAL_ORIGIN", now_s, None) if is_vehicle else None

    def _on_extended_sys_state(self, m: Any, kin: _Kin, is_vehicle: bool, now_s: float) -> Event | None:
        try:
            kin.landed_state = LandedState(int(m.landed_state))
        except ValueError as exc:
            raise _Reject(f"EXTENDED_SYS_STATE: landed_state {m.landed_state} unknown") from exc
        return self._emit(kin, is_vehicle, "EXTENDED_SYS_STATE", now_s, None) if is_vehicle else None

    def _on_command_ack(self, m: Any, kin: _Kin, is_vehicle: bool, now_s: float) -> Event | None:
        result = int(m.result)
        return CommandAck(
            system_id=m.get_srcSystem(),
            component_id=m.get_srcComponent(),
            command=int(m.command),
            result=result,
            result_name=MAV_RESULT_NAMES.get(result, f"RESULT({result})"),
            progress=int(getattr(m, "progress", 0)),
            time_s=now_s,
            target_system=int(getattr(m, "target_system", 0)),
            target_component=int(getattr(m, "target_component", 0)),
        )

    def _on_attitude_target(self, m: Any, kin: _Kin, is_vehicle: bool, now_s: float) -> Event | None:
        thrust = float(m.thrust)
        if not is_vehicle or not math.isfinite(thrust):
            return None
        return SetpointEcho(thrust=thrust, time_s=now_s)

    def _on_statustext(self, m: Any, kin: _Kin, is_vehicle: bool, now_s: float) -> Event | None:
        text = m.text
        if isinstance(text, bytes | bytearray):
            text = bytes(text).decode("utf-8", errors="replace")
        text = str(text).rstrip("\x00")
        sysid, compid = m.get_srcSystem(), m.get_srcComponent()
        chunk_id = int(getattr(m, "id", 0))
        if chunk_id != 0:  # a long text in 50-character chunks; a short chunk ends it
            key = (sysid, compid, chunk_id)
            parts = self._text_chunks.pop(key, {})
            parts[int(getattr(m, "chunk_seq", 0))] = text
            if len(text) >= 50:
                self._text_chunks[key] = parts
                while len(self._text_chunks) > 16:  # bounded: forget the oldest unfinished text
                    self._text_chunks.pop(next(iter(self._text_chunks)))
                return None
            text = "".join(parts[i] for i in sorted(parts))
        return StatusText(sysid, compid, int(m.severity), text, now_s)

    # ------------------------------------------------------------------ outputs
    def _emit(
        self, kin: _Kin, is_vehicle: bool, source: str, now_s: float, time_boot_ms: int | None
    ) -> Event | None:
        if time_boot_ms is not None:
            kin.time_boot_ms = time_boot_ms
        if not is_vehicle:
            if source in ("LOCAL_POSITION_NED", "ODOMETRY"):
                return self._carrier_from_local(source, now_s)
            if source in ("ATTITUDE", "ATTITUDE_QUATERNION") and self.carrier is not None:
                self.carrier = _replace_carrier_attitude(self.carrier, kin)
            return None
        assert self.vehicle_system_id is not None
        st = VehicleState(
            system_id=self.vehicle_system_id,
            source_message=source,
            time_s=now_s,
            time_boot_ms=kin.time_boot_ms,
            pos_enu_m=kin.pos_enu_m,
            vel_enu_mps=kin.vel_enu_mps,
            q_enu_flu_wxyz=kin.q_enu_flu_wxyz,
            rates_flu_radps=kin.rates_flu_radps,
            position_time_s=kin.position_time_s,
            attitude_time_s=kin.attitude_time_s,
            position_time_boot_ms=kin.position_time_boot_ms,
            pos_std_enu_m=kin.pos_std_enu_m,
            armed=kin.armed,
            mode=kin.mode,
            landed_state=kin.landed_state,
            heartbeat_time_s=kin.heartbeat_time_s,
            global_position=kin.global_position,
            origin=kin.origin,
        )
        self.vehicle = st
        return st

    def _origins_shared(self) -> bool:
        a, b = self._veh.origin, self._car.origin
        if a is None or b is None:
            return False
        key = (a, b)
        if self._shared_cache is not None and self._shared_cache[0] == key:
            return self._shared_cache[1]
        shared = self._origins_within_tol(a, b)
        self._shared_cache = (key, shared)
        return shared

    def _origins_within_tol(self, a: GeoPoint, b: GeoPoint) -> bool:
        e, n, u = pymap3d.geodetic2enu(b.lat_deg, b.lon_deg, b.alt_amsl_m, a.lat_deg, a.lon_deg, a.alt_amsl_m)
        return math.sqrt(e * e + n * n + u * u) <= self.config.shared_origin_tol_m

    def _carrier_frame_is_local(self) -> bool:
        mode = self.config.carrier_frame
        if mode == "local":
            return True
        if mode == "global":
            return False
        return self._origins_shared()

    def _carrier_from_local(self, source: str, now_s: float) -> CarrierState | None:
        kin = self._car
        if not self._carrier_frame_is_local():
            return None
        assert kin.pos_enu_m is not None and kin.vel_enu_mps is not None
        return self._set_carrier(source, FrameSource.LOCAL_NED, kin.pos_enu_m, kin.vel_enu_mps, now_s)

    def _carrier_from_global(self, now_s: float) -> CarrierState | None:
        kin, veh = self._car, self._veh
        if self._carrier_frame_is_local() or kin.global_position is None:
            return None
        g = kin.global_position
        if veh.origin is not None:
            o = veh.origin
            src = FrameSource.GLOBAL_VIA_ORIGIN
            offset = np.zeros(3)
        elif veh.home is not None and veh.home_local_enu_m is not None:
            o = veh.home
            src = FrameSource.GLOBAL_VIA_HOME
            offset = veh.home_local_enu_m
        else:
            return None
        e, n, u = pymap3d.geodetic2enu(g.lat_deg, g.lon_deg, g.alt_amsl_m, o.lat_deg, o.lon_deg, o.alt_amsl_m)
        pos = np.array([e, n, u]) + offset
        self._check_pos("carrier GLOBAL_POSITION_INT in vehicle frame", *pos)
        assert kin.global_vel_enu_mps is not None
        return self._set_carrier("GLOBAL_POSITION_INT", src, frozen_array(pos), kin.global_vel_enu_mps, now_s)

    def _set_carrier(
        self, source: str, frame_source: FrameSource, pos: FloatArray, vel: FloatArray, now_s: float
    ) -> CarrierState:
        kin = self._car
        assert self.config.carrier_system_id is not None
        st = CarrierState(
            system_id=self.config.carrier_system_id,
            source_message=source,
            frame_source=frame_source,
            time_s=now_s,
            time_boot_ms=kin.time_boot_ms,
            pos_enu_m=pos,
            vel_enu_mps=vel,
            q_enu_flu_wxyz=kin.q_enu_flu_wxyz,
            rates_flu_radps=kin.rates_flu_radps,
            attitude_time_s=kin.attitude_time_s,
            pos_std_enu_m=kin.pos_std_enu_m,
        )
        self.carrier = st
        return st


def _replace_carrier_attitude(c: CarrierState, kin: _Kin) -> CarrierState:
    return CarrierState(
        system_id=c.system_id,
        source_message=c.source_message,
        frame_source=c.frame_source,
        time_s=c.time_s,
        time_boot_ms=c.time_boot_ms,
        pos_enu_m=c.pos_enu_m,
        vel_enu_mps=c.vel_enu_mps,
        q_enu_flu_wxyz=kin.q_enu_flu_wxyz,
        rates_flu_radps=kin.rates_flu_radps,
        attitude_time_s=kin.attitude_time_s,
        pos_std_enu_m=c.pos_std_enu_m,
    )


class SetpointError(ValueError):
    """A setpoint that must not leave the process (non-finite, out of range)."""


class Encoder:
    """Builds and packs outgoing MAVLink 2 messages as the companion (component 191 by default).

    Setpoints are taken in planner frames (ENU/FLU) and converted to PX4's (NED/FRD) via frames.py.
    Anything non-finite or out of range raises :class:`SetpointError` and nothing is produced.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        max_body_rate_radps: float = 12.0,
        target_system: int | None = None,
    ):
        """``target_system``: PX4's system id for commands/setpoints (default: our own system id,
        since PX4 expects its companion to share its system id)."""
        if not (1 <= system_id <= 255 and 0 <= component_id <= 255):
            raise ValueError(f"bad source ids {system_id}/{component_id}")
        self.target_system = system_id if target_system is None else int(target_system)
        self._mav = mavlink2.MAVLink(None, system_id, component_id)
        self.signed = signing_key is not None
        if signing_key is not None:
            setup_signing(self._mav, signing_key, link_id=signing_link_id)
        self.max_body_rate_radps = max_body_rate_radps

    def _target(self, target_system: int | None) -> int:
        return self.target_system if target_system is None else int(target_system)

    @property
    def system_id(self) -> int:
        return int(self._mav.srcSystem)

    @property
    def component_id(self) -> int:
        return int(self._mav.srcComponent)

    @property
    def mav(self) -> Any:
        """The underlying pymavlink MAVLink object (for ``*_encode`` message factories)."""
        return self._mav

    def pack(self, msg: MAVLinkMessage) -> bytes:
        """Serialize with our ids and sequence (and signature when signing is on)."""
        if self.signed:
            refresh_timestamp(self._mav)
        buf = bytes(msg.pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256
        return buf

    # ---------------------------------------------------------------- messages
    def heartbeat(self) -> MAVLinkMessage:
        """Companion heartbeat: MAV_TYPE_ONBOARD_CONTROLLER, autopilot INVALID, state ACTIVE."""
        return self._mav.heartbeat_encode(
            MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE
        )

    def statustext(self, severity: int, text: str) -> MAVLinkMessage:
        """STATUSTEXT for the ground station (PX4 forwards it when MAV_x_FORWARD is on): ``severity``
        MAV_SEVERITY 0..7, ``text`` printable ASCII, 1..50 characters (one message, no chunks)."""
        sev = int(severity)
        if not 0 <= sev <= 7:
            raise SetpointError(f"STATUSTEXT severity {severity}: must be in [0, 7] (MAV_SEVERITY)")
        ok = isinstance(text, str) and 1 <= len(text) <= 50 and text.isascii() and text.isprintable()
        if not ok:
            raise SetpointError(f"STATUSTEXT text {text!r}: must be 1..50 printable ASCII characters")
        return self._mav.statustext_encode(sev, text.encode("ascii"), 0, 0)

    def named_value_float(self, name: str, value: float, time_boot_ms: int = 0) -> MAVLinkMessage:
        """NAMED_VALUE_FLOAT (a value a ground station can plot): ``name`` 1..10 ASCII letters, digits
        or '_', ``value`` finite (its unit is the name's)."""
        if not isinstance(name, str) or not 1 <= len(name) <= 10 or not re.fullmatch(r"[A-Za-z0-9_]+", name):
            raise SetpointError(f"NAMED_VALUE_FLOAT name {name!r}: must be 1..10 of [A-Za-z0-9_]")
        if not _finite(value):
            raise SetpointError(f"NAMED_VALUE_FLOAT {name} = {value}: must be finite")
        t_ms = int(time_boot_ms) & 0xFFFFFFFF
        return self._mav.named_value_float_encode(t_ms, name.encode("ascii"), float(value))

    def command_long(
        self,
        command: int,
        params: tuple[float, ...] = (),
        target_system: int | None = None,
        target_component: int = MAV_COMP_ID_AUTOPILOT1,
        confirmation: int = 0,
    ) -> MAVLinkMessage:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if len(p) != 7 or not _finite(*p):
            raise SetpointError(f"COMMAND_LONG {command}: need up to 7 finite params, got {params}")
        return self._mav.command_long_encode(
            self._target(target_system), target_component, int(command), int(confirmation) & 0xFF, *p
        )

    def attitude_target(
        self,
        q_enu_flu_wxyz: npt.ArrayLike,
        thrust_norm: float,
        target_system: int | None = None,
        target_component: int = MAV_COMP_ID_AUTOPILOT1,
        time_boot_ms: int = 0,
    ) -> MAVLinkMessage:
        """SET_ATTITUDE_TARGET type_mask 7: attitude (planner FLU->ENU, converted to FRD->NED) and
        collective thrust normalized 0..1."""
        q = np.asarray(q_enu_flu_wxyz, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(float(np.linalg.norm(q)) - 1.0) > 0.01:
            raise SetpointError(f"attitude setpoint quaternion {q.tolist()} not a finite unit quaternion")
        self._check_thrust(thrust_norm)
        q_ned = frames.quat_enu_flu_to_ned_frd(q)
        return self._set_attitude_target(
            TYPEMASK_IGNORE_BODY_RATES,
            q_ned,
            np.zeros(3),
            thrust_norm,
            target_system,
            target_component,
            time_boot_ms,
        )

    def body_rate_target(
        self,
        rates_flu_radps: npt.ArrayLike,
        thrust_norm: float,
        target_system: int | None = None,
        target_component: int = MAV_COMP_ID_AUTOPILOT1,
        time_boot_ms: int = 0,
    ) -> MAVLinkMessage:
        """SET_ATTITUDE_TARGET with the attitude ignored (type_mask 128): body rates (planner FLU,
        converted to FRD) and normalized thrust."""
        w = np.asarray(rates_flu_radps, dtype=float)
        if (
            w.shape != (3,)
            or not np.all(np.isfinite(w))
            or float(np.max(np.abs(w))) > self.max_body_rate_radps
        ):
            raise SetpointError(
                f"body-rate setpoint {w.tolist()} not finite or beyond {self.max_body_rate_radps} rad/s"
            )
        self._check_thrust(thrust_norm)
        w_frd = frames.flu_to_frd(w)
        return self._set_attitude_target(
            TYPEMASK_IGNORE_ATTITUDE,
            np.array([1.0, 0.0, 0.0, 0.0]),
            w_frd,
            thrust_norm,
            target_system,
            target_component,
            time_boot_ms,
        )

    def _set_attitude_target(
        self,
        type_mask: int,
        q_ned_frd_wxyz: FloatArray,
        rates_frd_radps: FloatArray,
        thrust_norm: float,
        target_system: int | None,
        target_component: int,
        time_boot_ms: int,
    ) -> MAVLinkMessage:
        """SET_ATTITUDE_TARGET from already checked values in PX4's frames."""
        return self._mav.set_attitude_target_encode(
            int(time_boot_ms) & 0xFFFFFFFF,
            self._target(target_system),
            target_component,
            type_mask,
            [float(x) for x in q_ned_frd_wxyz],
            float(rates_frd_radps[0]),
            float(rates_frd_radps[1]),
            float(rates_frd_radps[2]),
            float(thrust_norm),
        )

    @staticmethod
    def _check_thrust(thrust_norm: float) -> None:
        t = float(thrust_norm)
        if not (math.isfinite(t) and 0.0 <= t <= 1.0):
            raise SetpointError(f"normalized thrust {thrust_norm} not in [0, 1]")
