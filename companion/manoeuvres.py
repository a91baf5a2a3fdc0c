"""Closed-form manoeuvres the guidance core flies when it does not fly an SCP plan (pure numerics).

- :func:`quintic_plan`: the go-around climb (rest-to-rest quintic per axis);
- :func:`terminal_descent_plan`: the last metres, relative to the predicted pad.

Frames: z-up ENU inertial, body FLU, quaternions ``[w, x, y, z]`` body -> ENU; SI units.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from companion.safety import HoldEnvelope, hold_impact_speed_mps
from planning.model import NU, NX, FloatArray, QuadrotorParams
from planning.trajectory import Plan
from tracking.reference import quintic_coeffs

QUINTIC_NODES = 31  # nodes of a go-around plan
DESCENT_NODES = 41  # nodes of a terminal-descent plan
DESCENT_MIN_DURATION_S = 0.4  # shortest terminal descent considered
DESCENT_SEARCH_SPAN_S = 4.0  # durations tried: [t_min, t_min + this] in DESCENT_STEP_S steps
DESCENT_STEP_S = 0.1
ALIGN_FRACTION = 0.75  # the horizontal quintic ends this far into the descent: aligned, then down
ALIGN_SETTLE_S = 0.4  # ... and this long before the vertical one passes ``align_above_m`` (the gate)
ALIGN_MIN_FRACTION = 0.35  # ... but not earlier than this far into the descent
UNDERSHOOT_WEIGHT = 10.0  # violation per metre below the pad plane (vs m/s^2 of the others)


def carrier_track(carrier: Any, t_abs: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The carrier's position, velocity and acceleration (each (K, 3)) at the times ``t_abs``: in
    one pass where the motion offers it (``track``, the service's prediction), else node by node."""
    track = getattr(carrier, "track", None)
    if track is not None:
        return track(t_abs)
    return (
        np.array([carrier.position_m(tk) for tk in t_abs]),
        np.array([carrier.velocity_mps(tk) for tk in t_abs]),
        np.array([carrier.acceleration_mps2(tk) for tk in t_abs]),
    )


def _horizontal_end_s(
    T: float, z0: float, vz0: float, z_end: float, vz_end: float, az0: float, align_above_m: float
) -> float:
    """When the horizontal quintic of a descent of duration ``T`` (s) ends: ``ALIGN_FRACTION`` of
    it, or ``ALIGN_SETTLE_S`` before the vertical quintic (``z0``, ``vz0``, ``az0`` to ``z_end``,
    ``vz_end``; m, m/s, m/s^2 relative to the pad) first passes ``align_above_m``, if earlier
    (never before ``ALIGN_MIN_FRACTION`` of it)."""
    t_h = ALIGN_FRACTION * T
    if align_above_m <= z_end or z0 <= align_above_m:
        return t_h
    c = quintic_coeffs(z0, vz0, z_end, vz_end, T, az0)
    ts = np.linspace(0.0, T, 101)
    below = np.nonzero(np.vander(ts, 6, increasing=True) @ c <= align_above_m)[0]
    if below.size == 0:
        return t_h
    return float(min(t_h, max(ts[below[0]] - ALIGN_SETTLE_S, ALIGN_MIN_FRACTION * T)))


def quintic_plan(
    params: QuadrotorParams, x0: FloatArray, p_end: FloatArray, duration_s: float, t0_s: float
) -> Plan:
    """Rest-to-rest move from ``x0``'s position/velocity to ``p_end`` (3,) in ``duration_s`` (quintic
    per axis, zero end velocity and accelerations), level attitude, rotor thrusts from the vertical
    acceleration. The go-around climb; the NMPC resolves the tilt needed for the horizontal part."""
    n = QUINTIC_NODES
    t = np.linspace(0.0, duration_s, n)
    T = float(duration_s)
    pw = np.vander(t, 6, increasing=True)
    x = np.zeros((n, NX))
    x[:, 6] = 1.0
    az = np.zeros(n)
    for i in range(3):
        c = quintic_coeffs(float(x0[i]), float(x0[3 + i]), float(p_end[i]), 0.0, T)
        dc = np.array([c[1], 2 * c[2], 3 * c[3], 4 * c[4], 5 * c[5], 0.0])
        ddc = np.array([2 * c[2], 6 * c[3], 12 * c[4], 20 * c[5], 0.0, 0.0])
        x[:, i] = pw @ c
        x[:, 3 + i] = pw @ dc
        if i == 2:
            az = pw @ ddc
    u_each = params.mass_kg * (params.gravity_mps2 + az) / 4.0
    u_each = np.clip(u_each, params.rotor_thrust_min_n, params.rotor_thrust_max_n)
    u = np.repeat(u_each[:, None], NU, axis=1)
    return Plan(t, x, u, t_l_s=T / 2, t_f_s=T, status="converged", params=params, t0_s=t0_s)


