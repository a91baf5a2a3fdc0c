"""Vehicle simulator: the shared 6-DoF model flown by a PX4-like attitude controller.

Pure numerics (no sockets, no asyncio). Frames: inertial z-up ENU, body FLU, quaternions [w,x,y,z]
body->ENU, exactly as :mod:`planning.model`. The NED/FRD conversion happens at the mock's MAVLink
edge (:mod:`mav_link.frames`), never here.

What real flight adds to the planner's model, and is simulated here:

* first-order rotor thrust lag (``motor_time_constant_s``) and rotor thrust limits;
* linear aerodynamic drag on the air-relative velocity, with wind = mean + Ornstein-Uhlenbeck gusts;
* a mass error (true mass = nominal * (1 + e)) that the controller does not know;
* sensor noise on the measured state (:meth:`VehicleSim.measured_state`);
* a flat ground at ``ground_z_m`` and an optional lock onto a carrier pad.

The controller copies PX4's multicopter structure: quaternion attitude error with reduced-attitude
(tilt first, yaw weighted) -> body-rate setpoint (P, rate limits MC_*RATE_MAX) -> rate PID ->
torque -> mixer through the inverse of :meth:`QuadrotorParams.allocation_matrix` with rotor limits,
desaturated like PX4's sequential-desaturation mixer with airmode off (thrust may only be reduced,
roll/pitch are kept over yaw).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import lru_cache

import casadi as ca
import numpy as np
import numpy.typing as npt

from planning.geometry import yaw_from_quat
from planning.model import (
    NX,
    FloatArray,
    QuadrotorParams,
    dynamics_function,
    quat_multiply,
    rk4_foh_substeps,
)


@dataclass(frozen=True)
class Disturbances:
    """What real flight adds to the model (SI units, ENU frame)."""

    wind_mean_enu_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0  # Ornstein-Uhlenbeck gusts around the mean (stationary std, per axis)
    gust_time_constant_s: float = 1.0
    drag_coeff_n_per_mps: float = 0.05  # linear aerodynamic drag on air-relative velocity
    motor_time_constant_s: float = 0.03  # first-order rotor thrust lag
    mass_error_fraction: float = 0.0  # true mass = nominal * (1 + this)
    pos_noise_std_m: float = 0.0
    vel_noise_std_mps: float = 0.0
    att_noise_std_rad: float = 0.0
    rate_noise_std_radps: float = 0.0
    latency_s: float = 0.0  # command latency (applied by the sim's / mock's command queue)

    def __post_init__(self) -> None:
        vals = [
            *self.wind_mean_enu_mps,
            self.gust_std_mps,
            self.gust_time_constant_s,
            self.drag_coeff_n_per_mps,
            self.motor_time_constant_s,
            self.mass_error_fraction,
            self.pos_noise_std_m,
            self.vel_noise_std_mps,
            self.att_noise_std_rad,
            self.rate_noise_std_radps,
            self.latency_s,
        ]
        if not all(math.isfinite(v) for v in vals):
            raise ValueError("Disturbances: all values must be finite")
        nonneg = [
            self.gust_std_mps,
            self.drag_coeff_n_per_mps,
            self.motor_time_constant_s,
            self.pos_noise_std_m,
            self.vel_noise_std_mps,
            self.att_noise_std_rad,
            self.rate_noise_std_radps,
            self.latency_s,
        ]
        if min(nonneg) < 0.0 or self.gust_time_constant_s <= 0.0:
            raise ValueError("Disturbances: stds, drag, lag and latency must be >= 0, tau_gust > 0")
        if self.mass_error_fraction <= -0.5:
            raise ValueError("Disturbances: mass_error_fraction must be > -0.5")

    @staticmethod
    def mild() -> Disturbances:
        """Default for ``sim``: light wind + gusts, +3 % mass, small sensor noise, 20 ms latency."""
        return Disturbances(
            wind_mean_enu_mps=(0.5, 0.2, 0.0),
            gust_std_mps=0.3,
            gust_time_constant_s=2.0,
            drag_coeff_n_per_mps=0.05,
            motor_time_constant_s=0.03,
            mass_error_fraction=0.03,
            pos_noise_std_m=0.02,
            vel_noise_std_mps=0.02,
            att_noise_std_rad=0.003,
            rate_noise_std_radps=0.01,
            latency_s=0.02,
        )

    @staticmethod
    def none() -> Disturbances:
        """No wind, no drag, ideal motors (tiny lag kept at 0), exact mass, no noise, no latency."""
        return Disturbances(drag_coeff_n_per_mps=0.0, motor_time_constant_s=0.0)


@dataclass(frozen=True)
class AttitudeThrustCommand:
    """PX4 attitude setpoint in the planner's frames.

    ``q_enu_flu_wxyz`` (4,): desired attitude body(FLU)->ENU; ``thrust_normalized`` in [0, 1] is
    PX4's normalized collective thrust; ``body_rate_flu_radps`` (3,) feed-forward body rates, or
    None for pure attitude mode (SET_ATTITUDE_TARGET type_mask 7).
    """

    q_enu_flu_wxyz: np.ndarray
    thrust_normalized: float
    body_rate_flu_radps: np.ndarray | None = None


@dataclass(frozen=True)
class Px4Gains:
    """PX4 multicopter attitude/rate gains (defaults as PX4's MC_* parameters where they exist).

    Rate-loop gains are expressed as angular acceleration per rate error (1/s, 1/s^2, -), multiplied
    by the nominal inertia to get torque: PX4's own rate gains are in normalized-torque units of its
    airframe, so the numbers cannot be copied one to one.
    """

    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)  # MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    rate_max_radps: tuple[float, float, float] = (
        math.radians(220.0),
        math.radians(220.0),
        math.radians(200.0),
    )  # MC_*RATE_MAX
    rate_p: tuple[float, float, float] = (18.0, 18.0, 10.0)
    rate_i: tuple[float, float, float] = (15.0, 15.0, 5.0)
    rate_d: tuple[float, float, float] = (0.12, 0.12, 0.0)
    rate_i_limit: tuple[float, float, float] = (3.0, 3.0, 3.0)  # |integral term| (rad/s^2)


Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


def _qmul(a: Quat, b: Quat) -> Quat:
    """Hamilton product on plain floats (the controller runs every 2 ms: numpy is too slow here)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _qnorm(q: Quat) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _qconj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def _qcanon(q: Quat) -> Quat:
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])


