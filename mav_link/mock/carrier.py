"""Carrier simulator (MAVLink system 2): a vehicle that follows a :class:`CarrierMotion` exactly.

Pure numerics, z-up ENU / body FLU. The carrier is flown kinematically (its own autopilot is not
simulated): position, velocity and acceleration come from the motion model; its attitude is the one
a multicopter needs to make that acceleration (body z along ``a + g e_z``) at a fixed heading; body
rates are the finite-difference rate of that attitude. The pad is the carrier point plus a constant
inertial offset.
"""

from __future__ import annotations

import numpy as np

from mav_link.mock.vehicle import fast_quat_from_z_axis
from planning.carrier import CarrierMotion
from planning.model import FloatArray, quat_multiply

_DT_RATE_S = 1e-3


class CarrierSim:
    """Carrier state on the mock's sim clock. ``pad_offset_enu_m`` (3,) pad minus carrier point."""

    def __init__(
        self,
        motion: CarrierMotion,
        pad_offset_enu_m: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        yaw_enu_rad: float = 0.0,
        gravity_mps2: float = 9.81,
    ) -> None:
        self.motion = motion
        self.pad_offset_enu_m = np.asarray(pad_offset_enu_m, dtype=float).reshape(3)
        self.yaw_enu_rad = float(yaw_enu_rad)
        self.gravity_mps2 = float(gravity_mps2)
        self._cache: tuple[float, FloatArray] | None = None

    def _q(self, t_s: float) -> FloatArray:
        a = self.motion.acceleration_mps2(t_s) + np.array([0.0, 0.0, self.gravity_mps2])
        return fast_quat_from_z_axis(a, self.yaw_enu_rad)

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
        return np.concatenate([self.motion.position_m(t_s), self.motion.velocity_mps(t_s), q0, om]).astype(
            np.float64
        )

    def pad_position_m(self, t_s: float) -> FloatArray:
        return np.asarray(self.motion.position_m(t_s) + self.pad_offset_enu_m, dtype=np.float64)

    def pad_velocity_mps(self, t_s: float) -> FloatArray:
        return np.asarray(self.motion.velocity_mps(t_s), dtype=np.float64)

    def pad_state(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """(pad position, pad velocity) ENU at t_s: the shape :meth:`VehicleSim.lock_to` takes."""
        return self.pad_position_m(t_s), self.pad_velocity_mps(t_s)
