"""State filter and latency predictor for the tracker's input (pure numerics, ENU/FLU, SI).

Why: the NMPC acts on the measured state. Position noise of a few cm fed straight in, with tens of
ms of command latency, excites the loop (measured: the default disturbances crash a hand-made
descent without this filter, and land it with it). The filter is a per-axis Kalman filter on
``[p, v]`` driven by the specific force the vehicle is making (``R(q) e_z T / m``, from the
measured attitude and the thrust command that is acting), so it does not lag the way a low-pass
does. :meth:`StateFilter.predict_ahead` then rolls the estimate over the command latency with the
commands already sent, so the NMPC plans from where the vehicle will be when its command lands.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from planning.model import FloatArray, quat_multiply, quat_to_rotmat


@dataclass(frozen=True)
class FilterConfig:
    """Noise model: measurement stds (m, m/s) and the std of unmodelled acceleration (m/s^2)."""

    pos_std_m: float = 0.02
    vel_std_mps: float = 0.02
    accel_std_mps2: float = 0.6
    # random walk of the external acceleration. Gusts of std s (m/s, time constant 2 s) on SIH's
    # drag (1 N per m/s on 1 kg) are an acceleration walking at about s m/s^2/sqrt(s); at 0.3 the
    # estimate lagged the campaign's 0.6-1.0 m/s gusts (40 % landed of 15 there, 72.5 % of 40 in all,
    # seeds 0 and 1), at 0.6 80-82.5 % in all (seed 0: 66.7 % in the gusty bin) with the calm runs
    # as before; at 1.0 worse again (77.5 %, two crashes)
    bias_rw_std_mps2_per_sqrt_s: float = 0.6
    estimate_bias: bool = True
    initial_pos_std_m: float = 0.05
    initial_vel_std_mps: float = 0.1


class StateFilter:
    """Kalman filter on position, velocity and an external acceleration ``bias`` per axis.

    State per axis ``[p, v, b]`` with ``v' = a_model + b``, ``b`` a random walk: ``b`` absorbs
    wind, drag and model error (what the NMPC's model lacks), so the tracker can cancel it (offset-
    free tracking). The three axes share one 3x3 covariance (same noise model).
    """

    def __init__(
        self,
        mass_kg: float,
        gravity_mps2: float,
        config: FilterConfig | None = None,
        drag_n_per_mps: float = 0.0,
    ):
        """``drag_n_per_mps``: the vehicle model's linear drag (the NMPC's model has it too, so the
        bias is what neither models; with the drag left in the bias the tracker would count it twice)."""
        self.config = config or FilterConfig()
        self.mass_kg = mass_kg
        self.g = gravity_mps2
        self.drag_n_per_mps = drag_n_per_mps
        self.p: FloatArray | None = None
        self.v = np.zeros(3)
        self.bias = np.zeros(3)
        c = self.config
        self.cov = np.diag([c.initial_pos_std_m**2, c.initial_vel_std_mps**2, 0.2**2])
        self.t_s = math.nan

    def accel_enu(self, q_wxyz: FloatArray, thrust_n: float) -> FloatArray:
        """(3,) acceleration from collective thrust along body z, gravity and the model's drag at
        the filter's velocity (nominal mass)."""
        a = quat_to_rotmat(q_wxyz)[:, 2] * (thrust_n / self.mass_kg) - np.array([0, 0, self.g])
        return a - (self.drag_n_per_mps / self.mass_kg) * self.v

    def update(self, t_s: float, x_meas: FloatArray, thrust_n: float) -> FloatArray:
        """Fuse a measured 13-state at ``t_s`` given the collective thrust (N) acting since the last
        call; returns the filtered 13-state (attitude and rates passed through)."""
        x = np.asarray(x_meas, dtype=float).copy()
        c = self.config
        if self.p is None or not math.isfinite(self.t_s) or not np.all(np.isfinite(x)):
            if np.all(np.isfinite(x)):
                self.p, self.v, self.t_s = x[0:3].copy(), x[3:6].copy(), t_s
            return x
        dt = max(t_s - self.t_s, 0.0)
        a = self.accel_enu(x[6:10], thrust_n) if math.isfinite(thrust_n) else np.zeros(3)
        # predict
        ab = a + self.bias
        self.p = self.p + self.v * dt + 0.5 * ab * dt * dt
        self.v = self.v + ab * dt
        f = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        gq = np.array([0.5 * dt * dt, dt, 0.0])
        qb = c.bias_rw_std_mps2_per_sqrt_s**2 * dt if c.estimate_bias else 0.0
        self.cov = f @ self.cov @ f.T + np.outer(gq, gq) * c.accel_std_mps2**2
        self.cov[2, 2] += qb
        if not c.estimate_bias:
            self.cov[2, :] = 0.0
            self.cov[:, 2] = 0.0
        # correct with position and velocity (shared gain for the three axes)
        h = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        r = np.diag([c.pos_std_m**2, c.vel_std_mps**2])
        s = h @ self.cov @ h.T + r
        k = self.cov @ h.T @ np.linalg.inv(s)  # (3, 2)
        innov = np.vstack([x[0:3] - self.p, x[3:6] - self.v])  # (2, 3)
        corr = k @ innov  # (3, 3): rows p, v, b
        self.p = self.p + corr[0]
        self.v = self.v + corr[1]
        self.bias = self.bias + corr[2]
        self.cov = (np.eye(3) - k @ h) @ self.cov
        self.t_s = t_s
        x[0:3] = self.p
        x[3:6] = self.v
        return x


