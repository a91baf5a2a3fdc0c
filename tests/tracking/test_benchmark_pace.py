"""tracking.benchmark.nmpc_timing's pace: a tick starts every pace_s, as in the service's loop."""

from __future__ import annotations

import time

from tracking.benchmark import nmpc_timing


def test_paced_ticks_take_at_least_their_period_in_all() -> None:
    t0 = time.perf_counter()
    r = nmpc_timing(30, pace_s=0.02)
    wall = time.perf_counter() - t0
    assert r["ticks"] == 30 and r["fallbacks"] == 0
    assert wall >= 50 * 0.02  # 20 warm-up ticks + 30 timed, one every 20 ms
