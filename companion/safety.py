"""Safety: the last gate on every outgoing setpoint, watchdogs, and the touchdown check.

Pure functions and small state holders (no I/O, no clocks: times are passed in). The mission state
machine (:mod:`companion.mission`) turns the :class:`Fault` values found here into actions.

Failsafe decisions (each one an event in the report):

======================================  =================================================
condition                               decision
======================================  =================================================
vehicle telemetry older than 0.3 s      request HOLD, stop streaming (final: holding)
carrier older than 0.5 s (landing)      ABORT -> GO_AROUND (bounded) or HOLD
carrier off its predicted path (DESC.)  ABORT -> GO_AROUND (bounded) or HOLD
3 replans failed or late in a row       ABORT -> GO_AROUND (bounded) or HOLD
PX4 leaves OFFBOARD (pilot, failsafe)   stop commanding at once, never re-engage (aborted)
touchdown (ON_GROUND + rel. pos/vel)    disarm only when the relative state is safe
invalid setpoint from the tracker       level hover setpoint instead (event)
======================================  =================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from companion.config import MAX_TILT_DEG
from planning.geometry import yaw_from_quat
from planning.model import FloatArray


class Fault(Enum):
    VEHICLE_STALE = "vehicle_telemetry_lost"
    CARRIER_STALE = "carrier_telemetry_lost"
    CARRIER_DEVIATION = "carrier_left_predicted_path"
    REPLAN_FAILURES = "replans_failed"
    FIRST_PLAN_TIMEOUT = "no_first_plan"
    PILOT_OVERRIDE = "left_offboard"
    DESCENT_UNSAFE = "descent_too_fast"
    PAD_UNCERTAIN = "pad_height_unknown"  # the pad is not known well enough to descend onto it
    OFF_PAD_LOW = "off_pad_low"  # the terminal descent low beside the pad: no touchdown left to fly
    TRACKER_FAILURES = "nmpc_failures"  # the NMPC fell back this many ticks in a row: PX4 takes over


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds (SI). ``thrust_min_norm``/``thrust_max_norm``: normalized thrust bounds that may
    leave; ``max_tilt_deg``: setpoint tilt bound."""

    vehicle_timeout_s: float = 0.3
    carrier_timeout_s: float = 0.5
    carrier_deviation_m: float = 0.35
    max_replan_failures: int = 3
    max_tilt_deg: float = MAX_TILT_DEG
    thrust_min_norm: float = 0.0
    thrust_max_norm: float = 1.0
    touchdown_max_offset_m: float = 0.25
    touchdown_max_rel_speed_mps: float = 0.3


# -------------------------------------------------------------------------- setpoint gate
@dataclass(frozen=True)
class GatedSetpoint:
    """What may go out in SET_ATTITUDE_TARGET (planner frames ENU/FLU, normalized thrust)."""

    q_enu_flu_wxyz: FloatArray
    thrust_norm: float
    replaced: bool
    reason: str


def level_hover(yaw_rad: float, hover_thrust_norm: float) -> tuple[FloatArray, float]:
    """Level attitude with heading ``yaw_rad`` (ENU, from +x toward +y) and hover thrust."""
    y = yaw_rad if math.isfinite(yaw_rad) else 0.0
    q = np.array([math.cos(y / 2.0), 0.0, 0.0, math.sin(y / 2.0)])
    thr = hover_thrust_norm if math.isfinite(hover_thrust_norm) and 0.0 < hover_thrust_norm < 1.0 else 0.5
    return q, thr


def yaw_of(q_wxyz: FloatArray) -> float:
    """Heading (rad, ENU) of a body FLU -> ENU quaternion; 0 if not finite."""
    yaw = yaw_from_quat(q_wxyz)
    return yaw if math.isfinite(yaw) else 0.0


def setpoint_problem(q_wxyz: FloatArray, thrust_norm: float, limits: SafetyLimits) -> str:
    """Why this setpoint must not leave ("" when it may): finite, unit quaternion, tilt, thrust."""
    q = np.asarray(q_wxyz, dtype=float).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        return "non-finite attitude"
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-3:
        return f"quaternion norm {n:.4f} != 1"
    if not math.isfinite(thrust_norm):
        return "non-finite thrust"
    if not (limits.thrust_min_norm <= thrust_norm <= limits.thrust_max_norm):
        return f"thrust {thrust_norm:.3f} outside [{limits.thrust_min_norm}, {limits.thrust_max_norm}]"
    cos_tilt = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2) / (n * n)
    tilt = math.degrees(math.acos(min(max(cos_tilt, -1.0), 1.0)))
    if tilt > limits.max_tilt_deg + 1e-6:
        return f"tilt {tilt:.1f} deg > {limits.max_tilt_deg} deg"
    return ""


