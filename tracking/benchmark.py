"""NMPC per-tick timing (``avc-lander bench`` calls :func:`nmpc_timing` for BENCH.json).

Per-tick time is the wall time of one ``NmpcTracker.update`` (reference sampling, warm start, one
RTI step with the QP, setpoint validation) while tracking a moving reference in closed loop with
an ideal rate-controlled vehicle (the shared model flown with the commanded body rates), so the QP
is warm but active, as in flight. Timing belongs in benchmarks, never in tests.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np


def _lateral_plan(params: Any) -> Any:
    """A 4 s plan: climb 1 m while moving 1 m sideways (smooth, level-ish), built in the model."""
    from planning.model import NU, NX, quat_from_z_axis
    from planning.trajectory import Plan

    n = 81
    t_f = 4.0
    t = np.linspace(0.0, t_f, n)
    s = t / t_f
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    dblend = (30 * s**2 - 60 * s**3 + 30 * s**4) / t_f
    ddblend = (60 * s - 180 * s**2 + 120 * s**3) / t_f**2
    p0 = np.array([0.0, 0.0, 1.0])
    d = np.array([1.0, 0.5, 1.0])
    x = np.zeros((n, NX))
    u = np.zeros((n, NU))
    for k in range(n):
        acc = d * ddblend[k]
        f = params.mass_kg * (acc + np.array([0.0, 0.0, params.gravity_mps2]))
        x[k, 0:3] = p0 + d * blend[k]
        x[k, 3:6] = d * dblend[k]
        x[k, 6:10] = quat_from_z_axis(f, 0.0)
        u[k] = float(np.linalg.norm(f)) / 4.0
    return Plan(t, x, u, t_l_s=t_f / 2, t_f_s=t_f, status="converged", params=params)


def nmpc_timing(
    repeat: int = 400,
    model: str = "rate_lag",
    qp_solver: str = "hpipm",
    prepare: Any = None,
    pace_s: float = 0.0,
) -> dict[str, float]:
    """Per-tick NMPC wall time (ms): ``{"p50", "p99", "mean", "max", "ticks", "fallbacks"}``.

    ``prepare(tracker)`` runs once after construction (e.g. ``companion.closed_loop.compile_tracker``
    to time the compiled linearization); None times the CasADi virtual machine. ``pace_s`` > 0
    starts a tick every ``pace_s`` (sleeping between them, as the service's control loop does)
    instead of back to back: a tick that finds its caches cold costs more (measured here: 2.3 ms
    paced at 50 Hz against 0.8-1.2 back to back, the same ticks).
    """
    from planning.model import QuadrotorParams, rk4_step
    from tracking.nmpc import NmpcConfig, NmpcTracker

    params = QuadrotorParams()
    cfg = NmpcConfig(model=model, qp_solver=qp_solver)  # type: ignore[arg-type]
    tracker = NmpcTracker(params, cfg)
    if prepare is not None:
        prepare(tracker)
    plan = _lateral_plan(params)
    tracker.set_plan(plan)
    dt = 0.02
    times: list[float] = []
    x = params.hover_state([0.02, -0.02, 0.98])
    period = round(plan.t_f_s / dt)
    next_tick = time.perf_counter()
    for k in range(repeat + 20):
        if pace_s > 0:
            next_tick += pace_s
            if (wait := next_tick - time.perf_counter()) > 0:
                time.sleep(wait)
        t = (k % period) * dt
        if k % period == 0:
            x = params.hover_state([0.02, -0.02, 0.98])
        t0 = time.perf_counter()
        sp = tracker.update(t, x)
        el = (time.perf_counter() - t0) * 1e3
        if k >= 20:  # skip first-call costs
            times.append(el)
        # ideal rate loop: body rates = command, equal rotors (zero torque)
        x = x.copy()
        x[10:13] = sp.body_rate_flu_radps
        u = np.full(4, sp.thrust_n / 4.0)
        x = rk4_step(x, u, u, dt, params)
    a = np.asarray(times)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "mean": float(a.mean()),
        "max": float(a.max()),
        "ticks": len(times),
        "fallbacks": tracker.stats.fallbacks,
    }
