"""Landing outcomes against the CPU the companion computer has: the demo flow (``avc-lander mock`` +
``avc-lander run --auto-start`` as processes on loopback UDP, real time) with 0, 1 and 2 busy
processes beside it, and with the mock and the service pinned to one core.

    .venv/bin/python bench/bench_cpu_budget.py [--runs 20] [--scenario paper-4]
        [--conditions idle busy1 busy2 pinned] [--out BENCH_CPU.json]

A busy process is a Python busy loop at the same priority (``while True: pass``), unpinned: the
scheduler shares the cores between it and the demo. "pinned" runs the mock and the service (and
its planner worker, which inherits the affinity) under ``taskset -c 0``: one core for all of it.
Each run's outcome comes from the service's REPORT.json (final state) and what PX4 (the mock)
said: ``crashed`` when the mock reported a crash (the service logs PX4's STATUSTEXT), ``flyaway``
when the service's trace was more than 15 m from the carrier while the service was commanding
(APPROACH .. TOUCHDOWN, GO_AROUND; in HOLD PX4 holds position while a moving carrier drives on),
else the final state (``landed``, ``holding``, ``aborted``; ``error`` when no report came). The
reports and traces of runs that did not land are kept (the path is printed). Prints per condition
the counts, the service's CPU use (s of CPU per s of wall, from getrusage of the reaped children: its planner
worker included) and the nominal cores the demo had (its fair share of the cores), and the
smallest of those at which >= 90 % still landed. Issue "Never crash when compute is short".
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from companion.launcher import (
    airframe_argv,
    fly_quietly,
    free_udp_port,
    mock_argv,
    service_argv,
    stop_process,
)

CONDITIONS = {"idle": (0, False), "busy1": (1, False), "busy2": (2, False), "pinned": (0, True)}
FLYAWAY_M = 15.0
COMMANDING = ("approach", "descend", "touchdown", "abort", "go_around")  # trace states we steer in
OUTCOMES = ("landed", "holding", "aborted", "crashed", "flyaway", "error")


def _nominal_cores(hogs: int, pinned: bool) -> float:
    """Cores the demo's three processes (service, its planner worker, mock) get as a fair share
    of the cores they may use beside ``hogs`` busy loops: min(cores, cores x 3 / (3 + hogs))."""
    cores = 1 if pinned else (os.cpu_count() or 1)
    return min(float(cores), cores * 3.0 / (3.0 + hogs))


def classify(report: dict[str, Any] | None, trace: dict[str, Any] | None) -> str:
    """One run's outcome (module doc)."""
    if report is None:
        return "error"
    if any("crash" in str(e).lower() and "PX4" in str(e) for e in report.get("events", [])):
        return "crashed"
    if trace:
        pos, car = trace.get("pos_enu_m") or [], trace.get("carrier_enu_m") or []
        states = trace.get("state") or [""] * len(pos)
        far = max(
            (
                sum((a - b) ** 2 for a, b in zip(p, c, strict=True)) ** 0.5
                for p, c, st in zip(pos, car, states, strict=False)
                if p is not None
                and c is not None
                and None not in p
                and None not in c
                and str(st).lower() in COMMANDING
            ),
            default=0.0,
        )
        if far > FLYAWAY_M:
            return "flyaway"
    state = str(report.get("final_state") or "")
    return state if state in OUTCOMES else "aborted"