def gate_setpoint(
    q_wxyz: FloatArray, thrust_norm: float, limits: SafetyLimits, *, yaw_rad: float, hover_thrust_norm: float
) -> GatedSetpoint:
    """The last gate: the setpoint itself when valid, else a level hover setpoint (same heading)."""
    why = setpoint_problem(q_wxyz, thrust_norm, limits)
    if not why:
        q = np.asarray(q_wxyz, dtype=float) / float(np.linalg.norm(q_wxyz))
        return GatedSetpoint(q, float(thrust_norm), False, "")
    q, thr = level_hover(yaw_rad, hover_thrust_norm)
    thr = min(max(thr, limits.thrust_min_norm), limits.thrust_max_norm)
    return GatedSetpoint(q, thr, True, why)


# -------------------------------------------------------------------------- hold envelope
@dataclass(frozen=True)
class HoldEnvelope:
    """Every setpoint that leaves must be safe to be the last one.

    When the stream stops (the service killed, starved or cut off) PX4 keeps flying the last
    attitude + thrust setpoint for COM_OF_LOSS_T, then its own failsafe takes over (measured on
    genuine PX4: held 1.1 s; a low-thrust descent setpoint held that long met the ground at
    2.6-3.3 m/s). ``hold_s``: how long a setpoint may be held (COM_OF_LOSS_T plus the link's
    latency; 0 turns the envelope off); ``brake_mps2``: how hard PX4's failsafe is assumed to brake
    a descent after that (its climb-first RTL or HOLD, conservatively below MPC_ACC_UP_MAX);
    ``impact_mps``: the fastest the vehicle may meet the surface below it."""

    hold_s: float = 1.2
    brake_mps2: float = 2.0
    impact_mps: float = 1.0


def hold_impact_speed_mps(height_m: float, vz_mps: float, accel_mps2: float, env: HoldEnvelope) -> float:
    """Speed (m/s) at which the vehicle meets the surface ``height_m`` below it when the vertical
    acceleration ``accel_mps2`` (up +, net of gravity) is held ``env.hold_s`` from the vertical
    speed ``vz_mps`` (up +, relative to the surface), then a descent is braked at
    ``env.brake_mps2``; 0 when it never meets it. Drag is left out (it only slows a descent)."""
    h, v, a, t = float(height_m), float(vz_mps), float(accel_mps2), env.hold_s
    if h <= 0.0:
        return max(-v, 0.0)
    h_t = h + v * t + 0.5 * a * t * t
    lowest_inside = a > 0.0 and 0.0 < -v / a < t and h - v * v / (2.0 * a) <= 0.0
    if h_t <= 0.0 or lowest_inside:  # meets it during the hold: speed from energy at height 0
        return math.sqrt(max(v * v - 2.0 * a * h, 0.0))
    v_t = v + a * t
    if v_t >= 0.0:
        return 0.0
    return math.sqrt(max(v_t * v_t - 2.0 * env.brake_mps2 * h_t, 0.0))


def hold_safe_thrust_n(
    height_m: float,
    vz_mps: float,
    thrust_n: float,
    cos_tilt: float,
    mass_kg: float,
    gravity_mps2: float,
    thrust_max_n: float,
    env: HoldEnvelope,
    drag_accel_mps2: float = 0.0,
) -> float:
    """The least collective thrust (N) >= ``thrust_n`` whose hold at this attitude (``cos_tilt`` of
    the body z axis from vertical) keeps :func:`hold_impact_speed_mps` within ``env.impact_mps``.
    ``drag_accel_mps2``: the vertical drag acceleration at the current speed (up +), held constant
    (a descent that speeds up meets more drag than that: conservative);
    ``thrust_max_n`` when even that does not (the most the envelope can do). ``thrust_n`` itself
    whenever it is already safe, the envelope is off or the inputs are not finite: this is a floor
    on the tracker's thrust, never a replacement of its attitude. About 30 closed-form evaluations."""
    vals = (height_m, vz_mps, thrust_n, cos_tilt, thrust_max_n, drag_accel_mps2)
    if env.hold_s <= 0.0 or not all(math.isfinite(v) for v in vals) or cos_tilt <= 0.0:
        return thrust_n

    def impact(f: float) -> float:
        a = f * cos_tilt / mass_kg - gravity_mps2 + drag_accel_mps2
        return hold_impact_speed_mps(height_m, vz_mps, a, env)

    if thrust_n >= thrust_max_n or impact(thrust_n) <= env.impact_mps:
        return thrust_n
    if impact(thrust_max_n) > env.impact_mps:
        return thrust_max_n
    lo, hi = thrust_n, thrust_max_n  # impact(lo) too fast, impact(hi) within: monotone in thrust
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if impact(mid) <= env.impact_mps:
            hi = mid
        else:
            lo = mid
    return hi


