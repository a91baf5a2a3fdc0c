"""Mock profiles: the simulated vehicle's physics and PX4's parameters as a TOML data file.

``avc-lander mock --profile NAME|PATH``. Shipped profiles (package data in
``mav_link/mock/profiles/``):

* ``ideal``: the mock of v0.1 (the scenario's own vehicle model, a simple PX4-like controller,
  true state plus white noise as telemetry, ON_GROUND at contact). For unit tests of the method.
* ``px4-sih``: PX4 SITL's built-in simulator (SIH quadx) with PX4's controllers, gains read in PX4's
  source at main 02e73e3b (see the comments in the file), an EKF2-like estimate error, PX4's
  multicopter land detector and PX4's other onboard-link traffic.
* ``px4-sih-ekf``: ``px4-sih`` with external vision as PX4 EKF2 delivered it in flight on SIH (cm
  position, 5 cm/s velocity error correlated over 0.5 s; ``px4-sih``'s vision is the mocap alone):
  what the genuine-PX4 landings' precision is reproduced with.

A user can copy one and write a profile for their own airframe. Every key is checked: a bad file
raises :class:`planning.errors.InputError` naming the field, the value and the rule (e.g.
``vehicle.mass_kg = -1: must be in (0, 100]``). Units are SI unless the key says otherwise
(``_degps``, ``_hz``); body axes are FLU, the world ENU.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

from mav_link.mock.defaults import ESTIMATOR_CHOICES
from planning.errors import InputError
from planning.scenario import _Section

VehicleModel = Literal["ideal", "sih"]
EstimatorKind = Literal["truth", "gps", "vision"]
LandDetectorKind = Literal["contact", "px4"]


@dataclass(frozen=True)
class SihAirframe:
    """SIH's quad-X rigid body (PX4 ``SIH_*`` parameters): rotor ``i`` makes ``T_max * u_i`` N
    along body z, ``u_i`` in [0, 1] following its command with a first-order lag."""

    mass_kg: float = 1.0  # SIH_MASS
    inertia_kgm2: tuple[float, float, float] = (0.025, 0.025, 0.030)  # SIH_IXX, SIH_IYY, SIH_IZZ
    rotor_thrust_max_n: float = 5.0  # SIH_T_MAX
    yaw_torque_max_nm: float = 0.1  # SIH_Q_MAX
    arm_roll_m: float = 0.2  # SIH_L_ROLL
    arm_pitch_m: float = 0.2  # SIH_L_PITCH
    drag_n_per_mps: float = 1.0  # SIH_KDV, on the air-relative velocity
    angular_drag_nm_per_radps: float = 0.025  # SIH_KDW
    motor_time_constant_s: float = 0.05  # SIH_T_TAU
    gravity_mps2: float = 9.8077  # SIH's Somigliana gravity at its default latitude 47.4 deg
    gyro_noise_radps: tuple[float, float, float] = (0.14, 0.07, 0.03)  # SIH's gyro noise (motors on)


@dataclass(frozen=True)
class Px4Controller:
    """PX4's multicopter attitude and rate controller parameters (MC_*, IMU_*), PX4's units:
    rate gains act on rad/s and give normalized torque (the control allocator's input)."""

    att_p: tuple[float, float, float] = (4.0, 4.0, 2.8)  # MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    yaw_weight: float = 0.4  # MC_YAW_WEIGHT
    rate_max_degps: tuple[float, float, float] = (220.0, 220.0, 200.0)  # MC_*RATE_MAX
    rate_p: tuple[float, float, float] = (0.15, 0.15, 0.2)  # MC_*RATE_P (times MC_*RATE_K)
    rate_i: tuple[float, float, float] = (0.2, 0.2, 0.1)  # MC_*RATE_I
    rate_d: tuple[float, float, float] = (0.003, 0.003, 0.0)  # MC_*RATE_D
    rate_k: tuple[float, float, float] = (1.0, 1.0, 1.0)  # MC_*RATE_K
    rate_int_lim: tuple[float, float, float] = (0.3, 0.3, 0.3)  # MC_RR/PR/YR_INT_LIM
    rate_loop_hz: float = 250.0  # SIH's lockstep loop and the rate controller (250 Hz in SITL)
    gyro_cutoff_hz: float = 40.0  # IMU_GYRO_CUTOFF
    dgyro_cutoff_hz: float = 20.0  # IMU_DGYRO_CUTOFF (the D term's angular acceleration)
    # a setpoint reaches the rotors through mavlink receiver -> mc_att_control -> mc_rate_control ->
    # control_allocator -> pwm_out_sim -> SIH, each on the next 4 ms cycle: about two cycles
    setpoint_delay_s: float = 0.010


@dataclass(frozen=True)
class Px4LandDetector:
    """MulticopterLandDetector's parameters (LNDMC_*, MPC_*, COM_DISARM_LAND)."""

    z_vel_max_mps: float = 0.25  # LNDMC_Z_VEL_MAX
    xy_vel_max_mps: float = 1.5  # LNDMC_XY_VEL_MAX
    rot_max_degps: float = 20.0  # LNDMC_ROT_MAX
    thr_min: float = 0.12  # MPC_THR_MIN
    manthr_min: float = 0.08  # MPC_MANTHR_MIN
    detection_time_s: float = 1.0  # no range sensor: 1 s, split over three hysteresis stages


@dataclass(frozen=True)
class EstimatorSpec:
    """How wrong the reported position/velocity are (per vehicle, drawn independently).

    ``truth``: truth plus white noise (the ``--noise`` levels). ``gps``: EKF2 with GPS: a constant
    error of the local origin (horizontal std ``origin_h_std_m``; vertical uniform in
    ``origin_z_range_m``: the ground is not at local z = 0), a slowly varying bias (Ornstein-Uhlenbeck,
    stationary std ``bias_*``, time constant ``bias_time_constant_s``) and white noise. ``vision``:
    mocap-grade external vision, one shared frame, mm-cm errors. Pairs are (horizontal, vertical).
    """

    kind: EstimatorKind = "truth"
    pos_noise_m: tuple[float, float] = (0.01, 0.01)
    vel_noise_mps: tuple[float, float] = (0.01, 0.01)
    pos_bias_m: tuple[float, float] = (0.0, 0.0)
    vel_bias_mps: tuple[float, float] = (0.0, 0.0)
    bias_time_constant_s: float = 30.0
    origin_h_std_m: float = 0.0
    origin_z_range_m: tuple[float, float] = (0.0, 0.0)
    # what ODOMETRY's covariance reports (PX4: its EKF's variances); None: the white noise
    odometry_pos_std_m: tuple[float, float] | None = None
    odometry_vel_std_mps: tuple[float, float] | None = None


@dataclass(frozen=True)
class MockProfile:
    """One mock profile (see the module docstring)."""

    name: str
    description: str
    vehicle_model: VehicleModel = "ideal"
    airframe: SihAirframe = field(default_factory=SihAirframe)
    controller: Px4Controller = field(default_factory=Px4Controller)
    hover_thrust: float | None = None  # MPC_THR_HOVER; None: the CLI's --hover-thrust
    land_detector: LandDetectorKind = "contact"
    land_params: Px4LandDetector = field(default_factory=Px4LandDetector)
    disarm_land_s: float = 2.0  # COM_DISARM_LAND
    # a mode change shows in the HEARTBEAT this long after PX4 acknowledged it: a heartbeat sent in
    # between still says the old mode (genuine PX4 SITL: the ACK of OFFBOARD, 17 ms later a heartbeat
    # in HOLD, the next in OFFBOARD; at PX4's 1 Hz heartbeat that is a switch in ~60)
    mode_report_lag_s: float = 0.0
    estimator: EstimatorSpec = field(default_factory=EstimatorSpec)
    vision: EstimatorSpec = field(
        default_factory=lambda: EstimatorSpec("vision", (0.003, 0.003), (0.01, 0.01), (0.01, 0.01))
    )
    px4_traffic: bool = False  # PX4's other onboard-link messages (EVENT, CURRENT_MODE, ...)
    # the airframe (planning/airframes/) a service models to fly this vehicle; "" = the scenario's
    service_airframe: str = ""

    @property
    def attitude_p_gain(self) -> float:
        """MC_ROLL_P of the attitude loop this mock flies (and serves over PARAM_*): a ``sih``
        profile's [px4] table, else the ``ideal`` model's PX4 default (6.5). The service's
        ``vehicle.attitude_p_gain`` must equal it (``avc-lander check`` says so): its attitude lead
        is 1 / this."""
        if self.vehicle_model == "sih":
            return float(self.controller.att_p[0])
        from mav_link.mock.vehicle import Px4Gains

        return float(Px4Gains().att_p[0])

    def with_estimator(self, kind: EstimatorKind) -> MockProfile:
        """The same profile flown with another estimate (``vision`` takes the profile's [vision])."""
        from dataclasses import replace

        if kind == "vision":
            return replace(self, estimator=self.vision)
        if kind == self.estimator.kind:
            return self
        if kind == "truth":
            return replace(self, estimator=EstimatorSpec())
        raise InputError(f"--estimator = {kind!r}: profile {self.name!r} has no [estimator] of kind gps")

    def resolve_estimator(self, choice: str) -> MockProfile:
        """The profile flown with the estimate ``choice`` (one of ESTIMATOR_CHOICES): ``profile``
        is its own [estimator]; ``auto`` (the CLIs' default) is its [vision] where its own is EKF2
        on GPS, else its own. A carrier landing needs both vehicles' estimates in one frame: with
        two independent GPS EKFs the pad's height is known to tenths of a metre and the service
        refuses the terminal descent (``--estimator gps`` shows that)."""
        if choice == "profile":
            return self
        if choice == "auto":
            return self.with_estimator("vision") if self.estimator.kind == "gps" else self
        if choice not in ESTIMATOR_CHOICES:
            raise InputError(f"--estimator = {choice!r}: must be one of {', '.join(ESTIMATOR_CHOICES)}")
        return self.with_estimator(choice)  # type: ignore[arg-type]


def list_profiles() -> list[str]:
    """Names of the shipped profiles."""
    d = resources.files("mav_link.mock") / "profiles"
    return sorted(p.name.removesuffix(".toml") for p in d.iterdir() if p.name.endswith(".toml"))


def load_profile(name_or_path: str) -> MockProfile:
    """A shipped profile by name, or a TOML file by path (InputError on anything invalid)."""
    s = str(name_or_path)
    if s in list_profiles():
        text = (resources.files("mav_link.mock") / "profiles" / f"{s}.toml").read_text()
        return parse_profile(text, s)
    p = Path(s)
    if not p.is_file():
        raise InputError(
            f"--profile {s!r}: no such file and not a shipped name ({', '.join(list_profiles())})"
        )
    try:
        text = p.read_text()
    except OSError as exc:
        raise InputError(f"--profile {s!r}: {exc.strerror}") from None
    return parse_profile(text, p.stem)


def _pair(s: _Section, key: str, default: tuple[float, float], lo: float, hi: float) -> tuple[float, float]:
    v = s.vector(key, 2, default)
    for i, e in enumerate(v):
        if not lo <= e <= hi:
            raise InputError(f"{s.path}.{key}[{i}] = {e:g}: must be in [{lo:g}, {hi:g}]")
    return (v[0], v[1])


def _optional_pair(s: _Section, key: str, default: tuple[float, float] | None) -> tuple[float, float] | None:
    if not s.has(key):
        s.used.add(key)
        return default
    return _pair(s, key, (0.0, 0.0), 0.0, 100.0)


def _triple(
    s: _Section, key: str, default: tuple[float, float, float], lo: float, hi: float, lo_open: bool = False
) -> tuple[float, float, float]:
    v = s.vector(key, 3, default)
    for i, e in enumerate(v):
        if (e <= lo if lo_open else e < lo) or e > hi:
            left = "(" if lo_open else "["
            raise InputError(f"{s.path}.{key}[{i}] = {e:g}: must be in {left}{lo:g}, {hi:g}]")
    return (v[0], v[1], v[2])


def _estimator(s: _Section | None, default: EstimatorSpec) -> EstimatorSpec:
    if s is None:
        return default
    d = default
    kind = s.choice("kind", ("truth", "gps", "vision"), d.kind)
    z_range = _pair(s, "origin_z_range_m", d.origin_z_range_m, -10.0, 10.0)
    if z_range[0] > z_range[1]:
        raise InputError(f"{s.path}.origin_z_range_m = {list(z_range)}: must be [low, high] with low <= high")
    e = EstimatorSpec(
        kind=kind,  # type: ignore[arg-type]
        pos_noise_m=_pair(s, "pos_noise_m", d.pos_noise_m, 0.0, 10.0),
        vel_noise_mps=_pair(s, "vel_noise_mps", d.vel_noise_mps, 0.0, 10.0),
        pos_bias_m=_pair(s, "pos_bias_m", d.pos_bias_m, 0.0, 10.0),
        vel_bias_mps=_pair(s, "vel_bias_mps", d.vel_bias_mps, 0.0, 10.0),
        bias_time_constant_s=s.number("bias_time_constant_s", d.bias_time_constant_s, lo=0.1, hi=3600.0),
        origin_h_std_m=s.number("origin_h_std_m", d.origin_h_std_m, lo=0.0, hi=10.0),
        origin_z_range_m=z_range,
        odometry_pos_std_m=_optional_pair(s, "odometry_pos_std_m", d.odometry_pos_std_m),
        odometry_vel_std_mps=_optional_pair(s, "odometry_vel_std_mps", d.odometry_vel_std_mps),
    )
    s.finish()
    return e


def parse_profile(text: str, name: str) -> MockProfile:
    """Parse and validate a profile's TOML text (``name`` for messages and the default name)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"profile {name!r}: not valid TOML: {exc}") from None
    top = _Section(data, "")
    pname = top.string("name", name)
    desc = top.string("description", "")
    service_airframe = top.string("service_airframe", "")
    veh = top.sub("vehicle")
    assert veh is not None
    model = veh.choice("model", ("ideal", "sih"))
    a = SihAirframe()
    if model == "sih":
        a = SihAirframe(
            mass_kg=veh.number("mass_kg", a.mass_kg, lo=0.0, hi=100.0, lo_open=True),
            inertia_kgm2=_triple(veh, "inertia_kgm2", a.inertia_kgm2, 0.0, 10.0, lo_open=True),
            rotor_thrust_max_n=veh.number(
                "rotor_thrust_max_n", a.rotor_thrust_max_n, lo=0.0, hi=500.0, lo_open=True
            ),
            yaw_torque_max_nm=veh.number(
                "yaw_torque_max_nm", a.yaw_torque_max_nm, lo=0.0, hi=50.0, lo_open=True
            ),
            arm_roll_m=veh.number("arm_roll_m", a.arm_roll_m, lo=0.0, hi=5.0, lo_open=True),
            arm_pitch_m=veh.number("arm_pitch_m", a.arm_pitch_m, lo=0.0, hi=5.0, lo_open=True),
            drag_n_per_mps=veh.number("drag_n_per_mps", a.drag_n_per_mps, lo=0.0, hi=50.0),
            angular_drag_nm_per_radps=veh.number(
                "angular_drag_nm_per_radps", a.angular_drag_nm_per_radps, lo=0.0, hi=10.0
            ),
            motor_time_constant_s=veh.number(
                "motor_time_constant_s", a.motor_time_constant_s, lo=0.0, hi=1.0
            ),
            gravity_mps2=veh.number("gravity_mps2", a.gravity_mps2, lo=9.7, hi=9.9),
            gyro_noise_radps=_triple(veh, "gyro_noise_radps", a.gyro_noise_radps, 0.0, 5.0),
        )
        if 4.0 * a.rotor_thrust_max_n <= a.mass_kg * a.gravity_mps2:
            raise InputError(
                f"vehicle.rotor_thrust_max_n = {a.rotor_thrust_max_n:g}: four rotors cannot lift "
                f"{a.mass_kg:g} kg (need > {a.mass_kg * a.gravity_mps2 / 4.0:.3g} N each)"
            )
    veh.finish()

    px4 = top.sub("px4", required=False)
    c = Px4Controller()
    ld = Px4LandDetector()
    hover: float | None = None
    disarm_land = 2.0
    mode_lag = 0.0
    if px4 is not None:
        c = Px4Controller(
            att_p=(
                px4.number("MC_ROLL_P", c.att_p[0], lo=0.0, hi=12.0),
                px4.number("MC_PITCH_P", c.att_p[1], lo=0.0, hi=12.0),
                px4.number("MC_YAW_P", c.att_p[2], lo=0.0, hi=5.0),
            ),
            yaw_weight=px4.number("MC_YAW_WEIGHT", c.yaw_weight, lo=0.0, hi=1.0),
            rate_max_degps=(
                px4.number("MC_ROLLRATE_MAX", c.rate_max_degps[0], lo=0.0, hi=1800.0, lo_open=True),
                px4.number("MC_PITCHRATE_MAX", c.rate_max_degps[1], lo=0.0, hi=1800.0, lo_open=True),
                px4.number("MC_YAWRATE_MAX", c.rate_max_degps[2], lo=0.0, hi=1800.0, lo_open=True),
            ),
            rate_p=tuple(px4.number(f"MC_{a_}RATE_P", c.rate_p[i], lo=0.0, hi=5.0) for i, a_ in _AX),  # type: ignore[arg-type]
            rate_i=tuple(px4.number(f"MC_{a_}RATE_I", c.rate_i[i], lo=0.0, hi=10.0) for i, a_ in _AX),  # type: ignore[arg-type]
            rate_d=tuple(px4.number(f"MC_{a_}RATE_D", c.rate_d[i], lo=0.0, hi=2.0) for i, a_ in _AX),  # type: ignore[arg-type]
            rate_k=tuple(px4.number(f"MC_{a_}RATE_K", c.rate_k[i], lo=0.01, hi=5.0) for i, a_ in _AX),  # type: ignore[arg-type]
            rate_int_lim=tuple(  # type: ignore[arg-type]
                px4.number(f"MC_{k}_INT_LIM", c.rate_int_lim[i], lo=0.0, hi=10.0)
                for i, k in enumerate(("RR", "PR", "YR"))
            ),
            rate_loop_hz=px4.number("IMU_INTEG_RATE", c.rate_loop_hz, lo=100.0, hi=1000.0),
            gyro_cutoff_hz=px4.number("IMU_GYRO_CUTOFF", c.gyro_cutoff_hz, lo=0.0, hi=1000.0),
            dgyro_cutoff_hz=px4.number("IMU_DGYRO_CUTOFF", c.dgyro_cutoff_hz, lo=0.0, hi=1000.0),
            setpoint_delay_s=px4.number("setpoint_delay_s", c.setpoint_delay_s, lo=0.0, hi=0.5),
        )
        for name_, cut in (("IMU_GYRO_CUTOFF", c.gyro_cutoff_hz), ("IMU_DGYRO_CUTOFF", c.dgyro_cutoff_hz)):
            if cut >= c.rate_loop_hz / 2.0:
                raise InputError(
                    f"px4.{name_} = {cut:g}: must be below half IMU_INTEG_RATE ({c.rate_loop_hz / 2:g} Hz)"
                )
        hover = px4.optional_number("MPC_THR_HOVER", lo=0.1, hi=0.8)
        ld = Px4LandDetector(
            z_vel_max_mps=px4.number("LNDMC_Z_VEL_MAX", ld.z_vel_max_mps, lo=0.0, hi=10.0, lo_open=True),
            xy_vel_max_mps=px4.number("LNDMC_XY_VEL_MAX", ld.xy_vel_max_mps, lo=0.0, hi=10.0, lo_open=True),
            rot_max_degps=px4.number("LNDMC_ROT_MAX", ld.rot_max_degps, lo=0.1, hi=180.0),
            thr_min=px4.number("MPC_THR_MIN", ld.thr_min, lo=0.05, hi=0.5),
            manthr_min=px4.number("MPC_MANTHR_MIN", ld.manthr_min, lo=0.0, hi=1.0),
            detection_time_s=px4.number("land_detection_time_s", ld.detection_time_s, lo=0.03, hi=10.0),
        )
        disarm_land = px4.number("COM_DISARM_LAND", 2.0, lo=-1.0, hi=20.0)
        mode_lag = px4.number("mode_report_lag_s", 0.0, lo=0.0, hi=1.0)
        px4.finish()
    est = _estimator(top.sub("estimator", required=False), EstimatorSpec())
    vis_default = MockProfile(pname, desc).vision
    vis = _estimator(top.sub("vision", required=False), vis_default)
    if vis.kind != "vision":
        raise InputError(f"vision.kind = {vis.kind!r}: must be 'vision' (or left out)")
    lds = top.sub("land_detector", required=False)
    ld_kind = "contact"
    if lds is not None:
        ld_kind = lds.choice("kind", ("contact", "px4"), "contact")
        lds.finish()
    tr = top.sub("traffic", required=False)
    traffic = False
    if tr is not None:
        v = tr.data.get("px4_extra", False)
        tr.used.add("px4_extra")
        if not isinstance(v, bool):
            raise InputError(f"traffic.px4_extra = {v!r}: must be true or false")
        traffic = v
        tr.finish()
    top.finish()
    if model == "ideal" and (ld_kind == "px4"):
        raise InputError("land_detector.kind = 'px4': needs vehicle.model = 'sih' (PX4's thrust and rates)")
    if not math.isfinite(disarm_land):
        raise InputError(f"px4.COM_DISARM_LAND = {disarm_land}: must be finite")
    return MockProfile(
        name=pname,
        description=desc,
        vehicle_model=model,  # type: ignore[arg-type]
        airframe=a,
        controller=c,
        hover_thrust=hover,
        land_detector=ld_kind,  # type: ignore[arg-type]
        land_params=ld,
        disarm_land_s=disarm_land,
        mode_report_lag_s=mode_lag,
        estimator=est,
        vision=vis,
        px4_traffic=traffic,
        service_airframe=service_airframe,
    )


_AX = tuple(enumerate(("ROLL", "PITCH", "YAW")))
