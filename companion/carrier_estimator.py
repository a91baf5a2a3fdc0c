"""Carrier estimator: a Kalman filter over the carrier's telemetry that predicts ``p_a(t), v_a(t)``.

State ``s = [p (3) m, v (3) m/s, omega (rad/s)]`` in the vehicle's local ENU frame; ``omega`` is the
turn rate about +z. Motion models (``model``):

- ``"cv"``: constant velocity (omega pinned to 0),
- ``"ct"``: coordinated turn (horizontal velocity rotates at omega, vertical constant velocity),
- ``"auto"``: the filter estimates omega; predictions use the turn only when it is significant
  (|omega| > ``min_turn_radps`` and either > 2 sigma or on one side of ``min_turn_radps`` for
  ``turn_confirm_s``), else constant velocity. Why the second test: the random walk on omega keeps
  its sigma at 0.22-0.27 rad/s, so a carrier circling at 0.36 rad/s (1 m/s on a 2.8 m circle) was
  flown as a straight line: its 0.39 m/s^2 of centripetal acceleration was missing from the
  terminal descent, and the lander hovered 0.12-0.2 m outside the pad centre (campaign); on
  straight tracks the estimate stays within +-0.02 rad/s.

The filter is an EKF (the CT model is nonlinear in omega), with white-acceleration process noise and
a random walk on omega; measurements are position + velocity (6,), gated by Mahalanobis distance.

Latency compensation: each sample is placed at its *send* time on our clock
(:class:`companion.boot_clock.BootClock`: ``time_boot_ms`` plus the lower envelope of ``receive -
boot``, with the clocks' drift), so queueing delays and jitter do not bend the track, and
predictions from the filter's time to "now" bridge the transport delay (measured against SIH's
truth on recorded rehearsals: the carrier's along-track lead 13-14 cm with the envelope's plain
minimum, 1.7-3.5 cm with its slope). Without a boot timestamp the receive time is used.
Pure numerics: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from companion.boot_clock import BootClock
from planning.model import FloatArray

if TYPE_CHECKING:
    from companion.config import CarrierConfig


@dataclass(frozen=True)
class CarrierFilterConfig:
    """Noise model (stds) and gating."""

    pos_std_m: float = 0.02
    vel_std_mps: float = 0.05
    accel_std_mps2: float = 0.3
    turn_rate_walk: float = 0.2  # rad/s per sqrt(s)
    initial_turn_rate_std: float = 0.5
    gate_sigma: float = 6.0
    reset_after_rejects: int = 8
    min_turn_radps: float = 0.05
    turn_confirm_s: float = 0.5  # a turn rate beyond min_turn_radps with one sign this long is used
    model: str = "auto"  # "cv" | "ct" | "auto"
    offset_window_s: float = 2.0  # the clock offset is the lower envelope of receive - boot over this window
    clock_drift_max: float = 0.1  # the envelope's slope (s/s, the clocks' drift) is held within +- this


def filter_config_for(carrier: CarrierConfig) -> CarrierFilterConfig:
    """The filter the service runs for its ``[carrier]`` config (motion model, measurement noise);
    the rest at the filter's defaults."""
    c = carrier
    return CarrierFilterConfig(model=c.model, pos_std_m=c.pos_std_m, vel_std_mps=c.vel_std_mps)


