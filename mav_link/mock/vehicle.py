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

import numpy as np
import numpy.typing as npt

from planning.model import (
    NX,
    FloatArray,
    QuadrotorParams,
    dynamics_numpy,
    quat_multiply,
    quat_to_rotmat,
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


def _conj(q: FloatArray) -> FloatArray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _quat_between(a: FloatArray, b: FloatArray) -> FloatArray:
    """Shortest rotation quaternion taking unit vector a onto unit vector b (world frame)."""
    cr = np.cross(a, b)
    dt = float(np.dot(a, b))
    if dt < -1.0 + 1e-9:  # opposite: rotate by pi about any axis orthogonal to a
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return np.array([0.0, *axis])
    q = np.array([1.0 + dt, cr[0], cr[1], cr[2]])
    return np.asarray(q / np.linalg.norm(q), dtype=np.float64)


def _canonical(q: FloatArray) -> FloatArray:
    return q if q[0] >= 0 else -q


def attitude_rate_setpoint(
    q_wxyz: FloatArray, qd_wxyz: FloatArray, gains: Px4Gains, yawrate_ff_radps: float = 0.0
) -> FloatArray:
    """PX4-style attitude P law: (3,) body-rate setpoint (rad/s) from current and desired attitude.

    Tilt (reduced attitude) is corrected first; the yaw part of the error is weighted by
    ``yaw_P / roll_P`` as PX4's AttitudeControl does, so a large yaw error never slows levelling.
    """
    q = q_wxyz / np.linalg.norm(q_wxyz)
    qd = qd_wxyz / np.linalg.norm(qd_wxyz)
    e_z = quat_to_rotmat(q)[:, 2]
    e_z_d = quat_to_rotmat(qd)[:, 2]
    qd_red = quat_multiply(_quat_between(e_z, e_z_d), q)
    if abs(qd_red[1]) > 1 - 1e-5 or abs(qd_red[2]) > 1 - 1e-5:
        qd_use = qd  # 180 deg tilt error: take the full attitude
    else:
        q_mix = _canonical(quat_multiply(_conj(qd_red), qd))
        w = float(np.clip(q_mix[0], -1.0, 1.0))
        z = float(np.clip(q_mix[3], -1.0, 1.0))
        yaw_w = float(np.clip(gains.att_p[2] / gains.att_p[0], 0.0, 1.0))
        qd_use = quat_multiply(
            qd_red,
            np.array([math.cos(yaw_w * math.acos(w)), 0.0, 0.0, math.sin(yaw_w * math.asin(z))]),
        )
    qe = _canonical(quat_multiply(_conj(q), qd_use))
    rate_sp = 2.0 * qe[1:4] * np.asarray(gains.att_p)
    if yawrate_ff_radps != 0.0:
        rate_sp = rate_sp + quat_to_rotmat(q).T[:, 2] * yawrate_ff_radps
    lim = np.asarray(gains.rate_max_radps)
    return np.asarray(np.clip(rate_sp, -lim, lim), dtype=np.float64)


def _desat_gain(u: FloatArray, vec: FloatArray, lo: float, hi: float) -> float:
    """Gain k such that u + k*vec brings the most saturated rotors back inside [lo, hi]."""
    k_min = 0.0
    k_max = 0.0
    for i in range(u.shape[0]):
        if abs(vec[i]) < 1e-12:
            continue
        if u[i] < lo:
            k = (lo - u[i]) / vec[i]
            k_min, k_max = min(k_min, k), max(k_max, k)
        if u[i] > hi:
            k = (hi - u[i]) / vec[i]
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


def _desaturate(u: FloatArray, vec: FloatArray, lo: float, hi: float, reduce_only: bool) -> None:
    """Shift u along vec (in place) to reduce saturation; twice, the second half-strength."""
    for scale in (1.0, 0.5):
        k = scale * _desat_gain(u, vec, lo, hi)
        if reduce_only and k > 0.0:
            return
        u += k * vec


def mix_airmode_disabled(
    wrench_n_nm: FloatArray, m_inv: FloatArray, lo_n: float, hi_n: float
) -> FloatArray:
    """Rotor thrusts (4,) N for ``[T, tau_x, tau_y, tau_z]`` with PX4's airmode-off priorities.

    ``m_inv`` is the inverse of the allocation matrix. Roll/pitch + thrust are mixed first; the
    thrust may only be reduced to make room (never raised: airmode off), then roll and pitch are
    scaled back; yaw is added last and gives way first. The result is clipped to [lo_n, hi_n].
    """
    t, tx, ty, tz = (float(v) for v in wrench_n_nm)
    c_t, c_x, c_y, c_z = m_inv[:, 0], m_inv[:, 1], m_inv[:, 2], m_inv[:, 3]
    u = c_t * t + c_x * tx + c_y * ty
    _desaturate(u, c_t, lo_n, hi_n, reduce_only=True)
    _desaturate(u, c_x, lo_n, hi_n, reduce_only=False)
    _desaturate(u, c_y, lo_n, hi_n, reduce_only=False)
    u += c_z * tz
    _desaturate(u, c_z, lo_n, hi_n, reduce_only=False)
    _desaturate(u, c_z, lo_n, hi_n + 0.15 * (hi_n - lo_n), reduce_only=False)
    _desaturate(u, c_t, lo_n, hi_n, reduce_only=True)
    return np.asarray(np.clip(u, lo_n, hi_n), dtype=np.float64)


@dataclass
class _RateController:
    """Body-rate PID (derivative on measurement) producing body torques (N m)."""

    gains: Px4Gains
    inertia: FloatArray
    integral: FloatArray = field(default_factory=lambda: np.zeros(3))
    prev_rate: FloatArray | None = None

    def reset(self) -> None:
        self.integral = np.zeros(3)
        self.prev_rate = None

    def update(
        self, rate_sp: FloatArray, rate: FloatArray, dt_s: float, freeze_i: bool
    ) -> FloatArray:
        err = rate_sp - rate
        d_rate = np.zeros(3) if self.prev_rate is None else (rate - self.prev_rate) / dt_s
        self.prev_rate = rate.copy()
        kp, ki, kd = (
            np.asarray(g) for g in (self.gains.rate_p, self.gains.rate_i, self.gains.rate_d)
        )
        if not freeze_i:
            lim = np.asarray(self.gains.rate_i_limit)
            self.integral = np.clip(self.integral + ki * err * dt_s, -lim, lim)
        acc = kp * err + self.integral - kd * d_rate
        # torque = J acc + omega x J omega (gyroscopic feed-forward, as a rigid-body inverse)
        return np.asarray(
            self.inertia * acc + np.cross(rate, self.inertia * rate), dtype=np.float64
        )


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
            raise ValueError(
                "hover_thrust_normalized must be in [0.05, 0.95] and dt_s in (0, 0.02]"
            )
        x[6:10] /= np.linalg.norm(x[6:10])
        self.params = params
        self.disturbances = disturbances
        self.hover_thrust_normalized = float(hover_thrust_normalized)
        self.dt_s = float(dt_s)
        self.ground_z_m = float(ground_z_m)
        self.gains = gains or Px4Gains()
        self._rng = rng
        self._true_params = replace(
            params, mass_kg=params.mass_kg * (1.0 + disturbances.mass_error_fraction)
        )
        self._m_inv: FloatArray = np.asarray(
            np.linalg.inv(params.allocation_matrix()), dtype=np.float64
        )
        self._inertia = np.asarray(params.inertia_kgm2, dtype=float)
        self._rate_ctrl = _RateController(self.gains, self._inertia)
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
        w, x, y, z = self._x[6:10]
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        self._x[6:10] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]

    def _rotor_command(self, cmd: AttitudeThrustCommand | None) -> FloatArray:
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
        torque = self._rate_ctrl.update(rate_sp, self._x[10:13], self.dt_s, freeze_i=grounded)
        if grounded:
            self._rate_ctrl.integral = np.zeros(3)  # PX4 resets the rate integrator while landed
        thrust = self.thrust_n_from_normalized(cmd.thrust_normalized)
        # The mixer works in true newtons: the thrust normalization already carries the true scale.
        return mix_airmode_disabled(
            np.array([thrust, *torque]), self._m_inv, p.rotor_thrust_min_n, p.rotor_thrust_max_n
        )

    def _deriv(self, x: FloatArray, u: FloatArray, wind: FloatArray) -> FloatArray:
        xd = dynamics_numpy(x, u, self._true_params)
        c = self.disturbances.drag_coeff_n_per_mps
        if c > 0.0:
            xd[3:6] -= c / self._true_params.mass_kg * (x[3:6] - wind)
        return xd

    def _substep(self, cmd: AttitudeThrustCommand | None) -> None:
        dt = self.dt_s
        d = self.disturbances
        u_cmd = self._rotor_command(cmd)
        u0 = self._u
        if d.motor_time_constant_s > 0.0:
            u1 = u_cmd + (u0 - u_cmd) * math.exp(-dt / d.motor_time_constant_s)
        else:
            u1 = u_cmd.copy()
        if d.gust_std_mps > 0.0:
            a = math.exp(-dt / d.gust_time_constant_s)
            self._gust = a * self._gust + d.gust_std_mps * math.sqrt(1 - a * a) * self._rng.normal(
                0, 1, 3
            )
        wind = self.wind_enu_mps
        t1 = self.t_s + dt
        if self._lock is not None:
            self._u = u1
            self.t_s = t1
            self._apply_lock(t1)
            return
        if self.on_ground:
            r = quat_to_rotmat(self._x[6:10])
            lift = float(r[2, 2] * np.sum(u1))
            if lift <= self._true_params.mass_kg * self._true_params.gravity_mps2:
                self._u = u1
                self.t_s = t1
                self._x[3:6] = 0.0
                self._x[10:13] = 0.0
                self._level_attitude()
                return
            self.on_ground = False
        x = self._x
        um = 0.5 * (u0 + u1)
        k1 = self._deriv(x, u0, wind)
        k2 = self._deriv(x + 0.5 * dt * k1, um, wind)
        k3 = self._deriv(x + 0.5 * dt * k2, um, wind)
        k4 = self._deriv(x + dt * k3, u1, wind)
        xn = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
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
        """Advance by duration_s (rounded to whole dt_s steps, at least one) tracking ``cmd``.

        cmd None = motors at minimum thrust (disarmed / idle).
        """
        if not math.isfinite(duration_s) or duration_s < 0:
            raise ValueError("duration_s must be finite and >= 0")
        n = max(1, round(duration_s / self.dt_s)) if duration_s > 0 else 0
        self.last_command = cmd
        for _ in range(n):
            self._substep(cmd)
