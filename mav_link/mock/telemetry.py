"""Telemetry message builders: planner-frame states (ENU/FLU) -> PX4-convention MAVLink messages.

Every NED/FRD conversion goes through :mod:`mav_link.frames`. Conventions copied from the recorded
PX4 SITL logs (``shared/data/tlogs``): ODOMETRY ``frame_id = child_frame_id = MAV_FRAME_LOCAL_NED``
(pose and velocity in local NED, rates body FRD), ``estimator_type = 8`` (AUTOPILOT),
ATTITUDE_QUATERNION ``q`` FRD->NED, GLOBAL_POSITION_INT velocities in cm/s NED and ``hdg`` in cdeg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as mavlink2

from mav_link import frames
from planning.model import FloatArray

MAV_FRAME_LOCAL_NED = 1
MAV_ESTIMATOR_TYPE_AUTOPILOT = 8

# SYS_STATUS sensor bitmasks as recorded from PX4 SITL (SIH quadx).
_SENSORS_PRESENT = 50348079
_SENSORS_ENABLED = 50413615
_SENSORS_HEALTH = 320915519


_WGS84_A = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic origin of a local frame: WGS-84 degrees, altitude AMSL in metres.

    :meth:`to_geodetic` uses the local curvature radii at the origin (meridian M, prime vertical N)
    plus the tangent-plane height drop: within 1 km of the origin it agrees with pymap3d's exact
    ENU -> geodetic to about a millimetre (tested) at a fraction of the cost (it runs at
    100 Hz per vehicle).
    """

    lat_deg: float = 47.3977459  # PX4 SITL's default origin (as in the recorded logs)
    lon_deg: float = 8.5455930
    alt_m: float = 489.056

    def _radii(self) -> tuple[float, float]:
        s = math.sin(math.radians(self.lat_deg))
        d = 1.0 - _WGS84_E2 * s * s
        n = _WGS84_A / math.sqrt(d)
        m = _WGS84_A * (1.0 - _WGS84_E2) / (d * math.sqrt(d))
        return m + self.alt_m, n + self.alt_m

    def shifted(self, offset_enu_m: FloatArray) -> GeoOrigin:
        """The origin moved by ``offset_enu_m`` (3,) metres east/north/up (exact, pymap3d)."""
        lat, lon, alt = pymap3d.enu2geodetic(
            float(offset_enu_m[0]),
            float(offset_enu_m[1]),
            float(offset_enu_m[2]),
            self.lat_deg,
            self.lon_deg,
            self.alt_m,
        )
        return GeoOrigin(float(lat), float(lon), float(alt))

    def to_geodetic(self, p_enu_m: FloatArray) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of a point given in this local ENU frame (m)."""
        e, n, u = float(p_enu_m[0]), float(p_enu_m[1]), float(p_enu_m[2])
        rm, rn = self._radii()
        rm, rn = rm + u, rn + u  # a point u above the plane sweeps a larger radius
        phi0 = math.radians(self.lat_deg)
        tan0 = math.tan(phi0)
        # second order in distance / radius: the tangent plane curves away from the ellipsoid
        lat = self.lat_deg + math.degrees(n / rm - tan0 * e * e / (2.0 * rm * rn))
        lon = self.lon_deg + math.degrees(e / (rn * math.cos(phi0)) * (1.0 + n * tan0 / rm))
        alt = self.alt_m + u + 0.5 * (e * e / rn + n * n / rm)
        return lat, lon, alt


@dataclass(frozen=True)
class NedView:
    """One state (13,) seen in PX4 conventions (local NED position/velocity, FRD->NED attitude)."""

    pos_ned_m: FloatArray
    vel_ned_mps: FloatArray
    q_ned_frd_wxyz: FloatArray
    rate_frd_radps: FloatArray

    @staticmethod
    def of(x_enu: FloatArray, origin_offset_enu_m: FloatArray | None = None) -> NedView:
        """``x_enu`` (13,) planner state; ``origin_offset_enu_m``: where the vehicle's local origin
        sits in the shared ENU frame (its local position is ``p - offset``)."""
        p = x_enu[0:3] if origin_offset_enu_m is None else x_enu[0:3] - origin_offset_enu_m
        return NedView(
            frames.enu_to_ned(p),
            frames.enu_to_ned(x_enu[3:6]),
            frames.quat_enu_flu_to_ned_frd(x_enu[6:10]),
            frames.flu_to_frd(x_enu[10:13]),
        )


def heartbeat(base_mode: int, custom_mode: int, system_status: int) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(
        type=mavlink2.MAV_TYPE_QUADROTOR,
        autopilot=mavlink2.MAV_AUTOPILOT_PX4,
        base_mode=base_mode,
        custom_mode=custom_mode,
        system_status=system_status,
        mavlink_version=3,
    )


def attitude(t_boot_ms: int, v: NedView) -> mavlink2.MAVLink_message:
    r, p, y = frames.euler_from_quat_ned_frd(v.q_ned_frd_wxyz)
    w = v.rate_frd_radps
    return mavlink2.MAVLink_attitude_message(t_boot_ms, r, p, y, float(w[0]), float(w[1]), float(w[2]))


def attitude_quaternion(t_boot_ms: int, v: NedView) -> mavlink2.MAVLink_message:
    q = v.q_ned_frd_wxyz
    w = v.rate_frd_radps
    return mavlink2.MAVLink_attitude_quaternion_message(
        t_boot_ms,
        float(q[0]),
        float(q[1]),
        float(q[2]),
        float(q[3]),
        float(w[0]),
        float(w[1]),
        float(w[2]),
        [0.0, 0.0, 0.0, 0.0],
    )


def local_position_ned(t_boot_ms: int, v: NedView) -> mavlink2.MAVLink_message:
    p, u = v.pos_ned_m, v.vel_ned_mps
    return mavlink2.MAVLink_local_position_ned_message(
        t_boot_ms, float(p[0]), float(p[1]), float(p[2]), float(u[0]), float(u[1]), float(u[2])
    )


def odometry(
    t_usec: int,
    v: NedView,
    pos_std_m: float | tuple[float, float, float],
    vel_std_mps: float | tuple[float, float, float],
    att_std_rad: float,
) -> mavlink2.MAVLink_message:
    """ODOMETRY with diagonal covariances; ``pos_std_m`` / ``vel_std_mps`` one value for all axes
    or (north, east, down)."""
    pc = [0.0] * 21
    vc = [0.0] * 21
    ps = (pos_std_m,) * 3 if isinstance(pos_std_m, int | float) else tuple(pos_std_m)
    vs = (vel_std_mps,) * 3 if isinstance(vel_std_mps, int | float) else tuple(vel_std_mps)
    # upper-triangular row-major 6x6: diagonal indices 0, 6, 11, 15, 18, 20
    for i, s in zip((0, 6, 11), ps, strict=True):
        pc[i] = max(s, 1e-3) ** 2
    for i in (15, 18, 20):
        pc[i] = max(att_std_rad, 1e-4) ** 2
    for i, s in zip((0, 6, 11), vs, strict=True):
        vc[i] = max(s, 1e-3) ** 2
    for i in (15, 18, 20):
        vc[i] = math.nan  # rate covariance unknown (as PX4 leaves it)
    p, u, q, w = v.pos_ned_m, v.vel_ned_mps, v.q_ned_frd_wxyz, v.rate_frd_radps
    return mavlink2.MAVLink_odometry_message(
        time_usec=t_usec,
        frame_id=MAV_FRAME_LOCAL_NED,
        child_frame_id=MAV_FRAME_LOCAL_NED,
        x=float(p[0]),
        y=float(p[1]),
        z=float(p[2]),
        q=[float(c) for c in q],
        vx=float(u[0]),
        vy=float(u[1]),
        vz=float(u[2]),
        rollspeed=float(w[0]),
        pitchspeed=float(w[1]),
        yawspeed=float(w[2]),
        pose_covariance=pc,
        velocity_covariance=vc,
        reset_counter=0,
        estimator_type=MAV_ESTIMATOR_TYPE_AUTOPILOT,
        quality=0,
    )


def _clip_i(v: float, lo: int, hi: int) -> int:
    return int(max(lo, min(hi, round(v))))


def global_position_int(
    t_boot_ms: int, origin: GeoOrigin, p_local_enu_m: FloatArray, v: NedView, home_alt_m: float
) -> mavlink2.MAVLink_message:
    lat, lon, alt = origin.to_geodetic(p_local_enu_m)
    _, _, yaw = frames.euler_from_quat_ned_frd(v.q_ned_frd_wxyz)
    hdg = round(math.degrees(yaw) * 100.0) % 36000
    u = v.vel_ned_mps * 100.0
    return mavlink2.MAVLink_global_position_int_message(
        t_boot_ms,
        _clip_i(lat * 1e7, -900000000, 900000000),
        _clip_i(lon * 1e7, -1800000000, 1800000000),
        _clip_i(alt * 1000.0, -(2**31), 2**31 - 1),
        _clip_i((alt - home_alt_m) * 1000.0, -(2**31), 2**31 - 1),
        _clip_i(u[0], -32768, 32767),
        _clip_i(u[1], -32768, 32767),
        _clip_i(u[2], -32768, 32767),
        hdg,
    )


def extended_sys_state(landed_state: int) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_extended_sys_state_message(vtol_state=0, landed_state=landed_state)


def sys_status(load_permille: int = 117) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_sys_status_message(
        _SENSORS_PRESENT,
        _SENSORS_ENABLED,
        _SENSORS_HEALTH,
        load_permille,
        16200,
        -1,
        100,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        1,
    )


def home_position(t_usec: int, origin: GeoOrigin, home_local_enu_m: FloatArray) -> mavlink2.MAVLink_message:
    lat, lon, alt = origin.to_geodetic(home_local_enu_m)
    p = frames.enu_to_ned(home_local_enu_m)
    return mavlink2.MAVLink_home_position_message(
        latitude=_clip_i(lat * 1e7, -900000000, 900000000),
        longitude=_clip_i(lon * 1e7, -1800000000, 1800000000),
        altitude=_clip_i(alt * 1000.0, -(2**31), 2**31 - 1),
        x=float(p[0]),
        y=float(p[1]),
        z=float(p[2]),
        q=[1.0, 0.0, 0.0, 0.0],
        approach_x=0.0,
        approach_y=0.0,
        approach_z=0.0,
        time_usec=t_usec,
    )


def gps_global_origin(t_usec: int, origin: GeoOrigin) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_gps_global_origin_message(
        latitude=_clip_i(origin.lat_deg * 1e7, -900000000, 900000000),
        longitude=_clip_i(origin.lon_deg * 1e7, -1800000000, 1800000000),
        altitude=_clip_i(origin.alt_m * 1000.0, -(2**31), 2**31 - 1),
        time_usec=t_usec,
    )


def vfr_hud(v: NedView, alt_amsl_m: float, throttle_pct: float) -> mavlink2.MAVLink_message:
    _, _, yaw = frames.euler_from_quat_ned_frd(v.q_ned_frd_wxyz)
    gs = float(np.hypot(v.vel_ned_mps[0], v.vel_ned_mps[1]))
    return mavlink2.MAVLink_vfr_hud_message(
        airspeed=gs,
        groundspeed=gs,
        heading=round(math.degrees(yaw)) % 360,
        throttle=_clip_i(throttle_pct, 0, 100),
        alt=float(alt_amsl_m),
        climb=float(-v.vel_ned_mps[2]),
    )


def statustext(severity: int, text: str) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50])


def autopilot_version(system_id: int) -> mavlink2.MAVLink_message:
    """AUTOPILOT_VERSION as PX4 fills it (capabilities as PX4's mavlink module sets them, minus
    FTP/missions the mock does not serve). flight_sw_version: 1.17.0 dev (0x01110000 | type 0)."""
    caps = (
        mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    )
    return mavlink2.MAVLink_autopilot_version_message(
        capabilities=caps,
        flight_sw_version=0x01110000,
        middleware_sw_version=0x01110000,
        os_sw_version=0,
        board_version=0,
        flight_custom_version=[0] * 8,
        middleware_custom_version=[0] * 8,
        os_custom_version=[0] * 8,
        vendor_id=0,
        product_id=0,
        uid=0x4156434C414E4400 + system_id,  # "AVCLAND" + system id
        uid2=[0] * 18,
    )
