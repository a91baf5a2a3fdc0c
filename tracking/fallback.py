"""A closed-form tracker: the rung of the degradation ladder below the NMPC.

Why: the NMPC solves a QP every tick; when compute is short (a busy or slow companion computer) or
the QP fails, its own fallback is the plan's feed-forward attitude and thrust, which is open loop:
any position error grows. This tracker needs no solver and a few microseconds: a PD law on position
and velocity with the reference's acceleration as feed-forward,

    a_cmd = a_ref + Kp (p_ref - p) + Kd (v_ref - v) - b,       f = m (a_cmd + g e_z),

turned into PX4's attitude + collective-thrust setpoint (the body z axis along ``f``, heading
``yaw_rad``), with the horizontal part of ``a_cmd`` cut so the tilt stays within ``max_tilt_rad``
(vertical authority first: the vehicle never trades altitude for a lateral correction) and the thrust
clipped to the vehicle's bounds. ``b`` is the state filter's external-acceleration estimate (wind,
mass error), so the law is offset-free like the NMPC. Frames: z-up ENU, body FLU, SI units, as
:mod:`planning.model`. The gains default to a bandwidth (~1 rad/s horizontally) well inside PX4
SIH's attitude response (90 % rise 0.46 s), so the inner loop's lag cannot destabilise it.

:meth:`ClosedFormTracker.update_on_reference` flies a planned reference (the NMPC's, (17,) state +
rotor thrusts): ``a_ref`` is the reference's own acceleration under the shared model (its thrust
along its attitude, less gravity, plus the drag at its velocity), and it is taken
``attitude_lead_s`` ahead, with the vehicle's position advanced as far at its velocity, because
PX4's attitude loop reaches a commanded tilt only about 1/MC_ROLL_P later. Why both: on the paper-4
carrier (1 m/s circle) the closed form flew the gate's hover 0.9 m behind the pad and never landed
(virtual time, closed form only): the reference's thrust already pushes against the drag, and the
tracker pushed against it once more; with both mended it lands, RMSE 0.78 -> 0.14 m.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planning.model import FloatArray, QuadrotorParams, quat_from_z_axis, quat_to_rotmat
from tracking.nmpc import AttitudeSetpoint, SetpointLimits, validate_setpoint


@dataclass(frozen=True)
class FallbackGains:
    """PD gains per axis group (1/s^2 and 1/s); ``max_accel_mps2`` bounds |a_cmd - a_ref| so a large
    error (a go-around from far off) gives a firm, not violent, correction."""

    kp_xy: float = 1.2
    kd_xy: float = 1.8
    kp_z: float = 2.0
    kd_z: float = 2.6
    max_accel_mps2: float = 4.0
    # about PX4's attitude time constant 1/MC_ROLL_P (SIH 4.0: 0.25 s; PX4's default 6.5: 0.15 s)
    attitude_lead_s: float = 0.2

    def __post_init__(self) -> None:
        if not (math.isfinite(self.attitude_lead_s) and 0.0 <= self.attitude_lead_s <= 1.0):
            raise ValueError(f"attitude_lead_s = {self.attitude_lead_s}: must be in [0, 1] s")
        for name in ("kp_xy", "kd_xy", "kp_z", "kd_z", "max_accel_mps2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v}: must be > 0")


class ClosedFormTracker:
    """Position/velocity PD + feed-forward -> attitude + collective thrust; no solver, no state.

    ``update(t_s, x, p_ref, v_ref, a_ref, yaw_rad, accel_bias)`` with ``x`` (13,) the measured state
    [p, v, q_wxyz, w] (ENU/FLU) and references in ENU m, m/s, m/s^2 returns an
    :class:`~tracking.nmpc.AttitudeSetpoint` (status ``"fallback"``, event ``closed_form``) that has
    passed the same validation as the NMPC's (finite, unit quaternion, tilt and thrust in bounds).
    """

    def __init__(self, params: QuadrotorParams, limits: SetpointLimits, gains: FallbackGains | None = None):
        self.params = params
        self.limits = limits
        self.gains = gains or FallbackGains()
        self._weight_n = params.mass_kg * params.gravity_mps2

    def acceleration_command(
        self,
        x: npt.ArrayLike,
        p_ref: npt.ArrayLike,
        v_ref: npt.ArrayLike,
        a_ref: npt.ArrayLike,
        accel_bias: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """The commanded acceleration (3,) ENU m/s^2, before the tilt and thrust limits."""
        g = self.gains
        xs = np.asarray(x, dtype=float)
        ep = np.asarray(p_ref, dtype=float) - xs[0:3]
        ev = np.asarray(v_ref, dtype=float) - xs[3:6]
        fb = np.array(
            [
                g.kp_xy * ep[0] + g.kd_xy * ev[0],
                g.kp_xy * ep[1] + g.kd_xy * ev[1],
                g.kp_z * ep[2] + g.kd_z * ev[2],
            ]
        )
        n = float(np.linalg.norm(fb))
        if n > g.max_accel_mps2:
            fb *= g.max_accel_mps2 / n
        a = np.asarray(a_ref, dtype=float) + fb
        if accel_bias is not None:
            a = a - np.asarray(accel_bias, dtype=float)
        return a

    def update(
        self,
        t_s: float,
        x: npt.ArrayLike,
        p_ref: npt.ArrayLike,
        v_ref: npt.ArrayLike,
        a_ref: npt.ArrayLike,
        yaw_rad: float,
        accel_bias: npt.ArrayLike | None = None,
    ) -> AttitudeSetpoint:
        a = self.acceleration_command(x, p_ref, v_ref, a_ref, accel_bias)
        # the thrust must also push against the model's drag (0 in the paper's model)
        a = a - self.params.drag_accel(np.asarray(x, dtype=float)[3:6])
        m, grav = self.params.mass_kg, self.params.gravity_mps2
        lim = self.limits
        fz = m * (a[2] + grav)
        # vertical first: within the thrust bounds at the largest tilt, never below a tenth of g
        fz = float(
            np.clip(fz, max(0.1 * m * grav, lim.thrust_min_n), lim.thrust_max_n * math.cos(lim.max_tilt_rad))
        )
        fxy = m * a[0:2]
        max_xy = fz * math.tan(0.99 * lim.max_tilt_rad)  # inside the gate: it need not clamp again
        nxy = float(np.linalg.norm(fxy))
        if nxy > max_xy:
            fxy *= max_xy / nxy
        f = np.array([fxy[0], fxy[1], fz])
        thrust_n = float(np.clip(np.linalg.norm(f), lim.thrust_min_n, lim.thrust_max_n))
        q = quat_from_z_axis(f, yaw_rad)
        return validate_setpoint(
            t_s,
            q,
            thrust_n,
            np.zeros(3),
            lim,
            fallback_thrust_n=self._weight_n,
            status="fallback",
            events=("closed_form",),
            solve_ms=0.0,
        )

    def reference_acceleration(self, ref: npt.ArrayLike) -> FloatArray:
        """(3,) ENU m/s^2: the acceleration of a reference (17,) [p, v, q_wxyz, w, rotor thrusts] under
        the shared model: collective thrust along its body z over the mass, less gravity, plus the
        drag at its velocity (a planned thrust already pushes against the drag)."""
        r = np.asarray(ref, dtype=float)
        thrust_n = float(np.sum(r[13:17]))
        a = quat_to_rotmat(r[6:10])[:, 2] * (thrust_n / self.params.mass_kg)
        a[2] -= self.params.gravity_mps2
        return a + self.params.drag_accel(r[3:6])

    def update_on_reference(
        self,
        t_s: float,
        x: npt.ArrayLike,
        reference_at: Callable[[float], FloatArray],
        yaw_rad: float,
        accel_bias: npt.ArrayLike | None = None,
    ) -> AttitudeSetpoint:
        """:meth:`update` on a planned reference: ``reference_at(t)`` gives the (17,) reference at
        absolute ``t`` (s); it is sampled ``attitude_lead_s`` ahead and compared with the vehicle's
        position advanced as far at its velocity (see the module's docstring)."""
        lead = self.gains.attitude_lead_s
        r = np.asarray(reference_at(t_s + lead), dtype=float)
        xs = np.array(x, dtype=float)
        xs[0:3] = xs[0:3] + lead * xs[3:6]
        return self.update(t_s, xs, r[0:3], r[3:6], self.reference_acceleration(r), yaw_rad, accel_bias)
