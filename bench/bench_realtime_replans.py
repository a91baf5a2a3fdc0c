"""Real-time SCP replans: compute time against dynamic consistency, per warm-replan budget.

    .venv/bin/python bench/bench_realtime_replans.py [--budgets 0.1 0.025] [--landings 2] [--seed 0]
        [--out REALTIME.json]

Warm replans along paper-4 landings (the service's planning scenario, ``planning.benchmark
.bench_replans``: every 0.1 s from the previous plan's state plus a seeded tracking error), for
each ``rates.replan_budget_s`` value: compute p50/p99, SCP iterations, and every usable plan's
defect on the true dynamics (``planning.benchmark.true_dynamics_defect``, per interval, state
units). Why: a budget that allows one SCP iteration meets the service's timing, but its plans are
not converged; this says by how much (2026-12-25: budget 0.025 p50 15-22 ms, defect p50 2.6e-2,
max 7.5e-2; budget 0.1: 3 iterations, 58-68 ms, defect max 1e-4).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--budgets", type=float, nargs="+", default=[0.1, 0.025], metavar="S")
    ap.add_argument("--landings", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, metavar="REALTIME.json")
    a = ap.parse_args(argv)

    from companion.closed_loop import planning_scenario
    from planning.benchmark import bench_replans
    from planning.codegen import compile_discretization
    from planning.scenario import load_scenario

    sc = planning_scenario(load_scenario("paper-4"), 0.3)
    print(compile_discretization(sc.params))
    out = {}
    print("| budget s | p50 ms | p99 ms | iterations p50 | usable | true defect p50 | max |")
    print("|---|---|---|---|---|---|---|")
    for b in a.budgets:
        f = bench_replans(sc, budget_s=b, landings=a.landings, seed=a.seed, true_defect=True)
        d = f.to_dict()
        out[str(b)] = d
        print(
            f"| {b:g} | {np.median(f.total_ms):.1f} | {np.percentile(f.total_ms, 99):.1f} | "
            f"{np.median(f.iterations):.0f} | {f.usable}/{len(f.total_ms)} | "
            f"{d['true_defect']['p50']:.1e} | {d['true_defect']['max']:.1e} |"
        )
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
