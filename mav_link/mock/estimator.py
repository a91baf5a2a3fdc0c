"""EKF-like errors of a vehicle's reported position and velocity (pure numerics, world ENU, SI).

PX4's EKF2 with GPS does not report the truth plus white noise: its local origin is not the
ground (PX4-SITL.md: the ground read -0.50 .. +0.23 m in local z across starts), its error drifts
slowly, and two vehicles' EKFs err independently, so a carrier's pad seen through the global path
disagrees with the lander's own height by tenths of a metre. :class:`EstimateErrors` draws, per
vehicle and from its own seeded generator:

* a constant origin error: horizontal N(0, ``origin_h_std_m``) per axis, vertical uniform in
  ``origin_z_range_m`` (the ground's local height; ENU z up, so a negative draw puts the ground
  below local z = 0);
* a slowly varying bias of position and of velocity: Ornstein-Uhlenbeck processes with stationary
  std ``pos_bias_m`` / ``vel_bias_mps`` and time constant ``bias_time_constant_s``;
* white noise ``pos_noise_m`` / ``vel_noise_mps``.

Pairs are (horizontal per axis, vertical). The error is added to the true state in the vehicle's
local frame; its global position is derived from that local estimate and an exact published
origin, so both paths carry the same error (as PX4's do).
"""

from __future__ import annotations

import math

import numpy as np

from mav_link.mock.profile import EstimatorSpec
from planning.model import FloatArray


class EstimateErrors:
    """Errors of one vehicle's estimate. ``noise_scale`` scales the white noise only (``--noise``)."""

    def __init__(self, spec: EstimatorSpec, rng: np.random.Generator, noise_scale: float = 1.0) -> None:
        if not (math.isfinite(noise_scale) and noise_scale >= 0.0):
            raise ValueError("noise_scale must be finite and >= 0")
        self.spec = spec
        self._rng = rng
        self._noise_scale = float(noise_scale)
        h, v = spec.pos_bias_m
        self._pos_bias_std = np.array([h, h, v])
        h, v = spec.vel_bias_mps
        self._vel_bias_std = np.array([h, h, v])
        h, v = spec.pos_noise_m
        self._pos_noise = np.array([h, h, v]) * self._noise_scale
        h, v = spec.vel_noise_mps
        self._vel_noise = np.array([h, h, v]) * self._noise_scale
        lo, hi = spec.origin_z_range_m
        self.origin_error_enu_m = np.array(
            [
                rng.normal(0.0, spec.origin_h_std_m) if spec.origin_h_std_m > 0 else 0.0,
                rng.normal(0.0, spec.origin_h_std_m) if spec.origin_h_std_m > 0 else 0.0,
                rng.uniform(lo, hi) if hi > lo else lo,
            ]
        )
        self._pos_bias = rng.normal(0.0, 1.0, 3) * self._pos_bias_std
        self._vel_bias = rng.normal(0.0, 1.0, 3) * self._vel_bias_std
        self._t_s: float | None = None
        self._last: tuple[float, FloatArray, FloatArray] | None = None

    @property
    def ground_local_z_m(self) -> float:
        """Where the flat ground (true z = 0) reads in local z without bias and noise."""
        return float(self.origin_error_enu_m[2])

    def _advance(self, t_s: float) -> None:
        if self._t_s is None:
            self._t_s = t_s
            return
        dt = t_s - self._t_s
        if dt <= 0.0:
            return
        self._t_s = t_s
        a = math.exp(-dt / self.spec.bias_time_constant_s)
        s = math.sqrt(max(0.0, 1.0 - a * a))
        self._pos_bias = a * self._pos_bias + s * self._pos_bias_std * self._rng.normal(0.0, 1.0, 3)
        self._vel_bias = a * self._vel_bias + s * self._vel_bias_std * self._rng.normal(0.0, 1.0, 3)

    def errors(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """(position error (3,) m, velocity error (3,) m/s) at sim time ``t_s`` (one draw per instant:
        several messages sent at the same instant agree)."""
        if self._last is not None and self._last[0] == t_s:
            return self._last[1].copy(), self._last[2].copy()
        self._advance(t_s)
        dp = self.origin_error_enu_m + self._pos_bias
        dv = self._vel_bias.copy()
        if np.any(self._pos_noise > 0):
            dp = dp + self._rng.normal(0.0, 1.0, 3) * self._pos_noise
        if np.any(self._vel_noise > 0):
            dv = dv + self._rng.normal(0.0, 1.0, 3) * self._vel_noise
        self._last = (t_s, dp, dv)
        return dp.copy(), dv.copy()

    def apply(self, x_true: FloatArray, t_s: float) -> FloatArray:
        """(13,) state with the estimate's position and velocity (a copy; attitude untouched)."""
        dp, dv = self.errors(t_s)
        x = np.array(x_true, dtype=float, copy=True)
        x[0:3] += dp
        x[3:6] += dv
        return x