def _zcol(q: Quat) -> Vec3:
    """Body z axis in the world frame (third column of R(q))."""
    w, x, y, z = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _quat_between(a: Vec3, b: Vec3) -> Quat:
    """Shortest rotation quaternion taking unit vector a onto unit vector b (world frame)."""
    dt = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    if dt < -1.0 + 1e-9:  # opposite: rotate by pi about any axis orthogonal to a
        axis = _cross(a, (1.0, 0.0, 0.0))
        if math.hypot(*axis) < 1e-6:
            axis = _cross(a, (0.0, 1.0, 0.0))
        n = math.hypot(*axis)
        return (0.0, axis[0] / n, axis[1] / n, axis[2] / n)
    cr = _cross(a, b)
    return _qnorm((1.0 + dt, cr[0], cr[1], cr[2]))


def attitude_rate_setpoint(
    q_wxyz: npt.ArrayLike,
    qd_wxyz: npt.ArrayLike,
    gains: Px4Gains,
    yawrate_ff_radps: float = 0.0,
    yaw_weight: float | None = None,
) -> FloatArray:
    """PX4-style attitude P law: (3,) body-rate setpoint (rad/s) from current and desired attitude.

    Tilt (reduced attitude) is corrected first; the yaw part of the error is weighted by
    ``yaw_weight`` (PX4's MC_YAW_WEIGHT; None: ``yaw_P / roll_P``, as v0.1 did), so a large yaw
    error never slows levelling. The gains are applied as given (PX4 divides its MC_YAW_P by the
    weight: pass the divided gain in ``gains.att_p[2]``).
    """
    qa = np.asarray(q_wxyz, dtype=float)
    qb = np.asarray(qd_wxyz, dtype=float)
    q = _qnorm((float(qa[0]), float(qa[1]), float(qa[2]), float(qa[3])))
    qd = _qnorm((float(qb[0]), float(qb[1]), float(qb[2]), float(qb[3])))
    qd_red = _qmul(_quat_between(_zcol(q), _zcol(qd)), q)
    if abs(qd_red[1]) > 1 - 1e-5 or abs(qd_red[2]) > 1 - 1e-5:
        qd_use = qd  # 180 deg tilt error: take the full attitude
    else:
        q_mix = _qcanon(_qmul(_qconj(qd_red), qd))
        w = max(-1.0, min(1.0, q_mix[0]))
        z = max(-1.0, min(1.0, q_mix[3]))
        yaw_w = gains.att_p[2] / gains.att_p[0] if yaw_weight is None else yaw_weight
        yaw_w = max(0.0, min(1.0, yaw_w))
        qd_use = _qmul(qd_red, (math.cos(yaw_w * math.acos(w)), 0.0, 0.0, math.sin(yaw_w * math.asin(z))))
    qe = _qcanon(_qmul(_qconj(q), qd_use))
    rate = [2.0 * qe[i + 1] * gains.att_p[i] for i in range(3)]
    if yawrate_ff_radps != 0.0:  # world z seen in the body frame (third row of R)
        w, x, y, zq = q
        ez_b = (2 * (x * zq - w * y), 2 * (y * zq + w * x), 1 - 2 * (x * x + y * y))
        rate = [rate[i] + ez_b[i] * yawrate_ff_radps for i in range(3)]
    lim = gains.rate_max_radps
    return np.array([max(-lim[i], min(lim[i], rate[i])) for i in range(3)])


