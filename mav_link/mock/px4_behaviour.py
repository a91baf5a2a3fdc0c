"""Sans-I/O PX4 behaviour of the mock: decoded MAVLink messages + time in, messages out.

:class:`MockWorld` owns the simulated lander (system 1, component 1) and carrier (system 2) and
behaves at the MAVLink level like PX4 SITL on its onboard link, as measured on PX4 SITL (SIH quadx)
in ``shared/data/tlogs`` and described in ``shared/PX4-NOTES.md``:

* HEARTBEAT type QUADROTOR, autopilot PX4, ``base_mode`` CUSTOM_MODE_ENABLED | STABILIZE | GUIDED |
  AUTO in the AUTO modes (29 disarmed, 157 armed, as recorded), CUSTOM | STABILIZE in OFFBOARD
  (17 / 145); ``custom_mode = main << 16 | sub << 24``; system status STANDBY / ACTIVE / CRITICAL
  (in failsafe).
* Telemetry at PX4's onboard-link rates (ATTITUDE 100 Hz, ATTITUDE_QUATERNION 50,
  GLOBAL_POSITION_INT 50, LOCAL_POSITION_NED 30, ODOMETRY 30, VFR_HUD 10, ATTITUDE_TARGET 10,
  EXTENDED_SYS_STATE 5, SYS_STATUS 5, HEARTBEAT 1, HOME_POSITION 0.5), GPS_GLOBAL_ORIGIN at start
  and on request;
  MAV_CMD_SET_MESSAGE_INTERVAL changes them.
* Commands with COMMAND_ACK to the sender: arm/disarm (400), DO_SET_MODE (176, two identical ACKs
  as PX4 sends), REQUEST_MESSAGE (512), REQUEST_AUTOPILOT_CAPABILITIES (520), GET/SET message
  interval (510/511), NAV_LAND (21), NAV_RETURN_TO_LAUNCH (20), NAV_TAKEOFF (22); others UNSUPPORTED.
* OFFBOARD: accepted only while setpoints (SET_ATTITUDE_TARGET, or SET_POSITION_TARGET_LOCAL_NED
  position/velocity flown by the mock's position controller) stream faster than 2 Hz; applied only
  in OFFBOARD (after the configured latency); stream lost for COM_OF_LOSS_T ->
  "No offboard signal" and NAV_RCL_ACT's failsafe (no RC: RTL, as recorded); the stream resuming
  for >= 1 s brings OFFBOARD back by itself (as recorded). Arming in OFFBOARD needs the stream.
* Armed but never taken off for COM_DISARM_PRFLT (10 s): "Disarmed by auto preflight disarming".
* RTL as PX4's (navigator ``RTL::computeReturnAltitude``, ``RtlDirect``): climb to the return
  altitude (home + 2 x distance within NAV_ACC_RAD; else the RTL_CONE_ANG cone within
  RTL_MIN_DIST, at least home + 2 x NAV_ACC_RAD; RTL_RETURN_ALT beyond; never below the current
  altitude), fly home at it (RTL_XY_SPEED), then land there: it never descends while flying home.
* AUTO.LAND / RTL descend at MPC_LAND_SPEED and disarm COM_DISARM_LAND after landing ("Disarmed by
  landing"); then the mode reverts to the one before (the recorded logs show OFFBOARD after a
  LAND from OFFBOARD). AUTO.LOITER holds position with a simple PX4-like position controller.
* Parameters: PARAM_REQUEST_READ / LIST / SET answered with PARAM_VALUE, int32 params encoded
  bytewise in the float (PX4's MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, as recorded).
* PING and TIMESYNC answered.
* Contact with the carrier pad (:mod:`mav_link.mock.contact`): touchdown -> the lander rides on
  the pad (and, without a PX4 land detector, ON_GROUND at once); crash -> STATUSTEXT CRITICAL
  "crash: <reason>", the lander stops.

With a :class:`~mav_link.mock.profile.MockProfile` (``MockConfig.profile``; None = the ``ideal``
behaviour above): the ``sih`` vehicle (:mod:`.sih`), EKF-like estimate errors per vehicle
(:mod:`.estimator`), PX4's land detector (:mod:`.land_detector`: ON_GROUND, the rate integrator
freeze, "Disarmed by landing" COM_DISARM_LAND after it) and PX4's other traffic
(:mod:`.px4_traffic`: LINK_NODE_STATUS, TIME_ESTIMATE_TO_TARGET, CURRENT_EVENT_SEQUENCE,
CURRENT_MODE at the recorded rates, EVENT on arming, disarming, mode changes and failsafes;
"Connection to mission computer lost" (CRITICAL) COM_OBC_LOSS_T after a companion's heartbeats stop).
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mav_link import frames
from mav_link.mock import px4_traffic as px4tr
from mav_link.mock import telemetry as tm
from mav_link.mock.carrier import CarrierSim
from mav_link.mock.contact import check_contact
from mav_link.mock.estimator import EstimateErrors
from mav_link.mock.land_detector import LandDetectorInput, MulticopterLandDetector
from mav_link.mock.profile import MockProfile
from mav_link.mock.sih import SihVehicleSim
from mav_link.mock.telemetry import GeoOrigin, NedView
from mav_link.mock.vehicle import (
    AttitudeThrustCommand,
    Disturbances,
    VehicleSim,
)
from mav_link.px4_modes import (
    HOLD_MODE,
    LAND_MODE,
    OFFBOARD_MODE,
    RTL_MODE,
    Px4AutoSubMode,
    Px4MainMode,
    encode_custom_mode,
    mode_name,
)
from mav_link.states import LandedState
from planning.carrier import CarrierMotion, StaticCarrier
from planning.geometry import yaw_from_quat
from planning.model import FloatArray, QuadrotorParams, quat_from_z_axis

Msg = Any  # a pymavlink MAVLink_message (the generated classes are untyped)

LANDER_SYSID = 1
CARRIER_SYSID = 2
AUTOPILOT_COMPID = 1

# PX4 custom modes (main, sub): the same definitions the companion side uses (mav_link.px4_modes)
LOITER, OFFBOARD, LAND, RTL = HOLD_MODE, OFFBOARD_MODE, LAND_MODE, RTL_MODE
TAKEOFF: tuple[int, int] = (Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF)
_SUPPORTED_MODES = {LOITER, OFFBOARD, LAND, RTL, TAKEOFF}

MAV_MODE_FLAG_CUSTOM = 1
MAV_MODE_FLAG_AUTO = 4
MAV_MODE_FLAG_GUIDED = 8
MAV_MODE_FLAG_STABILIZE = 16
MAV_MODE_FLAG_ARMED = 128

SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6

PARAM_INT32 = 6
PARAM_REAL32 = 9

# PX4 onboard-link stream rates (Hz), as recorded on PX4 SITL; carrier gets the subset it sends.
LANDER_STREAMS_HZ: dict[int, float] = {
    30: 100.0,  # ATTITUDE
    31: 50.0,  # ATTITUDE_QUATERNION
    33: 50.0,  # GLOBAL_POSITION_INT
    32: 30.0,  # LOCAL_POSITION_NED
    331: 30.0,  # ODOMETRY
    74: 10.0,  # VFR_HUD
    83: 10.0,  # ATTITUDE_TARGET (the setpoint the attitude controller tracks)
    245: 5.0,  # EXTENDED_SYS_STATE
    1: 5.0,  # SYS_STATUS
    0: 1.0,  # HEARTBEAT
    242: 0.5,  # HOME_POSITION
}
CARRIER_STREAMS_HZ: dict[int, float] = {
    31: 50.0,
    33: 50.0,
    32: 30.0,
    331: 30.0,
    245: 5.0,
    0: 1.0,
    242: 0.5,
}

# (name, default, type, min, max) -- a handful of PX4 parameters the mock models or reports;
# min/max from PX4's parameter metadata (a set outside them is refused).
DEFAULT_PARAMS: tuple[tuple[str, float, int, float, float], ...] = (
    ("COM_DISARM_LAND", 2.0, PARAM_REAL32, -1.0, 20.0),
    ("COM_DISARM_PRFLT", 10.0, PARAM_REAL32, -1.0, 20.0),
    ("COM_FAIL_ACT_T", 5.0, PARAM_REAL32, 0.0, 25.0),
    ("COM_OBC_LOSS_T", 5.0, PARAM_REAL32, 0.0, 60.0),
    ("COM_OBL_RC_ACT", 0, PARAM_INT32, 0.0, 7.0),
    ("COM_OF_LOSS_T", 1.0, PARAM_REAL32, 0.0, 60.0),
    ("COM_RCL_EXCEPT", 4, PARAM_INT32, 0.0, 31.0),
    ("COM_RC_IN_MODE", 1, PARAM_INT32, 0.0, 4.0),
    ("MAV_1_CONFIG", 102, PARAM_INT32, 0.0, 1000.0),
    ("MAV_1_FORWARD", 1, PARAM_INT32, 0.0, 1.0),  # the companion's messages to the GCS link (server)
    ("MAV_HB_FORW_EN", 1, PARAM_INT32, 0.0, 1.0),  # ... HEARTBEATs included (PX4's default)
    ("MAV_1_MODE", 2, PARAM_INT32, 0.0, 13.0),
    ("MAV_FWDEXTSP", 1, PARAM_INT32, 0.0, 1.0),
    ("MAV_SYS_ID", 1, PARAM_INT32, 1.0, 250.0),
    ("MC_PITCHRATE_MAX", 220.0, PARAM_REAL32, 0.0, 1800.0),
    ("MC_PITCH_P", 6.5, PARAM_REAL32, 0.0, 12.0),
    ("MC_ROLLRATE_MAX", 220.0, PARAM_REAL32, 0.0, 1800.0),
    ("MC_ROLL_P", 6.5, PARAM_REAL32, 0.0, 12.0),
    ("MC_YAWRATE_MAX", 200.0, PARAM_REAL32, 0.0, 1800.0),
    ("MC_YAW_P", 2.8, PARAM_REAL32, 0.0, 5.0),
    ("MIS_TAKEOFF_ALT", 2.5, PARAM_REAL32, 0.0, 100.0),
    ("MPC_LAND_SPEED", 0.7, PARAM_REAL32, 0.2, 5.0),
    ("MPC_THR_HOVER", 0.5, PARAM_REAL32, 0.1, 0.8),
    ("MPC_TILTMAX_AIR", 45.0, PARAM_REAL32, 20.0, 89.0),
    ("MPC_XY_VEL_MAX", 12.0, PARAM_REAL32, 0.0, 20.0),
    ("MPC_Z_VEL_MAX_DN", 1.5, PARAM_REAL32, 0.5, 4.0),
    ("MPC_Z_VEL_MAX_UP", 3.0, PARAM_REAL32, 0.5, 8.0),
    ("NAV_ACC_RAD", 2.0, PARAM_REAL32, 0.05, 200.0),
    ("NAV_RCL_ACT", 2, PARAM_INT32, 0.0, 6.0),
    ("RTL_CONE_ANG", 45, PARAM_INT32, 0.0, 90.0),
    ("RTL_MIN_DIST", 10.0, PARAM_REAL32, 0.5, 100.0),
    ("RTL_RETURN_ALT", 60.0, PARAM_REAL32, 0.0, 150.0),
    ("RTL_XY_SPEED", 2.0, PARAM_REAL32, 0.5, 20.0),
    ("SYS_AUTOSTART", 10040, PARAM_INT32, 0.0, 9999999.0),
)


@dataclass(frozen=True)
class OutMsg:
    """A message to send, with the identity it is sent from."""

    src_system: int
    src_component: int
    msg: Msg


@dataclass(frozen=True)
class MockConfig:
    """Everything the mock world needs (z-up ENU, SI)."""

    params: QuadrotorParams = field(default_factory=QuadrotorParams)
    start_state: FloatArray = field(default_factory=lambda: QuadrotorParams().hover_state([0, 0, 2]))
    carrier: CarrierMotion = field(default_factory=lambda: StaticCarrier((3.0, 0.0, 2.0)))
    pad_offset_enu_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    disturbances: Disturbances = field(default_factory=Disturbances)
    seed: int = 0
    hover_thrust_normalized: float = 0.5
    start_on_ground: bool = False
    origin: GeoOrigin = field(default_factory=GeoOrigin)
    carrier_origin_offset_enu_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    physics_dt_s: float = 0.002
    pad_radius_m: float = 0.25
    max_touchdown_speed_mps: float = 0.5
    max_tilt_deg: float = 20.0
    ground_crash_speed_mps: float = 3.0
    carrier_deviation_std_m: float = 0.0  # smooth random wander off the scenario's motion (RMS)
    scenario_name: str = "default"
    profile: MockProfile | None = None  # None: the ideal mock (v0.1 behaviour)
    noise_scale: float = 1.0  # scales the profile's white noise (gyro, estimate): --noise


@dataclass
class _Stream:
    interval_s: float
    next_due_s: float = 0.0


@dataclass
class Counters:
    """What the world saw and did (for logs and tests)."""

    handled: int = 0
    ignored: int = 0
    rejected_setpoints: int = 0
    setpoints: int = 0
    commands: int = 0
    unsupported_commands: int = 0
    sent: int = 0


def _param_to_wire(value: float, ptype: int) -> float:
    """PX4 bytewise encoding: an int32 parameter's bytes carried in the float field."""
    if ptype == PARAM_INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def _param_from_wire(value: float, ptype: int) -> float:
    if ptype == PARAM_INT32:
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return float(value)


