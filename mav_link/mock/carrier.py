"""Carrier simulator (MAVLink system 2): a vehicle that follows a :class:`CarrierMotion`.

Pure numerics, z-up ENU / body FLU. The carrier is flown kinematically (its own autopilot is not
simulated): position, velocity and acceleration come from the motion model, optionally plus a
smooth random deviation (a real carrier lags and wanders off its reference: the recorded PX4
carrier flew its 1.5 m circle with 0.29 m mean radius error); its attitude is the one a multicopter
needs to make that acceleration (body z along ``a + g e_z``) at a fixed heading; body rates are the
finite-difference rate of that attitude. The pad is the carrier point plus a constant offset.
"""

from __future__ import annotations

import math

import numpy as np

from planning.carrier import CarrierMotion
from planning.model import FloatArray, quat_from_z_axis, quat_multiply

_DT_RATE_S = 1e-3
_N_WAVES = 6


class CarrierSim:
    """Carrier state on the mock's sim clock.

    ``pad_offset_enu_m`` (3,): pad minus carrier point. ``deviation_std_m``: RMS of the horizontal
    deviation from ``motion`` (per axis, m), a sum of sinusoids with random phases and periods of
    2..20 s (smooth: the velocity and acceleration are its exact derivatives); 0 = exactly on the
    reference. ``rng`` draws the waves (required when the deviation is on).
    """

    def __init__(
        self,
        motion: CarrierMotion,
        pad_offset_enu_m: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        yaw_enu_rad: float = 0.0,
        gravity_mps2: float = 9.81,
        deviation_std_m: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        if not (math.isfinite(deviation_std_m) and deviation_std_m >= 0.0):
            raise ValueError("deviation_std_m must be finite and >= 0")
        self.motion = motion
        self.pad_offset_enu_m = np.asarray(pad_offset_enu_m, dtype=float).reshape(3)
        self.yaw_enu_rad = float(yaw_enu_rad)
        self.gravity_mps2 = float(gravity_mps2)
        self.deviation_std_m = float(deviation_std_m)
        self._cache: tuple[float, FloatArray] | None = None
        self._waves: tuple[FloatArray, FloatArray, FloatArray] | None = None
        if deviation_std_m > 0.0:
            g = rng if rng is not None else np.random.default_rng(0)
            omega = 2 * math.pi / g.uniform(2.0, 20.0, (2, _N_WAVES))
            phase = g.uniform(0.0, 2 * math.pi, (2, _N_WAVES))
            w = g.uniform(0.5, 1.0, (2, _N_WAVES))
            # RMS of sum a_k sin(.) is sqrt(sum a_k^2 / 2): scale to deviation_std_m per axis
            amp = w * deviation_std_m / np.sqrt(0.5 * np.sum(w * w, axis=1, keepdims=True))
            self._waves = (amp, omega, phase)

    def deviation_m(self, t_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(position, velocity, acceleration) (3,) of the deviation from the reference at t_s."""
        z = np.zeros(3)
        if self._waves is None:
            return z, z.copy(), z.copy()
        amp, om, ph = self._waves
        arg = om * t_s + ph
        p = np.array([*np.sum(amp * np.sin(arg), axis=1), 0.0])
        v = np.array([*np.sum(amp * om * np.cos(arg), axis=1), 0.0])
        a = np.array([*np.sum(-amp * om * om * np.sin(arg), axis=1), 0.0])
        return p, v, a

    def position_m(self, t_s: float) -> FloatArray:
        return np.asarray(self.motion.position_m(t_s) + self.deviation_m(t_s)[0], dtype=np.float64)

    def velocity_mps(self, t_s: float) -> FloatArray:
        return np.asarray(self.motion.velocity_mps(t_s) + self.deviation_m(t_s)[1], dtype=np.float64)

    def acceleration_mps2(self, t_s: float) -> FloatArray:
        return np.asarray(self.motion.acceleration_mps2(t_s) + self.deviation_m(t_s)[2], dtype=np.float64)

    def _q(self, t_s: float) -> FloatArray:
        a = self.acceleration_mps2(t_s) + np.array([0.0, 0.0, self.gravity_mps2])
        return quat_from_z_axis(a, self.yaw_enu_rad)

    def state(self, t_s: float) -> FloatArray:
        """(13,) carrier state [p, v, q (FLU->ENU), omega (body FLU)] at sim time t_s (a copy)."""
        if self._cache is not None and self._cache[0] == t_s:
            return self._cache[1].copy()  # several telemetry streams ask at the same instant
        q0 = self._q(t_s)
        q1 = self._q(t_s + _DT_RATE_S)
        if float(np.dot(q0, q1)) < 0:
            q1 = -q1
        # omega_body = 2 * vec(conj(q0) * dq/dt)
        dq = (q1 - q0) / _DT_RATE_S
        conj = np.array([q0[0], -q0[1], -q0[2], -q0[3]])
        om = 2.0 * quat_multiply(conj, dq)[1:4]
        x = np.concatenate([self.position_m(t_s), self.velocity_mps(t_s), q0, om]).astype(np.float64)
        self._cache = (t_s, x)
        return x.copy()

    def pad_position_m(self, t_s: float) -> FloatArray:
        return np.asarray(self.position_m(t_s) + self.pad_offset_enu_m, dtype=np.float64)

    def pad_velocity_mps(self, t_s: float) -> FloatArray:
        return self.velocity_mps(t_s)

    def pad_state(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """(pad position, pad velocity) ENU at t_s: the shape :meth:`VehicleSim.lock_to` takes."""
        return self.pad_position_m(t_s), self.pad_velocity_mps(t_s)
