"""HPIPM's modes on the QPs of a real flight, timed interleaved.

    .venv/bin/python bench/bench_nmpc_qp_modes.py [--scenario paper-4] [--seed 1] [--wind 2]
        [--modes speed_abs speed balance] [--repeat 3]

Flies ``avc-lander sim`` (px4-sih, virtual time) and records every RTI call of the NMPC (the
linearization point, parameters, bounds and multipliers), then replays the recorded calls on
one tracker per HPIPM mode, the modes taking turns on each call so that all see the same load.
Prints per-call p50/p90/p99 (ms) and the largest difference of each mode's step from the first
mode's (and calls whose QP missed ``qp_feas_tol``). Why: the mode is chosen on the QPs the
service meets in flight, not a synthetic one (2026-12-25, the defaults, 1,433 QPs x 3: speed_abs
p50 0.57 / p99 1.34 ms, speed 0.64 / 1.61, balance 0.74 / 1.78; steps within 2.4e-3, none over
qp_feas_tol).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def record(scenario: str, seed: int, wind: float) -> tuple[Any, Any, list[list[np.ndarray]]]:
    """(params, NmpcConfig, calls) of the NMPC flown by ``avc-lander sim``."""
    import tracking.nmpc as nm
    from companion.cli import main

    calls: list[list[np.ndarray]] = []
    meta: list[tuple[Any, Any]] = []
    make = nm.NmpcTracker._make_rti

    def recording(self: Any, qp_data: Any) -> None:
        make(self, qp_data)
        rti = self._rti
        meta.append((self.params, self.config))

        def call(*args: Any) -> Any:
            calls.append([np.array(a, dtype=float).reshape(-1) for a in args])
            return rti(*args)

        self._rti = call

    nm.NmpcTracker._make_rti = recording  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as d:
            out = str(Path(d) / "r.json")
            main(["sim", scenario, "--seed", str(seed), "--wind", str(wind), "--out", out])
    finally:
        nm.NmpcTracker._make_rti = make  # type: ignore[method-assign]
    params, cfg = meta[-1]  # the trackers of one flight share the vehicle and the settings
    return params, cfg, calls


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="paper-4")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--wind", type=float, default=2.0)
    ap.add_argument("--modes", nargs="+", default=["speed_abs", "speed", "balance"])
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)

    from companion.closed_loop import compile_tracker
    from tracking.nmpc import NmpcTracker

    params, cfg, calls = record(a.scenario, a.seed, a.wind)
    trackers = {}
    for m in a.modes:
        t = NmpcTracker(params, dataclasses.replace(cfg, qp_options=(("hpipm", {"mode": m}),)))
        print(m, compile_tracker(t))
        trackers[m] = t
    nw = next(iter(trackers.values()))._nw
    calls = [c for c in calls if c[0].size == nw]
    ms: dict[str, list[float]] = {m: [] for m in trackers}
    dev: dict[str, float] = {m: 0.0 for m in trackers}
    missed: dict[str, int] = {m: 0 for m in trackers}
    for _ in range(a.repeat):
        for c in calls:
            first = None
            for m, t in trackers.items():
                t0 = time.perf_counter()
                w, _, _, viol = t._rti(*c)
                ms[m].append((time.perf_counter() - t0) * 1e3)
                w = np.asarray(w).reshape(-1)
                if float(viol) > cfg.qp_feas_tol:
                    missed[m] += 1
                first = w if first is None else first
                dev[m] = max(dev[m], float(np.max(np.abs(w - first))))
    print(f"{len(calls)} recorded QPs ({a.scenario}, seed {a.seed}, wind {a.wind} m/s) x {a.repeat}")
    print("| mode | p50 ms | p90 ms | p99 ms | max step difference | QPs over qp_feas_tol |")
    print("|---|---|---|---|---|---|")
    for m in trackers:
        x = np.asarray(ms[m])
        p50, p90, p99 = np.percentile(x, [50, 90, 99])
        print(f"| {m} | {p50:.3f} | {p90:.3f} | {p99:.3f} | {dev[m]:.1e} | {missed[m]} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