def _as_int(v: Any, default: int = -1) -> int:
    """A MAVLink float parameter as int; NaN / inf / out of range (clients send NaN for unused
    params) -> ``default``."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return default
    if not math.isfinite(f) or abs(f) > 2**31:
        return default
    return round(f)


def _name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def _ned_to_enu_within(ned: tuple[float, float, float], limit: float) -> tuple[FloatArray | None, bool]:
    """(ENU vector, False) if every NED component is finite and within +-limit, else (None, True)."""
    v = np.array(ned, dtype=float)
    if not np.all(np.isfinite(v)) or np.any(np.abs(v) > limit):
        return None, True
    return frames.ned_to_enu(v), False


class Px4Params:
    """PX4-like parameter store, ordered by name (index = position), typed int32 / real32."""

    def __init__(self, defaults: tuple[tuple[str, float, int, float, float], ...] = DEFAULT_PARAMS) -> None:
        self._order = sorted(d[0] for d in defaults)
        self._values = {d[0]: float(d[1]) for d in defaults}
        self._types = {d[0]: d[2] for d in defaults}
        self._bounds = {d[0]: (d[3], d[4]) for d in defaults}

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    @property
    def count(self) -> int:
        return len(self._order)

    def value_msg(self, name: str) -> Msg:
        t = self._types[name]
        return mavlink2.MAVLink_param_value_message(
            name.encode("ascii"),
            _param_to_wire(self._values[name], t),
            t,
            self.count,
            self._order.index(name),
        )

    def name_at(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def has(self, name: str) -> bool:
        return name in self._values

    def set_from_wire(self, name: str, wire_value: float, ptype: int) -> bool:
        """Set from a PARAM_SET; False if unknown, not finite or outside its range."""
        if name not in self._values:
            return False
        t = self._types[name]
        v = _param_from_wire(wire_value, t)  # PX4 decodes by the parameter's own type
        lo, hi = self._bounds[name]
        if not (math.isfinite(v) and lo <= v <= hi):
            return False
        self._values[name] = float(int(v)) if t == PARAM_INT32 else v
        return True

    def names(self) -> list[str]:
        return list(self._order)


@dataclass(frozen=True)
class _Setpoint:
    t_rx_s: float
    q_enu_flu_wxyz: FloatArray | None  # None: attitude ignored (rate mode)
    rate_flu_radps: FloatArray | None
    thrust_normalized: float | None  # 0..1; None: thrust ignored
    # SET_POSITION_TARGET_LOCAL_NED (ENU here); None per field: ignored
    pos_enu_m: FloatArray | None = None
    vel_enu_mps: FloatArray | None = None
    yaw_enu_rad: float | None = None
    kind: Literal["attitude", "position"] = "attitude"


class _StreamMonitor:
    """Offboard setpoint stream health: times of the recent setpoints (sim seconds)."""

    def __init__(self) -> None:
        self.times: deque[float] = deque(maxlen=64)

    def add(self, t: float) -> None:
        self.times.append(t)

    def last(self) -> float:
        return self.times[-1] if self.times else -math.inf

    def rate_ok(self, now: float) -> bool:
        """Faster than 2 Hz: the last setpoint within 0.5 s and another within the 0.5 s before."""
        if len(self.times) < 2:
            return False
        return now - self.times[-1] <= 0.5 and self.times[-1] - self.times[-2] <= 0.5

    def continuous_for(self, now: float) -> float:
        """How long (s) the stream has been flowing without a gap over 0.5 s, up to now."""
        if not self.rate_ok(now):
            return 0.0
        ts = list(self.times)
        start = ts[-1]
        for a, b in zip(reversed(ts[:-1]), reversed(ts[1:]), strict=True):
            if b - a > 0.5:
                break
            start = a
        return now - start


def _px4_param_values(prof: MockProfile) -> dict[str, float]:
    """The PX4 parameters a ``sih`` profile sets that the mock also serves over PARAM_*."""
    c = prof.controller
    out = {
        "MC_ROLL_P": c.att_p[0],
        "MC_PITCH_P": c.att_p[1],
        "MC_YAW_P": c.att_p[2],
        "MC_ROLLRATE_MAX": c.rate_max_degps[0],
        "MC_PITCHRATE_MAX": c.rate_max_degps[1],
        "MC_YAWRATE_MAX": c.rate_max_degps[2],
        "COM_DISARM_LAND": prof.disarm_land_s,
    }
    if prof.hover_thrust is not None:
        out["MPC_THR_HOVER"] = prof.hover_thrust
    return out


def _wind_accel_at_rest(cfg: MockConfig) -> FloatArray:
    """(3,) the acceleration (m/s^2, ENU) the mean wind's drag gives the true vehicle at rest."""
    d = cfg.disturbances
    prof = cfg.profile
    if prof is not None and prof.vehicle_model == "sih":
        k = prof.airframe.drag_n_per_mps / (prof.airframe.mass_kg * (1.0 + d.mass_error_fraction))
    else:
        k = d.drag_coeff_n_per_mps / (cfg.params.mass_kg * (1.0 + d.mass_error_fraction))
    return k * np.asarray(d.wind_mean_enu_mps, dtype=float)


