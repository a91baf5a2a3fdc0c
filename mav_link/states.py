"""Typed, frame-converted states and events the codec produces (planner frames: ENU z-up, body FLU).

Every array is a read-only float64 numpy array; every time is in seconds of the clock the link
runs on (``time.monotonic()`` for live links, the recorded Unix time for a .tlog replay).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def frozen_array(values: npt.ArrayLike) -> FloatArray:
    """float64 copy that cannot be modified (so frozen dataclasses really are immutable)."""
    a = np.array(values, dtype=np.float64)
    a.flags.writeable = False
    return a


class LandedState(IntEnum):
    """MAV_LANDED_STATE from EXTENDED_SYS_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class FrameSource(Enum):
    """How a carrier position was put into the vehicle's local frame."""

    # carrier's own LOCAL_POSITION_NED/ODOMETRY; origins shared
    LOCAL_NED = "LOCAL_NED"
    # carrier GLOBAL_POSITION_INT through the vehicle's GPS_GLOBAL_ORIGIN
    GLOBAL_VIA_ORIGIN = "GLOBAL_VIA_ORIGIN"
    # carrier GLOBAL_POSITION_INT through the vehicle's HOME_POSITION (and its local x, y, z)
    GLOBAL_VIA_HOME = "GLOBAL_VIA_HOME"


@dataclass(frozen=True, slots=True)
class GeoPoint:
    """WGS84 latitude/longitude in degrees, altitude above mean sea level in metres."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


@dataclass(frozen=True, slots=True)
class FlightMode:
    """Flight mode from HEARTBEAT. For PX4 (autopilot 12) main/sub are the decoded custom mode and
    ``name`` is e.g. "OFFBOARD" or "AUTO.LOITER"; for other autopilots main = sub = 0 and the name
    carries the raw custom_mode."""

    autopilot: int
    custom_mode: int
    main: int
    sub: int
    name: str


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Latest known state of the vehicle (PX4), aggregated from several messages.

    pos_enu_m (3,) / vel_enu_mps (3,): local frame, ENU z-up, origin = PX4's local NED origin.
    q_enu_flu_wxyz (4,): body FLU -> ENU. rates_flu_radps (3,): body rates in FLU.
    A field is None until a message carrying it has been accepted.
    ``source_message``: the message type that produced this update; ``time_s``: when it was
    received (link clock); ``time_boot_ms``: the vehicle's timestamp in that message (0 if none).
    """

    system_id: int
    source_message: str
    time_s: float
    time_boot_ms: int
    pos_enu_m: FloatArray | None = None
    vel_enu_mps: FloatArray | None = None
    q_enu_flu_wxyz: FloatArray | None = None
    rates_flu_radps: FloatArray | None = None
    position_time_s: float | None = None
    attitude_time_s: float | None = None
    position_time_boot_ms: int | None = None  # vehicle's stamp of the latest position/velocity, ms
    pos_std_enu_m: FloatArray | None = None  # (3,) estimator's own position 1-sigma (ODOMETRY), m
    armed: bool = False
    mode: FlightMode | None = None
    landed_state: LandedState = LandedState.UNDEFINED
    heartbeat_time_s: float | None = None
    global_position: GeoPoint | None = None
    origin: GeoPoint | None = None

    @property
    def has_kinematics(self) -> bool:
        """Position, velocity, attitude and rates all known."""
        return (
            self.pos_enu_m is not None
            and self.vel_enu_mps is not None
            and self.q_enu_flu_wxyz is not None
            and self.rates_flu_radps is not None
        )

    def age_s(self, now_s: float) -> float:
        """Staleness of the least fresh kinematic part (position or attitude), s; inf if unknown."""
        if self.position_time_s is None or self.attitude_time_s is None:
            return float("inf")
        return now_s - min(self.position_time_s, self.attitude_time_s)

    @property
    def mode_name(self) -> str:
        return self.mode.name if self.mode is not None else "UNKNOWN"


@dataclass(frozen=True, slots=True)
class CarrierState:
    """Carrier kinematics expressed in the VEHICLE's local frame (ENU z-up, vehicle's origin).

    ``frame_source`` says how the position got there (shared local origin, or the carrier's
    GLOBAL_POSITION_INT converted through the vehicle's GPS_GLOBAL_ORIGIN or HOME_POSITION).
    Attitude/rates come from the carrier's own attitude messages (None until seen).
    """

    system_id: int
    source_message: str
    frame_source: FrameSource
    time_s: float
    time_boot_ms: int
    pos_enu_m: FloatArray
    vel_enu_mps: FloatArray
    q_enu_flu_wxyz: FloatArray | None = None
    rates_flu_radps: FloatArray | None = None
    attitude_time_s: float | None = None
    pos_std_enu_m: FloatArray | None = None  # (3,) the carrier estimator's own 1-sigma (ODOMETRY), m

    def age_s(self, now_s: float) -> float:
        """Seconds since the position was received."""
        return now_s - self.time_s


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK: ``result`` is MAV_RESULT (0 accepted, 1 temporarily rejected, 2 denied,
    3 unsupported, 4 failed, 5 in progress, 6 cancelled). ``target_system``/``target_component``:
    whom PX4 answered (0 = not said, as in MAVLink 1)."""

    system_id: int
    component_id: int
    command: int
    result: int
    result_name: str
    progress: int
    time_s: float
    target_system: int = 0
    target_component: int = 0

    def is_for(self, system_id: int, component_id: int) -> bool:
        """True unless the ACK names another requester (e.g. a ground station on the same link)."""
        return self.target_system in (0, system_id) and self.target_component in (0, component_id)

    @property
    def accepted(self) -> bool:
        return self.result == 0


@dataclass(frozen=True, slots=True)
class StatusText:
    """STATUSTEXT: severity is MAV_SEVERITY (0 emergency .. 7 debug)."""

    system_id: int
    component_id: int
    severity: int
    text: str
    time_s: float


@dataclass(frozen=True, slots=True)
class SetpointEcho:
    """ATTITUDE_TARGET from the vehicle: the setpoint PX4's attitude controller is tracking, as it
    streams it (``thrust``: normalized collective, frame-free; ``time_s``: receive time). Matched
    against what the service sent, it measures the round trip of a setpoint."""

    thrust: float
    time_s: float


Event = VehicleState | CarrierState | CommandAck | StatusText | SetpointEcho
