"""The launcher's start order: the service first, the mock on the service's ready file."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from companion.launcher import start_service_then_mock, stop_process, wait_ready

# a stand-in service: takes its time to get ready, then writes the file named after --ready-file
_SERVICE = (
    "import sys, time, pathlib; p = pathlib.Path(sys.argv[sys.argv.index('--ready-file') + 1]); "
    "time.sleep(0.4); p.write_text('{}'); time.sleep(30)"
)
# a stand-in mock: notes when it started (wall clock)
_MOCK = "import sys, time, pathlib; pathlib.Path(sys.argv[1]).write_text(repr(time.time())); time.sleep(30)"


def test_the_mock_starts_only_once_the_service_is_ready(tmp_path: Path) -> None:
    ready, started = tmp_path / "READY.json", tmp_path / "mock_started"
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
        assert float(started.read_text()) >= ready.stat().st_mtime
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


def test_wait_ready_gives_up_after_its_timeout(tmp_path: Path) -> None:
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        t0 = time.monotonic()
        assert wait_ready(p, tmp_path / "never.json", 0.3) is None
        assert 0.3 <= time.monotonic() - t0 < 5.0
        assert p.poll() is None  # left running: the caller stops it
    finally:
        stop_process(p, 2.0)
