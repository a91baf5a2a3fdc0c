"""Smoke tests of the asyncio shell: the service against the mock over real UDP in real time (the
conftest checks every setpoint in the service's tlog). The failsafe matrix itself runs in virtual
time in ``test_failsafes_virtual.py`` (same core, deterministic; a signed link with an unsigned
intruder too, the transport's signing over real UDP in ``tests/mav_link/test_mavlink_transport.py``);
here: one landing (the README's ``avc-lander demo``, flown without matplotlib, as the flight install
has none), a flood of junk datagrams (the socket and the asyncio datagram path under load) and a
busy process beside the service."""

from __future__ import annotations

import pytest

from sitl_tests.conftest import WatchedFlight, compute_short, expect_landing

pytestmark = pytest.mark.sitl


def _landed_well(f, max_error_m: float | None = 0.25, max_speed_mps: float = 0.5) -> None:
    """Landed: the service says so, the mock saw a touchdown on its pad (feet within its 0.25 m
    radius, slower than 0.5 m/s) and no crash; ``max_error_m`` bounds the service's own estimate
    of the offset (None in the traffic tests, whose point is robustness, not accuracy). Where the
    service measured its computer short of time, a safe holding end is an xfail
    (:func:`conftest.expect_landing`); a crash never is."""
    r = f.report
    expect_landing(r, f.output)
    assert r["landed"] is True
    assert r["touchdown_error_m"] is not None
    if max_error_m is not None:
        assert r["touchdown_error_m"] < max_error_m
    assert r["touchdown_relative_speed_mps"] is not None and r["touchdown_relative_speed_mps"] < max_speed_mps
    px4_texts = [e["message"] for e in r["event_log"] if e["kind"] == "px4_text"]
    assert any("touchdown on carrier pad" in t for t in px4_texts), "the mock did not see a touchdown"
    assert not any("crash" in t.lower() for t in px4_texts)


def test_paper4_moving_carrier_lands(paper4_watched: WatchedFlight) -> None:
    """The nominal landing: ``avc-lander demo`` (flown once with a ground station watching, for
    test_pilot_messages.py too)."""
    f = paper4_watched.flight
    _landed_well(f)
    r = f.report
    assert f.rc == 0
    assert r["replans"] >= 1 and r["nmpc_ms"]["p50"] is not None
    truth = r["truth"]  # the mock's own (the demo's --truth-log): it saw the touchdown, no crash
    assert truth["touchdown"] and not truth["crashed"], truth
    if compute_short(r) is not None:
        return  # landed on a starved computer: the nominal flight's figures below do not apply
    # it tracks what it flies: measured position against the reference tracked (3-12 cm in demos;
    # the failed CI run of 388b024 flew 0.5 m off its plans)
    assert r["tracking_rmse_m"] is not None and r["tracking_rmse_m"] < 0.3
    # and against the mock's truth at the same instants (one host clock; off by 1 s it reads ~1 m)
    assert truth["tracking_rmse_m"] is not None and truth["tracking_rmse_m"] < 0.3
    assert r["setpoint_rate_hz"] >= 45.0  # control loop at ~50 Hz or faster, measured on the wire
    assert len(f.setpoints) > 100
    assert r["failsafes"] == [] and r["malformed_messages"] == 0
    states = [m["to"] for m in r["mission"]]
    assert states[:4] == ["WAIT_CARRIER", "READY", "APPROACH", "DESCEND"]
    assert states[-3:] == ["TOUCHDOWN", "DISARM", "LANDED"]
    # started as the demo starts it: the mock on the service's ready file, so the service's planner
    # was ready before the first telemetry came (the landing starts where `sim` starts it)
    assert f.ready is not None and f.ready["setup_ms"] > 0
    first_telemetry_s = r["mission"][0]["t_s"]
    assert 0 < f.ready["t_s"] < first_telemetry_s, (f.ready, r["mission"][0])


def test_the_demo_flies_without_matplotlib_and_says_how_to_get_the_plot(
    paper4_watched: WatchedFlight,
) -> None:
    """The flight install has no matplotlib (plots are the ``avc-lander[plot]`` extra): the demo's
    mock, service and planner worker never ask for it, and the plot it could not write says how."""
    f = paper4_watched.flight
    r = f.report
    # the worker imported the whole planning stack and came up (a typed event of the guidance core)
    assert any(e["kind"] == "planner" and "ready" in e["message"] for e in r["event_log"]), f.output[-3000:]
    assert r["setpoints_sent"] > 50 and r["replans"] >= 1  # it flew: tracker and planner ran
    bugs = ("ImportError", "ModuleNotFoundError", "tick error", "observer error", "worker failed")
    assert not [e for e in r["events"] if any(b in e for b in bugs)], r["events"]
    png = paper4_watched.plot
    assert f"{png} not written: plots need matplotlib" in f.output and not png.exists()
    asked = paper4_watched.matplotlib_log
    lines = asked.read_text().splitlines() if asked.exists() else []
    # only the demo's own check asked; not the service, its planner worker or the mock
    assert lines and all(" demo " in f" {a} " for a in lines), lines
    assert f.rc == (0 if r["final_state"] == "landed" else 1)


def test_flood_of_malformed_and_foreign_datagrams_during_landing(fly) -> None:
    f = fly(proxy_args=["--flood", "300", "--seed", "3"], timeout_s=60)
    r = f.report
    assert f.proxy["flood"] > 500
    assert r["malformed_messages"] > 100
    assert r["foreign_messages"] > 50
    _landed_well(f, max_error_m=None)


def test_a_busy_process_beside_the_service_never_ends_in_a_crash(fly) -> None:
    """Issue "Never crash when compute is short": a CPU hog at the same priority beside the mock
    and the service (bounded: it stops itself after 90 s, and is killed after the flight). The
    end is landed or a documented safe state (holding: PX4 holds), never a crash or a fly-away.
    bench/bench_cpu_budget.py measures the rate (20 of 20 landed here with one busy process)."""
    import subprocess
    import sys

    hog = subprocess.Popen(
        [sys.executable, "-c", "import time\nt = time.monotonic() + 90\nwhile time.monotonic() < t: pass"]
    )
    try:
        f = fly("paper-4", timeout_s=90)
    finally:
        hog.kill()
        hog.wait()
    r = f.report
    assert r["final_state"] in ("landed", "holding"), f.output[-3000:]
    px4_texts = [e["message"] for e in r["event_log"] if e["kind"] == "px4_text"]
    assert not any("crash" in t.lower() for t in px4_texts), px4_texts[-5:]
    if r["final_state"] == "landed":
        _landed_well(f)
