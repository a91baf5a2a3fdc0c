"""``avc-lander bench``: the paper's timing figures and Table V on this machine, beside the paper's."""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path
from typing import Any


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, help="write BENCH.json here")
    p.add_argument("--repeat", type=int, default=20, help="solves per case (default 20)")
    p.add_argument("--cases", nargs="*", default=None, help="subset of scenarios (default paper-1..4)")
    p.add_argument("--no-nmpc", action="store_true", help="skip the NMPC timing")
    p.add_argument("--no-replans", action="store_true", help="skip the warm-replan sequence")
    p.add_argument(
        "--no-compile",
        action="store_true",
        help="keep the SCP discretization and the NMPC linearization interpreted (no gcc)",
    )


def _fmt(v: int | None) -> str:
    return "fail" if v is None else str(v)


def run(args: argparse.Namespace) -> int:
    from planning.benchmark import PAPER, bench_case
    from planning.codegen import compile_discretization
    from planning.errors import InputError
    from planning.scenario import load_scenario

    cases = args.cases or list(PAPER)
    if args.repeat < 1:
        raise InputError(f"--repeat = {args.repeat}: must be >= 1")
    for name in args.cases or []:
        load_scenario(name)  # an unknown case is an InputError before anything is measured
    out: dict[str, Any] = {
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "platform": platform.platform(),
        },
        "repeat": args.repeat,
        "cases": {},
    }
    print(
        f"avc-lander bench: {args.repeat} solves per case on {os.cpu_count()} CPUs (paper: i5-1250P, MOSEK);"
        " ours = direct Clarabel path, base = plain CVXPY + Clarabel of the same problem\n"
        "(same run, interleaved, same discretization)"
    )
    hdr = (
        f"{'case':8} {'LC p50':>7} {'base':>6} {'paper':>6}"
        f" {'SCP p50':>8} {'p99':>6} {'base':>6} {'paper':>6}"
        f" {'it':>2}/{'base':<4} {'ms/it':>6} {'base':>6} {'ratio':>5} {'setup':>6}"
        "  iterations lc/straight/zero (paper)"
    )
    print(hdr)
    for name in cases:
        if not args.no_compile:
            out.setdefault("compile", {})[name] = compile_discretization(load_scenario(name).params)
        f = bench_case(name, args.repeat)
        d = f.to_dict()
        out["cases"][name] = d
        base = d["baseline"]
        paper = PAPER.get(name, {})
        pi = paper.get("iterations", {})
        ours = "/".join(_fmt(f.iterations_by_init.get(k)) for k in ("lc", "straight", "zero"))
        theirs = "/".join(_fmt(pi.get(k)) for k in ("lc", "straight", "zero")) if pi else "-"
        print(
            f"{name:8} {d['lc_ms']['p50']:7.2f} {base['lc_ms']['p50']:6.2f}"
            f" {paper.get('lc_ms', float('nan')):6.2f}"
            f" {d['scp_ms']['p50']:8.1f} {d['scp_ms']['p99']:6.1f} {base['scp_ms']['p50']:6.1f}"
            f" {paper.get('scp_ms', float('nan')):6.1f} {f.scp_iterations:>2}/{f.baseline_iterations:<4}"
            f" {d['scp_iteration_ms']['p50']:6.1f} {base['scp_iteration_ms']['p50']:6.1f}"
            f" {d['iteration_ratio_p50']:5.2f} {f.setup_ms / 1e3:5.2f}s  {ours} ({theirs})"
        )
        print(
            f"{'':8} an iteration (p50 ms): discretization {d['discretize_ms']['p50']:.1f}, Clarabel data +"
            f" solve {d['solver_ms']['p50']:.1f} (base: CVXPY + Clarabel {base['solver_ms']['p50']:.1f});"
            f" interior-point iterations per subproblem {d['interior_point_iterations']['p50']:.0f}"
            f" (base {base['interior_point_iterations']['p50']:.0f})"
        )
    if not args.no_replans:
        out["replans"] = _replans(args, compile_discretization)
    if not args.no_nmpc:
        try:
            from tracking.benchmark import nmpc_timing
        except ImportError:
            print("NMPC timing: tracking.benchmark not available")
        else:
            ticks = max(200, args.repeat * 20)
            status = "nmpc interpreted (--no-compile)"
            if not args.no_compile:  # what the service flies: the linearization compiled to C
                from companion.closed_loop import compile_tracker

                said: list[str] = []
                out["nmpc_ms"] = nmpc_timing(ticks, prepare=lambda t: said.append(compile_tracker(t)))
                status = said[0] if said else status
                # the same ticks at the service's pace (control_hz, sleeping between): what it sees
                from companion.config import RatesConfig

                pace_s = 1.0 / RatesConfig().control_hz
                out["nmpc_paced_ms"] = nmpc_timing(
                    max(100, ticks // 2), prepare=compile_tracker, pace_s=pace_s
                )
                out["nmpc_paced_ms"]["pace_s"] = pace_s
                out["nmpc_interpreted_ms"] = nmpc_timing(ticks)
            else:
                out["nmpc_ms"] = nmpc_timing(ticks)
            out["nmpc_status"] = status
            n = out["nmpc_ms"]
            vm, paced = out.get("nmpc_interpreted_ms"), out.get("nmpc_paced_ms")
            beside = f"; CasADi's virtual machine p50 {vm['p50']:.2f} ms" if vm else ""
            if paced:
                beside = (
                    f"; paced at {1 / paced['pace_s']:.0f} Hz as the service's loop (sleeping between "
                    f"ticks) p50 {paced['p50']:.2f} ms, p99 {paced['p99']:.2f} ms{beside}"
                )
            print(
                f"NMPC per tick ({status}): p50 {n['p50']:.2f} ms, p99 {n['p99']:.2f} ms{beside}"
                " (paper: 1.0-2.2 ms mean, acados)"
            )
    if args.out:
        args.out.write_text(json.dumps(out, indent=1))
        print(f"wrote {args.out}")
    return 0


def _replans(args: argparse.Namespace, compile_discretization: Any) -> dict[str, Any]:
    """Warm replans along a paper-4 landing as the service makes them (its planning scenario:
    0.3 N thrust margin, 1.5 m/s landing speed; node-2 rate bound 3 rad/s), planner only."""
    from companion.closed_loop import planning_scenario
    from planning.benchmark import bench_replans
    from planning.planner import WARM_MAX_ITERATIONS
    from planning.scenario import load_scenario

    sc = planning_scenario(load_scenario("paper-4"), 0.3)
    if not args.no_compile:
        compile_discretization(sc.params)
    res: dict[str, Any] = {}
    print("warm replans along a paper-4 landing every 0.1 s (planner only; tracking error 2 cm, 5 cm/s):")
    for label, mi, budget in (
        (f"default (<= {WARM_MAX_ITERATIONS} it)", None, None),
        ("real-time: <= 2 it, 25 ms budget", 2, 0.025),
    ):
        f = bench_replans(sc, max_iterations=mi, budget_s=budget, landings=max(1, args.repeat // 10))
        d = f.to_dict()
        res[label] = d
        print(
            f"  {label:34} p50 {d['total_ms']['p50']:6.1f} ms  p99 {d['total_ms']['p99']:6.1f} ms"
            f"  iterations p50 {d['iterations']['p50']:.0f}  usable {d['usable']}/{d['replans']}"
            f"  converged {d['converged']}  deadline {d['deadline_hits']}"
            f"  max vc {d['virtual_control_l1_max']:.1e} (eps 1e-4)"
        )
    return res