# -------------------------------------------------------------------------- watchdogs
def vehicle_stale(age_s: float, limits: SafetyLimits) -> bool:
    """Vehicle telemetry older than the limit (inf/nan count as stale)."""
    return not (age_s <= limits.vehicle_timeout_s)


def carrier_stale(age_s: float, limits: SafetyLimits) -> bool:
    return not (age_s <= limits.carrier_timeout_s)


def carrier_deviation_m(measured_pos_m: FloatArray, predicted_pos_m: FloatArray) -> float:
    """Distance (m) between where the carrier is and where the active plan expected it."""
    d = np.asarray(measured_pos_m, dtype=float) - np.asarray(predicted_pos_m, dtype=float)
    v = float(np.linalg.norm(d))
    return v if math.isfinite(v) else math.inf


class ReplanWatch:
    """Counts failed or late replans in a row; ``tripped`` at ``max_failures``."""

    def __init__(self, max_failures: int) -> None:
        self.max_failures = max_failures
        self.streak = 0
        self.failed_total = 0
        self.late_total = 0
        self.ok_total = 0

    def record(self, outcome: str) -> None:
        """``outcome``: "ok" | "failed" | "late"."""
        if outcome == "ok":
            self.streak = 0
            self.ok_total += 1
            return
        self.streak += 1
        if outcome == "late":
            self.late_total += 1
        else:
            self.failed_total += 1

    def reset(self) -> None:
        self.streak = 0

    @property
    def tripped(self) -> bool:
        return self.streak >= self.max_failures


# -------------------------------------------------------------------------- touchdown
@dataclass(frozen=True)
class TouchdownCheck:
    """``safe``: the relative state allows disarming; ``reason`` says why not."""

    safe: bool
    horizontal_offset_m: float
    relative_speed_mps: float
    reason: str


def check_touchdown(
    on_ground: bool, rel_pos_m: FloatArray, rel_vel_mps: FloatArray, limits: SafetyLimits
) -> TouchdownCheck:
    """Disarm is safe only with landed state ON_GROUND, the feet within the pad offset bound of its
    centre and the vehicle moving with the carrier (relative speed below the bound)."""
    rp = np.asarray(rel_pos_m, dtype=float)
    rv = np.asarray(rel_vel_mps, dtype=float)
    off = float(np.linalg.norm(rp[0:2]))
    spd = float(np.linalg.norm(rv))
    if not (math.isfinite(off) and math.isfinite(spd)):
        return TouchdownCheck(False, off, spd, "relative state not finite")
    if not on_ground:
        return TouchdownCheck(False, off, spd, "landed state is not ON_GROUND")
    if off > limits.touchdown_max_offset_m:
        return TouchdownCheck(False, off, spd, f"{off:.2f} m off the pad centre")
    if spd > limits.touchdown_max_rel_speed_mps:
        return TouchdownCheck(False, off, spd, f"relative speed {spd:.2f} m/s")
    return TouchdownCheck(True, off, spd, "")


def inside_cone(rel_pos_m: FloatArray, cone_angle_deg: float, max_height_m: float) -> bool:
    """Vehicle above the pad, inside the landing cone and below ``max_height_m``. The paper's
    gamma_c is measured from the pad plane (as the planner's constraint):
    ``horizontal <= height / tan(gamma_c)``."""
    rp = np.asarray(rel_pos_m, dtype=float)
    h = float(rp[2])
    if not (0.0 < h <= max_height_m):
        return False
    horiz = float(np.linalg.norm(rp[0:2]))
    return horiz <= h / math.tan(math.radians(cone_angle_deg))
