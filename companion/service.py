"""The guidance service: one asyncio program that lands the vehicle on the carrier over MAVLink.

Tasks (one :class:`asyncio.TaskGroup`):

- **telemetry in**: the UDP link(s) of :mod:`mav_link.transport` decode in their datagram callback;
  an observer sees every decoded event synchronously: carrier samples go straight into the carrier
  estimator, vehicle attitude/odometry updates wake the control loop (so a setpoint follows fresh
  telemetry within milliseconds);
- **control loop** (>= ``rates.control_hz``): watchdogs -> mission state machine -> NMPC on the
  current plan (landing plan, hold-here or go-around) -> safety gate -> SET_ATTITUDE_TARGET
  (type_mask 7) through the mav_link encoder. The stream starts in READY, before OFFBOARD is
  requested, and never pauses while engaged;
- **replanner**: requests to the planner worker process (:mod:`companion.replanner`) at
  ``rates.replan_hz``, warm-started from the current plan, with a deadline; late or failed plans are
  events and the tracker keeps the last good plan;
- **commands**: arm / OFFBOARD / HOLD / disarm with COMMAND_ACK waits run as their own tasks, so the
  control loop never waits for an ACK;
- **heartbeat** (ONBOARD_CONTROLLER, component 191) and the **status line**.

Shutdown: SIGINT/SIGTERM, ``--timeout`` or a final mission state (after a short linger) stop the
group; if the vehicle is still being commanded in OFFBOARD, HOLD is requested first so PX4 does not
fall into its offboard-loss failsafe. The worker process is always terminated.

Clock: ``time.monotonic()`` (the link's clock); plans and carrier predictions live on it.
Frames: ENU / FLU (the codec converts at the MAVLink edge).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.config import ServiceConfig
from companion.mission import (
    LANDING,
    Failsafe,
    Mission,
    MissionSettings,
    Notice,
    Observation,
    RequestArm,
    RequestDisarm,
    RequestHold,
    RequestOffboard,
    StartGoAround,
    StartLanding,
    State,
    Stream,
    Transition,
)
from companion.safety import (
    Fault,
    ReplanWatch,
    SafetyLimits,
    carrier_deviation_m,
    carrier_stale,
    check_touchdown,
    gate_setpoint,
    inside_cone,
    vehicle_stale,
    yaw_of,
)
from companion.status import FlightRecord, StatusLine, StatusSnapshot, report_dict, write_json
from planning.model import NU, NX, FloatArray, QuadrotorParams, tilt_rad
from planning.trajectory import Plan, hover_plan
from tracking.reference import quintic_coeffs


@dataclass(frozen=True)
class RunOptions:
    """Command-line options of ``avc-lander run`` (see companion.cmd_run)."""

    connect: str = "udpin://0.0.0.0:14540"
    carrier_connect: str | None = None
    auto_start: bool = False
    report_path: str | None = None
    tlog_path: str | None = None
    trace_path: str | None = None
    timeout_s: float | None = None
    signing_key_path: str | None = None
    quiet: bool = False
    tty: bool | None = None


class _Shutdown(Exception):
    """Raised by the supervisor task to end the TaskGroup."""


def quintic_plan(
    params: QuadrotorParams, x0: FloatArray, p_end: FloatArray, duration_s: float, t0_s: float
) -> Plan:
    """Rest-to-rest move from ``x0``'s position/velocity to ``p_end`` (3,) in ``duration_s`` (quintic
    per axis, zero end velocity and accelerations), level attitude, rotor thrusts from the vertical
    acceleration. The go-around climb; the NMPC resolves the tilt needed for the horizontal part."""
    n = 31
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
    thrust per mass in m/s^2): coming in too fast, no quintic can be flown."""
    from planning.model import quat_from_z_axis

    n = 41
    g = params.gravity_mps2
    best: tuple[float, float, Any] | None = None  # (violation, T, profile)
    h0 = max(float(rel_p0[2]), 0.05)
    vz0 = float(rel_v0[2])
    t_min = max(0.4, float(rel_p0[2]) / mean_descent_mps)
    g_vec = np.array([0.0, 0.0, g])
    f_min = 4.0 * (params.rotor_thrust_min_n + rotor_margin_n) / params.mass_kg
    f_max = 4.0 * (params.rotor_thrust_max_n - rotor_margin_n) / params.mass_kg
    # coming in fast: start braking at once (the deceleration that stops the sink within the height)
    a0 = min(vz0 * vz0 / (2.0 * h0), max_accel_mps2) if vz0 < 0 else 0.0
    acc0 = np.array([0.0, 0.0, a0]) if rel_a0 is None else np.asarray(rel_a0, dtype=float)
    durations = [duration_s] if duration_s is not None else list(np.arange(t_min, t_min + 4.01, 0.1))
    for T in durations:
        t = np.linspace(0.0, T, n)
        pw = np.vander(t, 6, increasing=True)
        prof = np.zeros((3, n, 3))  # rel position, velocity, acceleration
        for i in range(3):
            end_v = -touchdown_speed_mps if i == 2 else 0.0
            c = quintic_coeffs(float(rel_p0[i]), float(rel_v0[i]), 0.0, end_v, float(T), float(acc0[i]))
            dc = np.array([c[1], 2 * c[2], 3 * c[3], 4 * c[4], 5 * c[5], 0.0])
            ddc = np.array([2 * c[2], 6 * c[3], 12 * c[4], 20 * c[5], 0.0, 0.0])
            prof[0, :, i], prof[1, :, i], prof[2, :, i] = pw @ c, pw @ dc, pw @ ddc
        undershoot = max(0.0, -float(np.min(prof[0, :-1, 2])))
        over_acc = max(0.0, float(np.max(np.linalg.norm(prof[2], axis=1))) - max_accel_mps2)
        f_abs = np.array([carrier.acceleration_mps2(t0_s + tk) for tk in t]) + prof[2] + g_vec
        thrust_per_mass = np.linalg.norm(f_abs, axis=1)  # collective thrust / mass (m/s^2)
        over_thrust = max(0.0, float(np.max(thrust_per_mass)) - f_max, f_min - float(np.min(thrust_per_mass)))
        viol = 10.0 * undershoot + over_acc + over_thrust
        if best is None or viol < best[0] - 1e-9:
            best = (viol, float(T), (t, prof))
        if viol == 0.0:
            break  # the shortest that keeps the feet above the pad within the acceleration bound
    assert best is not None
    T = best[1]
    t, prof = best[2]
    rel, rel_v, rel_a = prof[0], prof[1], prof[2]
    x = np.zeros((n, NX))
    u = np.zeros((n, NU))
    for k in range(n):
        tk = t0_s + t[k]
        a_abs = carrier.acceleration_mps2(tk) + rel_a[k]
        f = a_abs + np.array([0.0, 0.0, g])
        x[k, 0:3] = carrier.position_m(tk) + pad_offset + rel[k]
        x[k, 3:6] = carrier.velocity_mps(tk) + rel_v[k]
        x[k, 6:10] = quat_from_z_axis(f, yaw_rad)
        thrust = params.mass_kg * float(np.linalg.norm(f))
        u[k, :] = np.clip(thrust / 4.0, params.rotor_thrust_min_n, params.rotor_thrust_max_n)
    plan = Plan(t, x, u, t_l_s=T / 2, t_f_s=T, status="converged", params=params, t0_s=t0_s)
    return plan, best[0]


