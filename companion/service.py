"""The guidance service: the asyncio shell around :class:`companion.guidance.GuidanceCore`.

Everything that decides (filters, mission, plan acceptance, terminal descent, go-around, NMPC,
safety gate) is in the core; this module only moves bytes, time and processes. Tasks (one
:class:`asyncio.TaskGroup`):

- **telemetry in**: the link(s) of :mod:`mav_link.transport` decode in their receive callback; an
  observer hands every decoded state to the core synchronously, and attitude/odometry updates wake
  the control loop (so a setpoint follows fresh telemetry within milliseconds);
- **control loop** (>= ``rates.control_hz``): ``core.tick(now)`` -> SET_ATTITUDE_TARGET (type_mask
  7) through the mav_link encoder, PX4 commands as tasks of their own (the loop never waits for an
  ACK), the plan request to the worker;
- **replanner**: polls the planner worker process (:mod:`companion.replanner`) and hands replies
  to the core;
- **heartbeat** (ONBOARD_CONTROLLER, component 191), the **status line** and the **supervisor**
  (timeout, final state).

Shutdown: SIGINT/SIGTERM, ``--timeout`` or a final mission state (after a short linger) stop the
group; if the vehicle is still being commanded in OFFBOARD, HOLD is requested first so PX4 does not
fall into its offboard-loss failsafe. The worker process is always terminated.

Clock: ``time.monotonic()`` (the link's clock), passed to the core. Frames: ENU / FLU (the codec
converts at the MAVLink edge).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import math
import os
import signal
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.config import ServiceConfig
from companion.guidance import (
    CONTROL_MIN_GAP,
    CONTROL_PERIOD_MARGIN,
    QUIET_KINDS,
    EventKind,
    GuidanceCore,
    Px4Command,
    TickOutput,
    vehicle_x,
)
from companion.mission import State, Stream
from companion.pilot import PilotMessenger, PilotText
from companion.status import StatusLine, StatusSnapshot, report_dict, write_json

REPLAN_POLL_S = 0.005  # how often the worker's reply queue is polled
SUPERVISOR_PERIOD_S = 0.05
UNSETTLED_LINGER_S = 5.0  # a final state whose PX4 mode does not follow is left after this much more
FORCED_EXIT_S = 15.0  # a shutdown that takes longer writes the report and exits hard
TICK_ERRORS_MAX = 3  # control tick errors in a row while engaged -> stop
HOLD_ON_EXIT_TIMEOUT_S = 0.5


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
    ready_file: str | None = None  # written (JSON) once the planner is ready: a launcher's cue


class _Shutdown(Exception):
    """Raised by the supervisor task to end the TaskGroup."""


class GuidanceService:
    """Build with a config and options, then ``await service.run()`` (returns the report dict)."""

    def __init__(self, config: ServiceConfig, options: RunOptions) -> None:
        self.cfg = config
        self.opts = options
        self.status = StatusLine(quiet=options.quiet, tty=options.tty)
        self._t_start = time.monotonic()
        self._t_start_unix_s = time.time()  # the report's t = 0 on the wall clock (tlog stamps)
        self._stop = asyncio.Event()
        self._stop_reason = ""
        self._tick_evt = asyncio.Event()
        self._tick_rx_s: float | None = None
        self._links: list[Any] = []
        self._cmd_tasks: set[asyncio.Task[Any]] = set()
        self._printed = 0
        self._tick_errors = 0
        self._stream_started_s: float | None = None
        self._last_sent_s: float | None = None
        self._boot_s = time.monotonic()
        self.final_state = "aborted"
        self.pilot = PilotMessenger()  # what the ground station is told (issue 15)

    # ================================================================== setup
    def _log(self, text: str) -> None:
        self.status.log(f"[service t={time.monotonic() - self._t_start:6.2f}] {text}")

    def _flush_events(self) -> None:
        """Print the core's new events (not the per-tick ones) on the status stream."""
        evs = self.core.events
        for ev in evs[self._printed :]:
            if ev.kind not in QUIET_KINDS:
                self.status.log(f"[service t={ev.t_s - self._t_start:6.2f}] {ev.message}")
                self.pilot.observe(ev)
        self._printed = len(evs)

    def _event(self, text: str) -> None:
        self.core.event(time.monotonic(), EventKind.SERVICE, text)
        self._flush_events()

    def _build(self) -> None:
        from companion.replanner import Replanner

        cfg = self.cfg
        self.replanner = Replanner(cfg, cfg.faults.planner_fail_after)
        self.replanner.start()  # builds while we set up the rest
        self.core = GuidanceCore(cfg, auto_start=self.opts.auto_start, t0_s=self._t_start)
        self._log(self.core.compile_status)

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
                self.opts.carrier_connect,
                dcfg,
                signing_key=key,
                decoder=self.link.decoder,
                tlog_path=self.link.tlog_writer,  # both links in one .tlog (replay needs the carrier)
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
                self.core.event(
                    time.monotonic(), EventKind.SERVICE, f"observer error {type(exc).__name__}: {exc}"
                )
            return False

        self._spawn(link.wait_for(observer, None))

    def _on_event(self, ev: Any) -> None:
        from mav_link.states import CarrierState, SetpointEcho, StatusText, VehicleState

        if isinstance(ev, CarrierState):
            self.core.on_carrier(ev)
        elif isinstance(ev, VehicleState):
            self.core.on_vehicle(ev)
            if ev.source_message in ("ATTITUDE_QUATERNION", "ODOMETRY"):
                self._tick_rx_s = ev.time_s
                self._tick_evt.set()
        elif isinstance(ev, StatusText):
            self.core.on_status_text(ev)
            self._flush_events()
        elif isinstance(ev, SetpointEcho):
            self.core.on_setpoint_echo(ev)

    def _spawn(self, coro: Any) -> None:
        task = asyncio.ensure_future(coro)
        self._cmd_tasks.add(task)
        task.add_done_callback(self._cmd_tasks.discard)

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
                    tg.create_task(self._control_loop())
                    tg.create_task(self._replan_loop())
                    tg.create_task(self._heartbeat_loop())
                    tg.create_task(self._status_loop())
                    tg.create_task(self._pilot_loop())
                    tg.create_task(self._origin_loop())
                    tg.create_task(self._supervisor())
            except* _Shutdown:
                pass
            await self._safe_exit()
            self._flush_events()
            await self._pilot_send(time.monotonic())  # the last texts (LANDED, HOLD ...)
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

            self._exit_timer = threading.Timer(FORCED_EXIT_S, self._forced_exit)
            self._exit_timer.daemon = True
            self._exit_timer.start()

    def _forced_exit(self) -> None:
        import faulthandler
        import os
        import sys

        print("avc-lander run: shutdown did not finish in 15 s; stacks follow, exiting", file=sys.stderr)
        faulthandler.dump_traceback(file=sys.stderr)
        try:
            self.core.event(
                time.monotonic(), EventKind.SERVICE, "forced exit: shutdown did not finish in 15 s"
            )
            if self.opts.report_path:
                write_json(self.opts.report_path, self._report())
        finally:
            with contextlib.suppress(Exception):
                self.replanner.close(timeout_s=0.5)
            os._exit(70)

    async def _supervisor(self) -> None:
        deadline = None if self.opts.timeout_s is None else self._t_start + self.opts.timeout_s
        final_since: float | None = None
        mission = self.core.mission
        while not self._stop.is_set():
            await asyncio.sleep(SUPERVISOR_PERIOD_S)
            now = time.monotonic()
            if self.replanner.fatal is not None:
                self.core.event(now, EventKind.PLANNER, f"planner worker failed: {self.replanner.fatal}")
                self._flush_events()
                self.replanner.fatal = None
            if self.core.gave_up is not None:
                self._request_stop(self.core.gave_up)
            if deadline is not None and now > deadline:
                self._event(f"timeout after {self.opts.timeout_s:.0f} s in {mission.state.value}")
                self._request_stop("timeout")
            if mission.final:
                final_since = final_since or now
                linger = self.cfg.mission.final_linger_s
                if now - final_since >= linger and self._final_settled():
                    self._request_stop(f"final state {mission.final_state_name}")
                elif now - final_since >= linger + UNSETTLED_LINGER_S:
                    self._request_stop(f"final state {mission.final_state_name} (unsettled)")
        raise _Shutdown()

    def _final_settled(self) -> bool:
        """HOLD (and a rehearsal's end, which asks for HOLD) is final once PX4 reports a mode other
        than OFFBOARD."""
        from mav_link.px4_modes import Px4MainMode

        if self.core.mission.state not in (State.HOLD, State.REHEARSED):
            return True
        v = self.link.vehicle
        return v is not None and v.mode is not None and v.mode.main != Px4MainMode.OFFBOARD

    async def _safe_exit(self) -> None:
        """Leaving while commanding in OFFBOARD: ask PX4 to HOLD first (no offboard-loss failsafe)."""
        from mav_link import px4_commands as px4
        from mav_link.px4_modes import Px4MainMode

        v = self.link.vehicle
        mission = self.core.mission
        engaged = mission.stream != Stream.NONE and mission.engaged
        if (
            engaged
            and v is not None
            and v.armed
            and v.mode is not None
            and v.mode.main == Px4MainMode.OFFBOARD
        ):
            self._event("shutdown while engaged: requesting HOLD")
            with contextlib.suppress(Exception):
                await px4.set_hold(self.link, timeout_s=HOLD_ON_EXIT_TIMEOUT_S, retries=1)
        self.final_state = mission.final_state_name or "aborted"

    # ================================================================== control loop
    async def _control_loop(self) -> None:
        """Tick on fresh attitude/odometry telemetry (so the setpoint follows it within the compute
        time), but not closer than 0.6 periods to the last tick, and at the latest one period after
        it (so the rate never falls below ``control_hz`` even when telemetry stalls)."""
        period = CONTROL_PERIOD_MARGIN / self.cfg.rates.control_hz
        min_gap = period * CONTROL_MIN_GAP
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
                out = self.core.tick(now)
                self.core.rec.tick_ms.append((time.monotonic() - now) * 1e3)
            except Exception as exc:  # a bug must not take the stream down silently: count, go on
                self._tick_errors += 1
                self._event(f"control tick error {type(exc).__name__}: {exc}")
                if self._tick_errors >= TICK_ERRORS_MAX and self.core.mission.engaged:
                    self._request_stop("repeated control tick errors")
                continue
            self._tick_errors = 0
            self._flush_events()
            await self._carry_out(out, now, rx)

    async def _carry_out(self, out: TickOutput, now: float, rx_s: float | None) -> None:
        for cmd in out.commands:
            self._spawn(self._command(cmd))
        if out.plan_request is not None and not self.replanner.submit(out.plan_request, now):
            self.core.on_plan_refused(out.plan_request)
        sp = out.setpoint
        if sp is None:
            self._stream_started_s = None
            self._last_sent_s = None
            return
        from mav_link.codec import SetpointError
        from mav_link.transport import LinkClosed

        try:
            msg = self.link.encoder.attitude_target(
                sp.q_enu_flu_wxyz,
                sp.thrust_norm,
                target_system=self.cfg.vehicle.system_id,
                target_component=self.cfg.vehicle.component_id,
                time_boot_ms=int((now - self._boot_s) * 1000),
            )
        except SetpointError as exc:  # cannot happen after the gate; never sent anyway
            self.core.rec.setpoints_replaced += 1
            self._event(f"encoder refused setpoint: {exc}")
            return
        try:
            await self.link.send(msg)
        except LinkClosed:
            return
        sent = time.monotonic()
        rec = self.core.rec
        rec.setpoints_sent += 1
        if self._stream_started_s is None:
            self._stream_started_s = sent
        if rx_s is not None:
            rec.latency_ms.append((sent - rx_s) * 1e3)
        if self._last_sent_s is not None:
            rec.stream_time_s += max(sent - self._last_sent_s, 0.0)
        self._last_sent_s = sent

    async def _command(self, cmd: Px4Command) -> None:
        from mav_link import px4_commands as px4

        kw: dict[str, Any] = dict(
            timeout_s=self.cfg.timeouts.command_ack_s,
            retries=1,
            still_wanted=lambda: self.core.command_wanted(cmd),
        )
        calls: dict[Px4Command, Callable[..., Awaitable[Any]]] = {
            Px4Command.ARM: px4.arm,
            Px4Command.OFFBOARD: px4.set_offboard,
            Px4Command.HOLD: px4.set_hold,
            Px4Command.DISARM: px4.disarm,
            Px4Command.FORCE_DISARM: functools.partial(px4.disarm, force=True),
        }
        try:
            await calls[cmd](self.link, **kw)
            self.core.on_command_result(time.monotonic(), cmd, True)
        except px4.CommandError as exc:
            self.core.on_command_result(time.monotonic(), cmd, False, str(exc))
        except Exception as exc:  # link closed during shutdown etc.
            self.core.on_command_result(time.monotonic(), cmd, False, f"{type(exc).__name__}: {exc}")
        self._flush_events()

    # ================================================================== replanner
    async def _replan_loop(self) -> None:
        announced = False
        started = time.monotonic()
        while True:
            await asyncio.sleep(REPLAN_POLL_S)
            now = time.monotonic()
            rep = self.replanner.poll()
            if self.replanner.ready and not announced:
                announced = True
                r = self.replanner
                self.core.on_planner_ready(
                    now, r.setup_ms, r.warm_up_ms, r.discretization, cold_plan_ms=r.cold_plan_ms
                )
                self._flush_events()
                if self.opts.ready_file is not None:
                    self._write_ready_file(now, self.opts.ready_file)
            if (
                not self.replanner.ready
                and now - started > self.cfg.timeouts.planner_start_s
                and not announced
            ):
                announced = True
                self._event("planner worker did not start in time")
            if rep is not None:
                self.core.on_plan_reply(now, rep)
                req = self.core.plan_request(now)  # the next one at once, not at the next tick
                if req is not None and not self.replanner.submit(req, now):
                    self.core.on_plan_refused(req)
                self._flush_events()

    def _write_ready_file(self, now: float, path: str) -> None:
        """The planner is built and warm: ``{"t_s", "pid", "setup_ms", "warm_up_ms"}`` at ``path``
        (atomically). A launcher (``avc-lander demo``) starts the simulated vehicle on it, so the
        mock's world begins when the service can plan, as ``avc-lander sim``'s does; a write error
        is an event, not a stop (the file is a convenience, the flight does not need it)."""
        r = self.replanner
        try:
            write_json(
                path,
                {
                    "t_s": now - self._t_start,
                    "pid": os.getpid(),
                    "setup_ms": r.setup_ms,
                    "warm_up_ms": r.warm_up_ms,
                },
            )
        except OSError as exc:
            self._event(f"ready file {path} not written: {exc}")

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
        core = self.core
        last_ok = 0
        last_t = time.monotonic()
        period = 1.0 / self.cfg.rates.status_hz if not self.status.tty else self.status.period_s
        while True:
            await asyncio.sleep(period)
            now = time.monotonic()
            x = vehicle_x(core.vehicle)
            dist = dz = math.nan
            if x is not None and core.carrier_est.initialized:
                pad = core.carrier_est.prediction().position_m(now) + core.pad_offset
                dist = float(np.linalg.norm(x[0:3] - pad))
                dz = float(x[2] - pad[2])
            v = self.link.vehicle
            rec = core.rec
            rate = (rec.replans_ok - last_ok) / max(now - last_t, 1e-6)
            last_ok, last_t = rec.replans_ok, now
            self.status.show(
                StatusSnapshot(
                    t_s=now - self._t_start,
                    state=core.mission.state.value,
                    mode=v.mode_name if v is not None else "-",
                    distance_to_pad_m=dist,
                    height_above_pad_m=dz,
                    replan_hz=rate,
                    nmpc_ms=rec.nmpc_ms[-1] if rec.nmpc_ms else math.nan,
                    setpoint_hz=rec.setpoints_sent / rec.stream_time_s if rec.stream_time_s > 0 else math.nan,
                    carrier_age_s=core.carrier_est.age_s(now),
                    failsafes=len(rec.failsafes),
                )
            )

    async def _origin_loop(self) -> None:
        """PX4 sends GPS_GLOBAL_ORIGIN once, when its EKF starts: a companion that joins later must
        ask for it, of the vehicle and of the carrier. Without both origins the carrier can only be
        related through global positions, and the core then (rightly) counts the bias between two
        independent frames against the pad's position. Asks once a second for 15 s at most."""
        from mav_link.px4_modes import MAV_CMD_REQUEST_MESSAGE
        from mav_link.states import FrameSource
        from mav_link.transport import LinkClosed

        gps_global_origin = 49.0
        car_link = getattr(self, "carrier_link", None) or self.link
        for _ in range(15):
            await asyncio.sleep(1.0)
            core = self.core
            c = core.carrier_state
            if c is not None and c.frame_source == FrameSource.LOCAL_NED:
                return  # both origins known and shared
            for ln, sysid in (
                (self.link, self.cfg.vehicle.system_id),
                (car_link, self.cfg.carrier.system_id),
            ):
                with contextlib.suppress(LinkClosed):
                    await ln.send(
                        ln.encoder.command_long(
                            MAV_CMD_REQUEST_MESSAGE,
                            (gps_global_origin,),
                            sysid,
                            self.cfg.vehicle.component_id,
                        )
                    )

    # ================================================================== pilot (issue 15)
    async def _pilot_loop(self) -> None:
        """Every 0.1 s: distance to the pad and relative speed in, the messenger's rate-limited
        STATUSTEXT / NAMED_VALUE_FLOAT out (component 191; PX4 forwards them to the GCS)."""
        core = self.core
        while True:
            await asyncio.sleep(0.1)
            now = time.monotonic()
            dv = core.pad_distance(now)
            if dv is not None:
                self.pilot.values(now, *dv)
            await self._pilot_send(now)

    async def _pilot_send(self, now: float) -> None:
        from mav_link.codec import SetpointError
        from mav_link.transport import LinkClosed

        if not self._links:
            return
        enc = self.link.encoder
        for m in self.pilot.drain(now):
            try:
                if isinstance(m, PilotText):
                    msg = enc.statustext(int(m.severity), m.text)
                else:
                    msg = enc.named_value_float(m.name, m.value, int((now - self._boot_s) * 1000))
                await self.link.send(msg)
            except (LinkClosed, SetpointError) as exc:
                self._event(f"pilot message not sent: {exc}")
                return

    # ================================================================== report
    def _report(self) -> dict[str, Any]:
        core = self.core
        c = self.link.counters() if self._links else None
        dec = c.decoder if c is not None else None
        malformed = 0
        counters: dict[str, Any] = {}
        if dec is not None and c is not None:
            malformed = dec.malformed()
            counters = {
                "decoder": dec.as_dict(),
                "datagrams_in": c.datagrams_in,
                "datagrams_out": c.datagrams_out,
                "send_errors": c.send_errors,
                "events_dropped": c.events_dropped,
                "max_read_batch": c.max_read_batch,  # a telemetry backlog the reader caught up
            }
        return report_dict(
            core,
            final_state=self.final_state,
            duration_s=time.monotonic() - self._t_start,
            malformed=malformed,
            counters=counters,
            extra={
                "stop_reason": self._stop_reason,
                "foreign_messages": dec.foreign_system if dec is not None else 0,
                "unknown_messages": dec.unknown_msgid if dec is not None else 0,
                "bad_signature": dec.bad_signature if dec is not None else 0,
                "planner_setup_ms": self.replanner.setup_ms,
                "planner_warm_up_ms": self.replanner.warm_up_ms,
                "t0_unix_s": self._t_start_unix_s,
            },
        )

    def _trace(self) -> dict[str, Any]:
        r = self.core.rec
        return {
            "t_s": r.trace_t,
            "pos_enu_m": r.trace_pos,
            "ref_enu_m": r.trace_ref,
            "carrier_enu_m": r.trace_carrier,
            "state": r.trace_state,
            "cmd_q_wxyz_thrust": r.trace_cmd,
            # the samples of tracking_rmse_m: this clock (time.monotonic(), s) and the reference
            "track_t_monotonic_s": r.track_t,
            "track_ref_enu_m": r.track_ref_now,
        }


async def run_service(config: ServiceConfig, options: RunOptions) -> dict[str, Any]:
    """Run the service until a final state, timeout or signal; returns the report dict."""
    return await GuidanceService(config, options).run()
