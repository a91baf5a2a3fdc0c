"""Benchmark of the guidance service while it lands the mock: telemetry -> setpoint latency
(p50/p99), achieved setpoint and replan rates, and the CPU share of the service (control loop +
planner worker) and of the mock on this machine.

    .venv/bin/python bench/bench_service.py [--scenario paper-4] [--runs 1] [--out BENCH_SERVICE.json]

Each run starts ``avc-lander run --auto-start`` and, once its planner is ready, ``avc-lander
mock`` as subprocesses on free loopback ports (as the demo does) and reads the service's
REPORT.json. CPU time comes from
``getrusage(RUSAGE_CHILDREN)`` after each process has been reaped (the planner worker is reaped
by the service, so its time is counted with the service's).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from companion.launcher import airframe_argv, fly_quietly, free_udp_port, mock_argv, service_argv


def one_run(scenario: str, seed: int, workdir: Path) -> dict:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    svc_port, mock_port = free_udp_port(), free_udp_port()
    report = workdir / f"REPORT-{seed}.json"
    run = fly_quietly(  # as the demo starts them: the mock on the ready file
        service_argv(scenario, svc_port, str(report), 90, "--quiet") + airframe_argv(()),
        mock_argv(scenario, svc_port, mock_port, "--seed", str(seed)),
        workdir / f"READY-{seed}.json",
        env=env,
        timeout_s=150,
    )
    if run.rc is None:
        raise TimeoutError(f"seed {seed}: the service was still running after 150 s")
    wall, cpu_svc, cpu_mock = run.wall_s, run.service_cpu_s, run.mock_cpu_s
    rep = json.loads(report.read_text())
    return {
        "seed": seed,
        "rc": run.rc,
        "final_state": rep["final_state"],
        "touchdown_error_m": rep["touchdown_error_m"],
        "touchdown_relative_speed_mps": rep["touchdown_relative_speed_mps"],
        "latency_ms": rep["latency_ms"],
        "setpoint_rate_hz": rep["setpoint_rate_hz"],
        "replan_rate_hz": rep["replan_rate_hz"],
        "replan_active_s": rep["replan_active_s"],
        "terminal_reaim_hz": rep["terminal_reaim_hz"],
        "replans": rep["replans"],
        "replan_ms": rep["replan_ms"],
        "nmpc_ms": rep["nmpc_ms"],
        "service_wall_s": wall,
        "service_cpu_s": cpu_svc,
        "service_cpu_share_of_one_core": cpu_svc / wall,
        "service_cpu_share_of_machine": cpu_svc / wall / (os.cpu_count() or 1),
        "mock_cpu_s": cpu_mock,
        "planner_setup_ms": rep.get("planner_setup_ms"),
        "planner_warm_up_ms": rep.get("planner_warm_up_ms"),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="paper-4")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--out", default="BENCH_SERVICE.json")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="avc-bench-"))
    runs = [one_run(args.scenario, seed, work) for seed in range(args.runs)]
    load = os.getloadavg()
    out = {"scenario": args.scenario, "cpu_count": os.cpu_count(), "loadavg_at_end": load, "runs": runs}
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"{'figure':<44} {'measured':>22}   target")
    for r in runs:
        lat = r["latency_ms"]
        rows = [
            ("final state", r["final_state"], "landed"),
            ("telemetry -> setpoint latency p50 / p99 ms", f"{lat['p50']:.1f} / {lat['p99']:.1f}", "-"),
            ("setpoint rate Hz (on the wire)", f"{r['setpoint_rate_hz']:.1f}", ">= 50"),
            (
                "SCP replan rate Hz (usable, while it runs)",
                f"{(r['replan_rate_hz'] or 0):.1f} over {r['replan_active_s']:.1f} s",
                ">= 5 (10)",
            ),
            ("terminal descent re-aim rate Hz", f"{(r['terminal_reaim_hz'] or 0):.1f}", "-"),
            (
                "replan compute p50 / p99 ms",
                f"{r['replan_ms']['p50']:.0f} / {r['replan_ms']['p99']:.0f}",
                "-",
            ),
            ("NMPC p50 / p99 ms", f"{r['nmpc_ms']['p50']:.2f} / {r['nmpc_ms']['p99']:.2f}", "<= 1 / 3"),
            ("service CPU (s) over wall (s)", f"{r['service_cpu_s']:.1f} / {r['service_wall_s']:.1f}", "-"),
            ("service CPU share of the machine", f"{100 * r['service_cpu_share_of_machine']:.0f} %", "-"),
            ("mock CPU (s)", f"{r['mock_cpu_s']:.1f}", "-"),
        ]
        for name, val, tgt in rows:
            print(f"{name:<44} {val:>22}   {tgt}")
    print(f"load average at the end {load}; written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
