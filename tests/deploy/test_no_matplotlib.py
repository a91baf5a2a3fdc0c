"""The flight install has no matplotlib (plots are the ``avc-lander[plot]`` extra): with matplotlib
made unimportable in subprocesses (a ``sitecustomize`` on PYTHONPATH that refuses it and logs who
asked), the flight modules and commands never ask for it, the plotting options say how to get it,
and a whole demo landing (mock, service, planner worker) flies without it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.deploy.conftest import REPO

BLOCKER = '''
import os, sys


class _NoMatplotlib:
    """Refuse matplotlib as if it were not installed; log the asking process's command line."""

    def find_spec(self, name, path=None, target=None):
        if name == "matplotlib" or name.startswith("matplotlib."):
            log = os.environ.get("AVC_TEST_MATPLOTLIB_LOG")
            if log:
                with open(log, "a") as fh:
                    fh.write(" ".join(sys.argv) + "\\n")
            raise ModuleNotFoundError(f"No module named {name!r} (made unimportable by the test)", name=name)
        return None


sys.meta_path.insert(0, _NoMatplotlib())
'''

FLIGHT_MODULES = [
    "companion.service",
    "companion.cmd_run",
    "companion.cmd_check",
    "companion.preflight",
    "companion.replanner",
    "companion.pilot",
    "companion.cli",
    "mav_link.transport",
    "mav_link.codec",
    "mav_link.mock.server",
    "mav_link.mock.cli",
    "planning.planner",
    "planning.scp",
    "tracking.nmpc",
]


@pytest.fixture
def no_matplotlib(tmp_path: Path) -> tuple[dict[str, str], Path]:
    """(environment for subprocesses without matplotlib, the log of who asked for it)."""
    site = tmp_path / "no-matplotlib"
    site.mkdir()
    (site / "sitecustomize.py").write_text(BLOCKER)
    log = tmp_path / "matplotlib-asked.log"
    pp = os.pathsep.join(p for p in (str(site), str(REPO), os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, PYTHONPATH=pp, AVC_TEST_MATPLOTLIB_LOG=str(log), PYTHONUNBUFFERED="1")
    return env, log


def _py(env: dict[str, str], *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, timeout=timeout, env=env, cwd=REPO
    )


def test_the_blocker_really_blocks(no_matplotlib) -> None:
    env, log = no_matplotlib
    r = _py(env, "-c", "import matplotlib")
    assert r.returncode != 0 and "made unimportable by the test" in r.stderr
    assert log.read_text().strip()  # and it logs who asked


def test_flight_modules_and_commands_never_import_matplotlib(no_matplotlib) -> None:
    env, log = no_matplotlib
    code = (
        "import importlib, sys\n"
        f"for m in {FLIGHT_MODULES!r}:\n"
        "    importlib.import_module(m)\n"
        "assert not [m for m in sys.modules if m.startswith('matplotlib')]\n"
        "print('ok')\n"
    )
    r = _py(env, "-c", code)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
    for cmd in ("run", "check", "mock", "replay", "demo", "plan", "sim"):
        h = _py(env, "-m", "companion.cli", cmd, "--help", timeout=120)
        assert h.returncode == 0, (cmd, h.stderr)
    assert not log.exists(), log.read_text()


@pytest.mark.parametrize("cmd", [["plan", "paper-1"], ["sim", "paper-1"]])
def test_plot_options_say_how_to_get_plots(no_matplotlib, tmp_path: Path, cmd: list[str]) -> None:
    env, _ = no_matplotlib
    png = tmp_path / "X.png"
    r = _py(env, "-m", "companion.cli", *cmd, "--plot", str(png), timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr  # refused up front, before any planning
    assert "pip install 'avc-lander[plot]'" in r.stderr and f"--plot {png}" in r.stderr
    assert "SCP" not in r.stdout and not png.exists()


@pytest.mark.sitl
@pytest.mark.timeout(200)
def test_demo_flies_without_matplotlib_and_says_how_to_get_the_plot(no_matplotlib, tmp_path: Path) -> None:
    """The whole flight stack (mock, service, planner worker) runs without matplotlib; how well it
    lands is sitl_tests/test_service.py's business (on this loaded 2-core machine a demo sometimes
    ends in a documented failsafe instead, with or without matplotlib: measured both ways)."""
    env, log = no_matplotlib
    png, report = tmp_path / "FLIGHT.png", tmp_path / "REPORT.json"
    r = _py(env, "-m", "companion.cli", "demo", "--plot", str(png), "--report", str(report), timeout=180)
    out = r.stdout[-2000:] + r.stderr[-3000:]
    rep = json.loads(report.read_text())
    assert rep["final_state"] in ("landed", "holding", "aborted"), out
    assert r.returncode == (0 if rep["final_state"] == "landed" else 1), out
    # the worker imported the whole planning stack and came up (a typed event of the guidance core)
    assert any(e["kind"] == "planner" and "ready" in e["message"] for e in rep["event_log"]), out
    assert rep["setpoints_sent"] > 50 and rep["replans"] >= 1, out  # it flew: tracker and planner ran
    bugs = ("ImportError", "ModuleNotFoundError", "tick error", "observer error", "worker failed")
    assert not [e for e in rep["events"] if any(b in e for b in bugs)], rep["events"]
    assert f"{png} not written: plots need matplotlib" in r.stderr and not png.exists()
    asked = log.read_text().splitlines() if log.exists() else []
    # only the demo's own check asked; not the service, its planner worker or the mock
    assert asked and all(" demo " in f" {a} " for a in asked), asked
