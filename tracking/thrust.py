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
    if k < 1e-9 or y <= 0.0:
        return max(y, 0.0)  # (at k = 1 and y = 0 the stable form below is 0 / 0)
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
    ``min_specific_force_mps2``: no update near free fall; ``gate_sigma``: innovation gate;
    ``band``: the estimate stays within this of the NOMINAL hover thrust (the configured value /
    PX4's MPC_THR_HOVER), whatever the measurements say: a companion starved of CPU sees jittered,
    late samples, and an estimate that runs away (0.19-0.39 against 0.5 was seen) flies the
    vehicle into the ground; a real airframe's hover thrust is known to this band before flight.
    """

    process_std_per_s: float = 0.02
    meas_std: float = 0.05
    initial_std: float = 0.05
    bounds: tuple[float, float] = (0.1, 0.9)
    max_tilt_rad: float = math.radians(45.0)
    min_specific_force_mps2: float = 3.0
    gate_sigma: float = 4.0
    band: float = 0.12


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
        c = self.config
        nominal = thrust_map.hover_thrust_normalized
        self.nominal = nominal
        self.bounds = (max(c.bounds[0], nominal - c.band), min(c.bounds[1], nominal + c.band))
        lo, hi = self.bounds
        self._k = thrust_map.motor_curve_k
        self._map = thrust_map
        self._g = gravity_mps2
        self.hover_thrust_normalized = min(max(nominal, lo), hi)
        self.variance = self.config.initial_std**2
        self.updates = 0
        self.rejected = 0
        self.frozen = False  # set while the guidance falls back: its samples are not trusted

    @property
    def thrust_map(self) -> ThrustMap:
        """The thrust map with the current hover estimate."""
        return self._map.with_hover(self.hover_thrust_normalized)

    def update(
        self,
        thr_applied: float,
        accel_z_mps2: float,
        tilt_rad: float,
        dt_s: float,
        drag_accel_mps2: float = 0.0,
    ) -> bool:
        """Fuse one sample; True when it was used (False: frozen, rejected, gated or not informative).
        ``drag_accel_mps2``: the vertical drag acceleration at the sample's speed (up +, -k v_z / m):
        the thrust supplied only the rest (left out, a steady descent against drag reads as a low
        hover thrust: 0.42 for SIH's true 0.50 at 1.8 m/s down, measured on the px4-sih mock)."""
        c = self.config
        if self.frozen:
            self.rejected += 1
            return False
        self.variance += (c.process_std_per_s**2) * max(dt_s, 0.0)
        vals = (thr_applied, accel_z_mps2, tilt_rad, dt_s, drag_accel_mps2)
        finite = all(math.isfinite(v) for v in vals)
        if not finite or tilt_rad > c.max_tilt_rad or thr_applied <= 0.02:
            self.rejected += 1
            return False
        specific_force = accel_z_mps2 + self._g - drag_accel_mps2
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
        lo, hi = self.bounds
        self.hover_thrust_normalized = min(max(self.hover_thrust_normalized + gain * innov, lo), hi)
        self.variance *= 1.0 - gain
        self.updates += 1
        return True


@dataclass(frozen=True)
class AccelSample:
    """Vertical acceleration (m/s^2, z up) over a window, with the mean thrust applied over it."""

    accel_z_mps2: float
    thrust_mean_normalized: float
    span_s: float
    last_dt_s: float


class VerticalAccelEstimator:
    """Vertical acceleration from velocity samples timed by the VEHICLE's clock.

    Why: differentiating velocity over the companion's receive clock turns scheduling jitter into
    acceleration noise (a sample that waited 40 ms in a busy process looks like a 40 ms longer
    interval), which biased the hover-thrust estimate on loaded machines. PX4 stamps each message
    (``time_boot_ms`` / ``time_usec``) when it was produced, so ``push`` takes that time. Samples with
    a repeated or backwards timestamp are dropped (duplicates, reordering); a gap longer than
    ``max_gap_s`` (link loss, a reboot) restarts the window. The slope is a least-squares fit over
    the window (``window`` samples spanning at least ``min_span_s``).
    """

    def __init__(self, window: int = 6, min_span_s: float = 0.05, max_gap_s: float = 0.5) -> None:
        if window < 3 or min_span_s <= 0 or max_gap_s <= 0:
            raise ValueError("window must be >= 3, min_span_s and max_gap_s > 0")
        self.window, self.min_span_s, self.max_gap_s = window, min_span_s, max_gap_s
        self._t: list[float] = []
        self._vz: list[float] = []
        self._thr: list[float] = []
        self.dropped = 0

    def reset(self) -> None:
        self._t.clear()
        self._vz.clear()
        self._thr.clear()

    def push(self, t_vehicle_s: float, vz_mps: float, thrust_normalized: float) -> AccelSample | None:
        """Add one sample; returns the window's estimate once the window is full, else None."""
        if not (math.isfinite(t_vehicle_s) and math.isfinite(vz_mps) and math.isfinite(thrust_normalized)):
            self.dropped += 1
            return None
        if self._t:
            dt = t_vehicle_s - self._t[-1]
            if dt <= 0.0:
                self.dropped += 1
                return None
            if dt > self.max_gap_s:
                self.reset()
        self._t.append(t_vehicle_s)
        self._vz.append(vz_mps)
        self._thr.append(thrust_normalized)
        if len(self._t) > self.window:
            del self._t[0], self._vz[0], self._thr[0]
        if len(self._t) < self.window:
            return None
        span = self._t[-1] - self._t[0]
        if span < self.min_span_s:
            return None
        n = len(self._t)
        tm = sum(self._t) / n
        vm = sum(self._vz) / n
        num = sum((t - tm) * (v - vm) for t, v in zip(self._t, self._vz, strict=True))
        den = sum((t - tm) ** 2 for t in self._t)
        return AccelSample(num / den, sum(self._thr) / n, span, self._t[-1] - self._t[-2])