def _desat_gain(u: list[float], vec: list[float], lo: float, hi: float) -> float:
    """Gain k such that u + k*vec brings the most saturated rotors back inside [lo, hi]."""
    k_min = 0.0
    k_max = 0.0
    for ui, vi in zip(u, vec, strict=True):
        if abs(vi) < 1e-12:
            continue
        if ui < lo:
            k = (lo - ui) / vi
            k_min, k_max = min(k_min, k), max(k_max, k)
        if ui > hi:
            k = (hi - ui) / vi
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


def _desaturate(u: list[float], vec: list[float], lo: float, hi: float, reduce_only: bool) -> None:
    """Shift u along vec (in place) to reduce saturation; twice, the second half-strength."""
    for scale in (1.0, 0.5):
        k = scale * _desat_gain(u, vec, lo, hi)
        if reduce_only and k > 0.0:
            return
        for i in range(len(u)):
            u[i] += k * vec[i]


def mix_airmode_disabled(
    wrench_n_nm: npt.ArrayLike, m_inv: npt.ArrayLike, lo_n: float, hi_n: float
) -> FloatArray:
    """Rotor thrusts (4,) N for ``[T, tau_x, tau_y, tau_z]`` with PX4's airmode-off priorities.

    ``m_inv`` is the inverse of the allocation matrix. Roll/pitch + thrust are mixed first; the
    thrust may only be reduced to make room (never raised: airmode off), then roll and pitch are
    scaled back; yaw is added last and gives way first. The result is clipped to [lo_n, hi_n].
    """
    t, tx, ty, tz = (float(v) for v in np.asarray(wrench_n_nm, dtype=float))
    mi = np.asarray(m_inv, dtype=float).tolist()
    c_t = [r[0] for r in mi]
    c_x = [r[1] for r in mi]
    c_y = [r[2] for r in mi]
    c_z = [r[3] for r in mi]
    u = [c_t[i] * t + c_x[i] * tx + c_y[i] * ty for i in range(4)]
    if lo_n <= min(u) and max(u) <= hi_n:
        full = [u[i] + c_z[i] * tz for i in range(4)]
        if lo_n <= min(full) and max(full) <= hi_n:
            return np.array(full)  # nothing saturates: every desaturation gain would be 0
    _desaturate(u, c_t, lo_n, hi_n, reduce_only=True)
    _desaturate(u, c_x, lo_n, hi_n, reduce_only=False)
    _desaturate(u, c_y, lo_n, hi_n, reduce_only=False)
    for i in range(4):
        u[i] += c_z[i] * tz
    _desaturate(u, c_z, lo_n, hi_n, reduce_only=False)
    _desaturate(u, c_z, lo_n, hi_n + 0.15 * (hi_n - lo_n), reduce_only=False)
    _desaturate(u, c_t, lo_n, hi_n, reduce_only=True)
    return np.array([max(lo_n, min(hi_n, v)) for v in u])


