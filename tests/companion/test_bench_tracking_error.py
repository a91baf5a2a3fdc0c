"""bench/bench_tracking_error.py's split of the tracking error along / across the reference's track
(the bench itself flies a landing and lives in bench/, not in the suite)."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from typing import Any

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_tracking_error.py"


def _bench() -> Any:
    spec = importlib.util.spec_from_file_location("bench_tracking_error", BENCH)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclass looks its module up there
    spec.loader.exec_module(mod)
    return mod


def test_an_error_behind_on_a_circle_reads_as_along_track_whatever_the_heading() -> None:
    """Round a circle (velocity turning with the heading) the vehicle 5 cm behind its reference and
    2 cm outside it, 1 cm high: along -5, across (left of the track positive) -2, vertical +1."""
    b = _bench()
    samples = []
    for k in range(36):
        th = 2 * math.pi * k / 36
        t_hat = (-math.sin(th), math.cos(th))  # CCW track direction
        n_out = (math.cos(th), math.sin(th))  # outward: to the right of a CCW track
        e = (-0.05 * t_hat[0] + 0.02 * n_out[0], -0.05 * t_hat[1] + 0.02 * n_out[1], 0.01)
        samples.append(b.Sample(0.1 * k, True, e, (t_hat[0], t_hat[1], 0.0), 0.5))
    d = b.split(samples)
    assert d["n"] == 36
    assert d["along_mean_m"] == pytest.approx(-0.05, abs=1e-12)
    assert d["across_mean_m"] == pytest.approx(-0.02, abs=1e-12)
    assert d["vertical_mean_m"] == pytest.approx(0.01, abs=1e-12)
    assert d["along_std_m"] < 1e-12 and d["across_std_m"] < 1e-12
    assert d["rms_m"] == pytest.approx(math.sqrt(0.05**2 + 0.02**2 + 0.01**2), rel=1e-12)
    assert b.split([]) == {"n": 0}