def predict_ahead(
    x: FloatArray,
    horizon_s: float,
    thrust_n: float,
    mass_kg: float,
    gravity_mps2: float,
    accel_bias_mps2: FloatArray | None = None,
    drag_n_per_mps: float = 0.0,
) -> FloatArray:
    """Roll the 13-state ``horizon_s`` ahead: attitude with the measured body rates, position and
    velocity with the thrust along the (midpoint) body z axis and the drag at the start velocity.
    For latency compensation."""
    out = np.asarray(x, dtype=float).copy()
    if horizon_s <= 0 or not np.all(np.isfinite(out)):
        return out
    om = out[10:13]
    ang = float(np.linalg.norm(om)) * horizon_s
    q = out[6:10]
    if ang > 1e-12:
        axis = om / np.linalg.norm(om)
        q_half = quat_multiply(q, np.concatenate([[math.cos(ang / 4)], math.sin(ang / 4) * axis]))
        q_end = quat_multiply(q, np.concatenate([[math.cos(ang / 2)], math.sin(ang / 2) * axis]))
    else:
        q_half = q_end = q
    a = quat_to_rotmat(q_half)[:, 2] * (thrust_n / mass_kg) - np.array([0.0, 0.0, gravity_mps2])
    a = a - (drag_n_per_mps / mass_kg) * out[3:6]
    if accel_bias_mps2 is not None:
        a = a + np.asarray(accel_bias_mps2, dtype=float)
    out[0:3] = out[0:3] + out[3:6] * horizon_s + 0.5 * a * horizon_s**2
    out[3:6] = out[3:6] + a * horizon_s
    out[6:10] = q_end / np.linalg.norm(q_end)
    return out


def predict_ahead_schedule(
    x: FloatArray,
    schedule: list[tuple[float, float]],
    mass_kg: float,
    gravity_mps2: float,
    accel_bias_mps2: FloatArray | None = None,
    drag_n_per_mps: float = 0.0,
) -> FloatArray:
    """:func:`predict_ahead` over consecutive ``(duration_s, thrust_n)`` segments: the thrusts
    already sent but not yet acting when the state was measured, then the newest."""
    out = np.asarray(x, dtype=float).copy()
    for dur, thrust in schedule:
        out = predict_ahead(out, dur, thrust, mass_kg, gravity_mps2, accel_bias_mps2, drag_n_per_mps)
    return out


def hold_thrust_accel_enu(q_enu_flu_wxyz: FloatArray, gravity_mps2: float) -> FloatArray:
    """(3,) the horizontal acceleration (m/s^2, ENU; z = 0) of a thrust along the body z axis whose
    vertical part carries the weight: ``g zb_xy / zb_z``. Zero beyond 60 deg of tilt (not a hold)."""
    zb = quat_to_rotmat(np.asarray(q_enu_flu_wxyz, dtype=float))[:, 2]
    out = np.zeros(3)
    if zb[2] > 0.5:
        out[0:2] = gravity_mps2 * zb[0:2] / zb[2]
    return out


class HoldDisturbance:
    """The external horizontal acceleration (m/s^2, ENU) while PX4 flies its own position hold,
    before the service engages: the state filter's starting estimate then (without it the filter
    starts at zero and learns a 2 m/s wind's drag over ~0.5 s, flying 10-15 cm off meanwhile).

    Over the last ``window_s``: the mean acceleration (the velocity's change over the window) minus
    the thrust's (:func:`hold_thrust_accel_enu` of the attitude: no thrust needs to be known) plus the
    model's own drag at the mean velocity (``drag_per_s``, N/(m/s) per kg: what the filter's model
    already has is not external). Exact in the mean whatever the vehicle does, gusts included, as
    long as the thrust carries the weight. ``value(t)`` is None until ``min_span_s`` is covered,
    when the newest sample is older than ``max_age_s`` or the vehicle was faster than
    ``max_speed_mps`` in the window (not a hold)."""

    def __init__(
        self,
        gravity_mps2: float,
        drag_per_s: float = 0.0,
        window_s: float = 1.0,
        min_span_s: float = 0.5,
        max_speed_mps: float = 2.0,
        max_age_s: float = 0.5,
    ) -> None:
        self.g = gravity_mps2
        self.drag_per_s = drag_per_s
        self.window_s = window_s
        self.min_span_s = min_span_s
        self.max_speed_mps = max_speed_mps
        self.max_age_s = max_age_s
        self._samples: deque[tuple[float, FloatArray, FloatArray]] = deque()

    def reset(self) -> None:
        self._samples.clear()

    def push(self, t_s: float, q_enu_flu_wxyz: FloatArray, vel_enu_mps: FloatArray) -> None:
        q = np.asarray(q_enu_flu_wxyz, dtype=float)
        v = np.asarray(vel_enu_mps, dtype=float)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            return
        if float(np.linalg.norm(v)) > self.max_speed_mps:
            self._samples.clear()
            return
        if self._samples and t_s <= self._samples[-1][0]:
            return
        self._samples.append((t_s, hold_thrust_accel_enu(q, self.g), v.copy()))
        while self._samples and self._samples[0][0] < t_s - self.window_s:
            self._samples.popleft()

    def value(self, t_s: float) -> FloatArray | None:
        s = self._samples
        if not s or t_s - s[-1][0] > self.max_age_s or s[-1][0] - s[0][0] < self.min_span_s:
            return None
        accel = (s[-1][2] - s[0][2]) / (s[-1][0] - s[0][0])
        thrust = np.mean([a for _, a, _ in s], axis=0)
        vel = np.mean([v for _, _, v in s], axis=0)
        out = accel - thrust + self.drag_per_s * vel
        out[2] = 0.0
        return np.asarray(out)