class GuidanceService:
    """Build with a config and options, then ``await service.run()`` (returns the report dict)."""

    def __init__(self, config: ServiceConfig, options: RunOptions) -> None:
        self.cfg = config
        self.opts = options
        self.status = StatusLine(quiet=options.quiet, tty=options.tty)
        self.rec = FlightRecord()
        self._t_start = time.monotonic()
        self._stop = asyncio.Event()
        self._stop_reason = ""
        self._tick_evt = asyncio.Event()
        self._tick_rx_s: float | None = None
        self._links: list[Any] = []
        self._cmd_tasks: set[asyncio.Task[Any]] = set()
        self._tg: asyncio.TaskGroup | None = None
        self.final_state = "aborted"

    # ================================================================== setup
    def _log(self, text: str) -> None:
        self.status.log(f"[service t={time.monotonic() - self._t_start:6.2f}] {text}")

    def _event(self, text: str) -> None:
        t = time.monotonic() - self._t_start
        self.rec.events.append(f"t={t:.2f} {text}")
        self._log(text)

    def _build(self) -> None:
        from companion.carrier_estimator import CarrierEstimator, CarrierFilterConfig
        from companion.replanner import Replanner
        from planning.scenario import load_scenario
        from tracking.estimator import StateFilter
        from tracking.nmpc import NmpcConfig, NmpcTracker
        from tracking.thrust import HoverThrustEstimator, ThrustMap

        cfg = self.cfg
        self.scenario = load_scenario(cfg.scenario)
        self.params: QuadrotorParams = self.scenario.params
        self.pad_offset = np.asarray(self.scenario.pad_offset_m, dtype=float)
        self.replanner = Replanner(
            cfg.scenario,
            cfg.limits.planning_margin_n,
            cfg.limits.max_rate_radps,
            cfg.limits.landing_speed_mps,
            cfg.faults.planner_fail_after,
        )
        self.replanner.start()  # builds while we set up the rest
        self.tracker = NmpcTracker(
            self.params,
            NmpcConfig(
                post_plan_descent_mps=0.2,
                attitude_lookahead_s=0.15,
                max_tilt_deg=cfg.limits.max_tilt_deg,
                max_rate_radps=cfg.limits.max_rate_radps,
            ),
        )
        # pay the tracker's first-call costs (reference table, first QP: ~60 ms) before any
        # telemetry arrives, not in the first control ticks; READY's hold plan replaces this one
        warm = hover_plan(self.params, np.array([0.0, 0.0, 1.0]), 2.0)
        self.tracker.set_plan(warm)
        self.tracker.update(0.5, self.params.hover_state([0.0, 0.0, 1.0]))
        weight_n = self.params.mass_kg * self.params.gravity_mps2
        self.hover_est = HoverThrustEstimator(
            ThrustMap(cfg.vehicle.hover_thrust, weight_n, cfg.vehicle.motor_curve_k), self.params.gravity_mps2
        )
        self.filter = StateFilter(self.params.mass_kg, self.params.gravity_mps2)
        self.carrier_est = CarrierEstimator(CarrierFilterConfig(model=cfg.carrier.model))
        self.limits = SafetyLimits(
            vehicle_timeout_s=cfg.timeouts.vehicle_s,
            carrier_timeout_s=cfg.timeouts.carrier_s,
            carrier_deviation_m=cfg.mission.carrier_deviation_m,
            max_replan_failures=cfg.timeouts.max_replan_failures,
            max_tilt_deg=cfg.limits.max_tilt_deg,
            thrust_min_norm=0.0,
            thrust_max_norm=1.0,
            touchdown_max_offset_m=cfg.mission.touchdown_max_offset_m,
            touchdown_max_rel_speed_mps=cfg.mission.touchdown_max_rel_speed_mps,
        )
        m = cfg.mission
        self.mission = Mission(
            MissionSettings(
                auto_start=self.opts.auto_start,
                stream_before_offboard_s=m.stream_before_offboard_s,
                go_around_attempts=m.go_around_attempts,
                go_around_min_s=m.go_around_time_s,
                carrier_reacquire_s=m.carrier_reacquire_s,
                first_plan_s=cfg.timeouts.first_plan_s,
                command_retry_s=max(cfg.timeouts.command_ack_s, 0.5),
            )
        )
        self.replan_watch = ReplanWatch(cfg.timeouts.max_replan_failures)
        # plan state
        self.landing_plan: Plan | None = None
        self.landing_carrier: Any = None  # the prediction the landing plan was made for
        self.hold_plan: Plan | None = None
        self.hold_pos: FloatArray | None = None
        self.go_around_plan: Plan | None = None
        self.go_around_target: FloatArray | None = None
        self._tracked: Plan | None = None
        self._fresh_plan_needed = False
        self._next_replan_s = 0.0
        self._late_marks = 0
        self._cold_request = False
        self._req_carriers: dict[int, Any] = {}
        self._lead_s = {True: 0.6, False: 0.2}  # planned start ahead of the request (cold, warm)
        self._compute_hist: dict[bool, list[float]] = {True: [], False: []}
        # telemetry facts
        self._last_carrier_meas: tuple[float, FloatArray] | None = None
        self._offboard_ack_s = -math.inf
        self._on_ground_since: float | None = None
        self._prev_rel: tuple[FloatArray, FloatArray] | None = None
        self._vel_hist: list[tuple[float, float, float]] = []  # (t, vz, thr)
        self._last_thr = cfg.vehicle.hover_thrust
        self._last_thrust_n = weight_n
        self._ticks = 0
        self._terminal = False  # flying the terminal descent (no more replans)
        self._descent_unsafe = False  # the terminal descent could not be flown: go around
        self._terminal_plan: Plan | None = None
        self._terminal_refresh_s = 0.0
        self._crashed = False
        self._tick_errors = 0
        self._stream_started_s: float | None = None
        self._landing_started_s: float | None = None
        self._last_status_s = 0.0
        self._last_tick_s: float | None = None
        self._boot_s = time.monotonic()
        self._last_sp: tuple[FloatArray, float] = (np.array([1.0, 0.0, 0.0, 0.0]), cfg.vehicle.hover_thrust)

    async def _open_links(self) -> None:
        from mav_link.codec import DecoderConfig
        from mav_link.signing import load_key
        from mav_link.transport import open_link

        cfg = self.cfg
        key_path = self.opts.signing_key_path or (cfg.signing.key_file or None)
        key = load_key(key_path) if key_path else None
        dcfg = DecoderConfig(
            vehicle_system_id=cfg.vehicle.system_id,
            autopilot_component_id=cfg.vehicle.component_id,
            carrier_system_id=cfg.carrier.system_id,
            carrier_frame=cfg.carrier.frame,  # type: ignore[arg-type]
        )
        self.link = await open_link(
            self.opts.connect,
            dcfg,
            signing_key=key,
            tlog_path=self.opts.tlog_path,
            system_id=cfg.vehicle.system_id,
        )
        self._links.append(self.link)
        if self.opts.carrier_connect:
            self.carrier_link = await open_link(
                self.opts.carrier_connect, dcfg, signing_key=key, decoder=self.link.decoder
            )
            self._links.append(self.carrier_link)
        for ln in self._links:
            self._observe(ln)
        self._log(f"listening on {self.opts.connect}" + (" (signed)" if key else ""))

    def _observe(self, link: Any) -> None:
        """Register a waiter that never resolves: it sees every decoded event synchronously, in the
        receive path (the Link keeps only the latest state; the estimator wants every sample)."""

        def observer(ev: Any) -> bool:
            try:
                self._on_event(ev)
            except Exception as exc:  # never let a bug here stop the receive path
                self.rec.events.append(f"observer error {type(exc).__name__}: {exc}")
            return False

        task = asyncio.ensure_future(link.wait_for(observer, None))
        self._cmd_tasks.add(task)
        task.add_done_callback(self._cmd_tasks.discard)

    def _on_event(self, ev: Any) -> None:
        from mav_link.states import CarrierState, StatusText, VehicleState

        if isinstance(ev, CarrierState):
            ok = self.carrier_est.update(ev.time_s, ev.pos_enu_m, ev.vel_enu_mps, ev.time_boot_ms)
            if ok or self._last_carrier_meas is None:
                t_meas = self.carrier_est.t_s if ok else ev.time_s
                self._last_carrier_meas = (t_meas, np.array(ev.pos_enu_m))
        elif isinstance(ev, VehicleState):
            if ev.source_message in ("ATTITUDE_QUATERNION", "ODOMETRY"):
                self._tick_rx_s = ev.time_s
                self._tick_evt.set()
        elif isinstance(ev, StatusText):
            self._event(f"PX4[{ev.system_id}] {ev.text}")
            if ev.system_id == self.cfg.vehicle.system_id and ev.severity <= 2 and "crash" in ev.text.lower():
                self._crashed = True  # the vehicle says it crashed (the mock does; PX4 may not)

    # ================================================================== run
    async def run(self) -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self._request_stop, f"signal {sig.name}")
        t0 = time.monotonic()
        self._build()
        self._log(f"tracker and estimators built in {time.monotonic() - t0:.1f} s; planner worker starting")
        try:
            await self._open_links()
            try:
                async with asyncio.TaskGroup() as tg:
                    self._tg = tg
                    tg.create_task(self._control_loop())
                    tg.create_task(self._replan_loop())
                    tg.create_task(self._heartbeat_loop())
                    tg.create_task(self._status_loop())
                    tg.create_task(self._supervisor())
            except* _Shutdown:
                pass
            await self._safe_exit()
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    loop.remove_signal_handler(sig)
            for task in list(self._cmd_tasks):
                task.cancel()
            self.replanner.close()
            for ln in self._links:
                with contextlib.suppress(Exception):
                    await ln.close()
            self.status.close()
        timer = getattr(self, "_exit_timer", None)
        if timer is not None:
            timer.cancel()
        report = self._report()
        if self.opts.report_path:
            write_json(self.opts.report_path, report)
        if self.opts.trace_path:
            write_json(self.opts.trace_path, self._trace())
        return report

    def _request_stop(self, why: str) -> None:
        if not self._stop.is_set():
            self._stop_reason = why
            self._log(f"stopping: {why}")
            self._stop.set()
            # safety net: a shutdown that does not finish in time still writes the report and exits
            import threading

            self._exit_timer = threading.Timer(15.0, self._forced_exit)
            self._exit_timer.daemon = True
            self._exit_timer.start()

    def _forced_exit(self) -> None:
        import faulthandler
        import os
        import sys

        print("avc-lander run: shutdown did not finish in 15 s; stacks follow, exiting", file=sys.stderr)
        faulthandler.dump_traceback(file=sys.stderr)
        try:
            self.rec.events.append("forced exit: shutdown did not finish in 15 s")
            if self.opts.report_path:
                write_json(self.opts.report_path, self._report())
        finally:
            with contextlib.suppress(Exception):
                self.replanner.close(timeout_s=0.5)
            os._exit(70)

    async def _supervisor(self) -> None:
        deadline = None if self.opts.timeout_s is None else self._t_start + self.opts.timeout_s
        final_since: float | None = None
        while not self._stop.is_set():
            await asyncio.sleep(0.05)
            now = time.monotonic()
            if self.replanner.fatal is not None:
                self._event(f"planner worker failed: {self.replanner.fatal}")
                self.replanner.fatal = None
            if deadline is not None and now > deadline:
                self._event(f"timeout after {self.opts.timeout_s:.0f} s in {self.mission.state.value}")
                self._request_stop("timeout")
            if self.mission.final:
                final_since = final_since or now
                if now - final_since >= self.cfg.mission.final_linger_s and self._final_settled():
                    self._request_stop(f"final state {self.mission.final_state_name}")
                elif now - final_since >= self.cfg.mission.final_linger_s + 5.0:
                    self._request_stop(f"final state {self.mission.final_state_name} (unsettled)")
        raise _Shutdown()

    def _final_settled(self) -> bool:
        """HOLD is final once PX4 reports a mode other than OFFBOARD."""
        if self.mission.state != State.HOLD:
            return True
        v = self.link.vehicle
        return v is not None and v.mode_name != "OFFBOARD"

    async def _safe_exit(self) -> None:
        """Leaving while commanding in OFFBOARD: ask PX4 to HOLD first (no offboard-loss failsafe)."""
        from mav_link import px4

        v = self.link.vehicle
        engaged = self.mission.stream != Stream.NONE and self.mission.engaged
        if engaged and v is not None and v.armed and v.mode_name == "OFFBOARD":
            self._event("shutdown while engaged: requesting HOLD")
            with contextlib.suppress(Exception):
                await px4.set_hold(self.link, timeout_s=0.5, retries=1)
        self.final_state = self.mission.final_state_name or "aborted"

    # ================================================================== control loop
    async def _control_loop(self) -> None:
        """Tick on fresh attitude/odometry telemetry (so the setpoint follows it within the compute
        time), but not closer than 0.6 periods to the last tick, and at the latest one period after
        it (so the rate never falls below ``control_hz`` even when telemetry stalls)."""
        period = 0.9 / self.cfg.rates.control_hz  # 10 % margin: timer wake-ups come late
        min_gap = period * 0.6
        last = time.monotonic()
        while True:
            # asyncio.timeout, not wait_for: in 3.11 wait_for can swallow a cancellation that
            # races with the event (the TaskGroup would then wait for this loop forever)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(max(last + period - time.monotonic(), 0.0)):
                    await self._tick_evt.wait()
            self._tick_evt.clear()
            now = time.monotonic()
            if now - last < min_gap:
                continue  # too soon after the last tick: wait for the next sample (or the period)
            last = now
            rx = self._tick_rx_s
            self._tick_rx_s = None
            try:
                out = self._tick(now)
                self.rec.tick_ms.append((time.monotonic() - now) * 1e3)
            except Exception as exc:  # a bug must not take the stream down silently: count, go on
                self._tick_errors += 1
                self._event(f"control tick error {type(exc).__name__}: {exc}")
                if self._tick_errors >= 3 and self.mission.engaged:
                    self._request_stop("repeated control tick errors")
                continue
            self._tick_errors = 0
            if out is not None:
                await self._send_setpoint(out, rx)

    def _vehicle_x(self) -> FloatArray | None:
        v = self.link.vehicle
        if v is None or not v.has_kinematics:
            return None
        assert v.pos_enu_m is not None and v.vel_enu_mps is not None
        assert v.q_enu_flu_wxyz is not None and v.rates_flu_radps is not None
        return np.concatenate([v.pos_enu_m, v.vel_enu_mps, v.q_enu_flu_wxyz, v.rates_flu_radps])

    def _offboard(self) -> bool:
        v = self.link.vehicle
        if v is None:
            return False
        hb = v.heartbeat_time_s if v.heartbeat_time_s is not None else -math.inf
        if self._offboard_ack_s > hb:
            return True  # our accepted request is newer than the last heartbeat
        return v.mode_name == "OFFBOARD"

    def _tick(self, now: float) -> Any:
        """One control tick; returns the SET_ATTITUDE_TARGET message to send (None: nothing)."""
        from mav_link.states import LandedState

        self._ticks += 1
        cfg = self.cfg
        v = self.link.vehicle
        x = self._vehicle_x()
        v_age = v.age_s(now) if v is not None else math.inf
        faults: set[Fault] = set()
        vehicle_fresh = x is not None and not vehicle_stale(v_age, self.limits)
        if not vehicle_fresh:
            faults.add(Fault.VEHICLE_STALE)
        c_age = self.carrier_est.age_s(now)
        c_ok = self.carrier_est.initialized and self.carrier_est.stats.updates >= 10
        if carrier_stale(c_age, self.limits):
            faults.add(Fault.CARRIER_STALE)
            c_ok = False
        pred = self.carrier_est.prediction() if self.carrier_est.initialized else None
        rel_p = rel_v = None
        if x is not None and pred is not None:
            pad_p = pred.position_m(now) + self.pad_offset
            rel_p = x[0:3] - pad_p
            rel_v = x[3:6] - pred.velocity_mps(now)
        # carrier vs the path the landing plan assumed
        if self.landing_carrier is not None and self._last_carrier_meas is not None:
            t_m, p_m = self._last_carrier_meas
            dev = carrier_deviation_m(p_m, self.landing_carrier.position_m(t_m))
            if dev > self.limits.carrier_deviation_m:
                faults.add(Fault.CARRIER_DEVIATION)
        if self.replan_watch.tripped:
            faults.add(Fault.REPLAN_FAILURES)
        if self._descent_unsafe:
            faults.add(Fault.DESCENT_UNSAFE)
        landed = v.landed_state if v is not None else LandedState.UNDEFINED
        on_ground = landed == LandedState.ON_GROUND
        armed = bool(v is not None and v.armed)
        in_air = landed in (LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING) or (
            landed == LandedState.UNDEFINED and armed
        )
        if on_ground:
            self._on_ground_since = self._on_ground_since or now
        else:
            self._on_ground_since = None
        td_safe = False
        td_reason = ""
        if rel_p is not None and rel_v is not None:
            confirmed = (
                self._on_ground_since is not None
                and now - self._on_ground_since >= cfg.mission.touchdown_confirm_s
            )
            td = check_touchdown(confirmed, rel_p, rel_v, self.limits)
            td_safe, td_reason = td.safe, td.reason
        near_target = False
        if self.go_around_target is not None and x is not None:
            near_target = bool(
                np.linalg.norm(x[0:3] - self.go_around_target) < 0.35 and np.linalg.norm(x[3:6]) < 0.4
            )
        on_pad = bool(
            rel_p is not None
            and float(np.linalg.norm(rel_p[0:2])) <= cfg.mission.touchdown_max_offset_m + 0.1
            and abs(float(rel_p[2])) <= 0.2
        )
        cone = rel_p is not None and inside_cone(
            rel_p, self.scenario.cone_angle_deg, self.scenario.safe_height_m + 0.3
        )
        obs = Observation(
            t_s=now,
            vehicle_fresh=vehicle_fresh,
            armed=armed,
            offboard=self._offboard(),
            in_air=in_air,
            on_ground=on_ground,
            on_pad=on_pad,
            carrier_ready=c_ok,
            planner_ready=self.replanner.ready,
            has_landing_plan=self.landing_plan is not None,
            inside_cone=cone,
            touchdown_safe=td_safe,
            touchdown_reason=td_reason,
            near_go_around_target=near_target,
            committed=self._committed(now, rel_p),
            crashed=self._crashed,
            faults=frozenset(faults),
            rel_pos_m=rel_p,
        )
        prev_state = self.mission.state
        for act in self.mission.step(obs):
            self._execute(act, now, x, pred)
        st = self.mission.state
        if (
            st == State.DESCEND
            and not self._terminal
            and not self._descent_unsafe
            and rel_p is not None
            and rel_v is not None
            and pred is not None
            and x is not None
            and float(rel_p[2]) <= cfg.mission.terminal_height_m
        ):
            plan, violation = terminal_descent_plan(
                self.params,
                rel_p,
                rel_v,
                pred,
                self.pad_offset,
                now,
                yaw_of(x[6:10]),
                touchdown_speed_mps=cfg.mission.terminal_touchdown_speed_mps,
                rotor_margin_n=cfg.limits.planning_margin_n,
            )
            if violation > cfg.mission.terminal_violation_max:
                # coming in faster than the rotors can brake within the height left: go around
                self._descent_unsafe = True
                self._event(
                    f"terminal descent refused at {float(rel_p[2]):.2f} m above the pad: relative velocity "
                    f"{np.round(rel_v, 2).tolist()} m/s cannot be flown (limit violation {violation:.2f})"
                )
            else:
                self._terminal = True
                self.landing_plan = self._terminal_plan = plan
                self.landing_carrier = pred
                self._terminal_refresh_s = now
                self._event(
                    f"terminal descent from {float(rel_p[2]):.2f} m above the pad "
                    f"({plan.t_f_s:.2f} s, relative to the predicted pad; limit violation {violation:.2f})"
                )
        elif st == State.DESCEND and self._terminal and pred is not None and x is not None:
            self._refresh_terminal(now, pred, x)
        if st not in LANDING:
            self._terminal = False
        # touchdown figures: horizontal offset and relative speed at the last tick before the
        # feet reached the pad plane (PX4 reports ON_GROUND up to 200 ms later)
        if st == State.TOUCHDOWN and prev_state != State.TOUCHDOWN:
            rp, rv = (rel_p, rel_v) if self._prev_rel is None else self._prev_rel
            if rp is not None and rv is not None:
                self.rec.touchdown_error_m = float(np.linalg.norm(rp[0:2]))
                self.rec.touchdown_relative_speed_mps = float(np.linalg.norm(rv))
        if rel_p is not None and rel_v is not None and not on_ground and float(rel_p[2]) > 0.02:
            self._prev_rel = (rel_p.copy(), rel_v.copy())
        if self.mission.engaged and x is not None:
            self.rec.max_tilt_deg = max(self.rec.max_tilt_deg, math.degrees(tilt_rad(x[6:10])))
        if st in LANDING:
            self._landing_started_s = self._landing_started_s or now
        msg = self._stream(now, x, vehicle_fresh, in_air, pred)
        if len(self.rec.trace_t) < 200_000 and x is not None and self._ticks % 2 == 0:
            self.rec.trace_t.append(now - self._t_start)
            self.rec.trace_pos.append([float(a) for a in x[0:3]])
            ref = (
                self._tracked.sample(now - self._tracked.t0_s).state[0:3]
                if self._tracked is not None
                else x[0:3]
            )
            self.rec.trace_ref.append([float(a) for a in ref])
            cp = pred.position_m(now) + self.pad_offset if pred is not None else [math.nan] * 3
            self.rec.trace_carrier.append([float(a) for a in cp])
            self.rec.trace_state.append(st.value)
            q_sp, thr_sp = self._last_sp if msg is not None else (np.array([1.0, 0, 0, 0]), math.nan)
            self.rec.trace_cmd.append([float(a) for a in q_sp] + [float(thr_sp)])
        return msg

    # ------------------------------------------------------------------ actions
    def _execute(self, act: Any, now: float, x: FloatArray | None, pred: Any) -> None:
        if isinstance(act, Transition):
            self._event(f"{act.old.value} -> {act.new.value}: {act.why}")
            if act.new in (State.HOLD, State.PILOT, State.LANDED):
                self.landing_plan = None
                self.landing_carrier = None
        elif isinstance(act, Failsafe):
            t = now - self._t_start
            self.rec.failsafes.append(
                {"t_s": round(t, 3), "fault": act.fault.value, "decision": act.decision}
            )
            self._event(f"FAILSAFE {act.fault.value}: {act.decision}")
        elif isinstance(act, StartLanding):
            self._descent_unsafe = False
            self.landing_plan = None
            self.landing_carrier = None
            self._fresh_plan_needed = True
            self._next_replan_s = now
            self.replan_watch.reset()
        elif isinstance(act, StartGoAround):
            self._descent_unsafe = False
            self.landing_plan = None
            self.landing_carrier = None
            self.replan_watch.reset()
            if x is not None:
                self._start_go_around(now, x, pred)
        elif isinstance(act, Notice):
            self._event(act.text)
        elif isinstance(act, RequestArm):
            self._spawn_command("arm")
        elif isinstance(act, RequestOffboard):
            self._spawn_command("offboard")
        elif isinstance(act, RequestHold):
            self._spawn_command("hold")
        elif isinstance(act, RequestDisarm):
            self._spawn_command("disarm")

    def _start_go_around(self, now: float, x: FloatArray, pred: Any) -> None:
        """Climb to a safe point above where the carrier will be (its last known position when its
        telemetry is stale), over ``go_around_time_s``."""
        m = self.cfg.mission
        if pred is not None and not carrier_stale(self.carrier_est.age_s(now), self.limits):
            base = pred.position_m(now + m.go_around_time_s)
        elif self._last_carrier_meas is not None:
            base = self._last_carrier_meas[1]
        else:
            base = x[0:3] - np.array([0.0, 0.0, self.scenario.safe_height_m])
        target = np.asarray(base, dtype=float) + self.pad_offset
        target = target + np.array([0.0, 0.0, self.scenario.safe_height_m + m.go_around_height_m])
        target[2] = max(target[2], x[2] + 0.3)  # never descend in a go-around
        pad_z = float(base[2] + self.pad_offset[2])
        d_xy = x[0:2] - (np.asarray(base, dtype=float)[0:2] + self.pad_offset[0:2])
        dist = float(np.linalg.norm(d_xy))
        if x[2] < pad_z + 0.3 and dist < m.go_around_clearance_m:
            # below the carrier: a climb would hit it from below; first step out sideways, same
            # height (the re-approach then plans around it)
            away = d_xy / dist if dist > 1e-3 else np.array([1.0, 0.0])
            target = np.array([*(x[0:2] + away * (m.go_around_clearance_m - dist)), x[2]])
        self.go_around_target = target
        self.go_around_plan = quintic_plan(self.params, x, target, m.go_around_time_s, now)
        self._event(f"go-around to {np.round(target, 2).tolist()} (ENU m)")

    def _spawn_command(self, name: str) -> None:
        task = asyncio.ensure_future(self._command(name))
        self._cmd_tasks.add(task)
        task.add_done_callback(self._cmd_tasks.discard)

    async def _command(self, name: str) -> None:
        from mav_link import px4

        kw: dict[str, Any] = dict(timeout_s=self.cfg.timeouts.command_ack_s, retries=1)
        try:
            if name == "arm":
                await px4.arm(self.link, **kw)
            elif name == "offboard":
                await px4.set_offboard(self.link, **kw)
                self._offboard_ack_s = time.monotonic()
            elif name == "hold":
                await px4.set_hold(self.link, **kw)
            elif name == "disarm":
                await px4.disarm(self.link, **kw)
            self._event(f"command {name}: accepted")
        except px4.CommandError as exc:
            self._event(f"command {name}: {exc}")
        except Exception as exc:  # link closed during shutdown etc.
            self._event(f"command {name}: {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ setpoint stream
    def _hold_here(self, now: float, x: FloatArray) -> Plan:
        m = self.cfg.mission
        if self.hold_pos is None:
            self.hold_pos = x[0:3].copy()
        if self.hold_plan is None or now > self.hold_plan.t0_s + self.hold_plan.t_f_s - 1.0:
            p = hover_plan(self.params, self.hold_pos, m.hold_hover_s)
            p.t0_s = now
            self.hold_plan = p
        return self.hold_plan

    def _plan_for(self, stream: Stream, now: float, x: FloatArray) -> Plan:
        if stream == Stream.PLAN and self.landing_plan is not None:
            self.hold_pos = None
            return self.landing_plan
        if stream == Stream.GO_AROUND and self.go_around_plan is not None:
            gp = self.go_around_plan
            if now <= gp.t0_s + gp.t_f_s:
                self.hold_pos = None
                return gp
            assert self.go_around_target is not None
            self.hold_pos = self.go_around_target.copy()  # then hold at the target
        return self._hold_here(now, x)

    def _stream(self, now: float, x: FloatArray | None, vehicle_fresh: bool, in_air: bool, pred: Any) -> Any:
        """The setpoint for the mission's stream (validated, encoded), or None when not streaming."""
        from mav_link.codec import SetpointError

        stream = self.mission.stream
        if stream == Stream.NONE or x is None or (not vehicle_fresh and self.mission.engaged):
            if stream == Stream.NONE:
                self._stream_started_s = None
                self._last_tick_s = None
                self.hold_pos = None
            return None
        if stream == Stream.HOLD and not in_air:
            stream = Stream.IDLE  # never "hold here" on the ground: that would be a take-off
        thr_map = self.hover_est.thrust_map
        yaw = yaw_of(x[6:10])
        if stream == Stream.IDLE:
            q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
            thrust_n = 4.0 * self.params.rotor_thrust_min_n
            thr = thr_map.normalized_from_newtons(thrust_n)
            nmpc_ms = None
        else:
            plan = self._plan_for(stream, now, x)
            if plan is not self._tracked:
                # blend from the old reference, except into the terminal descent: it starts from
                # the measured relative state, and the old plan's last metres are what it replaces
                blend = self._tracked is not None and not self._terminal
                self.tracker.set_plan(plan, now if blend else None)
                self._tracked = plan
            self._update_hover(now, x)
            x_est = self.filter.update(now, x, self._last_thrust_n)
            sp = self.tracker.update(now, x_est)
            if sp.status != "ok" or sp.events:
                self.rec.events.append(f"t={now - self._t_start:.2f} nmpc {sp.status} {','.join(sp.events)}")
            q, thrust_n = sp.q_enu_flu_wxyz, sp.thrust_n
            thr = thr_map.normalized_from_newtons(thrust_n)
            nmpc_ms = sp.solve_ms
            if stream == Stream.PLAN and self.landing_plan is not None:
                t_rel = now - plan.t0_s
                if t_rel <= plan.t_f_s:
                    # against the reference actually tracked (blended across a plan switch), as
                    # the sim measures it; x is the measured position (the service has no truth)
                    ref = self.tracker.reference_at(now)[0:3]
                    self.rec.sq_track_err.append(float(np.sum((x[0:3] - ref) ** 2)))
        lo, hi = 4.0 * self.params.rotor_thrust_min_n, 4.0 * self.params.rotor_thrust_max_n
        self.rec.thrust_violation_n = max(self.rec.thrust_violation_n, thrust_n - hi, lo - thrust_n)
        g = gate_setpoint(q, thr, self.limits, yaw_rad=yaw, hover_thrust_norm=thr_map.hover_thrust_normalized)
        if g.replaced:
            self.rec.setpoints_replaced += 1
            self.rec.events.append(f"t={now - self._t_start:.2f} setpoint gate: {g.reason}")
        self._last_thr = g.thrust_norm
        self._last_sp = (g.q_enu_flu_wxyz, g.thrust_norm)
        self._last_thrust_n = thr_map.newtons_from_normalized(g.thrust_norm)
        if nmpc_ms is not None:
            self.rec.nmpc_ms.append(nmpc_ms)
        try:
            return self.link.encoder.attitude_target(
                g.q_enu_flu_wxyz,
                g.thrust_norm,
                target_system=self.cfg.vehicle.system_id,
                target_component=self.cfg.vehicle.component_id,
                time_boot_ms=int((now - self._boot_s) * 1000),
            )
        except SetpointError as exc:  # cannot happen after the gate; never sent anyway
            self.rec.setpoints_replaced += 1
            self.rec.events.append(f"encoder refused setpoint: {exc}")
            return None

    def _update_hover(self, now: float, x: FloatArray) -> None:
        """Hover-thrust estimate from the measured vertical acceleration (as the in-process sim)."""
        if not self.cfg.vehicle.estimate_hover_thrust or not self.mission.engaged:
            return
        h = self._vel_hist
        h.append((now, float(x[5]), self._last_thr))
        if len(h) > 6:
            del h[0]
        if len(h) == 6 and h[-1][0] - h[0][0] > 1e-3:
            az = (h[-1][1] - h[0][1]) / (h[-1][0] - h[0][0])
            thr_mean = float(np.mean([e[2] for e in h]))
            self.hover_est.update(thr_mean, az, tilt_rad(x[6:10]), h[-1][0] - h[-2][0])

    async def _send_setpoint(self, msg: Any, rx_s: float | None) -> None:
        from mav_link.transport import LinkClosed

        try:
            await self.link.send(msg)
        except LinkClosed:
            return
        sent = time.monotonic()
        self.rec.setpoints_sent += 1
        if self._stream_started_s is None:
            self._stream_started_s = sent
        if rx_s is not None:
            self.rec.latency_ms.append((sent - rx_s) * 1e3)
        if self._last_tick_s is not None and self._stream_started_s is not None:
            self.rec.stream_time_s += max(sent - self._last_tick_s, 0.0)
        self._last_tick_s = sent

    # ================================================================== replanner
    async def _replan_loop(self) -> None:
        from companion.replanner import PlanRequest

        cfg = self.cfg
        period = 1.0 / cfg.rates.replan_hz
        announced = False
        started = time.monotonic()
        last = time.monotonic()
        while True:
            await asyncio.sleep(0.005)
            now = time.monotonic()
            if self.mission.state in LANDING and not self._terminal:
                self.rec.replan_active_s += now - last
            elif self.mission.state in LANDING:
                self.rec.terminal_time_s += now - last
            last = now
            rep = self.replanner.poll()
            if self.replanner.ready and not announced:
                announced = True
                self._log(
                    f"planner worker ready (set-up {self.replanner.setup_ms:.0f} ms, "
                    f"warm-up {self.replanner.warm_up_ms:.0f} ms)"
                )
            if not self.replanner.ready and now - started > cfg.timeouts.planner_start_s and not announced:
                announced = True
                self._event("planner worker did not start in time")
            if rep is not None:
                self._on_reply(rep, now)
            # overdue request: late once it has not arrived ``replan_deadline_s`` after its planned
            # start (it would start that far in the past), one more late per further deadline
            req = self.replanner.in_flight
            if req is not None and (self.mission.state not in LANDING or self._terminal):
                continue  # an answer nobody needs any more: not counted
            if req is not None:
                # a request is late once, when it has not arrived ``replan_deadline_s`` after its
                # planned start; a worker that hangs (no answer for ``planner_hang_s``) counts as
                # late for every replan it blocks, so it trips the watchdog
                deadline = cfg.timeouts.replan_deadline_s
                over = now - (req.t_now_s + deadline)
                marks = 0 if over < 0 else 1
                if now - self.replanner.in_flight_since_s > cfg.timeouts.planner_hang_s:
                    marks = cfg.timeouts.max_replan_failures
                if marks > self._late_marks:
                    self._late_marks = marks
                    self.replan_watch.record("late")
                    self.rec.replans_late += 1
                    self._event(f"replan {req.seq} late (> {deadline:.2f} s)")
                continue
            if self.mission.state not in LANDING or now < self._next_replan_s or self._terminal:
                continue
            x = self._vehicle_x()
            if x is None or not self.carrier_est.initialized:
                continue
            warm = None if self._fresh_plan_needed else self.landing_plan
            if warm is not None and warm.t0_s + warm.t_f_s - now < cfg.mission.replan_min_remaining_s:
                continue  # too close to touchdown: fly the last plan out
            t_plan = now + self._lead_s[warm is None]
            x0 = self._predicted_start(now, t_plan, x)
            req_new = PlanRequest(self.replanner.next_seq(), t_plan, x0, self.carrier_est.prediction(), warm)
            if self.replanner.submit(req_new, now):
                self._req_carriers[req_new.seq] = req_new.carrier
                self._cold_request = warm is None
                self._late_marks = 0
                self._fresh_plan_needed = False
                self._next_replan_s = now + period

    def _refresh_terminal(self, now: float, pred: Any, x: FloatArray) -> None:
        """Every 0.25 s re-aim the terminal descent at the newest carrier prediction, continuing
        the current reference (relative position, velocity and acceleration) to touchdown at the
        same time: the prediction made at the cone entry drifts over seconds on a turning carrier."""
        tp = self.landing_plan
        if tp is None:
            return
        t_rem = tp.t0_s + tp.t_f_s - now
        if now - self._terminal_refresh_s < 0.25 or t_rem < 0.6:  # 2.7 ms each, in the control tick
            return
        tr = now - tp.t0_s
        s0, s1 = tp.sample(tr - 0.01).state, tp.sample(tr + 0.01).state
        ref = tp.sample(tr).state
        acc_abs = (s1[3:6] - s0[3:6]) / 0.02
        self.landing_plan, _ = terminal_descent_plan(
            self.params,
            ref[0:3] - (pred.position_m(now) + self.pad_offset),
            ref[3:6] - pred.velocity_mps(now),
            pred,
            self.pad_offset,
            now,
            yaw_of(x[6:10]),
            touchdown_speed_mps=self.cfg.mission.terminal_touchdown_speed_mps,
            duration_s=t_rem,
            rel_a0=acc_abs - pred.acceleration_mps2(now),
            rotor_margin_n=self.cfg.limits.planning_margin_n,
        )
        self.landing_carrier = pred
        self._terminal_refresh_s = now
        self.rec.terminal_reaims += 1

    def _committed(self, now: float, rel_p: FloatArray | None) -> bool:
        """In the last part of the descent (plan ends within ``commit_s`` or the feet are within
        ``commit_height_m`` of the pad) a go-around is more dangerous than the last good plan."""
        m = self.cfg.mission
        if self.mission.state != State.DESCEND:
            return False
        if self._terminal:
            return True
        p = self.landing_plan
        if p is not None and p.t0_s + p.t_f_s - now < m.commit_s:
            return True
        return rel_p is not None and float(rel_p[2]) < m.commit_height_m

    def _predicted_start(self, now: float, t_plan: float, x: FloatArray) -> FloatArray:
        """The state at ``t_plan`` (when the plan will take over): the measured state moved along
        the reference being tracked (its change from now to ``t_plan``), attitude and rates taken
        from the reference then. Planning from where the vehicle will be, not where it was, keeps a
        plan that takes 200 ms to compute from starting 200 ms in the past."""
        out = np.asarray(x, dtype=float).copy()
        plan = self._tracked
        if plan is None:
            return out
        a = plan.sample(now - plan.t0_s).state
        b = plan.sample(t_plan - plan.t0_s).state
        out[0:6] += b[0:6] - a[0:6]
        if plan is self.landing_plan:
            out[6:10] = b[6:10] / max(float(np.linalg.norm(b[6:10])), 1e-9)
            out[10:13] = b[10:13]
        return out

    def _on_reply(self, rep: Any, now: float) -> None:
        self.rec.replan_ms.append(rep.compute_ms)
        if rep.compute_ms > 0:
            cold = self._cold_request
            # lead time for the next request of this kind: the slowest of the last few compute
            # times plus a margin (the plan then starts when it arrives, not before)
            hist = self._compute_hist[cold]
            hist.append(rep.compute_ms / 1e3)
            del hist[:-5]
            self._lead_s[cold] = min(max(1.1 * max(hist) + 0.03, 0.05), 3.0 if cold else 1.0)
        carrier = self._req_carriers.pop(rep.seq, None)
        self._req_carriers = {rep.seq: carrier} if carrier is not None else {}
        req_late = self._late_marks > 0
        self._late_marks = 0
        if req_late:
            self._event(f"replan {rep.seq} arrived late ({rep.compute_ms:.0f} ms): discarded")
            return
        if self.mission.state not in LANDING or self._terminal:
            return  # e.g. aborted meanwhile, or already in the terminal descent
        if not rep.ok or rep.plan is None:
            self.rec.replans_failed += 1
            self.replan_watch.record("failed")
            self._event(f"replan {rep.seq} failed: {rep.status} {rep.message[:80]}")
            if self.landing_plan is None:
                self._fresh_plan_needed = True
            return
        floor = self.cfg.mission.min_plan_height_m
        low = float(np.min(rep.plan.state[:, 2]))
        if low < floor:
            # below the local origin's ground level (+ margin): never fly it (a plan that dips into
            # the ground from a low start); counted as a failed replan
            self.rec.replans_failed += 1
            self.replan_watch.record("failed")
            self._event(f"replan {rep.seq} rejected: goes down to z = {low:.2f} m (< {floor:.2f} m)")
            if self.landing_plan is None:
                self._fresh_plan_needed = True
            return
        self.rec.replans_ok += 1
        self.replan_watch.record("ok")
        self.landing_plan = rep.plan
        self.landing_carrier = self._req_carriers.get(rep.seq)

    # ================================================================== heartbeat, status
    async def _heartbeat_loop(self) -> None:
        from mav_link.transport import LinkClosed

        period = 1.0 / self.cfg.rates.heartbeat_hz
        while True:
            for ln in self._links:
                with contextlib.suppress(LinkClosed):
                    await ln.send(ln.encoder.heartbeat())
            await asyncio.sleep(period)

    async def _status_loop(self) -> None:
        last_ok = 0
        last_t = time.monotonic()
        while True:
            await asyncio.sleep(self.status.period_s)
            now = time.monotonic()
            x = self._vehicle_x()
            dist = dz = math.nan
            if x is not None and self.carrier_est.initialized:
                pad = self.carrier_est.prediction().position_m(now) + self.pad_offset
                dist = float(np.linalg.norm(x[0:3] - pad))
                dz = float(x[2] - pad[2])
            v = self.link.vehicle
            rate = (self.rec.replans_ok - last_ok) / max(now - last_t, 1e-6)
            last_ok, last_t = self.rec.replans_ok, now
            self.status.show(
                StatusSnapshot(
                    t_s=now - self._t_start,
                    state=self.mission.state.value,
                    mode=v.mode_name if v is not None else "-",
                    distance_to_pad_m=dist,
                    height_above_pad_m=dz,
                    replan_hz=rate,
                    nmpc_ms=self.rec.nmpc_ms[-1] if self.rec.nmpc_ms else math.nan,
                    setpoint_hz=self.rec.setpoints_sent / self.rec.stream_time_s
                    if self.rec.stream_time_s > 0
                    else math.nan,
                    carrier_age_s=self.carrier_est.age_s(now),
                    failsafes=len(self.rec.failsafes),
                )
            )

    # ================================================================== report
    def _report(self) -> dict[str, Any]:
        c = self.link.counters() if self._links else None
        dec = c.decoder if c is not None else None
        malformed = 0
        counters: dict[str, Any] = {}
        if dec is not None and c is not None:
            malformed = (
                dec.bad_crc
                + dec.bad_signature
                + dec.bad_data
                + dec.truncated
                + dec.unknown_msgid
                + dec.rejected_values
            )
            counters = {
                "decoder": dec.as_dict(),
                "datagrams_in": c.datagrams_in,
                "datagrams_out": c.datagrams_out,
                "send_errors": c.send_errors,
                "events_dropped": c.events_dropped,
            }
        if self._landing_started_s is not None:
            self.rec.landing_time_s = max(
                (self._last_tick_s or time.monotonic()) - self._landing_started_s, 1e-6
            )
        est = self.carrier_est.stats
        res = est.residual_pos_m
        hist = [
            {"t_s": round(t - self._t_start, 3), "from": tr.old.value, "to": tr.new.value, "why": tr.why}
            for t, tr in self.mission.history
        ]
        return report_dict(
            self.rec,
            final_state=self.final_state,
            duration_s=time.monotonic() - self._t_start,
            malformed=malformed,
            counters=counters,
            mission_history=hist,
            extra={
                "scenario": self.cfg.scenario,
                "stop_reason": self._stop_reason,
                "foreign_messages": dec.foreign_system if dec is not None else 0,
                "bad_signature": dec.bad_signature if dec is not None else 0,
                "hover_thrust_estimate": self.hover_est.hover_thrust_normalized,
                "go_arounds": self.mission.go_arounds,
                "carrier_estimator": {
                    "updates": est.updates,
                    "rejected_outliers": est.rejected_outliers,
                    "duplicates": est.duplicates,
                    "resets": est.resets,
                    "turn_rate_radps": self.carrier_est.turn_rate_radps,
                    "residual_pos_rms_m": float(np.sqrt(np.mean(np.square(res)))) if res else None,
                },
                "planner_setup_ms": self.replanner.setup_ms,
                "planner_warm_up_ms": self.replanner.warm_up_ms,
            },
        )

    def _trace(self) -> dict[str, Any]:
        r = self.rec
        return {
            "t_s": r.trace_t,
            "pos_enu_m": r.trace_pos,
            "ref_enu_m": r.trace_ref,
            "carrier_enu_m": r.trace_carrier,
            "state": r.trace_state,
            "cmd_q_wxyz_thrust": r.trace_cmd,
        }


async def run_service(config: ServiceConfig, options: RunOptions) -> dict[str, Any]:
    """Run the service until a final state, timeout or signal; returns the report dict."""
    return await GuidanceService(config, options).run()
