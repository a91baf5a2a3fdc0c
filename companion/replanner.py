"""The replanner: LC + SCP in a worker process, so the control loop never waits for a solve.

The worker (``multiprocessing`` spawn context, so no event loop, sockets or CasADi state is
inherited) builds the :class:`planning.planner.Planner` once for the service's scenario (the rotor
bounds tightened by the planning margin, as the in-process sim does), warms it up, says ``ready``,
then answers :class:`PlanRequest` s one at a time: always the newest pending request (older ones are
superseded). Requests and replies cross as pickles: states and plans are numpy arrays, the carrier
prediction is a frozen dataclass of numbers. Timing (deadlines, late plans) is the caller's
business; the worker only measures its own compute time.

The worker runs at a lower CPU priority (nice +5) and with one BLAS/OpenMP thread: on a 2-core
companion it must not starve the control loop or the telemetry receiver.
"""

from __future__ import annotations

import contextlib
import os
import queue
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.config import LimitsConfig, ServiceConfig, flight_scenario
from planning.carrier import CarrierMotion
from planning.model import FloatArray
from planning.trajectory import Plan


@dataclass(frozen=True)
class PlanRequest:
    """Plan from ``state`` (13,) at ``t_now_s`` (service clock) toward the predicted carrier."""

    seq: int
    t_now_s: float
    state: FloatArray
    carrier: CarrierMotion
    warm_start: Plan | None
    budget_s: float | None = None  # compute budget of a warm replan (real-time SCP), s; None: unbounded


@dataclass(frozen=True)
class PlanReply:
    seq: int
    ok: bool
    plan: Plan | None
    status: str
    message: str
    compute_ms: float
    phase: str


@dataclass(frozen=True)
class _Ready:
    setup_ms: float
    warm_up_ms: float
    discretization: str = ""  # planning.codegen's status line
    cold_plan_ms: float = float("nan")  # one whole cold plan of the scenario, timed after the warm-up


def _compiled_discretization(params: Any) -> tuple[str, Any]:
    """Load the SCP discretization compiled to C when it is cached (35 % off a cold plan: 209 ->
    137 ms, measured); when it is not, build it in a niced background process (gcc, ~20 s) and
    say so: the worker loads it once built, while no landing is asking for plans, or at its next
    start. Returns (status, the builder process or None)."""
    import subprocess
    import sys

    from planning.codegen import compile_discretization, params_to_json

    status = compile_discretization(params, build=False)
    if "not built yet" not in status:
        return status, None
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "planning.codegen", params_to_json(params)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    except OSError as exc:
        return f"scp discretization interpreted (could not start the build: {exc})", None
    return "scp discretization interpreted (building it in the background)", proc


def _timed_cold_plan(planner: Any) -> float:
    """One whole cold plan of the scenario (LC + SCP to convergence, as a landing's first plan),
    timed in ms on this computer under its load now (nan if it fails). Why: a first plan is asked
    for this far ahead; the fixed 0.6 s was too short for a 1.2-1.4 s first plan beside a busy
    process on a slower computer, so every landing's first plan arrived late and was discarded."""
    t0 = time.perf_counter()
    try:
        planner.plan(planner.scenario.start_state, 0.0)
    except Exception:  # the warm-up already proved the planner; a bad start is not fatal here
        return float("nan")
    return (time.perf_counter() - t0) * 1e3


@dataclass(frozen=True)
class _Fatal:
    message: str


def _worker_main(
    req_q: Any,
    rep_q: Any,
    cfg: ServiceConfig,
    fail_after: int,
) -> None:
    """Worker process entry point (module-level so that spawn can import it)."""
    with contextlib.suppress(OSError, AttributeError):
        os.nice(5)
    parent = os.getppid()
    with contextlib.suppress(Exception):  # Linux: die with the service even if it is SIGKILLed
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    try:
        t0 = time.perf_counter()
        planner = make_planner(cfg)
        setup_ms = (time.perf_counter() - t0) * 1e3
        disc, builder = _compiled_discretization(planner.scenario.params)
        warm_ms = planner.warm_up()
    except Exception as exc:  # reported, the service decides (no landing without a planner)
        rep_q.put(_Fatal(f"{type(exc).__name__}: {exc}"))
        return
    rep_q.put(_Ready(setup_ms, warm_ms, disc, _timed_cold_plan(planner)))
    dump_dir = os.environ.get("AVC_LANDER_DUMP_FAILED_PLANS")
    served = 0
    while True:
        try:
            req = req_q.get(timeout=1.0)
        except queue.Empty:
            if os.getppid() != parent:
                return  # the service is gone (no PDEATHSIG on this platform): do not linger
            if builder is not None and builder.poll() is not None:
                # built in the background: load it now, a second without requests (not mid-landing)
                if builder.returncode == 0:
                    from planning.codegen import compile_discretization

                    compile_discretization(planner.scenario.params, build=False)
                builder = None
            continue
        if req is None:
            return
        with contextlib.suppress(queue.Empty):  # only the newest request matters
            while True:
                nxt = req_q.get_nowait()
                if nxt is None:
                    return
                req = nxt
        rep = answer(planner, req, injected_failure=0 <= fail_after <= served)
        served += 1
        if not rep.ok and dump_dir and rep.status != "injected":
            _dump(dump_dir, cfg.scenario, cfg.limits.planning_margin_n, req, rep.message)
        rep_q.put(rep)