class MockWorld:
    """The mock's sans-I/O core. Feed it with :meth:`handle` (decoded message, sim time) and
    :meth:`advance` (sim time); both return the :class:`OutMsg` to send. Sim time starts at 0."""

    def __init__(self, cfg: MockConfig, log: Callable[[str], None] | None = None) -> None:
        self.cfg = cfg
        self._log_fn = log
        self.events: deque[tuple[float, str]] = deque(maxlen=10000)  # bounded log
        self.params = Px4Params()
        self.params._values["MPC_THR_HOVER"] = float(cfg.hover_thrust_normalized)
        self.counters = Counters()
        rng = np.random.default_rng(cfg.seed)
        x0 = np.array(cfg.start_state, dtype=float)
        if cfg.start_on_ground:
            x0 = cfg.params.hover_state([x0[0], x0[1], 0.0])
        prof = cfg.profile
        # PX4's velocity-loop integral (MPC_*_VEL_I_ACC), m/s^2. An airborne start is a position
        # hold that has been flying in the mean wind a while: the integral holds the wind's drag
        # and the vehicle is tilted against it (the service then sees the attitude PX4 would show)
        self._vel_int = np.zeros(3)
        self._vel_int_t: float | None = None
        self._position_controlled = False
        self._rtl_z = 0.0  # RTL: the return altitude (ENU z, m) and the phase flown
        self._rtl_phase = "climb"
        if not cfg.start_on_ground:
            a_wind = _wind_accel_at_rest(cfg)
            if float(np.linalg.norm(a_wind[0:2])) > 0.0:
                self._vel_int[0:2] = -a_wind[0:2]
                t_vec = np.array([-a_wind[0], -a_wind[1], cfg.params.gravity_mps2])
                x0[6:10] = quat_from_z_axis(t_vec, yaw_from_quat(x0[6:10]))
        self.profile = prof
        self.vehicle: VehicleSim | SihVehicleSim
        if prof is not None and prof.vehicle_model == "sih":
            self.vehicle = SihVehicleSim(
                prof.airframe, prof.controller, x0, rng, cfg.disturbances, gyro_noise_scale=cfg.noise_scale
            )
            for name, value in _px4_param_values(prof).items():
                self.params._values[name] = value
            # MPC_THR_HOVER is a parameter PX4 reports (--hover-thrust, default the profile's);
            # SIH's true hover follows from its mass and rotors, whatever it says
            self.params._values["MPC_THR_HOVER"] = float(cfg.hover_thrust_normalized)
        else:
            self.vehicle = VehicleSim(
                cfg.params, x0, rng, cfg.disturbances, cfg.hover_thrust_normalized, cfg.physics_dt_s
            )
        self._est: EstimateErrors | None = None
        self._carrier_est: EstimateErrors | None = None
        if prof is not None and prof.estimator.kind != "truth":
            self._est = EstimateErrors(prof.estimator, np.random.default_rng([cfg.seed, 3]), cfg.noise_scale)
            self._carrier_est = EstimateErrors(
                prof.estimator, np.random.default_rng([cfg.seed, 4]), cfg.noise_scale
            )
        self._ld: MulticopterLandDetector | None = None
        if prof is not None and prof.land_detector == "px4":
            self._ld = MulticopterLandDetector(prof.land_params, initial_landed=self.vehicle.on_ground)
        self._next_ld_s = 0.0
        self._airborne_since: float | None = None if self.vehicle.on_ground else 0.0
        self._traffic = prof is not None and prof.px4_traffic
        self._event_seq = 0
        self._events_out: list[OutMsg] = []
        self._obc_last_s: float | None = None  # last HEARTBEAT of a mission computer
        self._obc_lost_reported = False
        self.carrier = CarrierSim(
            cfg.carrier,
            cfg.pad_offset_enu_m,
            gravity_mps2=cfg.params.gravity_mps2,
            deviation_std_m=cfg.carrier_deviation_std_m,
            rng=np.random.default_rng([cfg.seed, 2]),  # own stream: the lander's stays the same
        )
        # with a PX4 profile, a static carrier with its pad on the ground is a parked, disarmed PX4
        self._carrier_on_ground = (
            prof is not None
            and isinstance(cfg.carrier, StaticCarrier)
            and float(self.carrier.pad_position_m(0.0)[2]) <= 0.05
        )
        self.t_s = 0.0
        self.home_enu_m = np.array([x0[0], x0[1], 0.0])
        airborne = not self.vehicle.on_ground
        self.armed = airborne
        self.has_flown = airborne
        self.mode: tuple[int, int] = LOITER
        self._mode_before: tuple[float, tuple[int, int]] = (-math.inf, LOITER)  # (when, mode before)
        self.mode_before_land: tuple[int, int] | None = None
        self.failsafe_from_offboard = False
        self.crashed = False
        self.crash_reason = ""
        self.max_ground_impact_mps = 0.0  # fastest ground contact so far (truth, m/s)
        self.touchdown = False
        self.touchdown_speed_mps: float | None = None  # relative speed of the touchdown on the pad (truth)
        self._landed_since: float | None = None
        self._armed_at = 0.0
        self._after_landing_status0 = False
        self._hold_pos = x0[0:3].copy()
        self._hold_yaw = self._yaw_enu()
        self._stream = _StreamMonitor()
        self._pending: deque[_Setpoint] = deque(maxlen=256)
        self._active_sp: _Setpoint | None = None
        # what ATTITUDE_TARGET reports in OFFBOARD: PX4's mavlink receiver publishes the attitude
        # setpoint when the message arrives (after the link's latency), before the module chain
        # that the sih profile's setpoint_delay_s models acts on it
        self._published_sp: _Setpoint | None = None
        self._cmd: AttitudeThrustCommand | None = None
        self._next_ctrl_s = 0.0
        self._meas_cache: tuple[float, FloatArray, NedView] | None = None
        self._lander_streams = {m: _Stream(1.0 / hz) for m, hz in LANDER_STREAMS_HZ.items()}
        self._carrier_streams = {m: _Stream(1.0 / hz) for m, hz in CARRIER_STREAMS_HZ.items()}
        if self._traffic:
            for i, (mid, hz) in enumerate(px4tr.STREAMS_HZ.items()):
                self._lander_streams[mid] = _Stream(1.0 / hz, 0.05 * (i + 1))
                self._carrier_streams[mid] = _Stream(1.0 / hz, 0.05 * (i + 2))
        self._boot_out: list[OutMsg] = [
            OutMsg(LANDER_SYSID, AUTOPILOT_COMPID, tm.gps_global_origin(0, cfg.origin)),
            OutMsg(CARRIER_SYSID, AUTOPILOT_COMPID, tm.gps_global_origin(0, self.carrier_origin)),
        ]
        self._log(
            f"mock up: scenario {cfg.scenario_name}, lander {'airborne' if airborne else 'on ground'} "
            f"at {np.round(x0[0:3], 2).tolist()} (ENU m), mode AUTO.LOITER"
        )

    # ------------------------------------------------------------------ helpers
    @property
    def carrier_origin(self) -> GeoOrigin:
        off = np.asarray(self.cfg.carrier_origin_offset_enu_m, dtype=float)
        return self.cfg.origin.shifted(off) if np.any(off != 0.0) else self.cfg.origin

    def _log(self, text: str) -> None:
        self.events.append((self.t_s, text))
        if self._log_fn is not None:
            self._log_fn(f"[mock t={self.t_s:8.3f}] {text}")

    def _yaw_enu(self) -> float:
        return yaw_from_quat(self.vehicle.true_state[6:10])

    def _out(self, sysid: int, msg: Msg) -> OutMsg:
        return OutMsg(sysid, AUTOPILOT_COMPID, msg)

    def _event(self, name: str, sysid: int = LANDER_SYSID) -> None:
        """Queue a PX4 EVENT (410) for the next :meth:`advance` (profiles with PX4's traffic)."""
        if not getattr(self, "_traffic", False):
            return
        self._event_seq = (self._event_seq + 1) % 65536
        msg = px4tr.RawMessage(
            px4tr.EVENT,
            destination_component=0,
            destination_system=0,
            id=px4tr.event_id(name),
            event_time_boot_ms=int(self.t_s * 1000) & 0xFFFFFFFF,
            sequence=self._event_seq,
            log_levels=0x66,
            arguments=[0] * 40,
        )
        self._events_out.append(OutMsg(sysid, AUTOPILOT_COMPID, msg))

    def _text(self, severity: int, text: str) -> OutMsg:
        self._log(f"STATUSTEXT {severity}: {text}")
        return self._out(LANDER_SYSID, tm.statustext(severity, text))

    @property
    def landed(self) -> bool:
        """PX4's land detector (profile ``land_detector = "px4"``), or its stand-in: on the
        ground/pad and not pushing to take off."""
        v = self.vehicle
        if self.crashed:
            return True
        if self._ld is not None:
            return self._ld.landed
        if not (v.on_ground or v.locked):
            return False
        c = self._cmd
        return c is None or c.thrust_normalized <= self.cfg.hover_thrust_normalized

    def landed_state(self) -> int:
        if self.landed:
            return LandedState.ON_GROUND
        if self.armed and self.mode in (LAND, RTL):
            return LandedState.LANDING
        return LandedState.IN_AIR

    def reported_mode(self, now_s: float) -> tuple[int, int]:
        """The mode a HEARTBEAT says at ``now_s``: the one before the last change within the
        profile's ``mode_report_lag_s`` of it (PX4 acknowledges a DO_SET_MODE before its status,
        and so its heartbeat, shows the new mode)."""
        t_change, before = self._mode_before
        lag = self.profile.mode_report_lag_s if self.profile is not None else 0.0
        return before if now_s - t_change < lag else self.mode

    def base_mode(self, mode: tuple[int, int] | None = None) -> int:
        mode = self.mode if mode is None else mode
        b = MAV_MODE_FLAG_CUSTOM | MAV_MODE_FLAG_STABILIZE
        if mode[0] == Px4MainMode.AUTO:
            b |= MAV_MODE_FLAG_AUTO | MAV_MODE_FLAG_GUIDED
        if self.armed:
            b |= MAV_MODE_FLAG_ARMED
        return b

    def custom_mode(self, mode: tuple[int, int] | None = None) -> int:
        return encode_custom_mode(*(self.mode if mode is None else mode))

    def system_status(self) -> int:
        if self.crashed:
            return int(mavlink2.MAV_STATE_EMERGENCY)
        if self.armed and self.failsafe_from_offboard:
            return int(mavlink2.MAV_STATE_CRITICAL)
        if self.armed:
            return int(mavlink2.MAV_STATE_ACTIVE)
        if self._after_landing_status0:
            return int(mavlink2.MAV_STATE_UNINIT)  # as recorded after "disarmed by landing"
        return int(mavlink2.MAV_STATE_STANDBY)

    def _set_mode(self, mode: tuple[int, int], why: str) -> None:
        if mode == self.mode:
            return
        if mode in (LAND, RTL) and self.mode not in (LAND, RTL):
            self.mode_before_land = self.mode
        if mode in (LOITER, LAND, RTL, TAKEOFF):
            self._hold_pos = self.vehicle.true_state[0:3].copy()
            self._hold_yaw = self._yaw_enu()
        if mode == RTL:
            self._rtl_z = self._rtl_return_z(self._hold_pos)
            self._rtl_phase = "climb"
        self._log(f"mode {mode_name(*self.mode)} -> {mode_name(*mode)} ({why})")
        self._mode_before = (self.t_s, self.mode)
        self.mode = mode
        self._event(f"commander_mode_{mode[0]}_{mode[1]}")

    # ------------------------------------------------------------------ input
    def handle(self, msg: Msg, now_s: float) -> list[OutMsg]:
        """React to one decoded message received at sim time ``now_s``."""
        out: list[OutMsg] = []
        try:
            mtype = msg.get_type()
        except Exception:  # anything odd from the parser is just ignored
            self.counters.ignored += 1
            return out
        self.counters.handled += 1
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            out += self._on_command(msg, now_s)
        elif mtype == "SET_ATTITUDE_TARGET":
            self._on_attitude_target(msg, now_s)
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_position_target(msg, now_s)
        elif mtype == "PARAM_REQUEST_READ":
            out += self._on_param_read(msg)
        elif mtype == "PARAM_REQUEST_LIST":
            if self._for_me(msg, LANDER_SYSID):
                out += [self._out(LANDER_SYSID, self.params.value_msg(n)) for n in self.params.names()]
        elif mtype == "PARAM_SET":
            out += self._on_param_set(msg)
        elif mtype == "PING":
            if int(msg.target_system) == 0:  # a request: PX4 answers with the same seq/time
                for sysid in (LANDER_SYSID, CARRIER_SYSID):
                    out.append(
                        self._out(
                            sysid,
                            mavlink2.MAVLink_ping_message(
                                msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                            ),
                        )
                    )
        elif mtype == "HEARTBEAT":
            # a mission computer (MAV_TYPE_ONBOARD_CONTROLLER) talking to PX4: watched for loss
            if int(msg.type) == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER and msg.get_srcSystem() == LANDER_SYSID:
                self._obc_last_s = now_s
                self._obc_lost_reported = False
        elif mtype == "TIMESYNC":
            if int(msg.tc1) == 0:
                out.append(
                    self._out(LANDER_SYSID, mavlink2.MAVLink_timesync_message(int(now_s * 1e9), int(msg.ts1)))
                )
        else:
            self.counters.ignored += 1
        self.counters.sent += len(out)
        return out

    @staticmethod
    def _for_me(msg: Msg, sysid: int) -> bool:
        ts = int(getattr(msg, "target_system", 0))
        tc = int(getattr(msg, "target_component", 0))
        return ts in (0, sysid) and tc in (0, AUTOPILOT_COMPID)

    def _on_attitude_target(self, msg: Msg, now_s: float) -> None:
        if int(msg.target_system) != LANDER_SYSID or int(msg.target_component) not in (0, 1):
            self.counters.ignored += 1
            return
        mask = int(msg.type_mask)
        q_raw = np.array([float(c) for c in msg.q])
        rates = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], dtype=float)
        thrust = float(msg.thrust)
        q: FloatArray | None = None
        if not mask & 128:
            n = float(np.linalg.norm(q_raw))
            if not np.all(np.isfinite(q_raw)) or abs(n - 1.0) > 0.05:
                self.counters.rejected_setpoints += 1
                return
            q = frames.quat_ned_frd_to_enu_flu(q_raw / n)
        rate: FloatArray | None = None
        if (mask & 7) != 7:
            r = np.where([bool(mask & 1), bool(mask & 2), bool(mask & 4)], 0.0, rates)
            if not np.all(np.isfinite(r)):
                self.counters.rejected_setpoints += 1
                return
            rate = frames.frd_to_flu(r)
        thr: float | None = None
        if not mask & 64:
            if not math.isfinite(thrust):
                self.counters.rejected_setpoints += 1
                return
            thr = min(1.0, max(0.0, thrust))
        self.counters.setpoints += 1
        self._stream.add(now_s)
        self._pending.append(_Setpoint(now_s, q, rate, thr))

    def _on_position_target(self, msg: Msg, now_s: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED): position and/or velocity + yaw, flown
        by the mock's position controller in OFFBOARD (as the recorded carrier was flown)."""
        if int(msg.target_system) != LANDER_SYSID or int(msg.target_component) not in (0, 1):
            self.counters.ignored += 1
            return
        if int(msg.coordinate_frame) != mavlink2.MAV_FRAME_LOCAL_NED:
            self.counters.rejected_setpoints += 1
            return
        mask = int(msg.type_mask)
        pos: FloatArray | None = None
        vel: FloatArray | None = None
        yaw = None
        bad = False
        if (mask & 7) == 0:
            pos, bad = _ned_to_enu_within((msg.x, msg.y, msg.z), 1e5)
        if (mask & 56) == 0 and not bad:
            vel, bad = _ned_to_enu_within((msg.vx, msg.vy, msg.vz), 100.0)
        if bad:
            self.counters.rejected_setpoints += 1
            return
        if pos is None and vel is None:
            self.counters.rejected_setpoints += 1  # acceleration-only is not modelled
            return
        if not mask & 1024:
            if not math.isfinite(float(msg.yaw)):
                self.counters.rejected_setpoints += 1
                return
            yaw = frames.yaw_ned_to_enu_rad(float(msg.yaw))
        self.counters.setpoints += 1
        self._stream.add(now_s)
        self._pending.append(_Setpoint(now_s, None, None, None, pos, vel, yaw, "position"))

    # commands ----------------------------------------------------------------
    def _ack(self, sysid: int, msg: Msg, result: int) -> OutMsg:
        return self._out(
            sysid,
            mavlink2.MAVLink_command_ack_message(
                int(msg.command), result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
        )

    def _on_command(self, msg: Msg, now_s: float) -> list[OutMsg]:
        out = self._dispatch_command(msg, now_s)
        for o in out:
            if o.msg.get_type() == "COMMAND_ACK":
                self._log(
                    f"command {int(msg.command)} to {int(msg.target_system)} from "
                    f"{msg.get_srcSystem()}/{msg.get_srcComponent()}: result {int(o.msg.result)}"
                )
                break
        return out

    def _dispatch_command(self, msg: Msg, now_s: float) -> list[OutMsg]:
        ts = int(msg.target_system)
        if ts == CARRIER_SYSID:
            return self._carrier_command(msg)
        if ts not in (0, LANDER_SYSID) or int(msg.target_component) not in (0, AUTOPILOT_COMPID):
            self.counters.ignored += 1
            return []
        self.counters.commands += 1
        cmd = int(msg.command)
        p1 = float(msg.param1)
        if cmd == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(msg, p1, float(msg.param2), now_s)
        if cmd == mavlink2.MAV_CMD_DO_SET_MODE:
            res, texts = self._do_set_mode(p1, float(msg.param2), float(msg.param3), now_s)
            ack = self._ack(LANDER_SYSID, msg, res)
            return [*texts, ack, ack]  # PX4 sends two identical ACKs (recorded)
        if cmd == mavlink2.MAV_CMD_NAV_LAND:
            res, texts = self._do_set_mode(1, *LAND, now_s)
            return [*texts, self._ack(LANDER_SYSID, msg, res)]
        if cmd == mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            res, texts = self._do_set_mode(1, *RTL, now_s)
            return [*texts, self._ack(LANDER_SYSID, msg, res)]
        if cmd == mavlink2.MAV_CMD_NAV_TAKEOFF:
            res, texts = self._do_set_mode(1, *TAKEOFF, now_s)
            return [*texts, self._ack(LANDER_SYSID, msg, res)]
        if cmd in (mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = _as_int(p1) if cmd == mavlink2.MAV_CMD_REQUEST_MESSAGE else 148
            m = self._one_off(LANDER_SYSID, mid, now_s)
            res = mavlink2.MAV_RESULT_ACCEPTED if m is not None else mavlink2.MAV_RESULT_DENIED
            out = [] if m is None else [self._out(LANDER_SYSID, m)]
            return [*out, self._ack(LANDER_SYSID, msg, res)]
        if cmd in (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL):
            return self._message_interval(LANDER_SYSID, self._lander_streams, msg, now_s)
        self.counters.unsupported_commands += 1
        return [self._ack(LANDER_SYSID, msg, mavlink2.MAV_RESULT_UNSUPPORTED)]

    def _carrier_command(self, msg: Msg) -> list[OutMsg]:
        cmd = int(msg.command)
        if cmd in (mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = _as_int(msg.param1) if cmd == mavlink2.MAV_CMD_REQUEST_MESSAGE else 148
            m = self._one_off(CARRIER_SYSID, mid, self.t_s)
            res = mavlink2.MAV_RESULT_ACCEPTED if m is not None else mavlink2.MAV_RESULT_DENIED
            out = [] if m is None else [self._out(CARRIER_SYSID, m)]
            return [*out, self._ack(CARRIER_SYSID, msg, res)]
        if cmd in (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL):
            return self._message_interval(CARRIER_SYSID, self._carrier_streams, msg, self.t_s)
        # the carrier flies its own programme: it refuses to be commanded
        return [self._ack(CARRIER_SYSID, msg, mavlink2.MAV_RESULT_DENIED)]

    def _message_interval(
        self, sysid: int, streams: dict[int, _Stream], msg: Msg, now_s: float
    ) -> list[OutMsg]:
        mid = _as_int(msg.param1)
        if not 0 <= mid <= 0xFFFF:  # not a message id (MESSAGE_INTERVAL.message_id is uint16)
            return [self._ack(sysid, msg, mavlink2.MAV_RESULT_DENIED)]
        if int(msg.command) == mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL:
            s = streams.get(mid)
            iv = -1 if s is None or not math.isfinite(s.interval_s) else round(s.interval_s * 1e6)
            iv = min(iv, 2**31 - 1)  # int32 on the wire: a longer interval reads as ~36 min
            return [
                self._out(sysid, mavlink2.MAVLink_message_interval_message(mid, iv)),
                self._ack(sysid, msg, mavlink2.MAV_RESULT_ACCEPTED),
            ]
        iv_us = float(msg.param2)
        table = LANDER_STREAMS_HZ if sysid == LANDER_SYSID else CARRIER_STREAMS_HZ
        if mid not in table or not math.isfinite(iv_us):
            return [self._ack(sysid, msg, mavlink2.MAV_RESULT_DENIED)]
        if iv_us == -1:
            streams[mid] = _Stream(math.inf, math.inf)
        elif iv_us == 0:
            streams[mid] = _Stream(1.0 / table[mid], now_s)
        elif iv_us > 0:
            streams[mid] = _Stream(max(iv_us * 1e-6, 1e-3), now_s)
        else:
            return [self._ack(sysid, msg, mavlink2.MAV_RESULT_DENIED)]
        return [self._ack(sysid, msg, mavlink2.MAV_RESULT_ACCEPTED)]

    def _arm_disarm(self, msg: Msg, p1: float, p2: float, now_s: float) -> list[OutMsg]:
        force = _as_int(p2) == 21196
        if p1 == 1.0:
            if self.armed:
                return [self._ack(LANDER_SYSID, msg, mavlink2.MAV_RESULT_ACCEPTED)]
            if self.crashed:
                return [
                    self._text(SEV_CRITICAL, "Arming denied: vehicle crashed"),
                    self._ack(LANDER_SYSID, msg, mavlink2.MAV_RESULT_DENIED),
                ]
            if self.mode == OFFBOARD and not self._stream.rate_ok(now_s) and not force:
                return [
                    self._text(SEV_CRITICAL, "Arming denied: offboard signal lost"),
                    self._ack(LANDER_SYSID, msg, mavlink2.MAV_RESULT_TEMPORARILY_REJECTED),
                ]
            self.armed = True
            self.has_flown = False
            self._after_landing_status0 = False
            self._landed_since = None
            self._hold_pos = self.vehicle.true_state[0:3].copy()
            self._hold_yaw = self._yaw_enu()
            self.home_enu_m = np.array([self._hold_pos[0], self._hold_pos[1], self._hold_pos[2]])
            self._armed_at = now_s
            self._log("armed")
            self._event("commander_armed")
            return [
                self._text(SEV_INFO, "Armed by external command"),
                self._ack(LANDER_SYSID, msg, mavlink2.MAV_RESULT_ACCEPTED),
            ]
        if p1 == 0.0:
            if not self.armed:
                return [self._ack(LANDER_SYSID, msg, mavlink2.MAV_RESULT_ACCEPTED)]
            if not self.landed and not force:
                return [
                    self._text(SEV_CRITICAL, "Disarming denied: not landed"),
                    self._ack(LANDER_SYSID, msg, mavlink2.MAV_RESULT_DENIED),
                ]
            self._disarm("by command" if self.landed else "forced in flight")
            return [
                self._text(SEV_INFO, "Disarmed by external command"),
                self._ack(LANDER_SYSID, msg, mavlink2.MAV_RESULT_ACCEPTED),
            ]
        return [self._ack(LANDER_SYSID, msg, mavlink2.MAV_RESULT_DENIED)]

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._cmd = None
        self._log(f"disarmed ({why})")
        self._event("commander_disarmed")

    def _do_set_mode(self, p1: float, p2: float, p3: float, now_s: float) -> tuple[int, list[OutMsg]]:
        if not (math.isfinite(p1) and math.isfinite(p2) and math.isfinite(p3)):
            return mavlink2.MAV_RESULT_DENIED, []
        if not int(p1) & MAV_MODE_FLAG_CUSTOM:
            return mavlink2.MAV_RESULT_DENIED, []
        main, sub = int(p2), int(p3)
        mode = (main, sub if main == Px4MainMode.AUTO else 0)
        if mode not in _SUPPORTED_MODES:
            return mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, [
                self._text(SEV_CRITICAL, f"Switching to {mode_name(*mode)} is currently not available")
            ]
        if mode == OFFBOARD and not self._stream.rate_ok(now_s):
            return mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, [
                self._text(SEV_CRITICAL, "Switching to Offboard is currently not available")
            ]
        if mode == TAKEOFF and not self.armed:
            return mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, [
                self._text(SEV_CRITICAL, "Takeoff denied: disarmed")
            ]
        self.failsafe_from_offboard = False
        self._set_mode(mode, "command")
        return mavlink2.MAV_RESULT_ACCEPTED, []

    # params ------------------------------------------------------------------
    def _on_param_read(self, msg: Msg) -> list[OutMsg]:
        if not self._for_me(msg, LANDER_SYSID):
            return []
        idx = int(msg.param_index)
        name = self.params.name_at(idx) if idx >= 0 else _name(msg.param_id)
        if name is None or not self.params.has(name):
            self.counters.ignored += 1
            return []
        return [self._out(LANDER_SYSID, self.params.value_msg(name))]

    def _on_param_set(self, msg: Msg) -> list[OutMsg]:
        if not self._for_me(msg, LANDER_SYSID):
            return []
        name = _name(msg.param_id)
        if not self.params.has(name):
            self.counters.ignored += 1
            return []  # PX4 does not answer for a parameter it does not have
        if not self.params.set_from_wire(name, float(msg.param_value), int(msg.param_type)):
            self.counters.ignored += 1
            self._log(f"param {name}: refused value {msg.param_value!r}")
            return [self._out(LANDER_SYSID, self.params.value_msg(name))]  # unchanged value
        self._log(f"param {name} = {self.params[name]}")
        return [self._out(LANDER_SYSID, self.params.value_msg(name))]

    # one-off messages ---------------------------------------------------------
    def _one_off(self, sysid: int, mid: int, now_s: float) -> Msg | None:
        t_us = int(now_s * 1e6)
        origin = self.cfg.origin if sysid == LANDER_SYSID else self.carrier_origin
        if mid == 148:
            return tm.autopilot_version(sysid)
        if mid == 49:
            return tm.gps_global_origin(t_us, origin)
        if mid == 242:
            return self._home_msg(sysid, now_s)
        streams = LANDER_STREAMS_HZ if sysid == LANDER_SYSID else CARRIER_STREAMS_HZ
        if mid in streams:
            return self._stream_msg(sysid, mid, now_s)
        return None

    def _home_msg(self, sysid: int, now_s: float) -> Msg:
        t_us = int(now_s * 1e6)
        if sysid == LANDER_SYSID:
            return tm.home_position(t_us, self.cfg.origin, self.home_enu_m)
        off = np.asarray(self.cfg.carrier_origin_offset_enu_m, dtype=float)
        return tm.home_position(t_us, self.carrier_origin, self.carrier.state(0.0)[0:3] - off)

    # ------------------------------------------------------------------ time
    def advance(self, now_s: float) -> list[OutMsg]:
        """Step physics and behaviour up to sim time ``now_s``; return the telemetry that is due."""
        out: list[OutMsg] = list(self._boot_out)
        self._boot_out = []
        dt = self.cfg.physics_dt_s
        while self.t_s + dt <= now_s + 1e-9:
            out += self._physics_step(dt)
            out += self._telemetry(self.t_s)  # per step: rates hold at any --speed
            if self._events_out:
                out += self._events_out
                self._events_out = []
        self.counters.sent += len(out)
        return out

    def _physics_step(self, dt: float) -> list[OutMsg]:
        out: list[OutMsg] = []
        t = self.t_s
        out += self._commander(t)
        if not self.crashed:
            self.vehicle.step(dt, self._cmd if self.armed else None)
        self.t_s = self.vehicle.t_s if not self.crashed else t + dt
        if not self.crashed:
            out += self._contact()
        if self._ld is not None and self.t_s + 1e-9 >= self._next_ld_s:
            self._next_ld_s = self.t_s + 0.02  # PX4 runs it on each local position (~50 Hz)
            self._update_land_detector()
        return out

    def _update_land_detector(self) -> None:
        assert self._ld is not None
        v = self.vehicle
        if v.on_ground or v.locked:
            self._airborne_since = None
        elif self._airborne_since is None:
            self._airborne_since = self.t_s
        c = self._cmd if self.armed else None
        x_est, _ = self._lander_view()
        rates = v.gyro_filtered_flu_radps if isinstance(v, SihVehicleSim) else v.true_state[10:13]
        sf = float(np.linalg.norm(v.specific_force_enu_mps2)) if isinstance(v, SihVehicleSim) else 9.81
        climb_ctrl = self.mode != OFFBOARD or (
            self._active_sp is not None and self._active_sp.kind == "position"
        )
        hover = v.hover_command() if isinstance(v, SihVehicleSim) else self.cfg.hover_thrust_normalized
        hover_valid = self._airborne_since is not None and self.t_s - self._airborne_since > 2.0
        was = self._ld.landed
        self._ld.update(
            self.t_s,
            LandDetectorInput(
                armed=self.armed,
                thrust=0.0 if c is None else float(c.thrust_normalized),
                vel_est_enu_mps=(float(x_est[3]), float(x_est[4]), float(x_est[5])),
                rates_flu_radps=(float(rates[0]), float(rates[1]), float(rates[2])),
                specific_force_mps2=sf,
                climb_rate_control=climb_ctrl,
                descending=self.mode in (LAND, RTL),
                hover_thrust=hover,
                hover_valid=hover_valid,
            ),
        )
        if isinstance(v, SihVehicleSim):
            v.landed_for_integrator = self._ld.landed or self._ld.maybe_landed
        if self._ld.landed != was and self.armed:
            self._log("land detector: landed" if self._ld.landed else "land detector: in air")
            self._event("land_detector_landed" if self._ld.landed else "land_detector_takeoff")

    def _commander(self, t: float) -> list[OutMsg]:
        """Mode logic + the command the attitude controller tracks (called every physics step)."""
        out: list[OutMsg] = []
        # setpoints whose latency has elapsed become active
        lat = self.cfg.disturbances.latency_s
        if self.profile is not None and self.profile.vehicle_model == "sih":
            lat += self.profile.controller.setpoint_delay_s  # PX4's module chain
        link = self.cfg.disturbances.latency_s
        for sp in self._pending:
            if sp.t_rx_s + link > t + 1e-12:
                break
            self._published_sp = sp
        while self._pending and self._pending[0].t_rx_s + lat <= t + 1e-12:
            self._active_sp = self._pending.popleft()
        loss_t = self.params["COM_OF_LOSS_T"]
        if self.mode == OFFBOARD and t - self._stream.last() > loss_t:
            if self.armed:
                action = self._failsafe_mode()
                out.append(self._text(SEV_CRITICAL, "No offboard signal"))
                out.append(self._text(SEV_WARNING, f"Failsafe activated: switching to {mode_name(*action)}"))
                self._set_mode(action, "offboard signal lost")
                self.failsafe_from_offboard = True
        elif self.failsafe_from_offboard and self.mode != OFFBOARD and self._stream.continuous_for(t) >= 1.0:
            self.failsafe_from_offboard = False
            self._set_mode(OFFBOARD, "offboard signal regained")
            out.append(self._text(SEV_INFO, "Offboard signal regained"))
        if t >= self._next_ctrl_s:
            self._next_ctrl_s = t + 0.004  # position/mode controller at 250 Hz
            self._cmd = self._mode_command(t)
        elif self.mode == OFFBOARD:
            self._cmd = self._mode_command(t)
        out += self._land_detector(t)
        if (
            self._traffic
            and self._obc_last_s is not None
            and not self._obc_lost_reported
            and t - self._obc_last_s > self.params["COM_OBC_LOSS_T"]
        ):
            self._obc_lost_reported = True  # PX4 says so once per loss (measured on SITL)
            out.append(self._text(SEV_CRITICAL, "Connection to mission computer lost"))
        return out

    def _failsafe_mode(self) -> tuple[int, int]:
        act = int(self.params["NAV_RCL_ACT"])  # no RC present: the RC-loss action decides
        return {1: LOITER, 3: LAND}.get(act, RTL)

    def _mode_command(self, t: float) -> AttitudeThrustCommand | None:
        self._position_controlled = False
        cmd = self._mode_command_of(t)
        if not self._position_controlled:
            # not position-controlled (disarmed, idle, OFFBOARD attitude): PX4 resets the
            # integral (MulticopterPositionControl: resetIntegral outside position control)
            self._vel_int[:] = 0.0
            self._vel_int_t = None
        return cmd

    def _mode_command_of(self, t: float) -> AttitudeThrustCommand | None:
        if not self.armed:
            return None
        x = self.vehicle.true_state
        if self.mode == OFFBOARD:
            sp = self._active_sp
            if sp is None:
                return AttitudeThrustCommand(x[6:10], 0.0)
            if sp.kind == "position":
                p_sp = x[0:3] if sp.pos_enu_m is None else sp.pos_enu_m
                if sp.yaw_enu_rad is not None:
                    self._hold_yaw = sp.yaw_enu_rad
                return self._position_control(
                    x, p_sp, None, v_ff=sp.vel_enu_mps, use_pos=sp.pos_enu_m is not None
                )
            q = sp.q_enu_flu_wxyz if sp.q_enu_flu_wxyz is not None else x[6:10]
            thr = (
                sp.thrust_normalized
                if sp.thrust_normalized is not None
                else (self._cmd.thrust_normalized if self._cmd else 0.0)
            )
            return AttitudeThrustCommand(q, thr, sp.rate_flu_radps)
        if (self.vehicle.on_ground or self.vehicle.locked) and self.mode in (LOITER, LAND, RTL):
            return AttitudeThrustCommand(x[6:10], 0.0)  # armed on the ground / pad: idle
        if self.mode == LOITER:
            return self._position_control(x, self._hold_pos, None)
        if self.mode == TAKEOFF:
            target = np.array(
                [
                    self._hold_pos[0],
                    self._hold_pos[1],
                    self.vehicle.ground_z_m + self.params["MIS_TAKEOFF_ALT"],
                ]
            )
            if abs(x[2] - target[2]) < 0.1:
                self._set_mode(LOITER, "takeoff complete")
            return self._position_control(x, target, None)
        if self.mode == LAND:
            return self._position_control(x, self._hold_pos, -self.params["MPC_LAND_SPEED"])
        if self.mode == RTL:
            return self._rtl_command(x)
        return self._position_control(x, self._hold_pos, None)

    def _rtl_return_z(self, p: FloatArray) -> float:
        """PX4's RTL return altitude (ENU z, m) from position ``p`` for a multicopter
        (``RTL::computeReturnAltitude`` with the home as destination)."""
        home_z = float(self.home_enu_m[2])
        d = float(np.linalg.norm(p[0:2] - self.home_enu_m[0:2]))
        acc = self.params["NAV_ACC_RAD"]
        top = home_z + self.params["RTL_RETURN_ALT"]
        ret = top
        if d <= acc:
            ret = home_z + 2.0 * d
        else:
            if d <= self.params["RTL_MIN_DIST"]:
                cone = math.radians(min(max(self.params["RTL_CONE_ANG"], 1.0), 89.0))
                ret = min(home_z + d / math.tan(cone), ret)
            ret = max(ret, home_z + 2.0 * acc)
        return float(min(max(ret, float(p[2])), top))

    def _rtl_command(self, x: FloatArray) -> AttitudeThrustCommand:
        """RtlDirect's phases: climb where it is, fly home at the return altitude, land there."""
        home = self.home_enu_m
        if self._rtl_phase == "climb":
            if x[2] >= self._rtl_z - 0.2:
                self._rtl_phase = "move"
            else:
                above = np.array([self._hold_pos[0], self._hold_pos[1], self._rtl_z])
                return self._position_control(x, above, None)
        if self._rtl_phase == "move":
            if float(np.linalg.norm(x[0:2] - home[0:2])) > 0.3 or float(np.linalg.norm(x[3:5])) > 0.3:
                target = np.array([home[0], home[1], self._rtl_z])
                return self._position_control(x, target, None, xy_speed_max=self.params["RTL_XY_SPEED"])
            self._rtl_phase = "land"
        return self._position_control(x, home, -self.params["MPC_LAND_SPEED"])

    def _position_control(
        self,
        x: FloatArray,
        p_sp: FloatArray,
        vz_sp: float | None,
        xy_speed_max: float | None = None,
        *,
        v_ff: FloatArray | None = None,
        use_pos: bool = True,
    ) -> AttitudeThrustCommand:
        """PX4-like cascaded P (position) -> PI (velocity) -> acceleration -> attitude + thrust.

        Gains as PX4's defaults: MPC_XY_P 0.95, MPC_Z_P 1, MPC_XY_VEL_P_ACC 1.8,
        MPC_Z_VEL_P_ACC 4, MPC_XY_VEL_I_ACC 0.4, MPC_Z_VEL_I_ACC 2; ``v_ff`` (3,) velocity
        feed-forward (or the velocity setpoint alone when ``use_pos`` is False); tilt limited to
        MPC_TILTMAX_AIR.
        """
        g = self.cfg.params.gravity_mps2
        v_sp = np.zeros(3)
        if use_pos:
            v_sp[0:2] = 0.95 * (p_sp[0:2] - x[0:2])
            v_sp[2] = 1.0 * (p_sp[2] - x[2])
        if v_ff is not None:
            v_sp = v_sp + v_ff
        vmax = min(self.params["MPC_XY_VEL_MAX"], xy_speed_max or math.inf)
        n = float(np.linalg.norm(v_sp[0:2]))
        if n > vmax:
            v_sp[0:2] *= vmax / n
        if vz_sp is not None:
            v_sp[2] = vz_sp
        v_sp[2] = float(np.clip(v_sp[2], -self.params["MPC_Z_VEL_MAX_DN"], self.params["MPC_Z_VEL_MAX_UP"]))
        self._position_controlled = True
        err = v_sp - x[3:6]
        a = np.array([1.8, 1.8, 4.0]) * err + self._vel_int
        a[2] = max(a[2], -0.7 * g)
        # the integral: PX4's MPC_XY_VEL_I_ACC 0.4, MPC_Z_VEL_I_ACC 2; vertical within +-g as
        # PX4's, horizontal within what the tilt limit can make (a simple anti-windup)
        t = self.t_s
        dt = 0.0 if self._vel_int_t is None else min(max(t - self._vel_int_t, 0.0), 0.02)
        self._vel_int_t = t
        self._vel_int += np.array([0.4, 0.4, 2.0]) * err * dt
        self._vel_int[2] = float(np.clip(self._vel_int[2], -g, g))
        h_lim = g * math.tan(math.radians(self.params["MPC_TILTMAX_AIR"]))
        h = float(np.linalg.norm(self._vel_int[0:2]))
        if h > h_lim:
            self._vel_int[0:2] *= h_lim / h
        tilt_max = math.radians(self.params["MPC_TILTMAX_AIR"])
        t_vec = a + np.array([0.0, 0.0, g])
        h = float(np.linalg.norm(t_vec[0:2]))
        if h > t_vec[2] * math.tan(tilt_max):
            t_vec[0:2] *= t_vec[2] * math.tan(tilt_max) / h
        q = quat_from_z_axis(t_vec, self._hold_yaw)
        # normalized thrust through the hover thrust, as PX4's position controller does
        thr = self.params["MPC_THR_HOVER"] * float(np.linalg.norm(t_vec)) / g
        return AttitudeThrustCommand(q, float(np.clip(thr, 0.05, 1.0)))

    def _land_detector(self, t: float) -> list[OutMsg]:
        out: list[OutMsg] = []
        if not self.landed:
            if self.armed:
                self.has_flown = True
            self._landed_since = None
            return out
        if self._landed_since is None:
            self._landed_since = t
            if self.has_flown and self.armed:
                self._log("landing detected")
        prflt = self.params["COM_DISARM_PRFLT"]
        if self.armed and not self.has_flown and prflt > 0 and t - self._armed_at >= prflt:
            self._disarm("auto preflight disarming")
            out.append(self._text(SEV_INFO, "Disarmed by auto preflight disarming"))
            return out
        if self.armed and self.has_flown and t - self._landed_since >= self.params["COM_DISARM_LAND"]:
            self._disarm("by landing")
            out.append(self._text(SEV_INFO, "Disarmed by landing"))
            self._after_landing_status0 = True
            if self.mode in (LAND, RTL) and self.mode_before_land is not None:
                self._set_mode(self.mode_before_land, "landed: back to the mode before landing")
            self.failsafe_from_offboard = False
        return out

    def _contact(self) -> list[OutMsg]:
        v = self.vehicle
        out: list[OutMsg] = []
        if v.locked:
            c = self._cmd
            if self.armed and c is not None:
                pad_acc_z = float(self.carrier.acceleration_mps2(self.t_s)[2])
                need = v.true_mass_kg * (self.cfg.params.gravity_mps2 + pad_acc_z) * 1.05
                if v.thrust_n_from_normalized(c.thrust_normalized) > need:
                    v.lock_to(None)
                    self.touchdown = False
                    self._log("lift-off from the carrier pad")
            return out
        self.max_ground_impact_mps = max(self.max_ground_impact_mps, v.last_ground_impact_speed_mps)
        if v.on_ground and v.last_ground_impact_speed_mps > self.cfg.ground_crash_speed_mps:
            out += self._crash(f"hit the ground at {v.last_ground_impact_speed_mps:.1f} m/s")
            return out
        v.last_ground_impact_speed_mps = 0.0 if v.on_ground else v.last_ground_impact_speed_mps
        x = v.true_state
        pad_p = self.carrier.pad_position_m(self.t_s)
        reach = self.cfg.pad_radius_m + 2.0 * self.cfg.params.arm_length_m + 1.0
        if abs(x[2] - pad_p[2]) > 1.0 or abs(x[0] - pad_p[0]) > reach or abs(x[1] - pad_p[1]) > reach:
            return out  # cheap pre-check: nowhere near the carrier
        r = check_contact(
            x,
            pad_p,
            self.carrier.pad_velocity_mps(self.t_s),
            self.cfg.params,
            pad_radius_m=self.cfg.pad_radius_m,
            max_touchdown_speed_mps=self.cfg.max_touchdown_speed_mps,
            max_tilt_deg=self.cfg.max_tilt_deg,
        )
        if r.kind == "touchdown":
            v.lock_to(self.carrier.pad_state)
            self.touchdown = True
            self.touchdown_speed_mps = r.relative_speed_mps
            out.append(
                self._text(
                    SEV_INFO,
                    f"touchdown on carrier pad: {r.relative_speed_mps:.2f} m/s, "
                    f"{r.horizontal_error_m:.2f} m off centre",
                )
            )
        elif r.kind == "crash":
            out += self._crash(r.reason)
        return out

    def _crash(self, reason: str) -> list[OutMsg]:
        self.crashed = True
        self.crash_reason = reason
        self.armed = False
        self._cmd = None
        return [self._text(SEV_CRITICAL, f"crash: {reason}"[:50])]

    # ------------------------------------------------------------------ telemetry
    def _due(self, streams: dict[int, _Stream], now_s: float) -> list[int]:
        due = []
        for mid, s in streams.items():
            if now_s + 1e-9 >= s.next_due_s:
                due.append(mid)
                s.next_due_s = max(s.next_due_s + s.interval_s, now_s)
        return due

    def _telemetry(self, now_s: float) -> list[OutMsg]:
        out: list[OutMsg] = []
        for mid in self._due(self._lander_streams, now_s):
            out.append(OutMsg(LANDER_SYSID, AUTOPILOT_COMPID, self._stream_msg(LANDER_SYSID, mid, now_s)))
        for mid in self._due(self._carrier_streams, now_s):
            out.append(OutMsg(CARRIER_SYSID, AUTOPILOT_COMPID, self._stream_msg(CARRIER_SYSID, mid, now_s)))
        return out

    def _lander_view(self) -> tuple[FloatArray, NedView]:
        """Measured (noisy) lander state, sampled once per sim instant for all messages."""
        if self._meas_cache is None or self._meas_cache[0] != self.t_s:
            x = self.vehicle.measured_state()
            if self._est is not None:
                xt = self.vehicle.true_state
                x[0:6] = self._est.apply(xt, self.t_s)[0:6]
            self._meas_cache = (self.t_s, x, NedView.of(x))
        return self._meas_cache[1], self._meas_cache[2]

    def _attitude_target_msg(self, t_ms: int) -> Msg:
        c = self._cmd
        pub = self._published_sp
        if self.mode == OFFBOARD and c is not None and pub is not None and pub.kind != "position":
            q_pub = pub.q_enu_flu_wxyz if pub.q_enu_flu_wxyz is not None else c.q_enu_flu_wxyz
            thr_pub = pub.thrust_normalized if pub.thrust_normalized is not None else c.thrust_normalized
            c = AttitudeThrustCommand(q_pub, thr_pub, pub.rate_flu_radps)
        if c is None:
            q = frames.quat_enu_flu_to_ned_frd(self.vehicle.true_state[6:10])
            rates, thr = np.zeros(3), 0.0
        else:
            q = frames.quat_enu_flu_to_ned_frd(c.q_enu_flu_wxyz)
            rr = c.body_rate_flu_radps
            rates = np.zeros(3) if rr is None else frames.flu_to_frd(rr)
            thr = float(c.thrust_normalized)
        return mavlink2.MAVLink_attitude_target_message(
            t_ms, 0, [float(v) for v in q], float(rates[0]), float(rates[1]), float(rates[2]), thr
        )

    def _traffic_msg(self, sysid: int, mid: int, now_s: float) -> Msg:
        """PX4's other onboard-link messages (ids the ``common`` dialect does not define)."""
        t_ms = int(now_s * 1000)
        if mid == 8:
            return px4tr.RawMessage(
                px4tr.LINK_NODE_STATUS,
                timestamp=t_ms,
                tx_buf=100,
                rx_buf=100,
                tx_rate=24000,
                rx_rate=1700,
                messages_sent=self.counters.sent & 0xFFFFFFFF,
                messages_received=self.counters.handled & 0xFFFFFFFF,
            )
        if mid == 380:
            landed = self.landed if sysid == LANDER_SYSID else False
            t_land = -1 if landed else 5
            return px4tr.RawMessage(
                px4tr.TIME_ESTIMATE_TO_TARGET,
                safe_return=t_land,
                land=t_land,
                mission_next_item=-1,
                mission_end=-1,
                commanded_action=-1,
            )
        if mid == 411:
            return px4tr.RawMessage(px4tr.CURRENT_EVENT_SEQUENCE, sequence=self._event_seq, flags=0)
        if mid == 436:
            carrier_mode = LOITER if self._carrier_on_ground else OFFBOARD
            cm = self.custom_mode() if sysid == LANDER_SYSID else encode_custom_mode(*carrier_mode)
            return px4tr.current_mode(cm, cm)
        raise KeyError(mid)

    def _stream_msg(self, sysid: int, mid: int, now_s: float) -> Msg:
        t_ms = int(now_s * 1000)
        t_us = int(now_s * 1e6)
        d = self.cfg.disturbances
        if mid in px4tr.STREAMS_HZ and self._traffic:
            return self._traffic_msg(sysid, mid, now_s)
        if sysid == LANDER_SYSID:
            if mid == 0:
                mode = self.reported_mode(now_s)
                return tm.heartbeat(self.base_mode(mode), self.custom_mode(mode), self.system_status())
            if mid == 245:
                return tm.extended_sys_state(self.landed_state())
            if mid == 1:
                return tm.sys_status()
            if mid == 242:
                return self._home_msg(LANDER_SYSID, now_s)
            x, v = self._lander_view()
            origin, off = self.cfg.origin, np.zeros(3)
            home_alt = origin.to_geodetic(self.home_enu_m)[2]
        else:
            if mid == 0:
                if self._carrier_on_ground:  # a PX4 carrier parked on the ground: disarmed, LOITER
                    return tm.heartbeat(
                        MAV_MODE_FLAG_CUSTOM
                        | MAV_MODE_FLAG_STABILIZE
                        | MAV_MODE_FLAG_AUTO
                        | MAV_MODE_FLAG_GUIDED,
                        encode_custom_mode(*LOITER),
                        int(mavlink2.MAV_STATE_STANDBY),
                    )
                return tm.heartbeat(
                    MAV_MODE_FLAG_CUSTOM | MAV_MODE_FLAG_STABILIZE | MAV_MODE_FLAG_ARMED,
                    encode_custom_mode(*OFFBOARD),
                    int(mavlink2.MAV_STATE_ACTIVE),
                )
            if mid == 245:
                return tm.extended_sys_state(
                    LandedState.ON_GROUND if self._carrier_on_ground else LandedState.IN_AIR
                )
            if mid == 242:
                return self._home_msg(CARRIER_SYSID, now_s)
            if mid == 1:
                return tm.sys_status()
            off = np.asarray(self.cfg.carrier_origin_offset_enu_m, dtype=float)
            x = self.carrier.state(now_s)
            if self._carrier_est is not None:
                x = self._carrier_est.apply(x, now_s)
            v = NedView.of(x, off)
            origin = self.carrier_origin
            home_alt = origin.to_geodetic(self.carrier.state(0.0)[0:3] - off)[2]
        if mid == 30:
            return tm.attitude(t_ms, v)
        if mid == 31:
            return tm.attitude_quaternion(t_ms, v)
        if mid == 32:
            return tm.local_position_ned(t_ms, v)
        if mid == 331:
            est = self._est if sysid == LANDER_SYSID else self._carrier_est
            if est is not None and est.spec.odometry_pos_std_m and est.spec.odometry_vel_std_mps:
                (ph, pv), (vh, vv) = est.spec.odometry_pos_std_m, est.spec.odometry_vel_std_mps
                return tm.odometry(t_us, v, (ph, ph, pv), (vh, vh, vv), d.att_noise_std_rad)
            return tm.odometry(t_us, v, d.pos_noise_std_m, d.vel_noise_std_mps, d.att_noise_std_rad)
        if mid == 33:
            return tm.global_position_int(t_ms, origin, x[0:3] - off, v, home_alt)
        if mid == 83:
            return self._attitude_target_msg(t_ms)
        if mid == 74:
            alt = origin.to_geodetic(x[0:3] - off)[2]
            thr = 0.0 if self._cmd is None else 100.0 * self._cmd.thrust_normalized
            return tm.vfr_hud(v, alt, thr if sysid == LANDER_SYSID else 50.0)
        raise KeyError(mid)