def one_run(scenario: str, seed: int, hogs: int, pinned: bool, workdir: Path) -> dict[str, Any]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    pin = ["taskset", "-c", "0"] if pinned else []
    svc_port, mock_port = free_udp_port(), free_udp_port()
    tag = f"{'pin' if pinned else 'busy'}{hogs}-{seed}"
    report, trace = workdir / f"REPORT-{tag}.json", workdir / f"TRACE-{tag}.json"
    busy = [
        subprocess.Popen(
            [sys.executable, "-c", "while True: pass"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        for _ in range(hogs)
    ]
    try:
        run = fly_quietly(  # as the demo starts them: the mock on the ready file
            pin
            + service_argv(scenario, svc_port, str(report), 90, "--quiet", "--trace", str(trace))
            + airframe_argv(()),  # the vehicle the mock's default profile flies
            pin + mock_argv(scenario, svc_port, mock_port, "--seed", str(seed)),
            workdir / f"READY-{tag}.json",
            env=env,
            timeout_s=180,
        )
        rc, wall, cpu_svc = run.rc, run.wall_s, run.service_cpu_s
    finally:
        for b in busy:
            stop_process(b)
    rep = json.loads(report.read_text()) if report.is_file() else None
    tr = json.loads(trace.read_text()) if trace.is_file() else None
    out = classify(rep, tr)
    if out == "landed":
        report.unlink(missing_ok=True)
        trace.unlink(missing_ok=True)
    return {
        "seed": seed,
        "rc": rc,
        "outcome": out,
        "final_state": None if rep is None else rep.get("final_state"),
        "touchdown_error_m": None if rep is None else rep.get("touchdown_error_m"),
        "tracking_rmse_m": None if rep is None else rep.get("tracking_rmse_m"),
        "failsafes": [] if rep is None else [f.get("fault") for f in rep.get("failsafes", [])],
        "service_wall_s": wall,
        "service_cpu_per_wall": cpu_svc / wall if wall > 0 else None,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--scenario", default="paper-4")
    ap.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=list(CONDITIONS))
    ap.add_argument("--seed", type=int, default=0, help="first mock seed; run k uses seed + k")
    ap.add_argument("--out", type=Path, default=Path("BENCH_CPU.json"))
    args = ap.parse_args()
    if args.runs < 1:
        print("--runs must be >= 1", file=sys.stderr)
        return 2
    if "pinned" in args.conditions and shutil.which("taskset") is None:
        print("condition 'pinned' needs taskset (util-linux)", file=sys.stderr)
        return 2
    workdir = Path(tempfile.mkdtemp(prefix="avc-bench-cpu-"))
    results: dict[str, Any] = {}
    for name in args.conditions:
        hogs, pinned = CONDITIONS[name]
        runs = []
        for k in range(args.runs):
            r = one_run(args.scenario, args.seed + k, hogs, pinned, workdir)
            runs.append(r)
            print(
                f"{name:7s} run {k + 1:2d}/{args.runs}: {r['outcome']:8s} failsafes {r['failsafes']}",
                flush=True,
            )
        counts = {o: sum(r["outcome"] == o for r in runs) for o in OUTCOMES}
        cpu = sorted(r["service_cpu_per_wall"] for r in runs if r["service_cpu_per_wall"] is not None)
        results[name] = {
            "busy_processes": hogs,
            "pinned_to_one_core": pinned,
            "nominal_cores": _nominal_cores(hogs, pinned),
            "counts": counts,
            "landed_share": counts["landed"] / len(runs),
            "service_cpu_per_wall_p50": cpu[len(cpu) // 2] if cpu else None,
            "runs": runs,
        }
    print(f"\nbench_cpu_budget: {args.scenario}, {args.runs} runs per condition, {os.cpu_count()} cores")
    print(
        f"{'condition':10s} {'cores':>5s} "
        + " ".join(f"{o:>8s}" for o in OUTCOMES)
        + "  service CPU/wall p50"
    )
    for name, r in results.items():
        c = r["counts"]
        cpu_s = "-" if r["service_cpu_per_wall_p50"] is None else f"{r['service_cpu_per_wall_p50']:.2f}"
        print(
            f"{name:10s} {r['nominal_cores']:5.2f} " + " ".join(f"{c[o]:8d}" for o in OUTCOMES) + f"  {cpu_s}"
        )
    ok = [r["nominal_cores"] for r in results.values() if r["landed_share"] >= 0.9]
    smallest = min(ok) if ok else None
    print(
        "smallest nominal cores with >= 90 % landed: "
        + ("none of the conditions" if smallest is None else f"{smallest:.2f}")
    )
    doc = {"scenario": args.scenario, "runs_per_condition": args.runs, "conditions": results}
    doc["smallest_nominal_cores_landing_90pct"] = smallest
    args.out.write_text(json.dumps(doc, indent=2))
    print(f"wrote {args.out}")
    kept = [r for c in results.values() for r in c["runs"] if r["outcome"] != "landed"]
    if kept:
        print(f"the reports and traces of the {len(kept)} runs that did not land are in {workdir}")
    else:
        shutil.rmtree(workdir, ignore_errors=True)
    bad = sum(r["counts"]["crashed"] + r["counts"]["flyaway"] for r in results.values())
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
