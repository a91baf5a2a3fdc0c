"""Collective thrust: newtons <-> PX4's normalized thrust, and an in-flight hover-thrust estimator.

PX4 takes a normalized collective thrust ``thr`` in [0, 1] (SET_ATTITUDE_TARGET ``thrust``). The
vehicle's thrust curve is modelled as PX4's ``THR_MDL_FAC`` does:
``T(thr) = T_full * ((1 - k) thr + k thr^2)`` with ``k`` in [0, 1] (0 = linear). ``T_full`` is
fixed by the hover point: ``T(thr_hover) = m g``. With ``k = 0`` this is the straight line through
zero and the hover point.

Why the map is defined through hover and the NOMINAL weight: the tracker's model uses the nominal
mass, so the thrust it asks for means "acceleration times nominal mass". Mapping it through the
vehicle's TRUE hover thrust (which PX4 and :class:`HoverThrustEstimator` learn in flight) makes the
vehicle produce that acceleration even when the real mass differs from the model's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace


def _curve(thr: float, k: float) -> float:
    """Normalized thrust curve ``(1 - k) thr + k thr^2`` (0 at 0, 1 at 1, monotone on [0, 1])."""
    return (1.0 - k) * thr + k * thr * thr


def _curve_inverse(y: float, k: float) -> float:
    """Inverse of :func:`_curve` on [0, 1] (y >= 0)."""
    if k < 1e-9:
        return y
    # k thr^2 + (1-k) thr - y = 0, positive root (stable form)
    b = 1.0 - k
    disc = b * b + 4.0 * k * y
    return 2.0 * y / (b + math.sqrt(disc))


@dataclass(frozen=True)
class ThrustMap:
    """Maps collective thrust (N, nominal-model units) to PX4 normalized thrust and back.

    ``hover_thrust_normalized`` in (0, 1): thr that holds hover; ``weight_n``: nominal ``m g`` (N);
    ``motor_curve_k`` in [0, 1]: PX4 ``THR_MDL_FAC`` (0 = linear).
    """

    hover_thrust_normalized: float
    weight_n: float
    motor_curve_k: float = 0.0

    def __post_init__(self) -> None:
        if not (0.02 <= self.hover_thrust_normalized <= 0.98):
            raise ValueError(
                f"hover_thrust_normalized = {self.hover_thrust_normalized}: must be in [0.02, 0.98]"
            )
        if not (math.isfinite(self.weight_n) and self.weight_n > 0):
            raise ValueError(f"weight_n = {self.weight_n}: must be > 0")
        if not (0.0 <= self.motor_curve_k <= 1.0):
            raise ValueError(f"motor_curve_k = {self.motor_curve_k}: must be in [0, 1]")

    @property
    def full_thrust_n(self) -> float:
        """Collective thrust (N) at thr = 1."""
        return self.weight_n / _curve(self.hover_thrust_normalized, self.motor_curve_k)

    def normalized_from_newtons(self, thrust_n: float) -> float:
        """PX4 normalized thrust in [0, 1] for collective ``thrust_n`` (N); non-finite -> hover."""
        if not math.isfinite(thrust_n):
            return self.hover_thrust_normalized
        y = min(max(thrust_n / self.full_thrust_n, 0.0), 1.0)
        return min(max(_curve_inverse(y, self.motor_curve_k), 0.0), 1.0)

    def newtons_from_normalized(self, thr: float) -> float:
        """Collective thrust (N) for normalized ``thr`` (clipped to [0, 1])."""
        t = min(max(thr, 0.0), 1.0) if math.isfinite(thr) else self.hover_thrust_normalized
        return self.full_thrust_n * _curve(t, self.motor_curve_k)

    def with_hover(self, hover_thrust_normalized: float) -> ThrustMap:
        return replace(self, hover_thrust_normalized=hover_thrust_normalized)


@dataclass(frozen=True)
class HoverEstimatorConfig:
    """Tuning of :class:`HoverThrustEstimator` (a scalar Kalman filter on the hover thrust).

    ``process_std_per_s``: random-walk std of hover thrust (1/sqrt(s)); ``meas_std``: std of one
    hover-thrust measurement derived from vertical acceleration; ``bounds``: hard limits of the
    estimate; ``max_tilt_rad``: no update above this tilt (cos(tilt) divides the measurement);
    ``min_specific_force_mps2``: no update near free fall; ``gate_sigma``: innovation gate.
    """

    process_std_per_s: float = 0.02
    meas_std: float = 0.05
    initial_std: float = 0.05
    bounds: tuple[float, float] = (0.1, 0.9)
    max_tilt_rad: float = math.radians(45.0)
    min_specific_force_mps2: float = 3.0
    gate_sigma: float = 4.0


class HoverThrustEstimator:
    """Refines the hover thrust in flight from commanded thrust and measured vertical acceleration.

    Measurement: with thr applied, tilt ``theta`` and vertical acceleration ``a_z`` (z-up, m/s^2),
    ``T/W = (a_z + g) / (g cos theta)`` and ``T/W = c(thr) / c(thr_hover)`` (c the motor curve), so
    one sample gives ``thr_hover = c^-1(c(thr) / (T/W))``. A scalar Kalman filter with a random walk
    fuses these, gates outliers and clamps to ``bounds``. Like PX4's mc_hover_thrust_estimator, but
    run on the companion so that newtons -> normalized stays right when PX4's estimate is unknown.
    """

    def __init__(
        self,
        thrust_map: ThrustMap,
        gravity_mps2: float = 9.81,
        config: HoverEstimatorConfig | None = None,
    ) -> None:
        self.config = config or HoverEstimatorConfig()
        lo, hi = self.config.bounds
        self._k = thrust_map.motor_curve_k
        self._map = thrust_map
        self._g = gravity_mps2
        self.hover_thrust_normalized = min(max(thrust_map.hover_thrust_normalized, lo), hi)
        self.variance = self.config.initial_std**2
        self.updates = 0
        self.rejected = 0

    @property
    def thrust_map(self) -> ThrustMap:
        """The thrust map with the current hover estimate."""
        return self._map.with_hover(self.hover_thrust_normalized)

    def update(self, thr_applied: float, accel_z_mps2: float, tilt_rad: float, dt_s: float) -> bool:
        """Fuse one sample; True when it was used (False: rejected, gated or not informative)."""
        c = self.config
        self.variance += (c.process_std_per_s**2) * max(dt_s, 0.0)
        vals = (thr_applied, accel_z_mps2, tilt_rad, dt_s)
        finite = all(math.isfinite(v) for v in vals)
        if not finite or tilt_rad > c.max_tilt_rad or thr_applied <= 0.02:
            self.rejected += 1
            return False
        specific_force = accel_z_mps2 + self._g
        if specific_force < c.min_specific_force_mps2:
            self.rejected += 1
            return False
        ratio = specific_force / (self._g * math.cos(tilt_rad))  # T / W
        y = _curve(min(thr_applied, 1.0), self._k) / ratio
        if not (0.0 < y <= 1.0):
            self.rejected += 1
            return False
        meas = _curve_inverse(y, self._k)
        innov = meas - self.hover_thrust_normalized
        s = self.variance + c.meas_std**2
        if innov * innov > (c.gate_sigma**2) * s:
            self.rejected += 1
            return False
        gain = self.variance / s
        lo, hi = c.bounds
        self.hover_thrust_normalized = min(max(self.hover_thrust_normalized + gain * innov, lo), hi)
        self.variance *= 1.0 - gain
        self.updates += 1
        return True