def make_planner(cfg: ServiceConfig) -> Any:
    """The service's :class:`planning.planner.Planner` (worker and in-process drivers alike): its
    scenario flown by its airframe (:func:`companion.config.flight_scenario`), bounded by its limits
    (:func:`flight_planner`)."""
    return flight_planner(flight_scenario(cfg), cfg.limits, cfg.mission.min_plan_height_m)


def flight_planner(scenario: Any, limits: LimitsConfig, plan_floor_m: float | None = None) -> Any:
    """A :class:`planning.planner.Planner` for ``scenario`` as
    :func:`companion.closed_loop.planning_scenario` bounds it for flight (rotor margin, speed in the
    cone, tilt below the setpoint limit, the approach above ``plan_floor_m``); node 2's body rates
    within the tracker's limit."""
    from companion.closed_loop import planning_scenario
    from planning.planner import Planner

    return Planner(
        planning_scenario(
            scenario,
            limits.planning_margin_n,
            limits.landing_speed_mps,
            limits.max_tilt_deg,
            plan_floor_m=plan_floor_m,
        ),
        start_rate_max_radps=limits.max_rate_radps,
    )


def answer(planner: Any, req: PlanRequest, *, injected_failure: bool = False) -> PlanReply:
    """Plan ``req`` (its measured compute time in the reply); never raises. ``injected_failure``:
    the ``faults.planner_fail_after`` test hook (a failed reply, 0 ms)."""
    if injected_failure:
        return PlanReply(req.seq, False, None, "injected", "injected planner failure", 0.0, "")
    t0 = time.perf_counter()
    try:
        res = planner.plan(
            req.state, req.t_now_s, carrier=req.carrier, warm_start=req.warm_start, budget_s=req.budget_s
        )
        plan = res.plan
        ok = bool(plan.usable) and bool(np.all(np.isfinite(plan.state)))
        ms = (time.perf_counter() - t0) * 1e3
        return PlanReply(req.seq, ok, plan if ok else None, str(plan.status), plan.message, ms, res.phase)
    except Exception as exc:  # a failed plan is an event, not a crash
        import traceback

        ms = (time.perf_counter() - t0) * 1e3
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {os.path.basename(tb[-1].filename)}:{tb[-1].lineno}" if tb else ""
        return PlanReply(req.seq, False, None, "error", f"{type(exc).__name__}{where}: {exc}", ms, "")


def _dump(dump_dir: str, scenario_name: str, margin_n: float, req: PlanRequest, message: str) -> None:
    """Keep a failed request for offline study (``AVC_LANDER_DUMP_FAILED_PLANS=DIR``)."""
    import pickle
    from pathlib import Path

    with contextlib.suppress(OSError):
        d = Path(dump_dir)
        d.mkdir(parents=True, exist_ok=True)
        name = f"failed-{os.getpid()}-{req.seq:05d}.pkl"
        with open(d / name, "wb") as fh:
            pickle.dump(
                {"scenario": scenario_name, "margin_n": margin_n, "request": req, "message": message}, fh
            )


class Replanner:
    """Parent-side handle of the worker. Non-blocking: :meth:`submit` and :meth:`poll` never wait."""

    def __init__(
        self,
        cfg: ServiceConfig,
        fail_after: int = -1,
    ) -> None:
        """``cfg``: the service's (scenario, airframe and the limits that bound the plans: see
        :func:`make_planner`); ``fail_after``: the ``faults.planner_fail_after`` test hook."""
        import multiprocessing as mp

        self._ctx = mp.get_context("spawn")
        self._req: Any = self._ctx.Queue()
        self._rep: Any = self._ctx.Queue()
        self._args = (cfg, int(fail_after))
        self._proc: Any = None
        self.ready = False
        self.fatal: str | None = None
        self.setup_ms = float("nan")
        self.warm_up_ms = float("nan")
        self.cold_plan_ms = float("nan")  # the worker's timed cold plan at start (nan: none)
        self.discretization = ""  # the worker's planning.codegen status
        self.in_flight: PlanRequest | None = None
        self.in_flight_since_s = 0.0
        self._seq = 0

    def start(self) -> None:
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
        self._proc = self._ctx.Process(
            target=_worker_main, args=(self._req, self._rep, *self._args), daemon=True, name="avc-replanner"
        )
        self._proc.start()

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    @property
    def busy(self) -> bool:
        return self.in_flight is not None

    def next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def submit(self, req: PlanRequest, now_s: float) -> bool:
        """Send ``req`` if the worker is idle and ready (False otherwise: nothing is queued)."""
        if not self.ready or self.in_flight is not None or not self.alive:
            return False
        self._req.put(req)
        self.in_flight = req
        self.in_flight_since_s = now_s
        return True

    def poll(self) -> PlanReply | None:
        """A reply if one has arrived (also consumes the worker's ready/fatal notices)."""
        while True:
            try:
                msg = self._rep.get_nowait()
            except queue.Empty:
                return None
            if isinstance(msg, _Ready):
                self.ready = True
                self.setup_ms, self.warm_up_ms = msg.setup_ms, msg.warm_up_ms
                self.cold_plan_ms = msg.cold_plan_ms
                self.discretization = msg.discretization
                continue
            if isinstance(msg, _Fatal):
                self.fatal = msg.message
                continue
            if isinstance(msg, PlanReply):
                if self.in_flight is not None and msg.seq == self.in_flight.seq:
                    self.in_flight = None
                return msg

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the worker (politely, then terminate) and release the queues."""
        if self._proc is None:
            return
        with contextlib.suppress(Exception):
            self._req.put(None)
        self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(1.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(1.0)
        for q in (self._req, self._rep):
            with contextlib.suppress(Exception):
                q.cancel_join_thread()
                q.close()
        self._proc = None