@dataclass(frozen=True)
class CarrierPrediction:
    """Carrier motion extrapolated from the filter at ``t_ref_s`` (the service's clock).

    Implements :class:`planning.carrier.CarrierMotion`; a frozen dataclass of numbers, so it pickles
    to the planner's worker process. ``omega_radps`` 0 means constant velocity.
    """

    t_ref_s: float
    pos_enu_m: tuple[float, float, float]
    vel_enu_mps: tuple[float, float, float]
    omega_radps: float = 0.0
    pos_std_m: float = 0.0

    def _terms(self, t_s: float) -> tuple[float, float, float, float]:
        tau = float(t_s) - self.t_ref_s
        w = self.omega_radps
        if abs(w) < 1e-6:
            return tau, 0.0, 1.0, 0.0  # sin(wt)/w -> tau, (1-cos)/w -> 0
        s, c = math.sin(w * tau), math.cos(w * tau)
        return s / w, (1.0 - c) / w, c, s

    def position_m(self, t_s: float) -> FloatArray:
        a, b, _, _ = self._terms(t_s)
        px, py, pz = self.pos_enu_m
        vx, vy, vz = self.vel_enu_mps
        tau = float(t_s) - self.t_ref_s
        return np.array([px + a * vx - b * vy, py + b * vx + a * vy, pz + tau * vz])

    def velocity_mps(self, t_s: float) -> FloatArray:
        _, _, c, s = self._terms(t_s)
        vx, vy, vz = self.vel_enu_mps
        return np.array([c * vx - s * vy, s * vx + c * vy, vz])

    def acceleration_mps2(self, t_s: float) -> FloatArray:
        v = self.velocity_mps(t_s)
        w = self.omega_radps
        return np.array([-w * v[1], w * v[0], 0.0])

    def track(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity and acceleration (each (K, 3)) at the times ``t_s`` (K,), as
        :meth:`position_m` etc. one by one would give them, in one pass (a terminal plan samples
        41 nodes per re-aim, inside a control tick)."""
        tau = np.asarray(t_s, dtype=float) - self.t_ref_s
        w = self.omega_radps
        if abs(w) < 1e-6:
            a, b, c, s = tau, np.zeros_like(tau), np.ones_like(tau), np.zeros_like(tau)
        else:
            s, c = np.sin(w * tau), np.cos(w * tau)
            a, b = s / w, (1.0 - c) / w
        px, py, pz = self.pos_enu_m
        vx, vy, vz = self.vel_enu_mps
        pos = np.stack([px + a * vx - b * vy, py + b * vx + a * vy, pz + tau * vz], axis=1)
        vxt, vyt = c * vx - s * vy, s * vx + c * vy
        vel = np.stack([vxt, vyt, np.full_like(tau, vz)], axis=1)
        acc = np.stack([-w * vyt, w * vxt, np.zeros_like(tau)], axis=1)
        return pos, vel, acc


def _ct_step(s: FloatArray, dt: float) -> FloatArray:
    """Propagate the 7-state over ``dt`` (CT horizontally, CV vertically)."""
    p = CarrierPrediction(0.0, (s[0], s[1], s[2]), (s[3], s[4], s[5]), float(s[6]))
    out = np.empty(7)
    out[0:3] = p.position_m(dt)
    out[3:6] = p.velocity_mps(dt)
    out[6] = s[6]
    return out


@dataclass
class EstimatorStats:
    updates: int = 0
    rejected_outliers: int = 0
    rejected_stale: int = 0
    duplicates: int = 0
    resets: int = 0
    residual_pos_m: list[float] = field(default_factory=list)  # |innovation| of position per update
    residual_vel_mps: list[float] = field(default_factory=list)


class CarrierEstimator:
    """Feed carrier samples with :meth:`update`, ask :meth:`prediction` for the motion model."""

    H = np.hstack([np.eye(6), np.zeros((6, 1))])

    def __init__(self, config: CarrierFilterConfig | None = None, max_residuals: int = 100_000):
        self.config = config or CarrierFilterConfig()
        if self.config.model not in ("cv", "ct", "auto"):
            raise ValueError(f"carrier model {self.config.model!r}: must be cv, ct or auto")
        self.s: FloatArray | None = None
        self.cov = np.eye(7)
        self.t_s = math.nan  # time of the filter state (our clock, latency-compensated)
        self.last_receive_s = -math.inf
        self._clock = BootClock(self.config.offset_window_s, self.config.clock_drift_max)
        self._last_boot_ms = -1
        self._consecutive_rejects = 0
        self._turn_since_s: float | None = None  # filter time since which |omega| > min_turn, one sign
        self._turn_sign = 0.0
        self._max_residuals = max_residuals
        self.stats = EstimatorStats()

    # ------------------------------------------------------------------ time
    def measurement_time(self, receive_s: float, time_boot_ms: int) -> float:
        """Our-clock time at which the sample was taken (see module doc)."""
        return self._clock.measurement_time(receive_s, time_boot_ms)

    @property
    def clock_drift(self) -> float:
        """s/s: how much faster our clock runs than the carrier's boot clock."""
        return self._clock.drift

    # ------------------------------------------------------------------ filter
    def _q(self, dt: float) -> FloatArray:
        c = self.config
        qa = c.accel_std_mps2**2
        q = np.zeros((7, 7))
        for i in range(3):
            q[i, i] = qa * dt**3 / 3.0
            q[i, i + 3] = q[i + 3, i] = qa * dt**2 / 2.0
            q[i + 3, i + 3] = qa * dt
        q[6, 6] = 0.0 if c.model == "cv" else c.turn_rate_walk**2 * dt
        return q

    def _predict(self, dt: float) -> None:
        assert self.s is not None
        if dt <= 0:
            return
        s0 = self.s
        f = np.empty((7, 7))
        base = _ct_step(s0, dt)
        for j in range(7):
            h = 1e-6 * max(1.0, abs(float(s0[j])))
            sp = s0.copy()
            sp[j] += h
            f[:, j] = (_ct_step(sp, dt) - base) / h
        self.s = base
        self.cov = f @ self.cov @ f.T + self._q(dt)

    def _init(self, t: float, pos: FloatArray, vel: FloatArray) -> None:
        c = self.config
        self.s = np.concatenate([pos, vel, [0.0]])
        self.cov = np.diag([c.pos_std_m**2] * 3 + [c.vel_std_mps**2] * 3 + [c.initial_turn_rate_std**2])
        if c.model == "cv":
            self.cov[6, 6] = 0.0
        self.t_s = t
        self._turn_since_s = None

    def update(
        self, receive_s: float, pos_enu_m: FloatArray, vel_enu_mps: FloatArray, time_boot_ms: int = 0
    ) -> bool:
        """Fuse one sample (vehicle-frame ENU). Returns False if it was rejected (stale, outlier,
        non-finite, duplicate)."""
        pos = np.asarray(pos_enu_m, dtype=float).reshape(-1)
        vel = np.asarray(vel_enu_mps, dtype=float).reshape(-1)
        if (
            pos.shape != (3,)
            or vel.shape != (3,)
            or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)))
        ):
            self.stats.rejected_outliers += 1
            return False
        if time_boot_ms > 0 and time_boot_ms == self._last_boot_ms:
            self.stats.duplicates += 1  # the same sample via another message (LOCAL_POSITION, ODOMETRY)
            return False
        t = self.measurement_time(receive_s, time_boot_ms)
        self.last_receive_s = max(self.last_receive_s, receive_s)
        if self.s is None:
            self._init(t, pos, vel)
            self._last_boot_ms = time_boot_ms
            self.stats.updates += 1
            return True
        if t < self.t_s - 1e-6:
            self.stats.rejected_stale += 1
            return False
        s_save, cov_save = self.s.copy(), self.cov.copy()
        self._predict(t - self.t_s)
        assert self.s is not None
        c = self.config
        z = np.concatenate([pos, vel])
        innov = z - self.H @ self.s
        r = np.diag([c.pos_std_m**2] * 3 + [c.vel_std_mps**2] * 3)
        s_mat = self.H @ self.cov @ self.H.T + r
        try:
            s_inv = np.linalg.inv(s_mat)
        except np.linalg.LinAlgError:
            self._init(t, pos, vel)
            self.stats.resets += 1
            return True
        d2 = float(innov @ s_inv @ innov)
        if d2 > c.gate_sigma**2:  # Mahalanobis gate (6 dof: 36 is far beyond the 99.99 % quantile, 28)
            self._consecutive_rejects += 1
            if self._consecutive_rejects >= c.reset_after_rejects:
                self._init(t, pos, vel)  # the carrier really is somewhere else: start over
                self._last_boot_ms = time_boot_ms
                self.stats.resets += 1
                self._consecutive_rejects = 0
                return True
            self.s, self.cov = s_save, cov_save
            self.stats.rejected_outliers += 1
            return False
        self._consecutive_rejects = 0
        self._last_boot_ms = time_boot_ms
        k = self.cov @ self.H.T @ s_inv
        self.s = self.s + k @ innov
        ikh = np.eye(7) - k @ self.H
        self.cov = ikh @ self.cov @ ikh.T + k @ r @ k.T  # Joseph form: stays symmetric PSD
        if c.model == "cv":
            self.s[6] = 0.0
        self.t_s = t
        self._track_turn(t)
        self.stats.updates += 1
        if len(self.stats.residual_pos_m) < self._max_residuals:
            self.stats.residual_pos_m.append(float(np.linalg.norm(innov[0:3])))
            self.stats.residual_vel_mps.append(float(np.linalg.norm(innov[3:6])))
        return True

    # ------------------------------------------------------------------ outputs
    @property
    def initialized(self) -> bool:
        return self.s is not None

    def age_s(self, now_s: float) -> float:
        """Seconds since the last sample was received (inf before the first)."""
        return now_s - self.last_receive_s

    @property
    def turn_rate_radps(self) -> float:
        return 0.0 if self.s is None else float(self.s[6])

    def _track_turn(self, t: float) -> None:
        """Since when the turn-rate estimate has been beyond ``min_turn_radps`` on one side."""
        assert self.s is not None
        w = float(self.s[6])
        sign = math.copysign(1.0, w)
        if abs(w) <= self.config.min_turn_radps:
            self._turn_since_s = None
        elif self._turn_since_s is None or sign != self._turn_sign:
            self._turn_since_s, self._turn_sign = t, sign

    def turn_used(self) -> bool:
        """Whether predictions use the coordinated turn (see module doc)."""
        c = self.config
        if self.s is None or c.model == "cv":
            return False
        w = float(self.s[6])
        if c.model == "ct":
            return True
        if abs(w) <= c.min_turn_radps:
            return False
        sd = math.sqrt(max(float(self.cov[6, 6]), 0.0))
        held = self._turn_since_s is not None and self.t_s - self._turn_since_s >= c.turn_confirm_s
        return abs(w) > 2.0 * sd or held

    def prediction(self) -> CarrierPrediction:
        """The motion model from the current estimate (raises before the first sample)."""
        if self.s is None:
            raise RuntimeError("carrier estimator has no sample yet")
        s = self.s
        w = float(s[6]) if self.turn_used() else 0.0
        pos_sd = math.sqrt(max(float(np.trace(self.cov[0:3, 0:3])), 0.0))
        return CarrierPrediction(
            t_ref_s=float(self.t_s),
            pos_enu_m=(float(s[0]), float(s[1]), float(s[2])),
            vel_enu_mps=(float(s[3]), float(s[4]), float(s[5])),
            omega_radps=w,
            pos_std_m=pos_sd,
        )
