"""What flies against what is measured: the same scenario and seed flown by ``avc-lander sim``
(the guidance core against the mock's world in virtual time) and by ``avc-lander demo`` (the
service and the mock as processes over loopback UDP, wall clock), side by side.

    .venv/bin/python bench/bench_sim_vs_demo.py [--scenarios paper-2 paper-4] [--seeds 0 1 2]
        [--profiles px4-sih] [--out BENCH_SIM_VS_DEMO.json]

Per run: the final state, the tracking RMSE (the service's measured position against the
reference it tracked, the same measure in both reports), the RMSE on the mock's truth (the true
position against the reference at the same instant: the sim's in process, the demo's from the
mock's ``--truth-log`` on the host clock), the touchdown error, and the ratios demo / sim of both
(issue "One guidance core" asks for 1.3 at most). The demo starts the mock once the service's planner is ready
(``companion.launcher``), so both flights begin the landing with the carrier at the same place;
the sim's planner answers after its measured compute time, the demo's after its wall time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from companion.launcher import cli_argv


def _run(argv: list[str], out: Path, timeout_s: float) -> dict[str, Any] | None:
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=timeout_s, check=False)
    return json.loads(out.read_text()) if out.is_file() else None


def one(scenario: str, seed: int, profile: str, work: Path) -> dict[str, Any]:
    tag = f"{scenario}-{profile}-{seed}"
    common = [scenario, "--seed", str(seed), "--profile", profile]
    sim_out, demo_out = work / f"SIM-{tag}.json", work / f"DEMO-{tag}.json"
    sim = _run(cli_argv("sim", *common, "--out", str(sim_out)), sim_out, 300)
    demo = _run(
        cli_argv("demo", *common, "--report", str(demo_out), "--plot", str(work / f"DEMO-{tag}.png")),
        demo_out,
        300,
    )

    def g(rep: dict[str, Any] | None, *keys: str) -> Any:
        v: Any = rep
        for k in keys:
            v = None if not isinstance(v, dict) else v.get(k)
        return v

    s_rm, d_rm = g(sim, "tracking_rmse_m"), g(demo, "tracking_rmse_m")
    s_tr, d_tr = g(sim, "truth", "tracking_rmse_m"), g(demo, "truth", "tracking_rmse_m")
    return {
        "scenario": scenario,
        "profile": profile,
        "seed": seed,
        "sim_final_state": g(sim, "final_state"),
        "demo_final_state": g(demo, "final_state"),
        "sim_tracking_rmse_m": s_rm,
        "sim_truth_tracking_rmse_m": s_tr,
        "demo_tracking_rmse_m": d_rm,
        "demo_truth_tracking_rmse_m": d_tr,
        "ratio_demo_over_sim": d_rm / s_rm if s_rm and d_rm else None,
        "truth_ratio_demo_over_sim": d_tr / s_tr if s_tr and d_tr else None,
        "sim_touchdown_error_m": g(sim, "touchdown_error_m"),
        "demo_touchdown_error_m": g(demo, "touchdown_error_m"),
        "sim_approach_s": g(sim, "replan_active_s"),
        "demo_approach_s": g(demo, "replan_active_s"),
        "demo_nmpc_ms_p50": g(demo, "nmpc_ms", "p50"),
        "demo_replan_ms_p50": g(demo, "replan_ms", "p50"),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", nargs="+", default=["paper-2", "paper-4"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--profiles", nargs="+", default=["px4-sih"])
    ap.add_argument("--out", type=Path, default=Path("BENCH_SIM_VS_DEMO.json"))
    a = ap.parse_args(argv)
    rows: list[dict[str, Any]] = []

    def cm(v: Any) -> str:
        return "   -" if v is None else f"{100 * v:4.1f}"

    print(
        "profile   scenario seed | sim RMSE (truth) cm | demo RMSE (truth) cm | demo/sim (truth) | "
        "touchdown sim/demo cm"
    )
    with tempfile.TemporaryDirectory(prefix="avc-sim-vs-demo-") as d:
        for profile in a.profiles:
            for scenario in a.scenarios:
                for seed in a.seeds:
                    r = one(scenario, seed, profile, Path(d))
                    rows.append(r)
                    ratio, t_ratio = r["ratio_demo_over_sim"], r["truth_ratio_demo_over_sim"]
                    print(
                        f"{profile:9s} {scenario:8s} {seed:4d} | {cm(r['sim_tracking_rmse_m'])} "
                        f"({cm(r['sim_truth_tracking_rmse_m'])}) {r['sim_final_state']:>8s} | "
                        f"{cm(r['demo_tracking_rmse_m'])} ({cm(r['demo_truth_tracking_rmse_m'])}) "
                        f"{r['demo_final_state']!s:>8s} | "
                        f"{'   -' if ratio is None else f'{ratio:4.2f}'} "
                        f"({'   -' if t_ratio is None else f'{t_ratio:4.2f}'}) | "
                        f"{cm(r['sim_touchdown_error_m'])} / {cm(r['demo_touchdown_error_m'])}",
                        flush=True,
                    )
    for profile in a.profiles:
        for scenario in a.scenarios:

            def col(key: str, p: str = profile, sc: str = scenario) -> list[float]:
                return [r[key] for r in rows if r["profile"] == p and r["scenario"] == sc and r[key]]

            rs, dm = col("ratio_demo_over_sim"), col("demo_tracking_rmse_m")
            ts, dt = col("truth_ratio_demo_over_sim"), col("demo_truth_tracking_rmse_m")
            if rs:
                print(
                    f"{profile} {scenario}: demo/sim ratio {min(rs):.2f}-{max(rs):.2f} (median "
                    f"{statistics.median(rs):.2f}); demo RMSE {100 * min(dm):.1f}-{100 * max(dm):.1f} cm "
                    "(issue 11: ratio <= 1.3, demo <= 3 cm)"
                )
            if ts:
                print(
                    f"{profile} {scenario}: on the mock's truth: demo/sim ratio {min(ts):.2f}-{max(ts):.2f}; "
                    f"demo RMSE {100 * min(dt):.1f}-{100 * max(dt):.1f} cm"
                )
    a.out.write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
