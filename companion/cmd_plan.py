"""``avc-lander plan SCENARIO``: one LC + SCP landing plan, a summary, PLAN.json and a plot."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from planning.planner import PlanResult
    from planning.scenario import Scenario


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="shipped name (paper-1 .. paper-4) or a scenario TOML file")
    p.add_argument(
        "--init",
        choices=("lc", "straight", "zero"),
        default="lc",
        help="SCP initial guess (Table V); default lc (eq. 52)",
    )
    p.add_argument("--out", type=Path, help="write PLAN.json here")
    p.add_argument("--plot", type=Path, help="write a PNG plot (3-D path, rotor thrusts) here")


def _finite_list(a: Any) -> Any:
    """Nested lists with non-finite numbers as null (JSON has no NaN)."""
    import numpy as np

    arr = np.asarray(a, dtype=float)
    return (
        [None if not math.isfinite(v) else v for v in arr]
        if arr.ndim == 1
        else [_finite_list(r) for r in arr]
    )


def _num(v: float) -> float | None:
    return v if math.isfinite(v) else None


def plan_json(scenario: Scenario, r: PlanResult) -> dict[str, Any]:
    """PLAN.json (z-up inertial frame, SI units, quaternion [w,x,y,z] body->inertial)."""
    out: dict[str, Any] = {"scenario": scenario.name, "frame": "z-up inertial (ENU), body FLU"}
    lc = r.lc
    if lc is not None:
        out["lc"] = {
            "status": lc.status,
            "solve_ms": lc.solve_ms,
            "t_l": lc.t_l_s,
            "t_f": lc.t_f_s,
            "t": lc.t_s.tolist(),
            "position": _finite_list(lc.position_m),
            "velocity": _finite_list(lc.velocity_mps),
            "thrust": _finite_list(lc.thrust_n),
            "lossless_gap": _num(lc.lossless_gap_n),
        }
    else:
        out["lc"] = None
    s = r.scp
    out["scp"] = {
        "status": r.plan.status,
        "message": r.plan.message,
        "init": r.init,
        "iterations": s.iterations,
        "solve_ms": s.solve_ms,
        "iteration_ms": s.iteration_ms,
        "t_l": r.plan.t_l_s,
        "t_f": r.plan.t_f_s,
        "t": r.plan.t_s.tolist(),
        "state": _finite_list(r.plan.state),
        "rotor_thrust": _finite_list(r.plan.rotor_thrust_n),
        "virtual_control_l1": _num(s.virtual_control_l1),
        "trust_region": _num(s.trust_region),
    }
    if r.flight_time is not None:
        out["flight_time_search"] = {
            "t_f_min": r.flight_time.t_f_min_s,
            "margin": scenario.time_margin,
            "solves": r.flight_time.solves,
            "search_ms": r.flight_time.search_ms,
        }
    return out


def run(args: argparse.Namespace) -> int:
    from planning.planner import Planner
    from planning.scenario import load_scenario

    if args.plot:
        from companion.plots import require_matplotlib

        require_matplotlib(f"--plot {args.plot}")
    sc = load_scenario(args.scenario)
    planner = Planner(sc)
    planner.warm_up()  # pay first-call costs so the printed times are the steady-state ones
    r = planner.plan(sc.start_state, 0.0, init=args.init)
    p = r.plan
    lc = r.lc
    print(f"scenario   {sc.name}: {sc.description}")
    if lc is not None:
        print(
            f"LC 3-DoF   {lc.status}  {lc.solve_ms:.1f} ms  t_l={lc.t_l_s:.3f} s  t_f={lc.t_f_s:.3f} s"
            f"  lossless gap={lc.lossless_gap_n:.2e} N"
        )
    print(
        f"SCP 6-DoF  {p.status}  {r.scp.iterations} iterations  {r.scp.solve_ms:.1f} ms"
        f"  t_l={p.t_l_s:.3f} s  t_f={p.t_f_s:.3f} s  init={r.init}"
        f"  vc={r.scp.virtual_control_l1:.1e}  tr={r.scp.trust_region:.1e}"
    )
    if p.message:
        print(f"note       {p.message}")
    if args.out:
        args.out.write_text(json.dumps(plan_json(sc, r), indent=1))
        print(f"wrote      {args.out}")
    if args.plot and p.usable:
        from companion.plots import plot_plan

        plot_plan(sc, r, args.plot)
        print(f"wrote      {args.plot}")
    return 0 if p.usable else 1
