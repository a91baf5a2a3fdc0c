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


def _fmt(v: int | None) -> str:
    return "fail" if v is None else str(v)


def run(args: argparse.Namespace) -> int:
    from planning.benchmark import PAPER, bench_case

    cases = args.cases or list(PAPER)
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
        f"avc-lander bench: {args.repeat} solves per case on {os.cpu_count()} CPUs (paper: i5-1250P, MOSEK)"
    )
    hdr = (
        f"{'case':8} {'LC p50':>8} {'paper':>7} {'SCP p50':>8} {'p99':>7} {'paper':>7} {'it/iter ms':>11}"
        f" {'setup':>7}  iterations lc/straight/zero (paper)"
    )
    print(hdr)
    for name in cases:
        f = bench_case(name, args.repeat)
        d = f.to_dict()
        out["cases"][name] = d
        paper = PAPER.get(name, {})
        pi = paper.get("iterations", {})
        ours = "/".join(_fmt(f.iterations_by_init.get(k)) for k in ("lc", "straight", "zero"))
        theirs = "/".join(_fmt(pi.get(k)) for k in ("lc", "straight", "zero")) if pi else "-"
        print(
            f"{name:8} {d['lc_ms']['p50']:7.2f}  {paper.get('lc_ms', float('nan')):6.2f} "
            f"{d['scp_ms']['p50']:7.1f}  {d['scp_ms']['p99']:6.1f} {paper.get('scp_ms', float('nan')):7.1f}"
            f" {f.scp_iterations:>3}/{d['scp_iteration_ms']['p50']:6.1f} {f.setup_ms / 1e3:6.2f}s"
            f"  {ours} ({theirs})"
        )
        print(
            f"{'':8} where an SCP iteration goes (p50 ms): discretization {d['discretize_ms']['p50']:.1f},"
            f" CVXPY+Clarabel {d['solver_ms']['p50']:.1f}"
        )
    if not args.no_nmpc:
        try:
            from tracking.benchmark import nmpc_timing
        except ImportError:
            print("NMPC timing: tracking.benchmark not available")
        else:
            out["nmpc_ms"] = nmpc_timing(max(200, args.repeat * 20))
            n = out["nmpc_ms"]
            print(
                f"NMPC per tick: p50 {n['p50']:.2f} ms, p99 {n['p99']:.2f} ms"
                " (paper: 1.0-2.2 ms mean, acados)"
            )
    if args.out:
        args.out.write_text(json.dumps(out, indent=1))
        print(f"wrote {args.out}")
    return 0