@dataclass
class _RateController:
    """Body-rate PID (derivative on measurement) producing body torques (N m)."""

    gains: Px4Gains
    inertia: tuple[float, float, float]
    integral: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    prev_rate: tuple[float, float, float] | None = None

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]
        self.prev_rate = None

    def update(
        self, rate_sp: FloatArray, rate_arr: FloatArray, dt_s: float, freeze_i: bool
    ) -> tuple[float, float, float]:
        g = self.gains
        rate = (float(rate_arr[0]), float(rate_arr[1]), float(rate_arr[2]))
        prev = self.prev_rate
        self.prev_rate = rate
        j = self.inertia
        acc = [0.0, 0.0, 0.0]
        for i in range(3):
            err = float(rate_sp[i]) - rate[i]
            d_rate = 0.0 if prev is None else (rate[i] - prev[i]) / dt_s
            if not freeze_i:
                lim = g.rate_i_limit[i]
                self.integral[i] = max(-lim, min(lim, self.integral[i] + g.rate_i[i] * err * dt_s))
            acc[i] = g.rate_p[i] * err + self.integral[i] - g.rate_d[i] * d_rate
        # torque = J acc + omega x J omega (gyroscopic feed-forward, as a rigid-body inverse)
        jw = (j[0] * rate[0], j[1] * rate[1], j[2] * rate[2])
        gyro = _cross(rate, jw)
        return (j[0] * acc[0] + gyro[0], j[1] * acc[1] + gyro[1], j[2] * acc[2] + gyro[2])


@lru_cache(maxsize=32)
def _rk4_function(true_params: QuadrotorParams, drag_coeff: float) -> ca.Function:
    """CasADi ``step(z) -> x_next`` with ``z = [x (13), u0 (4), u1 (4), wind (3), dt]`` (25,): one
    RK4 step of THE shared model (:func:`planning.model.dynamics_function` of the true parameters)
    plus linear drag on the air-relative velocity, the rotor thrusts ramping u0 -> u1 (first-order
    hold). One packed input: the Python -> CasADi call overhead dominates at 500 steps/s."""
    f = dynamics_function(true_params)
    z = ca.SX.sym("z", NX + 4 + 4 + 3 + 1)
    x, u0, u1, wind, dt = z[0:13], z[13:17], z[17:21], z[21:24], z[24]
    k_drag = drag_coeff / true_params.mass_kg

    def rhs(xx: ca.SX, uu: ca.SX) -> ca.SX:
        xd = f(xx, uu)
        drag = ca.vertcat(ca.SX.zeros(3), -k_drag * (xx[3:6] - wind), ca.SX.zeros(7))
        return xd + drag

    xn = rk4_foh_substeps(rhs, x, u0, u1, dt, 1)[-1]
    return ca.Function("mock_rk4", [z], [xn])