def terminal_descent_plan(
    params: QuadrotorParams,
    rel_p0: FloatArray,
    rel_v0: FloatArray,
    carrier: Any,
    pad_offset: FloatArray,
    t0_s: float,
    yaw_rad: float,
    touchdown_speed_mps: float = 0.15,
    max_accel_mps2: float = 4.0,
    mean_descent_mps: float = 0.5,
    duration_s: float | None = None,
    rel_a0: FloatArray | None = None,
    rotor_margin_n: float = 0.0,
    hold: HoldEnvelope | None = None,
    max_tilt_deg: float | None = None,
    external_accel_mps2: FloatArray | None = None,
    end_height_m: float = 0.0,
    dwell_s: float = 0.0,
    align_above_m: float = 0.0,
) -> tuple[Plan, float]:
    """The last metres, flown relative to the predicted pad (like PX4's land mode, but on a moving
    carrier): quintic in the relative position from (``rel_p0``, ``rel_v0``) to the pad centre,
    arriving at ``touchdown_speed_mps`` downward with zero relative horizontal velocity. Absolute
    state = predicted pad + relative; attitude along the needed specific force; rotor thrusts from
    it. The duration is the shortest (but at least height / ``mean_descent_mps``) that keeps the
    feet above the pad, the relative acceleration below ``max_accel_mps2`` and the collective
    thrust within the rotor bounds ``rotor_margin_n`` inside the vehicle's (a quadrotor sinks at
    most at ``g - 4 T_min / m``: the paper's vehicle with the 0.3 N margin only at 0.7 m/s^2, and a
    quintic that asked for more left the vehicle behind its reference, then touching down at
    0.6-0.7 m/s, measured on paper-2); ``duration_s`` fixes it (a refresh toward the same touchdown
    time with a newer carrier prediction). Returns the plan and how far the best duration still
    breaks those limits (0 when it keeps them: 10 x undershoot in m + excess acceleration and
    thrust per mass in m/s^2): coming in too fast, no quintic can be flown.

    ``hold``: among the durations that keep those limits, the shortest whose every point is safe
    to be the last setpoint PX4 holds (:class:`companion.safety.HoldEnvelope`: its relative height,
    sink and acceleration held), else the one least over the envelope's impact speed. A quick
    quintic accelerates down at minimum thrust, then brakes: held there, it drops onto the pad (on
    paper-4 the hold floor then had to fight it, and it touched down at 0.68 m/s).

    ``max_tilt_deg``: likewise, preferred are durations whose specific force (carrier acceleration,
    drag and the quintic's) never tilts the thrust more than this: a quick quintic behind a moving
    carrier asked for more tilt than a setpoint may have, the vehicle fell 1 m behind, caught up
    and overshot, and touched down sliding at 0.66 m/s (campaign case, px4-sih, 0.84 m/s carrier).
    The excess (hold m/s + tilt rad x g) is the second criterion, after the limit violation.

    ``external_accel_mps2`` (3,): the state filter's estimate of what the model lacks (wind, mostly:
    3 m/s of wind on SIH's drag is 3 m/s^2, 17 deg of tilt before any manoeuvre); the thrust must
    also cancel it, so it counts in the thrust and tilt checks (not in the plan's attitude: the
    NMPC gets the same estimate and resolves it).

    ``end_height_m`` > 0 with ``dwell_s`` > 0: the alignment gate instead of the touchdown: the
    quintic ends at rest ``end_height_m`` above the pad centre and the plan then holds there,
    relative to the predicted pad, for ``dwell_s`` (the gate's hover while the vehicle aligns).

    ``align_above_m`` > 0 (a descent to touchdown through the alignment gate at that height): the
    horizontal quintic ends ``ALIGN_SETTLE_S`` before the vertical one passes it (at most
    ``ALIGN_FRACTION`` into the descent, at least ``ALIGN_MIN_FRACTION``), so that the vehicle meets
    the gate over the centre and at rest across the pad: ending at 0.75 T, the reference itself was
    still 0.18 m off and 0.6 m/s across at the gate, the vehicle 0.33 m and 1.1 m/s (campaign,
    circling carrier), and the gate's hover could not settle it."""
    from planning.model import quat_from_z_axis

    n = DESCENT_NODES
    g = params.gravity_mps2
    best: tuple[float, float, float, Any] | None = None  # (violation, excess, T, profile)
    gate = dwell_s > 0.0
    if gate and not end_height_m > 0.0:
        raise ValueError(f"end_height_m = {end_height_m}: a dwell needs a gate above the pad")
    end_vz = 0.0 if gate else -touchdown_speed_mps
    h0 = max(float(rel_p0[2]) - end_height_m, 0.05)
    vz0 = float(rel_v0[2])
    t_min = max(DESCENT_MIN_DURATION_S, abs(float(rel_p0[2]) - end_height_m) / mean_descent_mps)
    g_vec = np.array([0.0, 0.0, g])
    if external_accel_mps2 is not None and np.all(np.isfinite(external_accel_mps2)):
        g_vec = g_vec - np.asarray(external_accel_mps2, dtype=float)
    f_min = 4.0 * (params.rotor_thrust_min_n + rotor_margin_n) / params.mass_kg
    f_max = 4.0 * (params.rotor_thrust_max_n - rotor_margin_n) / params.mass_kg
    # coming in fast: start braking at once (the deceleration that stops the sink within the height)
    a0 = min(vz0 * vz0 / (2.0 * h0), max_accel_mps2) if vz0 < 0 else 0.0
    acc0 = np.array([0.0, 0.0, a0]) if rel_a0 is None else np.asarray(rel_a0, dtype=float)
    durations = (
        [duration_s]
        if duration_s is not None
        else list(np.arange(t_min, t_min + DESCENT_SEARCH_SPAN_S + 0.01, DESCENT_STEP_S))
    )
    for T in durations:
        t = np.linspace(0.0, T + dwell_s, n)
        prof = np.zeros((3, n, 3))  # rel position, velocity, acceleration
        t_h = _horizontal_end_s(
            float(T), float(rel_p0[2]), vz0, end_height_m, end_vz, float(acc0[2]), align_above_m
        )
        for i in range(3):
            end_v = end_vz if i == 2 else 0.0
            end_p = end_height_m if i == 2 else 0.0
            t_axis = float(T) if i == 2 else t_h
            c = quintic_coeffs(float(rel_p0[i]), float(rel_v0[i]), end_p, end_v, t_axis, float(acc0[i]))
            dc = np.array([c[1], 2 * c[2], 3 * c[3], 4 * c[4], 5 * c[5], 0.0])
            ddc = np.array([2 * c[2], 6 * c[3], 12 * c[4], 20 * c[5], 0.0, 0.0])
            # past t_axis the quintic is held at its end (the horizontal one over the pad centre,
            # the gate's vertical one at its height), at rest relative to the pad
            pwa = np.vander(np.minimum(t, t_axis), 6, increasing=True)
            prof[0, :, i], prof[1, :, i], prof[2, :, i] = pwa @ c, pwa @ dc, pwa @ ddc
        undershoot = max(0.0, -float(np.min(prof[0, :-1, 2])))
        over_acc = max(0.0, float(np.max(np.linalg.norm(prof[2], axis=1))) - max_accel_mps2)
        c_pos, c_vel, c_acc = carrier_track(carrier, t0_s + t)
        f_abs = c_acc + prof[2] + g_vec
        if params.drag_n_per_mps:  # the thrust also pushes against the drag
            f_abs = f_abs - params.drag_accel(c_vel + prof[1])
        thrust_per_mass = np.linalg.norm(f_abs, axis=1)  # collective thrust / mass (m/s^2)
        over_thrust = max(0.0, float(np.max(thrust_per_mass)) - f_max, f_min - float(np.min(thrust_per_mass)))
        viol = UNDERSHOOT_WEIGHT * undershoot + over_acc + over_thrust
        excess = 0.0  # the second criterion: over the tilt bound (rad x g) and the hold envelope (m/s)
        if max_tilt_deg is not None and viol == 0.0:
            tilt = np.arctan2(np.linalg.norm(f_abs[:, 0:2], axis=1), f_abs[:, 2])
            excess += max(0.0, float(np.max(tilt)) - np.radians(max_tilt_deg)) * g
        if hold is not None and viol == 0.0:
            hz, hv, ha = prof[0, :-1, 2], prof[1, :-1, 2], prof[2, :-1, 2]
            worst = max(
                hold_impact_speed_mps(float(a), float(b), float(c), hold)
                for a, b, c in zip(hz, hv, ha, strict=True)
            )
            excess += max(0.0, worst - hold.impact_mps)
        if best is None or viol < best[0] - 1e-9 or (viol <= best[0] + 1e-9 and excess < best[1] - 1e-9):
            best = (viol, excess, float(T), (t, prof, (c_pos, c_vel, c_acc)))
        if viol == 0.0 and excess == 0.0:
            break  # the shortest within the limits (and, where asked, the tilt bound and the hold)
    assert best is not None
    T = best[2]
    t, prof, (c_pos, c_vel, c_acc) = best[3]
    x = np.zeros((n, NX))
    x[:, 0:3] = c_pos + np.asarray(pad_offset, dtype=float) + prof[0]
    x[:, 3:6] = c_vel + prof[1]
    f_all = c_acc + prof[2] + np.array([0.0, 0.0, g]) - params.drag_accel(x[:, 3:6])
    for k in range(n):
        x[k, 6:10] = quat_from_z_axis(f_all[k], yaw_rad)
    thrust = params.mass_kg * np.linalg.norm(f_all, axis=1)
    u_each = np.clip(thrust / 4.0, params.rotor_thrust_min_n, params.rotor_thrust_max_n)
    u = np.repeat(u_each[:, None], NU, axis=1)
    t_end = T + dwell_s
    plan = Plan(t, x, u, t_l_s=t_end / 2, t_f_s=t_end, status="converged", params=params, t0_s=t0_s)
    return plan, best[0]
