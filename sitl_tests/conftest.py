"""Harness for the service's SITL tests: (fault proxy) + service + mock as subprocesses on free
loopback ports, the mock started once the service's planner is ready (as the demo starts them);
the result is the service's REPORT.json, its .tlog and the proxy's log.

``fly(...)`` runs one landing and returns a :class:`Flight`. Every flight's tlog is checked for
the one rule that holds in every case: no invalid setpoint ever left the service (finite, unit
quaternion, tilt within the limit, normalized thrust in [0, 1]).
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from companion.launcher import (
    airframe_argv,
    free_udp_port,
    mock_argv,
    service_argv,
    start_service_then_mock,
    stop_process,
)

REPO = Path(__file__).resolve().parent.parent
PROXY = REPO / "sitl_tests" / "faultproxy.py"
MAX_TILT_DEG = 35.0  # the service's default setpoint tilt limit


free_port = free_udp_port


@dataclass
class Flight:
    report: dict[str, Any]
    proxy: dict[str, Any]
    setpoints: list[tuple[float, list[float], float, int]]  # (t, q NED/FRD wxyz, thrust, type_mask)
    output: str
    rc: int
    ready: dict[str, Any] | None = None  # the service's --ready-file (t_s: service time)

    @property
    def failsafe_faults(self) -> list[str]:
        return [f["fault"] for f in self.report["failsafes"]]


def read_setpoints(tlog: Path) -> list[tuple[float, list[float], float, int]]:
    """Every SET_ATTITUDE_TARGET the service sent (system 1, component 191) in its tlog."""
    from pymavlink.dialects.v20 import common as mavlink2

    from mav_link.tlog import iter_tlog

    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    out = []
    for rec in iter_tlog(tlog):
        for m in mav.parse_buffer(rec.data) or []:
            if m.get_type() == "SET_ATTITUDE_TARGET" and m.get_srcComponent() == 191:
                out.append((rec.t_s, [float(v) for v in m.q], float(m.thrust), int(m.type_mask)))
    return out


def assert_setpoints_valid(sps: list[tuple[float, list[float], float, int]]) -> None:
    for t, q, thr, mask in sps:
        assert mask == 7, f"type_mask {mask} at {t}"
        assert all(math.isfinite(v) for v in q) and math.isfinite(thr), (t, q, thr)
        assert abs(math.sqrt(sum(v * v for v in q)) - 1.0) < 1e-3, (t, q)
        assert 0.0 <= thr <= 1.0, (t, thr)
        w, x, y, z = q
        n2 = w * w + x * x + y * y + z * z
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y) / n2))))
        assert tilt <= MAX_TILT_DEG + 0.05, (t, tilt)


def compute_short(report: dict[str, Any]) -> str | None:
    """Why the service judged its computer short of time during a flight, from its report's
    ``compute`` block (steps down the degradation ladder for starved or overrun ticks, replans
    past their deadline), or None when it had what it needs."""
    c = report.get("compute") or {}
    parts = []
    if c.get("ladder_drops"):
        parts.append(
            f"{c['ladder_drops']} ladder step(s) down for starved ticks "
            f"({c.get('starved_ticks')} ticks over 4 periods apart)"
        )
    if c.get("replans_late"):
        parts.append(f"{c['replans_late']} replan(s) past their deadline")
    return "; ".join(parts) or None


def expect_landing(report: dict[str, Any], output: str) -> None:
    """The outcome rule of a real-time flight against the mock. Never a crash, whatever the machine
    gives: no crash text from the mock, and the end is landed or holding (PX4 holds, the documented
    safe end). Landed is demanded unless the service itself measured its computer short of time
    (:func:`compute_short`): then a holding end is the degradation working as designed and the
    landing an expected failure, reported as xfail with the service's figures, not as a pass.
    Why: CI ran these flights on a host 2.3x slower than this machine's quiet figures (the whole
    wall-clock step 716 s against 308 s, NMPC p50 10-25 ms against 3): the service degraded
    (closed-form rung, late replans, go-around, PX4 HOLD) in 2 flights and crashed in a third (the
    deck guard's case, now tested in virtual time). Whether it lands when compute is short is the
    business of ``bench/bench_cpu_budget.py`` (a rate over many flights), not of one flight."""
    texts = [e["message"] for e in report["event_log"] if e["kind"] == "px4_text"]
    assert not any("crash" in t.lower() for t in texts), output[-3000:]
    state = report["final_state"]
    if state == "landed":
        return
    short = compute_short(report)
    assert short is not None and state == "holding", output[-3000:]
    pytest.xfail(f"computer short of time ({short}); ended {state}, safely")


def _stop(p: subprocess.Popen[Any], timeout_s: float = 8.0) -> None:
    stop_process(p, timeout_s)


def _fly(
    tmp_path: Path,
    procs: list[subprocess.Popen[Any]],
    scenario: str = "paper-4",
    *,
    proxy_args: list[str] | None = None,
    config: str | None = None,
    service_args: list[str] = (),  # type: ignore[assignment]
    timeout_s: float = 60.0,
    mock_args: list[str] = (),  # type: ignore[assignment]
) -> Flight:
    """One landing in ``tmp_path``; processes it leaves running are in ``procs`` (stopped here or
    by the fixture)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    svc_port, mock_port = free_port(), free_port()
    report, tlog = tmp_path / "REPORT.json", tmp_path / "service.tlog"
    proxy_log = tmp_path / "proxy.json"
    target = svc_port
    if proxy_args is not None:
        target = free_port()
        procs.append(
            subprocess.Popen(
                [
                    sys.executable,
                    str(PROXY),
                    "--listen",
                    str(target),
                    "--service",
                    str(svc_port),
                    "--mock",
                    str(mock_port),
                    "--log",
                    str(proxy_log),
                    *proxy_args,
                ],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
    ready = tmp_path / "READY.json"
    cmd = service_argv(scenario, svc_port, str(report), timeout_s, "--tlog", str(tlog), *service_args)
    if "--airframe" not in service_args:  # the vehicle the mock's profile flies
        cmd += airframe_argv(mock_args)
    if config is not None:
        cfg = tmp_path / "service.toml"
        cfg.write_text(config)
        cmd += ["--config", str(cfg)]
    # the mock once the service can plan, as the demo starts them
    svc, mock = start_service_then_mock(
        cmd,
        mock_argv(scenario, target, mock_port, *mock_args),
        ready,
        env=env,
        mock_out=subprocess.DEVNULL,
        ready_timeout_s=timeout_s,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    if mock is not None:
        procs.append(mock)
    try:
        out, _ = svc.communicate(timeout=timeout_s + 30)
    except subprocess.TimeoutExpired:
        _stop(svc)
        out = "(service did not exit in time)"
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(svc.pid, signal.SIGKILL)  # anything the service left behind (worker, tracker)
    for p in reversed(procs):
        _stop(p)
    procs.clear()
    time.sleep(0.1)
    assert report.is_file(), f"no report; service output:\n{out[-3000:]}"
    rep = json.loads(report.read_text())
    prox = json.loads(proxy_log.read_text()) if proxy_log.is_file() else {}
    sps = read_setpoints(tlog)
    assert_setpoints_valid(sps)
    ready_info = json.loads(ready.read_text()) if ready.is_file() else None
    return Flight(rep, prox, sps, out, svc.returncode, ready_info)


@pytest.fixture
def fly(tmp_path: Path) -> Iterator[Callable[..., Flight]]:
    """``fly(scenario, proxy_args=..., service_args=..., mock_args=..., timeout_s=...)``: one landing."""
    procs: list[subprocess.Popen[Any]] = []
    yield functools.partial(_fly, tmp_path, procs)
    for p in reversed(procs):
        _stop(p)


@dataclass
class GcsClient:
    """pymavlink on udpin:127.0.0.1:PORT (a ground station on the mock's GCS link, as QGroundControl
    on PX4's), collecting what component 191 sends, until stopped."""

    port: int
    texts: list[tuple[int, str]] = field(default_factory=list)  # (severity, text)
    values: list[tuple[str, float]] = field(default_factory=list)
    autopilot_heartbeats: int = 0

    def __post_init__(self) -> None:
        from pymavlink import mavutil

        self._conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}", dialect="common")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            msg: Any = self._conn.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            t = msg.get_type()
            if msg.get_srcSystem() == 1 and msg.get_srcComponent() == 191:
                if t == "STATUSTEXT":
                    self.texts.append((int(msg.severity), str(msg.text)))
                elif t == "NAMED_VALUE_FLOAT":
                    self.values.append((str(msg.name), float(msg.value)))
            elif t == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.autopilot_heartbeats += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._conn.close()


@dataclass(frozen=True)
class WatchedFlight:
    """A landing with a ground station on the mock's GCS link; ``tlog``: the service's own;
    ``plot``: the demo's --plot; ``matplotlib_log``: who asked for matplotlib (absent: nobody)."""

    flight: Flight
    gcs: GcsClient
    tlog: Path
    plot: Path
    matplotlib_log: Path


def fly_demo_watched(tmp_path: Path, timeout_s: float = 60.0) -> WatchedFlight:
    """``avc-lander demo`` as the README runs it (mock, service, planner worker: its own processes,
    stopped by itself), with matplotlib made unimportable (the flight install has none) and a
    ground station on the mock's GCS link (``--gcs-target``); its files kept in ``tmp_path``."""
    from sitl_tests.no_matplotlib import no_matplotlib_env

    env, asked = no_matplotlib_env(tmp_path)
    report, tlog, plot, work = (tmp_path / n for n in ("REPORT.json", "service.tlog", "FLIGHT.png", "demo"))
    gcs = GcsClient(free_port())
    try:
        demo = [sys.executable, "-m", "companion.cli", "demo", "--report", str(report), "--tlog", str(tlog)]
        demo += ["--plot", str(plot), "--gcs-target", f"127.0.0.1:{gcs.port}", "--workdir", str(work)]
        p = subprocess.run(
            [*demo, "--timeout", f"{timeout_s:g}"],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout_s + 120,
        )
    finally:
        gcs.close()
    out = p.stdout + p.stderr
    assert report.is_file(), f"no report; demo output:\n{out[-3000:]}"
    sps = read_setpoints(tlog)
    assert_setpoints_valid(sps)
    ready = work / "READY.json"
    ready_info = json.loads(ready.read_text()) if ready.is_file() else None
    f = Flight(json.loads(report.read_text()), {}, sps, out, p.returncode, ready_info)
    return WatchedFlight(f, gcs, tlog, plot, asked)


@pytest.fixture(scope="session")
def paper4_watched(tmp_path_factory: pytest.TempPathFactory) -> WatchedFlight:
    """The nominal real-time paper-4 landing, flown once by ``avc-lander demo`` for the tests that
    read it (``test_service.py``'s landing and demo, ``test_pilot_messages.py``'s texts): one
    flight, not three (each is 13-14 s of the serial wall-clock step)."""
    return fly_demo_watched(tmp_path_factory.mktemp("paper4_watched"))