class VehicleSim:
    """The simulated lander: true dynamics + PX4-like attitude controller + disturbances.

    ``params`` is the NOMINAL model (what the controller knows); the true mass has the mass error.
    ``x0`` (13,) the initial true state. All randomness comes from ``rng`` (same seed, same run).
    """

    def __init__(
        self,
        params: QuadrotorParams,
        x0: npt.ArrayLike,
        rng: np.random.Generator,
        disturbances: Disturbances,
        hover_thrust_normalized: float = 0.5,
        dt_s: float = 0.002,
        *,
        gains: Px4Gains | None = None,
        ground_z_m: float = 0.0,
    ) -> None:
        x = np.asarray(x0, dtype=float).reshape(-1)
        if x.shape != (NX,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x0 must be a finite ({NX},) state")
        if not (0.05 <= hover_thrust_normalized <= 0.95) or not (0.0 < dt_s <= 0.02):
            raise ValueError("hover_thrust_normalized must be in [0.05, 0.95] and dt_s in (0, 0.02]")
        x[6:10] /= np.linalg.norm(x[6:10])
        self.params = params
        self.disturbances = disturbances
        self.hover_thrust_normalized = float(hover_thrust_normalized)
        self.dt_s = float(dt_s)
        self.ground_z_m = float(ground_z_m)
        self.gains = gains or Px4Gains()
        self._rng = rng
        self._true_params = replace(params, mass_kg=params.mass_kg * (1.0 + disturbances.mass_error_fraction))
        self._rk4 = _rk4_function(self._true_params, float(disturbances.drag_coeff_n_per_mps))
        self._m_inv: FloatArray = np.asarray(np.linalg.inv(params.allocation_matrix()), dtype=np.float64)
        jx, jy, jz = (float(j) for j in params.inertia_kgm2)
        self._rate_ctrl = _RateController(self.gains, (jx, jy, jz))
        self._x = x
        self.t_s = 0.0
        self._u = np.full(4, params.rotor_thrust_min_n)
        self._gust = np.zeros(3)
        if disturbances.gust_std_mps > 0:
            self._gust = rng.normal(0.0, disturbances.gust_std_mps, 3)
        self._lock: Callable[[float], tuple[FloatArray, FloatArray]] | None = None
        self.on_ground = bool(x[2] <= self.ground_z_m + 1e-9 and x[5] <= 0.0)
        if self.on_ground:
            self._x[2] = self.ground_z_m
        else:  # airborne start: rotors already at the hover thrust of the true mass
            self._u = np.full(4, self.thrust_n_from_normalized(self.hover_thrust_normalized) / 4.0)
        self.last_ground_impact_speed_mps = 0.0
        self.last_command: AttitudeThrustCommand | None = None

    # --- read-only views -------------------------------------------------------------------------
    @property
    def true_state(self) -> FloatArray:
        """(13,) copy of the true state."""
        return self._x.copy()

    @property
    def rotor_thrust_n(self) -> FloatArray:
        """(4,) actual (lagged, saturated) rotor thrusts, N."""
        return self._u.copy()

    @property
    def true_mass_kg(self) -> float:
        return self._true_params.mass_kg

    @property
    def wind_enu_mps(self) -> FloatArray:
        """(3,) current wind (mean + gust), ENU."""
        return np.asarray(self.disturbances.wind_mean_enu_mps, dtype=float) + self._gust

    @property
    def locked(self) -> bool:
        """True while the vehicle is held on a carrier pad (see :meth:`lock_to`)."""
        return self._lock is not None

    # --- model pieces ----------------------------------------------------------------------------
    def thrust_n_from_normalized(self, thr: float) -> float:
        """TRUE collective thrust (N) for PX4 normalized thrust ``thr``.

        Linear through zero as PX4's thrust model with THR_MDL_FAC = 0 (thrust proportional to the
        motor command), scaled so that ``thr == hover_thrust_normalized`` makes the TRUE weight;
        monotone, clipped to [4 * T_min, 4 * T_max]. Non-finite input gives the minimum.
        """
        if not math.isfinite(thr):
            thr = 0.0
        weight = self._true_params.mass_kg * self._true_params.gravity_mps2
        t = max(0.0, min(1.0, thr)) / self.hover_thrust_normalized * weight
        p = self.params
        return float(min(max(t, 4.0 * p.rotor_thrust_min_n), 4.0 * p.rotor_thrust_max_n))

    def measured_state(self) -> FloatArray:
        """(13,) true state + sensor noise (position, velocity, attitude as a small turn, rates)."""
        d = self.disturbances
        x = self._x.copy()
        if d.pos_noise_std_m > 0:
            x[0:3] += self._rng.normal(0.0, d.pos_noise_std_m, 3)
        if d.vel_noise_std_mps > 0:
            x[3:6] += self._rng.normal(0.0, d.vel_noise_std_mps, 3)
        if d.att_noise_std_rad > 0:
            dth = self._rng.normal(0.0, d.att_noise_std_rad, 3)
            ang = float(np.linalg.norm(dth))
            if ang > 0:
                dq = np.concatenate([[math.cos(ang / 2)], math.sin(ang / 2) * dth / ang])
                q = quat_multiply(x[6:10], dq)
                x[6:10] = q / np.linalg.norm(q)
        if d.rate_noise_std_radps > 0:
            x[10:13] += self._rng.normal(0.0, d.rate_noise_std_radps, 3)
        return x

    def lock_to(self, pad_state: Callable[[float], tuple[FloatArray, FloatArray]] | None) -> None:
        """Hold the vehicle on a moving pad: ``pad_state(t_s) -> (pos_enu_m, vel_enu_mps)``.

        While locked the translational state follows the pad, the attitude is levelled (yaw kept),
        rates are zero; None releases. The mock decides lift-off (thrust above the true weight).
        """
        self._lock = pad_state
        if pad_state is not None:
            self._apply_lock(self.t_s)
            self._rate_ctrl.reset()

    def _apply_lock(self, t_s: float) -> None:
        assert self._lock is not None
        p, v = self._lock(t_s)
        self._x[0:3] = p
        self._x[3:6] = v
        self._level_attitude()
        self._x[10:13] = 0.0

    def _level_attitude(self) -> None:
        yaw = yaw_from_quat(self._x[6:10])
        self._x[6:10] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]

    def _rotor_command(self, cmd: AttitudeThrustCommand | None, dt: float) -> FloatArray:
        p = self.params
        if cmd is None:
            self._rate_ctrl.reset()
            return np.full(4, p.rotor_thrust_min_n)
        q = self._x[6:10]
        qd = np.asarray(cmd.q_enu_flu_wxyz, dtype=float)
        if qd.shape != (4,) or not np.all(np.isfinite(qd)) or np.linalg.norm(qd) < 1e-6:
            qd = q.copy()
        rate_sp = attitude_rate_setpoint(q, qd, self.gains)
        if cmd.body_rate_flu_radps is not None:
            ff = np.asarray(cmd.body_rate_flu_radps, dtype=float)
            if ff.shape == (3,) and np.all(np.isfinite(ff)):
                lim = np.asarray(self.gains.rate_max_radps)
                rate_sp = np.clip(rate_sp + ff, -lim, lim)
        grounded = self.on_ground or self.locked
        torque = self._rate_ctrl.update(rate_sp, self._x[10:13], dt, freeze_i=grounded)
        if grounded:
            self._rate_ctrl.integral = [0.0, 0.0, 0.0]  # PX4 resets the rate integrator when landed
        thrust = self.thrust_n_from_normalized(cmd.thrust_normalized)
        # The mixer works in true newtons: the thrust normalization already carries the true scale.
        return mix_airmode_disabled(
            np.array([thrust, *torque]), self._m_inv, p.rotor_thrust_min_n, p.rotor_thrust_max_n
        )

    def _integrate(self, u0: FloatArray, u1: FloatArray, wind: FloatArray, dt: float) -> FloatArray:
        z = np.concatenate([self._x, u0, u1, wind, (dt,)])
        out = self._rk4(z)
        return np.asarray(out.full(), dtype=np.float64).reshape(-1)

    def _substep(self, cmd: AttitudeThrustCommand | None, dt: float) -> None:
        d = self.disturbances
        u_cmd = self._rotor_command(cmd, dt)
        u0 = self._u
        if d.motor_time_constant_s > 0.0:
            u1 = u_cmd + (u0 - u_cmd) * math.exp(-dt / d.motor_time_constant_s)
        else:
            u1 = u_cmd.copy()
        if d.gust_std_mps > 0.0:
            a = math.exp(-dt / d.gust_time_constant_s)
            self._gust = a * self._gust + d.gust_std_mps * math.sqrt(1 - a * a) * self._rng.normal(0, 1, 3)
        wind = self.wind_enu_mps
        t1 = self.t_s + dt
        if self._lock is not None:
            self._u = u1
            self.t_s = t1
            self._apply_lock(t1)
            return
        if self.on_ground:
            qx, qy = float(self._x[7]), float(self._x[8])
            lift = (1 - 2 * (qx * qx + qy * qy)) * float(np.sum(u1))
            if lift <= self._true_params.mass_kg * self._true_params.gravity_mps2:
                self._u = u1
                self.t_s = t1
                self._x[3:6] = 0.0
                self._x[10:13] = 0.0
                self._level_attitude()
                return
            self.on_ground = False
        xn = self._integrate(u0, u1, wind, dt)
        xn[6:10] /= np.linalg.norm(xn[6:10])
        if xn[2] <= self.ground_z_m and xn[5] <= 0.0:
            self.last_ground_impact_speed_mps = float(np.linalg.norm(xn[3:6]))
            xn[2] = self.ground_z_m
            xn[3:6] = 0.0
            xn[10:13] = 0.0
            self._x = xn
            self._level_attitude()
            self.on_ground = True
        else:
            self._x = xn
        self._u = u1
        self.t_s = t1

    def step(self, duration_s: float, cmd: AttitudeThrustCommand | None) -> None:
        """Advance by exactly ``duration_s`` (whole dt_s steps, then one shorter step for any
        remainder) tracking ``cmd``; cmd None = motors at minimum thrust (disarmed / idle)."""
        if not math.isfinite(duration_s) or duration_s < 0:
            raise ValueError("duration_s must be finite and >= 0")
        self.last_command = cmd
        t_end = self.t_s + duration_s
        while t_end - self.t_s > 1e-9:
            dt = min(self.dt_s, t_end - self.t_s)
            self._substep(cmd, dt)
        self.t_s = t_end if duration_s > 0 else self.t_s
