"""The ``px4-sih`` vehicle: a quad-X rigid body like PX4's SIH, flown by PX4's attitude and rate loops.

Pure numerics (no I/O). Frames: world ENU, body FLU, quaternions [w,x,y,z] body->ENU (as
:mod:`planning.model`); PX4's FRD conventions are translated once, in the rotor table below.
Written from what PX4's source does (main 02e73e3b), not copied:

* **Rotors** (SIH): rotor ``i`` pushes ``T_max * u_i`` N along body z, ``u_i`` in [0, 1] following
  its command with a first-order lag ``tau``; torques ``L_roll * T_max * sum(y_i u_i)``,
  ``-L_pitch * T_max * sum(x_i u_i)`` and ``Q_max * sum(s_i u_i)`` for the quad-X layout of
  ``sihsim_quadx`` (CA_ROTOR*_PX/PY/KM); linear drag ``-KDV (v - wind)`` and an angular damper
  ``-KDW w``. On the ground (below ``ground_z_m`` with the net force pointing down) all forces are
  cancelled but not the torques: like SIH, a vehicle on the ground can tilt and rock when tilt is
  commanded, and lifts off as soon as the net force points up.
* **Controller** (PX4), at the rate loop's rate (250 Hz in SITL): attitude P with
  reduced-attitude priority and MC_YAW_WEIGHT (PX4 divides MC_YAW_P by the weight) -> rate
  setpoint limited to MC_*RATE_MAX -> rate PID in normalized torque (P and I on the rate error, D on
  the filtered angular acceleration, K times all three, the I term scaled down at large errors and
  frozen while landed) -> PX4's normalized allocation for a quad X (thrust 1 per rotor, roll and
  pitch columns of norm sqrt(2), yaw 1) with the airmode-off sequential desaturation
  (:func:`mav_link.mock.vehicle.mix_airmode_disabled`). Gyro: SIH's noise while the motors run,
  2nd-order Butterworth at IMU_GYRO_CUTOFF; the D term's derivative filtered at IMU_DGYRO_CUTOFF.
* **Thrust interface**: SET_ATTITUDE_TARGET's normalized thrust goes straight to the rotors (no
  tilt compensation, no hover scaling): thrust 0.5 on 1 kg with 4 x 5 N makes 10 N and climbs.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from mav_link.mock.profile import Px4Controller, SihAirframe
from mav_link.mock.vehicle import (
    AttitudeThrustCommand,
    Disturbances,
    Px4Gains,
    attitude_rate_setpoint,
    mix_airmode_disabled,
)
from planning.model import NX, FloatArray, quat_multiply

# sihsim_quadx rotors in body FLU: x forward, y left (PX4's CA_ROTOR*_PX/PY are FRD: y right) and
# the sign of each rotor's yaw torque about FLU z (PX4's CA_ROTOR*_KM: +0.05, +0.05, -0.05, -0.05
# in FRD, i.e. the opposite about FLU z).
ROTOR_X = (1.0, -1.0, 1.0, -1.0)
ROTOR_Y = (-1.0, 1.0, 1.0, -1.0)
ROTOR_YAW = (-1.0, -1.0, 1.0, 1.0)
_RP = math.sqrt(0.5)


def normalized_mix() -> FloatArray:
    """(4, 4) rotor commands per [thrust, tau_x, tau_y, tau_z] in PX4's normalized units (FLU).

    The pseudo-inverse of the quad-X effectiveness, scaled as PX4's ControlAllocationPseudoInverse
    does: thrust column all ones, roll and pitch columns scaled to an RMS of sqrt(2) over their
    non-zero entries (entries +-1/sqrt(2)), yaw column to a maximum of 1.
    """
    return np.array(
        [[1.0, _RP * ROTOR_Y[i], -_RP * ROTOR_X[i], ROTOR_YAW[i]] for i in range(4)], dtype=np.float64
    )


class _Biquad:
    """2nd-order Butterworth low-pass (bilinear transform), one channel; cutoff 0 = pass-through."""

    def __init__(self, sample_hz: float, cutoff_hz: float) -> None:
        self.on = cutoff_hz > 0.0
        self.z1 = self.z2 = 0.0
        if not self.on:
            self.b0 = 1.0
            self.b1 = self.b2 = self.a1 = self.a2 = 0.0
            return
        k = math.tan(math.pi * cutoff_hz / sample_hz)
        q = math.sqrt(2.0)
        c = 1.0 + q * k + k * k
        self.b0 = k * k / c
        self.b1 = 2.0 * self.b0
        self.b2 = self.b0
        self.a1 = 2.0 * (k * k - 1.0) / c
        self.a2 = (1.0 - q * k + k * k) / c

    def reset(self, value: float) -> None:
        """Settle the filter on a constant input ``value``."""
        dc = 1.0 + self.a1 + self.a2
        self.z1 = self.z2 = value / dc if self.on and dc != 0.0 else 0.0

    def apply(self, x: float) -> float:
        if not self.on:
            return x
        w = x - self.a1 * self.z1 - self.a2 * self.z2
        y = self.b0 * w + self.b1 * self.z1 + self.b2 * self.z2
        self.z2, self.z1 = self.z1, w
        return y


class SihVehicleSim:
    """The simulated SIH lander, with the same interface as :class:`mav_link.mock.vehicle.VehicleSim`.

    ``x0`` (13,) initial true state; ``disturbances`` supplies wind, gusts, mass error, attitude /
    rate noise of the reported state and latency (its drag and motor lag are ignored: the airframe
    has its own); ``gyro_noise_scale`` scales SIH's gyro noise (0 = none). ``dt_s`` is the rate-loop
    period (1 / IMU_INTEG_RATE); physics runs in two substeps of it.
    """

    def __init__(
        self,
        airframe: SihAirframe,
        controller: Px4Controller,
        x0: npt.ArrayLike,
        rng: np.random.Generator,
        disturbances: Disturbances,
        *,
        ground_z_m: float = 0.0,
        gyro_noise_scale: float = 1.0,
    ) -> None:
        x = np.asarray(x0, dtype=float).reshape(-1)
        if x.shape != (NX,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x0 must be a finite ({NX},) state")
        if not (math.isfinite(gyro_noise_scale) and gyro_noise_scale >= 0.0):
            raise ValueError("gyro_noise_scale must be finite and >= 0")
        x[6:10] /= np.linalg.norm(x[6:10])
        self.airframe = airframe
        self.controller = controller
        self.disturbances = disturbances
        self.dt_s = 1.0 / controller.rate_loop_hz
        self.ground_z_m = float(ground_z_m)
        self.gyro_noise_scale = float(gyro_noise_scale)
        self._rng = rng
        self._mass = airframe.mass_kg * (1.0 + disturbances.mass_error_fraction)
        self._mix = normalized_mix()
        c = controller
        self._gains = Px4Gains(
            att_p=(c.att_p[0], c.att_p[1], c.att_p[2] / c.yaw_weight if c.yaw_weight > 1e-4 else c.att_p[2]),
            rate_max_radps=(
                math.radians(c.rate_max_degps[0]),
                math.radians(c.rate_max_degps[1]),
                math.radians(c.rate_max_degps[2]),
            ),
        )
        self._kp = [c.rate_p[i] * c.rate_k[i] for i in range(3)]
        self._ki = [c.rate_i[i] * c.rate_k[i] for i in range(3)]
        self._kd = [c.rate_d[i] * c.rate_k[i] for i in range(3)]
        fs = c.rate_loop_hz
        self._gyro_lpf = [_Biquad(fs, c.gyro_cutoff_hz) for _ in range(3)]
        self._dgyro_lpf = [_Biquad(fs, c.dgyro_cutoff_hz) for _ in range(3)]
        self._integral = [0.0, 0.0, 0.0]
        self._w_filt = [0.0, 0.0, 0.0]
        self._w_prev: list[float] | None = None
        self._u = [0.0, 0.0, 0.0, 0.0]  # rotor states in [0, 1]
        self._u_cmd = [0.0, 0.0, 0.0, 0.0]
        self._x = x
        self.t_s = 0.0
        self._gust = np.zeros(3)
        if disturbances.gust_std_mps > 0:
            self._gust = rng.normal(0.0, disturbances.gust_std_mps, 3)
        self._lock: Callable[[float], tuple[FloatArray, FloatArray]] | None = None
        self.on_ground = bool(x[2] <= self.ground_z_m + 1e-9 and x[5] <= 0.0)
        if self.on_ground:
            self._x[2] = self.ground_z_m
            self._x[3:6] = 0.0
        else:  # airborne start: rotors at the true hover
            h = self.hover_command()
            self._u = [h, h, h, h]
        self.landed_for_integrator = self.on_ground  # the world sets it from its land detector
        self.last_ground_impact_speed_mps = 0.0
        self.last_command: AttitudeThrustCommand | None = None
        self._specific_force = np.array([0.0, 0.0, airframe.gravity_mps2])
        self._next_ctrl_s = 0.0

    # --- read-only views -------------------------------------------------------------------------
    @property
    def true_state(self) -> FloatArray:
        """(13,) copy of the true state."""
        return self._x.copy()

    @property
    def rotor_thrust_n(self) -> FloatArray:
        """(4,) rotor thrusts (N), PX4's motor order."""
        return np.array([self.airframe.rotor_thrust_max_n * u for u in self._u])

    @property
    def rotor_commands(self) -> FloatArray:
        """(4,) the mixer's last outputs in [0, 1] (before the motor lag)."""
        return np.array(self._u_cmd)

    @property
    def true_mass_kg(self) -> float:
        return self._mass

    @property
    def wind_enu_mps(self) -> FloatArray:
        return np.asarray(self.disturbances.wind_mean_enu_mps, dtype=float) + self._gust

    @property
    def locked(self) -> bool:
        return self._lock is not None

    @property
    def gyro_filtered_flu_radps(self) -> FloatArray:
        """(3,) the body rates PX4's controllers and land detector see (noisy, filtered), FLU."""
        return np.array(self._w_filt)

    @property
    def specific_force_enu_mps2(self) -> FloatArray:
        """(3,) what an accelerometer measures (world frame): acceleration minus gravity."""
        return self._specific_force.copy()

    def hover_command(self) -> float:
        """Normalized thrust that holds the TRUE weight (0.49 for SIH's 1 kg on 4 x 5 N)."""
        return self._mass * self.airframe.gravity_mps2 / (4.0 * self.airframe.rotor_thrust_max_n)

    def thrust_n_from_normalized(self, thr: float) -> float:
        """Collective thrust (N) for normalized thrust ``thr``: ``4 T_max thr`` (thr clipped to
        [0, 1]; non-finite -> 0)."""
        if not math.isfinite(thr):
            thr = 0.0
        return 4.0 * self.airframe.rotor_thrust_max_n * max(0.0, min(1.0, thr))

    def measured_state(self) -> FloatArray:
        """(13,) true state with the white noise of ``disturbances`` and the filtered gyro rates
        (the EKF-like position / velocity errors are :mod:`mav_link.mock.estimator`'s)."""
        d = self.disturbances
        x = self._x.copy()
        if d.pos_noise_std_m > 0:  # estimator kind "truth": white noise only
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
        x[10:13] = self._w_filt
        return x

    def lock_to(self, pad_state: Callable[[float], tuple[FloatArray, FloatArray]] | None) -> None:
        """Ride a pad: translation follows ``pad_state(t) -> (pos, vel)``; rotation stays free (as
        SIH's ground); None releases (the world decides lift-off)."""
        self._lock = pad_state
        if pad_state is not None:
            p, v = pad_state(self.t_s)
            self._x[0:3] = p
            self._x[3:6] = v

    # --- controller --------------------------------------------------------------------------------
    def _gyro(self) -> None:
        w = self._x[10:13]
        running = sum(self._u) > 1e-6
        sd = self.airframe.gyro_noise_radps if running else (0.01, 0.01, 0.01)
        k = self.gyro_noise_scale
        meas = [
            float(w[i]) + (k * sd[i] * float(self._rng.standard_normal()) if k > 0 else 0.0) for i in range(3)
        ]
        self._w_filt = [self._gyro_lpf[i].apply(meas[i]) for i in range(3)]

    def _control(self, cmd: AttitudeThrustCommand | None) -> None:
        dt = self.dt_s
        self._gyro()
        w = self._w_filt
        prev = self._w_prev
        self._w_prev = list(w)
        acc = [0.0, 0.0, 0.0] if prev is None else [(w[i] - prev[i]) / dt for i in range(3)]
        acc_f = [self._dgyro_lpf[i].apply(acc[i]) for i in range(3)]
        if cmd is None:  # disarmed: motors off, integrators reset
            self._integral = [0.0, 0.0, 0.0]
            self._u_cmd = [0.0, 0.0, 0.0, 0.0]
            return
        q = self._x[6:10]
        qd = np.asarray(cmd.q_enu_flu_wxyz, dtype=float)
        if qd.shape != (4,) or not np.all(np.isfinite(qd)) or np.linalg.norm(qd) < 1e-6:
            qd = q.copy()
        rate_sp = attitude_rate_setpoint(q, qd, self._gains, yaw_weight=self.controller.yaw_weight)
        if cmd.body_rate_flu_radps is not None:
            ff = np.asarray(cmd.body_rate_flu_radps, dtype=float)
            if ff.shape == (3,) and np.all(np.isfinite(ff)):
                lim = np.asarray(self._gains.rate_max_radps)
                rate_sp = np.clip(rate_sp + ff, -lim, lim)
        torque = [0.0, 0.0, 0.0]
        landed = self.landed_for_integrator
        for i in range(3):
            err = float(rate_sp[i]) - w[i]
            torque[i] = self._kp[i] * err + self._integral[i] - self._kd[i] * acc_f[i]
            if not landed:
                i_factor = err / math.radians(400.0)
                i_factor = max(0.0, 1.0 - i_factor * i_factor)
                i_lim = self.controller.rate_int_lim[i]
                self._integral[i] = max(
                    -i_lim, min(i_lim, self._integral[i] + i_factor * self._ki[i] * err * dt)
                )
        thr = cmd.thrust_normalized if math.isfinite(cmd.thrust_normalized) else 0.0
        thr = max(0.0, min(1.0, thr))
        u = mix_airmode_disabled(np.array([thr, *torque]), self._mix, 0.0, 1.0)
        self._u_cmd = [float(v) for v in u]

    # --- physics -----------------------------------------------------------------------------------
    def _physics(self, dt: float) -> None:
        a = self.airframe
        tau = a.motor_time_constant_s
        k = 1.0 - math.exp(-dt / tau) if tau > 0 else 1.0
        u = self._u
        for i in range(4):
            u[i] += (self._u_cmd[i] - u[i]) * k
        tmax = a.rotor_thrust_max_n
        thrust = tmax * (u[0] + u[1] + u[2] + u[3])
        wx, wy, wz = (float(v) for v in self._x[10:13])
        tx = a.arm_roll_m * tmax * sum(ROTOR_Y[i] * u[i] for i in range(4)) - a.angular_drag_nm_per_radps * wx
        ty = (
            -a.arm_pitch_m * tmax * sum(ROTOR_X[i] * u[i] for i in range(4))
            - a.angular_drag_nm_per_radps * wy
        )
        tz = (
            a.yaw_torque_max_nm * sum(ROTOR_YAW[i] * u[i] for i in range(4))
            - a.angular_drag_nm_per_radps * wz
        )
        qw, qx, qy, qz = (float(v) for v in self._x[6:10])
        zb = (2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy))
        d = self.disturbances
        if d.gust_std_mps > 0.0:
            g = math.exp(-dt / d.gust_time_constant_s)
            self._gust = g * self._gust + d.gust_std_mps * math.sqrt(1 - g * g) * self._rng.normal(0, 1, 3)
        wind = self.wind_enu_mps
        v = self._x[3:6]
        m = self._mass
        f = [thrust * zb[i] - a.drag_n_per_mps * (float(v[i]) - float(wind[i])) for i in range(3)]
        f[2] -= m * a.gravity_mps2
        self._specific_force = np.array([f[0] / m, f[1] / m, f[2] / m + a.gravity_mps2])
        t1 = self.t_s + dt
        if self._lock is not None:
            p_pad, v_pad = self._lock(t1)
            # resting on the pad, the accelerometer reads the pad's acceleration plus the pad's
            # reaction against gravity, not the rotors' thrust alone (which at the settle thrust
            # 0.085 read 1.7 m/s^2: PX4's land detector took that for free fall and never landed)
            a_pad = (np.asarray(v_pad, dtype=float) - v) / dt if dt > 0 else np.zeros(3)
            self._specific_force = a_pad + np.array([0.0, 0.0, a.gravity_mps2])
            self._x[0:3] = p_pad
            self._x[3:6] = v_pad
        elif self.on_ground and f[2] <= 0.0:
            self._x[3:6] = 0.0  # the ground cancels every force (not the torques)
            self._x[2] = self.ground_z_m
            self._specific_force = np.array([0.0, 0.0, a.gravity_mps2])
        else:
            self.on_ground = False
            vn = [float(v[i]) + f[i] / m * dt for i in range(3)]
            pn = [float(self._x[i]) + 0.5 * (float(v[i]) + vn[i]) * dt for i in range(3)]
            if pn[2] <= self.ground_z_m and vn[2] <= 0.0:
                self.last_ground_impact_speed_mps = math.sqrt(vn[0] ** 2 + vn[1] ** 2 + vn[2] ** 2)
                pn[2] = self.ground_z_m
                vn = [0.0, 0.0, 0.0]
                self.on_ground = True
            self._x[0:3] = pn
            self._x[3:6] = vn
        # rotation (free on the ground too): Euler's equations with the diagonal inertia
        jx, jy, jz = a.inertia_kgm2
        dwx = (tx - (jz - jy) * wy * wz) / jx
        dwy = (ty - (jx - jz) * wz * wx) / jy
        dwz = (tz - (jy - jx) * wx * wy) / jz
        lim = 6.0 * math.pi
        wn = (
            max(-lim, min(lim, wx + dwx * dt)),
            max(-lim, min(lim, wy + dwy * dt)),
            max(-lim, min(lim, wz + dwz * dt)),
        )
        ang = math.sqrt(wn[0] ** 2 + wn[1] ** 2 + wn[2] ** 2) * dt
        if ang > 0.0:
            s = math.sin(ang / 2) / (ang / dt)
            dq = (math.cos(ang / 2), wn[0] * s, wn[1] * s, wn[2] * s)
            q = (
                qw * dq[0] - qx * dq[1] - qy * dq[2] - qz * dq[3],
                qw * dq[1] + qx * dq[0] + qy * dq[3] - qz * dq[2],
                qw * dq[2] - qx * dq[3] + qy * dq[0] + qz * dq[1],
                qw * dq[3] + qx * dq[2] - qy * dq[1] + qz * dq[0],
            )
            n = math.sqrt(sum(c * c for c in q))
            self._x[6:10] = [c / n for c in q]
        self._x[10:13] = wn
        self.t_s = t1

    def step(self, duration_s: float, cmd: AttitudeThrustCommand | None) -> None:
        """Advance by ``duration_s`` tracking ``cmd`` (None = disarmed): the controller runs every
        rate-loop period, physics in two substeps of it."""
        if not math.isfinite(duration_s) or duration_s < 0:
            raise ValueError("duration_s must be finite and >= 0")
        self.last_command = cmd
        t_end = self.t_s + duration_s
        half = 0.5 * self.dt_s
        while t_end - self.t_s > 1e-9:
            if self.t_s + 1e-9 >= self._next_ctrl_s:
                self._control(cmd)
                self._next_ctrl_s += self.dt_s
                if self._next_ctrl_s < self.t_s:
                    self._next_ctrl_s = self.t_s + self.dt_s
            self._physics(min(half, t_end - self.t_s, max(self._next_ctrl_s - self.t_s, 1e-6)))
        self.t_s = t_end
