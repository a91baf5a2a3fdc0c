"""The launcher's start order: the service first, the mock on the service's ready file."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.launcher import start_service_then_mock, stop_process, wait_ready

# a stand-in service: takes its time to get ready, then writes the file named after --ready-file
_SERVICE = (
    "import sys, time, pathlib; p = pathlib.Path(sys.argv[sys.argv.index('--ready-file') + 1]); "
    "time.sleep(0.4); p.write_text('{}'); time.sleep(30)"
)
# a stand-in mock: notes when it started (wall clock)
_MOCK = "import sys, time, pathlib; pathlib.Path(sys.argv[1]).write_text(repr(time.time())); time.sleep(30)"


@pytest.mark.parametrize("stale", [False, True], ids=["fresh-folder", "ready-file-of-an-earlier-run"])
def test_the_mock_starts_only_once_the_service_is_ready(tmp_path: Path, stale: bool) -> None:
    ready, started = tmp_path / "READY.json", tmp_path / "mock_started"
    if stale:  # a kept folder (demo --workdir): the last run's ready file must not start the mock
        ready.write_text("{}")
        os.utime(ready, (time.time() - 60.0, time.time() - 60.0))
    t_call = time.time()
    svc, mock = start_service_then_mock(
        [sys.executable, "-c", _SERVICE],
        [sys.executable, "-c", _MOCK, str(started)],
        ready,
        env=dict(os.environ),
        service_out=subprocess.DEVNULL,
        mock_out=subprocess.DEVNULL,
        ready_timeout_s=20.0,
    )
    try:
        assert mock is not None
        assert ready.is_file()  # returned only after the ready file
        deadline = time.monotonic() + 20.0
        while not started.is_file() and time.monotonic() < deadline:
            time.sleep(0.02)
        while ready.stat().st_mtime < t_call and time.monotonic() < deadline:  # this service's file
            time.sleep(0.02)
        assert float(started.read_text()) >= ready.stat().st_mtime >= t_call
        assert svc.poll() is None and mock.poll() is None
    finally:
        for p in (svc, mock):
            if p is not None:
                stop_process(p, 2.0)


def test_a_service_that_exits_first_starts_no_mock(tmp_path: Path) -> None:
    svc, mock = start_service_then_mock(
        [sys.executable, "-c", "raise SystemExit(3)"],
        [sys.executable, "-c", "raise SystemExit('the mock must not start')"],
        tmp_path / "READY.json",
        env=dict(os.environ),
        service_out=subprocess.DEVNULL,
        ready_timeout_s=20.0,
    )
    assert mock is None and svc.returncode == 3


def test_a_quiet_flight_is_timed_and_both_processes_stopped(tmp_path: Path) -> None:
    """fly_quietly waits for the service (here it exits 0 once ready and 0.3 s more), stops the
    mock after it, and measures the CPU each burnt (the stand-in mock spins: its CPU is its own);
    a service still running at the timeout reads rc None and is stopped."""
    from companion.launcher import fly_quietly

    done = (
        "import sys, time, pathlib; p = pathlib.Path(sys.argv[sys.argv.index('--ready-file') + 1]); "
        "p.write_text('{}'); time.sleep(0.3)"
    )
    spin = "import time; t = time.monotonic(); exec('while time.monotonic() - t < 30: pass')"
    run = fly_quietly(
        [sys.executable, "-c", done],
        [sys.executable, "-c", spin],
        tmp_path / "READY.json",
        env=dict(os.environ),
        timeout_s=20.0,
    )
    assert run.rc == 0 and 0.3 <= run.wall_s < 20.0
    assert run.mock_cpu_s > 0.05 and run.service_cpu_s > 0.0  # the mock spun until stopped
    stuck = fly_quietly(
        [sys.executable, "-c", _SERVICE],
        [sys.executable, "-c", "import time; time.sleep(30)"],
        tmp_path / "READY2.json",
        env=dict(os.environ),
        timeout_s=1.0,
    )
    assert stuck.rc is None and 1.0 <= stuck.wall_s < 15.0


def test_wait_ready_gives_up_after_its_timeout(tmp_path: Path) -> None:
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        t0 = time.monotonic()
        assert wait_ready(p, tmp_path / "never.json", 0.3) is None
        assert 0.3 <= time.monotonic() - t0 < 5.0
        assert p.poll() is None  # left running: the caller stops it
    finally:
        stop_process(p, 2.0)


def test_the_service_is_configured_for_the_attitude_loop_the_mock_flies() -> None:
    """The attitude gain the service is given for a mock profile is the MC_ROLL_P that mock both
    flies and serves over PARAM_* (what `avc-lander check` compares), per profile; a config that
    names its own gain or airframe keeps them."""
    from companion.launcher import airframe_argv, service_attitude_p_gain_for
    from companion.virtual import mock_world, with_airframe

    for profile, gain in (("ideal", 6.5), ("px4-sih", 4.0)):
        args = ["--scenario", "paper-1", "--profile", profile]
        assert service_attitude_p_gain_for(args) == gain
        world = mock_world(args)
        assert world.params["MC_ROLL_P"] == gain and world.params["MC_PITCH_P"] == gain
        argv = airframe_argv(args)
        assert argv[argv.index("--attitude-p-gain") + 1] == f"{gain:g}"
        assert with_airframe({}, args)["vehicle"]["attitude_p_gain"] == gain
    own = with_airframe({"vehicle": {"attitude_p_gain": 5.0, "airframe": "x"}}, ["--profile", "px4-sih"])
    assert own["vehicle"] == {"attitude_p_gain": 5.0, "airframe": "x"}
    assert with_airframe({}, ["--profile", "px4-sih"])["vehicle"]["airframe"] == "px4-sih-quadx"
    assert "airframe" not in with_airframe({}, ["--profile", "ideal"])["vehicle"]
