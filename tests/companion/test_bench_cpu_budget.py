"""bench/bench_cpu_budget.py's outcome of a run, from the service's report and trace (the bench
itself flies real-time landings and lives in bench/, not in the suite)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_cpu_budget.py"


def _bench() -> Any:
    spec = importlib.util.spec_from_file_location("bench_cpu_budget", BENCH)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_run_is_classified_by_what_px4_said_the_trace_and_the_final_state() -> None:
    b = _bench()
    near = {"pos_enu_m": [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]], "carrier_enu_m": [None, [0.0, 0.0, 0.0]]}
    far = {"pos_enu_m": [[30.0, 0.0, 5.0]], "carrier_enu_m": [[0.0, 0.0, 0.0]], "state": ["GO_AROUND"]}
    # in HOLD PX4 holds position while a moving carrier drives on: far from it, not a fly-away
    held = {"pos_enu_m": [[30.0, 0.0, 5.0]], "carrier_enu_m": [[0.0, 0.0, 0.0]], "state": ["HOLD"]}
    assert b.classify(None, None) == "error"
    assert b.classify({"final_state": "landed", "events": []}, near) == "landed"
    assert b.classify({"final_state": "holding", "events": []}, near) == "holding"
    crash = {"final_state": "aborted", "events": ["t=5.1 PX4[1] crash: touchdown too fast (0.66 m/s)"]}
    assert b.classify(crash, near) == "crashed"
    assert b.classify({"final_state": "holding", "events": []}, far) == "flyaway"
    assert b.classify({"final_state": "holding", "events": []}, held) == "holding"
    assert b.classify({"final_state": None, "events": []}, None) == "aborted"  # no final state
