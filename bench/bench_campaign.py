"""Benchmark: campaign throughput, landings per minute, with 1, 2, ... Dask workers on this machine.

The same ``--runs`` cases (default space, ``--seed``) are flown once per worker count on a fresh
``LocalCluster`` (processes, one thread each), each into its own temporary directory; the wall time
includes starting the cluster and each worker's one-off planner warm-up, as a user would see it.
Also prints the per-run CPU-side figures (median wall s per landing inside a worker) and the
speed-up over one worker. The machine's load is printed too: on a shared machine compare ratios.

Usage: ``nice -n 10 .venv/bin/python bench/bench_campaign.py [--runs 8] [--workers 1 2] [--space F]``
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--space", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = ap.parse_args()

    from companion.campaign.runner import run_campaign
    from companion.campaign.space import load_space, sample_cases

    cases = sample_cases(load_space(args.space), args.runs, args.seed)
    rows = []
    tables = []
    for k in args.workers:
        load0 = os.getloadavg()[0]
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.monotonic()
            res = run_campaign(cases, Path(tmp), scheduler="local", workers=k, stream=io.StringIO())
            wall = time.monotonic() - t0
        outs = [o for _, o in res.results.values()]
        tables.append([(o.case_id, o.outcome, o.touchdown_error_m, o.t_end_s) for o in outs])
        landed = sum(o.outcome == "landed" for o in outs)
        rows.append(
            {
                "workers": k,
                "runs": len(outs),
                "landed": landed,
                "wall_s": wall,
                "runs_per_min": 60.0 * len(outs) / wall,
                "landings_per_min": 60.0 * landed / wall,
                "run_wall_s_p50": statistics.median(o.wall_s for o in outs),
                "setup_s_total": sum(o.setup_s for o in outs if o.setup_s == o.setup_s),
                "loadavg_1min_before": load0,
            }
        )
        r = rows[-1]
        print(
            f"{k} worker(s): {r['runs']} runs ({landed} landed) in {wall:.0f} s ="
            f" {r['runs_per_min']:.2f} runs/min, {r['landings_per_min']:.2f} landings/min;"
            f" per run p50 {r['run_wall_s_p50']:.1f} s; planner warm-ups {r['setup_s_total']:.0f} s;"
            f" load {load0:.1f} on {os.cpu_count()} CPUs",
            flush=True,
        )
    base = rows[0]["runs_per_min"]
    for r in rows[1:]:
        print(f"speed-up {r['workers']} vs {rows[0]['workers']} worker(s): {r['runs_per_min'] / base:.2f}x")
    same = all(repr(t) == repr(tables[0]) for t in tables)  # repr: nan == nan
    print(f"same outcomes with every worker count: {'yes' if same else 'NO'}")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
