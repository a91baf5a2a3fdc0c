"""In-process closed loop: planner -> NMPC -> simulated vehicle -> measured state, no sockets.

Time: one clock, the sim's (s), which is also the plan clock of the scenario (t = 0 at the start).
Frames: ENU / FLU, SI units throughout (the MAVLink edge is not involved here).

Honest timing: a replan started at sim time ``t`` from the state measured at ``t`` takes effect
only at ``t + compute_s`` where ``compute_s`` is its measured wall time (so a slow planner costs
tracking quality as it would on the vehicle). Control commands reach the vehicle after the
disturbance model's ``latency_s`` through a command queue.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from companion.config import MAX_TILT_DEG
from planning.carrier import CarrierMotion
from planning.model import FloatArray, QuadrotorParams, tilt_rad
from planning.trajectory import Plan


class PlanResultLike(Protocol):
    """What a planner returns (``planning.planner.PlanResult`` satisfies it)."""

    @property
    def plan(self) -> Plan: ...


class ReplannerLike(Protocol):
    """A receding-horizon planner: a plan from ``start_state`` at ``t_now`` (absolute, s)."""

    def plan(
        self,
        start_state: FloatArray,
        t_now_s: float,
        /,
        *,
        carrier: CarrierMotion,
        warm_start: Plan | None,
    ) -> PlanResultLike: ...


class ContactFn(Protocol):
    def __call__(
        self,
        lander_state: FloatArray,
        pad_position_enu_m: FloatArray,
        pad_velocity_enu_mps: FloatArray,
        params: QuadrotorParams,
    ) -> Any: ...


@dataclass(frozen=True)
class LoopConfig:
    """Closed-loop settings. ``replan_hz`` 0 disables replanning (the first plan is flown)."""

    control_hz: float = 50.0
    replan_hz: float = 10.0
    max_time_s: float = 12.0
    hover_thrust_nominal: float = 0.5
    estimate_hover_thrust: bool = True
    accel_window_ticks: int = 5  # velocity-difference window for the hover-thrust estimator
    replan_min_remaining_s: float = 0.6  # no replans this close to the planned touchdown
    contact_substep_s: float = 0.004
    # a replan is discarded (an event) when it took longer than this (stale: the state it started
    # from is old) or when it lands later than the plan it would replace by more than
    # replan_max_delay_s (a receding horizon that keeps postponing the touchdown never lands)
    replan_deadline_s: float = 0.3
    replan_max_delay_s: float = 0.5
    replan_total_delay_s: float = 0.75  # ... or later than the FIRST plan's touchdown by this
    replan_max_iterations: int = 10
    # None: a replan takes effect after its MEASURED compute time (honest, but run-to-run
    # variable under CPU load); a number: after this fixed modelled time (reproducible runs;
    # tests use it). The measured time is reported either way.
    replan_delay_s: float | None = None
    # a replan must be flyable: body rates within this factor of the vehicle's body_rate_max and
    # tilt within plan_max_tilt_deg at every node (measured: replans that break these were the
    # ones that threw the tracker off)
    plan_max_rate_factor: float = 1.5
    plan_max_tilt_deg: float = MAX_TILT_DEG
    filter_state: bool = True  # Kalman filter on p, v, bias (tracking.estimator.StateFilter)
    compensate_latency: bool = True  # NMPC plans from the state predicted over the latency
    use_accel_bias: bool = True  # NMPC model includes the filter's external-acceleration estimate


@dataclass
class LoopLog:
    """Time series of one run (arrays of equal length, one row per control tick)."""

    t_s: list[float] = field(default_factory=list)
    pos_true_m: list[FloatArray] = field(default_factory=list)
    pos_ref_m: list[FloatArray] = field(default_factory=list)
    carrier_m: list[FloatArray] = field(default_factory=list)
    thrust_cmd_n: list[float] = field(default_factory=list)
    rotor_thrust_n: list[FloatArray] = field(default_factory=list)
    tilt_deg: list[float] = field(default_factory=list)
    nmpc_ms: list[float] = field(default_factory=list)
    hover_thrust: list[float] = field(default_factory=list)
    accel_bias_mps2: list[FloatArray] = field(default_factory=list)
    # (sim time the replan started, sim time its plan took effect = start + measured compute)
    replan_activation: list[tuple[float, float]] = field(default_factory=list)


@dataclass(frozen=True)
class LoopResult:
    """Summary of one closed-loop run (definitions as issue 4)."""

    outcome: str  # "touchdown" | "crash" | "timeout"
    landed: bool
    t_end_s: float
    touchdown_error_m: float  # horizontal distance from the pad centre at contact (nan: none)
    touchdown_relative_speed_mps: float  # |v_lander - v_carrier| at contact (nan: none)
    tracking_rmse_m: float  # true position vs the plan being tracked, over all ticks
    nmpc_ms_p50: float
    nmpc_ms_p99: float
    replans: int
    replans_failed: int
    replan_ms_p50: float
    replan_ms_p99: float
    replan_rate_hz: float  # replans over the whole run
    # seconds in which the replanner runs (a plan is tracked with more than replan_min_remaining_s
    # left) and the replan rate over them: the "while tracking" figure, as the service reports it
    replan_active_s: float
    replan_rate_active_hz: float
    max_tilt_deg: float
    # max over the run of the vehicle's actual rotor thrusts beyond [T_min, T_max] (N); the mixer
    # clips, so this is 0 unless the vehicle model changes: rotor_saturation_fraction says how
    # often a rotor sat on a bound (lost attitude authority)
    rotor_thrust_violation_n: float
    rotor_saturation_fraction: float
    fallbacks: int
    events: tuple[str, ...]
    plans: tuple[Plan, ...]
    log: LoopLog

    def to_json(self) -> dict[str, Any]:
        def f(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {
            "outcome": self.outcome,
            "landed": self.landed,
            "t_end_s": f(self.t_end_s),
            "touchdown_error_m": f(self.touchdown_error_m),
            "touchdown_relative_speed_mps": f(self.touchdown_relative_speed_mps),
            "tracking_rmse_m": f(self.tracking_rmse_m),
            "nmpc_ms": {"p50": f(self.nmpc_ms_p50), "p99": f(self.nmpc_ms_p99)},
            "replans": self.replans,
            "replans_failed": self.replans_failed,
            "replan_ms": {"p50": f(self.replan_ms_p50), "p99": f(self.replan_ms_p99)},
            "replan_rate_hz": f(self.replan_rate_hz),
            "replan_active_s": f(self.replan_active_s),
            "replan_rate_active_hz": f(self.replan_rate_active_hz),
            "max_tilt_deg": f(self.max_tilt_deg),
            "rotor_thrust_violation_n": f(self.rotor_thrust_violation_n),
            "rotor_saturation_fraction": f(self.rotor_saturation_fraction),
            "nmpc_fallbacks": self.fallbacks,
            "events": list(self.events),
        }


def plan_unflyable(plan: Plan, params: QuadrotorParams, cfg: LoopConfig) -> str:
    """Why ``plan`` should not be flown ('' when it may): body rates or tilt beyond the limits.

    Rates count from node 3: node 2 may carry the tracker's rate limit (the start transition from
    a measured state, :class:`planning.planner.Planner` ``start_rate_max_radps``)."""
    rate = float(np.max(np.abs(plan.state[2:, 10:13])))
    if rate > cfg.plan_max_rate_factor * params.body_rate_max_radps:
        return f"body rate {rate:.2f} rad/s"
    s2 = float(np.max(plan.state[:, 7] ** 2 + plan.state[:, 8] ** 2))
    tilt = math.degrees(2.0 * math.asin(min(1.0, math.sqrt(s2))))
    if tilt > cfg.plan_max_tilt_deg:
        return f"tilt {tilt:.0f} deg"
    return ""


def _pct(a: list[float], q: float) -> float:
    return float(np.percentile(a, q)) if a else math.nan


def run_closed_loop(
    *,
    params: QuadrotorParams,
    start_state: FloatArray,
    carrier: CarrierMotion,
    pad_position_m: Callable[[float], FloatArray],
    pad_velocity_mps: Callable[[float], FloatArray],
    initial_plan: Plan,
    vehicle: Any,
    tracker: Any,
    contact: ContactFn,
    planner: ReplannerLike | None = None,
    config: LoopConfig | None = None,
) -> LoopResult:
    """Fly ``initial_plan`` (and its replans) on ``vehicle`` until contact, crash or timeout.

    ``vehicle``: a :class:`mav_link.mock.vehicle.VehicleSim` (``step``, ``measured_state``,
    ``true_state``, ``rotor_thrust_n``, ``t_s``); ``tracker``: a :class:`tracking.nmpc.NmpcTracker`;
    ``contact``: :func:`mav_link.mock.contact.check_contact`. ``vehicle.t_s`` must equal the plan
    clock at the start (0 for a scenario).
    """
    from mav_link.mock.vehicle import AttitudeThrustCommand
    from tracking.estimator import StateFilter, predict_ahead
    from tracking.thrust import HoverThrustEstimator, ThrustMap

    cfg = config or LoopConfig()
    dt = 1.0 / cfg.control_hz
    latency = float(getattr(vehicle.disturbances, "latency_s", 0.0))
    weight_n = params.mass_kg * params.gravity_mps2
    estimator = HoverThrustEstimator(ThrustMap(cfg.hover_thrust_nominal, weight_n), params.gravity_mps2)
    filt = StateFilter(params.mass_kg, params.gravity_mps2)
    events: list[str] = []
    log = LoopLog()
    plans: list[Plan] = [initial_plan]
    tracker.set_plan(initial_plan)
    current_plan = initial_plan
    pending: tuple[float, Plan] | None = None  # (activation time, plan)
    replan_ms: list[float] = []
    replans = 0
    replans_failed = 0
    replan_active_s = 0.0
    replan_period = 1.0 / cfg.replan_hz if cfg.replan_hz > 0 else math.inf
    next_replan = replan_period
    cmd_queue: deque[tuple[float, Any, float, float]] = deque()  # (apply t, cmd, thr, thrust N)
    active_cmd: Any = None
    active_thr = cfg.hover_thrust_nominal
    active_thrust_n = weight_n
    vel_hist: deque[tuple[float, FloatArray, float]] = deque(maxlen=cfg.accel_window_ticks + 1)
    sq_err: list[float] = []
    max_tilt = 0.0
    thrust_violation = 0.0
    sat_steps = 0
    sat_hits = 0
    lo_n, hi_n = params.rotor_thrust_min_n, params.rotor_thrust_max_n
    outcome = "timeout"
    td_err = math.nan
    td_speed = math.nan
    t = float(vehicle.t_s)
    t_start = t
    end_first = initial_plan.t0_s + initial_plan.t_f_s

    while t < t_start + cfg.max_time_s:
        # ---- activate a finished replan
        if pending is not None and pending[0] <= t + 1e-9:
            tracker.set_plan(pending[1], t)
            current_plan = pending[1]
            pending = None
        # ---- measure and filter
        x_meas = vehicle.measured_state()
        x_filt = filt.update(t, x_meas, active_thrust_n) if cfg.filter_state else x_meas
        # ---- replan (synchronously; its result takes effect after its measured compute time)
        remaining = current_plan.t0_s + current_plan.t_f_s - t
        replanning = planner is not None and remaining > cfg.replan_min_remaining_s
        if replanning:
            replan_active_s += dt
        if replanning and planner is not None and pending is None and t >= next_replan - 1e-9:
            next_replan = t + replan_period
            w0 = time.perf_counter()
            try:
                res = planner.plan(x_filt, t, carrier=carrier, warm_start=current_plan)
                new_plan: Plan | None = res.plan
            except Exception as exc:  # a failed replan is an event, not a crash
                new_plan = None
                events.append(f"t={t:.2f} replan_error {type(exc).__name__}: {exc}")
            measured_s = time.perf_counter() - w0
            replan_ms.append(measured_s * 1e3)
            compute_s = measured_s if cfg.replan_delay_s is None else cfg.replan_delay_s
            replans += 1
            end_new = new_plan.t0_s + new_plan.t_f_s if new_plan is not None else math.inf
            end_cur = current_plan.t0_s + current_plan.t_f_s
            if new_plan is not None and new_plan.usable and compute_s > cfg.replan_deadline_s:
                replans_failed += 1
                events.append(f"t={t:.2f} replan_late {compute_s * 1e3:.0f} ms")
            elif (
                new_plan is not None
                and new_plan.usable
                and (
                    end_new > end_cur + cfg.replan_max_delay_s
                    or end_new > end_first + cfg.replan_total_delay_s
                )
            ):
                replans_failed += 1
                events.append(f"t={t:.2f} replan_postpones_touchdown by {end_new - end_cur:.2f} s")
            elif (
                new_plan is not None and new_plan.usable and (reason := plan_unflyable(new_plan, params, cfg))
            ):
                replans_failed += 1
                events.append(f"t={t:.2f} replan_unflyable {reason}")
            elif new_plan is not None and new_plan.usable:
                pending = (t + compute_s, new_plan)
                plans.append(new_plan)
                log.replan_activation.append((t, t + compute_s))
            else:
                replans_failed += 1
                if new_plan is not None:
                    events.append(f"t={t:.2f} replan_unusable status={new_plan.status}")
        # ---- hover thrust estimate from the measured vertical acceleration
        vel_hist.append((t, x_meas[3:6].copy(), active_thr))
        if cfg.estimate_hover_thrust and len(vel_hist) == vel_hist.maxlen:
            t_a, v_a, _ = vel_hist[0]
            az = float((x_meas[5] - v_a[2]) / (t - t_a))
            thr_mean = float(np.mean([h[2] for h in vel_hist]))
            drag_az = float(params.drag_accel(x_meas[3:6])[2])
            estimator.update(thr_mean, az, tilt_rad(x_meas[6:10]), dt, drag_accel_mps2=drag_az)
        # ---- control: filtered state, predicted over the command latency
        x_est = x_filt
        bias = filt.bias.copy() if cfg.filter_state and cfg.use_accel_bias else None
        t_ctrl = t
        if cfg.compensate_latency and latency > 0:
            thrust_ahead = cmd_queue[-1][3] if cmd_queue else active_thrust_n
            x_est = predict_ahead(x_est, latency, thrust_ahead, params.mass_kg, params.gravity_mps2, bias)
            t_ctrl = t + latency
        sp = tracker.update(t_ctrl, x_est, bias)
        if sp.status != "ok" or sp.events:
            events.append(f"t={t:.2f} nmpc {sp.status} {','.join(sp.events)}")
        thr = estimator.thrust_map.normalized_from_newtons(sp.thrust_n)
        cmd = AttitudeThrustCommand(
            q_enu_flu_wxyz=sp.q_enu_flu_wxyz,
            thrust_normalized=thr,
            body_rate_flu_radps=sp.body_rate_flu_radps,
        )
        cmd_queue.append((t + latency, cmd, thr, sp.thrust_n))
        # ---- log
        xt = vehicle.true_state
        # the reference actually tracked (blended across plan switches) at this tick's time
        p_ref = tracker.reference_at(t)[0:3]
        if t <= current_plan.t0_s + current_plan.t_f_s:  # RMSE over the plan (not the press-down)
            sq_err.append(float(np.sum((xt[0:3] - p_ref) ** 2)))
        log.t_s.append(t)
        log.pos_true_m.append(xt[0:3].copy())
        log.pos_ref_m.append(p_ref)
        log.carrier_m.append(np.asarray(pad_position_m(t), dtype=float))
        log.thrust_cmd_n.append(sp.thrust_n)
        log.rotor_thrust_n.append(vehicle.rotor_thrust_n)
        log.tilt_deg.append(math.degrees(tilt_rad(xt[6:10])))
        log.nmpc_ms.append(sp.solve_ms)
        log.hover_thrust.append(estimator.hover_thrust_normalized)
        log.accel_bias_mps2.append(filt.bias.copy())
        # ---- advance the vehicle to the next tick, applying queued commands when they arrive
        t_next = t + dt
        contact_res = None
        while t < t_next - 1e-9:
            while cmd_queue and cmd_queue[0][0] <= t + 1e-9:
                _, active_cmd, active_thr, active_thrust_n = cmd_queue.popleft()
            seg_end = t_next
            if cmd_queue and cmd_queue[0][0] < seg_end:
                seg_end = max(cmd_queue[0][0], t + vehicle.dt_s)
            # finer steps near the pad so contact is caught at the plane
            xt = vehicle.true_state
            pad = np.asarray(pad_position_m(t), dtype=float)
            if xt[2] - pad[2] < 0.3:
                seg_end = min(seg_end, t + cfg.contact_substep_s)
            vehicle.step(seg_end - t, active_cmd)
            t = float(vehicle.t_s)
            xt = vehicle.true_state
            u = vehicle.rotor_thrust_n
            thrust_violation = max(thrust_violation, float(np.max(u - hi_n)), float(np.max(lo_n - u)))
            sat_steps += 1
            if bool(np.any(u <= lo_n + 1e-3) or np.any(u >= hi_n - 1e-3)):
                sat_hits += 1
            max_tilt = max(max_tilt, math.degrees(tilt_rad(xt[6:10])))
            pad = np.asarray(pad_position_m(t), dtype=float)
            padv = np.asarray(pad_velocity_mps(t), dtype=float)
            c = contact(xt, pad, padv, params)
            if c.kind != "none":
                contact_res = c
                break
            if bool(getattr(vehicle, "on_ground", False)):
                contact_res = None
                outcome = "crash"
                events.append(f"t={t:.2f} hit the ground")
                break
        if contact_res is not None:
            outcome = "touchdown" if contact_res.kind == "touchdown" else "crash"
            td_err = float(contact_res.horizontal_error_m)
            td_speed = float(contact_res.relative_speed_mps)
            events.append(f"t={t:.2f} {contact_res.kind}: {contact_res.reason}")
            break
        if outcome == "crash":
            break
        # a vehicle that falls far below the pad or leaves the scene is lost
        if not np.all(np.isfinite(xt)):
            outcome = "crash"
            events.append(f"t={t:.2f} non-finite vehicle state")
            break
    else:
        events.append(f"t={t:.2f} timeout after {cfg.max_time_s:.1f} s")

    nm = log.nmpc_ms
    t_span = max(t - t_start, 1e-9)
    return LoopResult(
        outcome=outcome,
        landed=outcome == "touchdown",
        t_end_s=t,
        touchdown_error_m=td_err,
        touchdown_relative_speed_mps=td_speed,
        tracking_rmse_m=float(math.sqrt(np.mean(sq_err))) if sq_err else math.nan,
        nmpc_ms_p50=_pct(nm, 50),
        nmpc_ms_p99=_pct(nm, 99),
        replans=replans,
        replans_failed=replans_failed,
        replan_ms_p50=_pct(replan_ms, 50),
        replan_ms_p99=_pct(replan_ms, 99),
        replan_rate_hz=replans / t_span,
        replan_active_s=replan_active_s,
        replan_rate_active_hz=replans / replan_active_s if replan_active_s > 0 else math.nan,
        max_tilt_deg=max_tilt,
        rotor_thrust_violation_n=max(thrust_violation, 0.0),
        rotor_saturation_fraction=sat_hits / sat_steps if sat_steps else 0.0,
        fallbacks=int(tracker.stats.fallbacks),
        events=tuple(events),
        plans=tuple(plans),
        log=log,
    )


_QP_DATA_LIBS: dict[tuple[str, str, str], Path] = {}  # (function hash, cache, flag) -> library


def compile_tracker(tracker: Any, cache_dir: str | None = None, opt_flag: str = "-O1") -> str:
    """Compile the tracker's linearization (``qp_data``) to C with gcc, cached by source hash.

    Measured: the CasADi virtual machine spends ~0.5 ms per tick in it, the compiled code ~0.17 ms.
    The library lives in ``$AVC_LANDER_CACHE`` (default ``~/.cache/avc-lander``)/nmpc; the first
    build of a configuration takes seconds, later runs load it. Returns a one-line status; on any
    failure the tracker keeps the (equivalent) interpreted function.
    """
    import shutil
    import subprocess

    import casadi as ca

    from planning.codegen import c_source, cache_root, cached_library

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        return "nmpc interpreted (no C compiler)"
    try:
        cache = cache_root(cache_dir) / "nmpc"
        fn = tracker.qp_data_function
        # the same function again in this process (every virtual flight, every replay builds its
        # tracker anew): its serialization (~45 ms) names the library, not its C source (~180 ms)
        memo_key = (hashlib.sha256(fn.serialize().encode()).hexdigest(), str(cache), opt_flag)
        lib = _QP_DATA_LIBS.get(memo_key)
        built = False
        if lib is None or not lib.exists():
            cache.mkdir(parents=True, exist_ok=True)
            found = cached_library(cache, "qp_data", c_source("qp_data", [fn]), cc, opt_flag, 300)
            assert found is not None  # build=True
            lib, built = found
            _QP_DATA_LIBS[memo_key] = lib
        tracker.use_qp_data(ca.external("qp_data", str(lib)))
    except (OSError, subprocess.SubprocessError, RuntimeError, ValueError) as exc:
        return f"nmpc interpreted (compile failed: {type(exc).__name__})"
    return f"nmpc compiled ({'built' if built else 'cached'} {lib.name})"


LANDING_SPEED_MPS = 1.5  # default bound on the plans' speed relative to the carrier in the cone
PLAN_TILT_MARGIN_DEG = 5.0  # plans tilt at most this much less than a setpoint may (deg)
PLAN_FLOOR_HORIZON_S = 30.0  # the approach's floor is at most the lowest pad over this much motion


def planning_scenario(
    scenario: Any,
    margin_n: float,
    landing_speed_mps: float | None = LANDING_SPEED_MPS,
    max_tilt_deg: float = MAX_TILT_DEG,
    *,
    plan_floor_m: float | None = None,
) -> Any:
    """The scenario the planner sees: rotor thrust bounds tightened by ``margin_n`` per rotor, the
    speed relative to the carrier on the cone nodes bounded by ``landing_speed_mps`` (unless the
    scenario sets its own ``limits.max_landing_speed_mps``), the tilt (3-DoF thrust and 6-DoF
    attitude) bounded by ``max_tilt_deg - PLAN_TILT_MARGIN_DEG`` (or the scenario's own, if lower),
    and, given ``plan_floor_m`` (the service's ``mission.min_plan_height_m``), the approach kept at
    or above that floor, lowered to the scenario's lowest pad where that is lower (the acceptance
    lets a plan dip 5 cm below its own pad; the scenario's own ``limits.min_height_m`` wins).
    Without the floor, plans around a carrier standing on the ground went 0.65 m below it and were
    refused by the acceptance one after another.

    Why: PX4's mixer with airmode off cannot raise the thrust to make room for attitude torques, so
    a plan that sits on ``T_min`` (the paper's objective drives rotors there) leaves the vehicle
    unable to steer; the tracker also keeps its own margin. The vehicle keeps the true bounds.
    The paper bounds the thrust tilt of the 3-DoF plan only (80 deg in its cases); its 6-DoF plans
    from live states tilted 35-39 deg, which the setpoint limit (``max_tilt_deg``) cannot fly and
    the acceptance refused, several in a row, until the replan watchdog aborted the approach
    (measured: 2 of 4 demo landings went around). The margin leaves the tracker room to correct.
    """
    import dataclasses

    tilt = max_tilt_deg - PLAN_TILT_MARGIN_DEG
    p = scenario.params
    params = dataclasses.replace(
        p,
        rotor_thrust_min_n=p.rotor_thrust_min_n + margin_n,
        rotor_thrust_max_n=p.rotor_thrust_max_n - margin_n,
    )
    floor = scenario.min_height_m
    if floor is None and plan_floor_m is not None:
        horizon = np.arange(0.0, PLAN_FLOOR_HORIZON_S, 0.5)
        lowest_pad = min(float(scenario.pad_position_m(float(t))[2]) for t in horizon)
        floor = min(plan_floor_m, lowest_pad)
    return dataclasses.replace(
        scenario,
        params=params,
        min_height_m=floor,
        lc_thrust_min_n=max(scenario.lc_thrust_min_n, 4.0 * params.rotor_thrust_min_n),
        lc_thrust_max_n=min(scenario.lc_thrust_max_n, 4.0 * params.rotor_thrust_max_n),
        max_landing_speed_mps=scenario.max_landing_speed_mps
        if scenario.max_landing_speed_mps is not None
        else landing_speed_mps,
        lc_tilt_max_deg=min(scenario.lc_tilt_max_deg, tilt),
        max_attitude_tilt_deg=min(scenario.max_attitude_tilt_deg or tilt, tilt),
    )


@dataclass(frozen=True)
class CappedReplanner:
    """A :class:`planning.planner.Planner` seen through :class:`ReplannerLike`, with the SCP
    iterations of a replan capped (a replan that needs more is too late at 10 Hz anyway)."""

    planner: Any
    max_iterations: int = 10

    def plan(
        self,
        start_state: FloatArray,
        t_now_s: float,
        /,
        *,
        carrier: CarrierMotion,
        warm_start: Plan | None,
    ) -> PlanResultLike:
        result: PlanResultLike = self.planner.plan(
            start_state,
            t_now_s,
            carrier=carrier,
            warm_start=warm_start,
            max_iterations=self.max_iterations,
        )
        return result


@dataclass(frozen=True)
class ScenarioRun:
    """A closed-loop run of a scenario with what it was run with (for RUN.json and plots)."""

    scenario_name: str
    seed: int
    replan: bool
    disturbances: Any
    result: LoopResult
    initial_plan_ms: float
    planner_setup_ms: float

    def to_json(self) -> dict[str, Any]:
        import dataclasses

        d = {
            "scenario": self.scenario_name,
            "seed": self.seed,
            "replan": self.replan,
            "disturbances": dataclasses.asdict(self.disturbances),
            "initial_plan_ms": self.initial_plan_ms,
            "planner_setup_ms": self.planner_setup_ms,
        }
        d.update(self.result.to_json())
        return d


def simulate_scenario(
    scenario: Any,
    *,
    seed: int = 0,
    disturbances: Any = None,
    replan: bool = True,
    nmpc_config: Any = None,
    loop_config: LoopConfig | None = None,
    planner: Any = None,
    planning_margin_n: float = 0.3,
    compile_nmpc: bool = True,
) -> ScenarioRun:
    """Plan ``scenario`` (a :class:`planning.scenario.Scenario`) and fly it closed loop.

    The vehicle's true hover thrust is the nominal one times ``1 + mass_error`` (same motors, more
    mass: PX4's thrust is linear in the throttle here); the tracker starts from the nominal value
    and refines it in flight. ``planner``: a prebuilt :class:`planning.planner.Planner` (reused
    between runs of the same scenario) or None (built here from :func:`planning_scenario`).
    """
    import dataclasses

    from mav_link.mock.contact import check_contact
    from mav_link.mock.vehicle import Disturbances, VehicleSim
    from planning.planner import Planner
    from tracking.nmpc import NmpcConfig, NmpcTracker

    dist = Disturbances.mild() if disturbances is None else disturbances
    lcfg = loop_config or LoopConfig()
    ncfg = nmpc_config or NmpcConfig(post_plan_descent_mps=0.2)
    params = scenario.params
    t0 = time.perf_counter()
    if planner is None:
        planner = Planner(
            planning_scenario(scenario, planning_margin_n), start_rate_max_radps=ncfg.max_rate_radps
        )
        planner.warm_up()
    setup_ms = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    first = planner.plan(scenario.start_state, 0.0)
    initial_ms = (time.perf_counter() - t0) * 1e3
    if not first.plan.usable:
        from planning.errors import InputError

        raise InputError(
            f"scenario {scenario.name}: no usable initial plan ({first.plan.status}: {first.plan.message})"
        )
    rng = np.random.default_rng(seed)
    hover_true = lcfg.hover_thrust_nominal * (1.0 + dist.mass_error_fraction)
    vehicle = VehicleSim(params, scenario.start_state, rng, dist, hover_thrust_normalized=hover_true)
    tracker = NmpcTracker(params, ncfg)
    compile_status = compile_tracker(tracker) if compile_nmpc else "nmpc interpreted"
    result = run_closed_loop(
        params=params,
        start_state=scenario.start_state,
        carrier=scenario.carrier,
        pad_position_m=scenario.pad_position_m,
        pad_velocity_mps=scenario.pad_velocity_mps,
        initial_plan=first.plan,
        vehicle=vehicle,
        tracker=tracker,
        contact=check_contact,
        planner=CappedReplanner(planner, lcfg.replan_max_iterations) if replan else None,
        config=lcfg,
    )
    result = dataclasses.replace(result, events=(compile_status, *result.events))
    return ScenarioRun(scenario.name, seed, replan, dist, result, initial_ms, setup_ms)
