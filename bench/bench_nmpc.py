"""NMPC and closed-loop benchmark: our figures beside issue 4's targets and the paper's.

Run: ``.venv/bin/python bench/bench_nmpc.py [--quick] [--out BENCH_NMPC.json]``.
``nmpc_timing(repeat)`` (defined in :mod:`tracking.benchmark`, re-exported here) is what
``avc-lander bench`` calls for ``"nmpc_ms"`` in BENCH.json.

Per-tick time is the wall time of one ``NmpcTracker.update`` (reference sampling, warm start, one
RTI step with the QP, setpoint validation) while tracking a moving reference in closed loop with
an ideal rate-controlled vehicle (the shared model with the commanded body rates), so the QP is
warm but active, as in flight.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

TARGETS = {
    "nmpc_p50_ms": 1.0,
    "nmpc_p99_ms": 3.0,
    "tracking_rmse_cm": 3.0,
    "touchdown_static_cm": 3.0,
    "touchdown_moving_cm": 6.0,
    "relative_speed_mps": 0.3,
    "replan_hz": 10.0,
}


from tracking.benchmark import nmpc_timing  # noqa: E402  (re-exported for callers of this script)


def terminal_reaim_timing(repeat: int = 50) -> dict[str, float]:
    """Wall time (ms) of one terminal re-aim as the guidance core makes it inside a control tick
    every 0.25 s of a terminal descent, gate hover or rehearsal: a terminal plan of the fixed
    remaining duration on a circling carrier's prediction (``terminal_descent_plan``) and its dense
    table for the NMPC (``set_plan``). Before 2026-12-18 this took 17 + 1 ms on this machine
    and 50-70 ms beside two PX4 SITL instances: a stalled control loop every 0.25 s."""
    import time

    from companion.carrier_estimator import CarrierPrediction
    from companion.manoeuvres import terminal_descent_plan
    from companion.safety import HoldEnvelope
    from planning.scenario import load_scenario
    from tracking.nmpc import NmpcConfig, NmpcTracker

    params = load_scenario("paper-4").params
    pred = CarrierPrediction(0.0, (1.5, 0.0, 2.0), (0.0, -1.0, 0.0), -0.67)  # 1 m/s, r 1.5 m
    tracker = NmpcTracker(params, NmpcConfig())
    ms = []
    for i in range(repeat + 1):
        t0 = time.perf_counter()
        plan, _ = terminal_descent_plan(
            params,
            np.array([0.05, 0.02, 0.6]),
            np.array([0.0, 0.0, -0.05]),
            pred,
            np.zeros(3),
            float(i),
            0.3,
            duration_s=1.0,
            rel_a0=np.array([0.1, 0.0, 0.0]),
            hold=HoldEnvelope(),
            max_tilt_deg=30.0,
            external_accel_mps2=np.array([0.05, -0.02, 0.1]),
            end_height_m=0.5,
            dwell_s=0.6,
        )
        tracker.set_plan(plan)
        if i:  # the first pays one-off costs
            ms.append((time.perf_counter() - t0) * 1e3)
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99))}


def plan_switch_timing(repeat: int = 50) -> dict[str, float]:
    """Wall time (ms) of ``NmpcTracker.set_plan`` on a fresh paper-4 plan (its dense table built
    anew each time, as for a plan arriving from the replanner): it runs inside the control loop."""
    import time

    from planning.planner import Planner
    from planning.scenario import load_scenario
    from planning.trajectory import Plan
    from tracking.nmpc import NmpcConfig, NmpcTracker

    sc = load_scenario("paper-4")
    p = Planner(sc).plan(sc.start_state).plan
    tracker = NmpcTracker(sc.params, NmpcConfig())
    tracker.set_plan(p)  # one-off costs (CasADi function builds) are paid at start-up, not here
    ms = []
    for i in range(repeat):
        fresh = Plan(p.t_s, p.state, p.rotor_thrust_n, p.t_l_s, p.t_f_s, p.status, p.params)
        t0 = time.perf_counter()
        tracker.set_plan(fresh, float(i))
        ms.append((time.perf_counter() - t0) * 1e3)
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99))}


def closed_loop_figures(
    names: list[str], seeds: list[int], replan: bool, wind_mps: float | None = None
) -> list[dict[str, Any]]:
    """RUN.json dicts of ``avc-lander sim`` runs (measured replan timing, default disturbances)."""
    import dataclasses

    from companion.closed_loop import planning_scenario, simulate_scenario
    from mav_link.mock.vehicle import Disturbances
    from planning.planner import Planner
    from planning.scenario import load_scenario
    from tracking.nmpc import NmpcConfig

    out = []
    for name in names:
        sc = load_scenario(name)
        planner = Planner(planning_scenario(sc, 0.3), start_rate_max_radps=NmpcConfig().max_rate_radps)
        planner.warm_up()
        dist = Disturbances.mild()
        if wind_mps is not None:
            w = np.asarray(dist.wind_mean_enu_mps)
            w = w / np.linalg.norm(w) * wind_mps
            dist = dataclasses.replace(dist, wind_mean_enu_mps=(float(w[0]), float(w[1]), float(w[2])))
        for seed in seeds:
            run = simulate_scenario(sc, seed=seed, replan=replan, disturbances=dist, planner=planner)
            d = run.to_json()
            d["moving"] = bool(sc.moving_carrier)
            out.append(d)
    return out


def _agg(runs: list[dict[str, Any]]) -> dict[str, Any]:
    landed = [r for r in runs if r["landed"]]

    def mean(key: str, sel: list[dict[str, Any]]) -> float:
        vals = [r[key] for r in sel if r[key] is not None]
        return float(np.mean(vals)) if vals else math.nan

    def mx(key: str, sel: list[dict[str, Any]]) -> float:
        vals = [r[key] for r in sel if r[key] is not None]
        return float(np.max(vals)) if vals else math.nan

    static = [r for r in landed if not r["moving"]]
    moving = [r for r in landed if r["moving"]]
    return {
        "runs": len(runs),
        "landed": len(landed),
        "tracking_rmse_cm_mean": 100 * mean("tracking_rmse_m", landed),
        "touchdown_static_cm_mean": 100 * mean("touchdown_error_m", static),
        "touchdown_static_cm_max": 100 * mx("touchdown_error_m", static),
        "touchdown_moving_cm_mean": 100 * mean("touchdown_error_m", moving),
        "touchdown_moving_cm_max": 100 * mx("touchdown_error_m", moving),
        "relative_speed_mps_mean": mean("touchdown_relative_speed_mps", landed),
        "relative_speed_mps_max": mx("touchdown_relative_speed_mps", landed),
        "replan_hz_mean": mean("replan_rate_hz", runs),
        "replan_active_hz_mean": mean("replan_rate_active_hz", runs),
        "replan_ms_p50_mean": float(
            np.mean([r["replan_ms"]["p50"] for r in runs if r["replan_ms"]["p50"] is not None])
        )
        if any(r["replan_ms"]["p50"] is not None for r in runs)
        else math.nan,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="timing only, no closed-loop runs")
    ap.add_argument("--repeat", type=int, default=500)
    ap.add_argument("--seeds", default="0,1", help="comma-separated seeds for the closed loop")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    report: dict[str, Any] = {"targets": TARGETS}
    print("NMPC per tick (ms), ideal rate-loop plant, moving reference:")
    print(f"{'model':6s} {'QP':8s} {'p50':>7s} {'p99':>7s} {'mean':>7s} {'fallbacks':>9s}")
    timing: dict[str, Any] = {}
    import casadi

    combos = [
        ("rate_lag", "hpipm"),
        ("rate_lag", "osqp"),
        ("rate_lag", "qrqp"),
        ("rate", "hpipm"),
        ("full", "hpipm"),
    ]
    if casadi.has_conic("qpoases"):
        combos.append(("rate_lag", "qpoases"))
    for model, qp in combos:
        rep = args.repeat if (model, qp) == ("rate_lag", "hpipm") else max(100, args.repeat // 4)
        tm = nmpc_timing(rep, model, qp)
        timing[f"{model}/{qp}"] = tm
        print(f"{model:6s} {qp:8s} {tm['p50']:7.3f} {tm['p99']:7.3f} {tm['mean']:7.3f} {tm['fallbacks']:9d}")
    from companion.closed_loop import compile_tracker

    status: list[str] = []
    tm = nmpc_timing(args.repeat, "rate_lag", "hpipm", prepare=lambda t: status.append(compile_tracker(t)))
    timing["rate_lag/hpipm/compiled"] = tm
    print(
        f"{'rate_lag':6s} {'hpipm':8s} {tm['p50']:7.3f} {tm['p99']:7.3f} {tm['mean']:7.3f}"
        f" {tm['fallbacks']:9d}"
        f"   <- {status[0] if status else ''}"
    )
    report["nmpc_ms"] = timing
    sw = plan_switch_timing()
    report["plan_switch_ms"] = sw
    print(f"plan switch (set_plan, in the control loop): p50 {sw['p50']:.2f} ms, p99 {sw['p99']:.2f} ms")
    ra = terminal_reaim_timing()
    report["terminal_reaim_ms"] = ra
    print(
        f"terminal re-aim (plan + set_plan, in the control loop every 0.25 s): p50 {ra['p50']:.2f} ms, "
        f"p99 {ra['p99']:.2f} ms (one control period: {1e3 / 50:.0f} ms)"
    )
    print(
        f"target: p50 <= {TARGETS['nmpc_p50_ms']} ms, p99 <= {TARGETS['nmpc_p99_ms']} ms; "
        "paper: 1.0-2.2 ms mean (acados, NUC i5-1250P)"
    )
    if not args.quick:
        seeds = [int(s) for s in args.seeds.split(",")]
        names = ["paper-1", "paper-2", "paper-3", "paper-4"]
        for label, replan, wind in (
            ("mild, replan on", True, None),
            ("mild, replan off", False, None),
            ("wind 2 m/s, replan on", True, 2.0),
            ("wind 2 m/s, replan off", False, 2.0),
        ):
            runs = closed_loop_figures(names, seeds, replan, wind)
            agg = _agg(runs)
            report[label] = {"aggregate": agg, "runs": runs}
            print(f"\nclosed loop, {label}: {agg['landed']}/{agg['runs']} landed")
            rows = [
                ("tracking RMSE (cm)", agg["tracking_rmse_cm_mean"], "<= 3", "3.8-6.9 Gazebo"),
                (
                    "touchdown static (cm) mean/max",
                    f"{agg['touchdown_static_cm_mean']:.1f} / {agg['touchdown_static_cm_max']:.1f}",
                    "<= 3",
                    "n/a",
                ),
                (
                    "touchdown moving (cm) mean/max",
                    f"{agg['touchdown_moving_cm_mean']:.1f} / {agg['touchdown_moving_cm_max']:.1f}",
                    "<= 6",
                    "n/a",
                ),
                (
                    "relative speed (m/s) mean/max",
                    f"{agg['relative_speed_mps_mean']:.2f} / {agg['relative_speed_mps_max']:.2f}",
                    "<= 0.3",
                    "n/a",
                ),
                ("replan rate, whole landing (Hz)", agg["replan_hz_mean"], "", "4-5"),
                ("replan rate, while replanning (Hz)", agg["replan_active_hz_mean"], ">= 10", "4-5"),
                ("replan p50 (ms)", agg["replan_ms_p50_mean"], "", "184-254 (SCP)"),
            ]
            for name, val, tgt, paper in rows:
                v = f"{val:.2f}" if isinstance(val, float) else str(val)
                print(f"  {name:32s} {v:>14s}   target {tgt:7s} paper {paper}")
    if args.out is not None:
        args.out.write_text(json.dumps(report, indent=1, default=float))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
