"""The flight install has no matplotlib (plots are the ``avc-lander[plot]`` extra): with matplotlib
made unimportable in subprocesses (a ``sitecustomize`` on PYTHONPATH that refuses it and logs who
asked), the flight modules and commands never ask for it, the plotting options say how to get it,
and a whole demo landing (mock, service, planner worker) flies without it: the nominal real-time
landing of ``sitl_tests/test_service.py`` is the README's demo, flown with matplotlib blocked."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from sitl_tests.no_matplotlib import no_matplotlib_env
from tests.deploy.conftest import REPO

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
    return no_matplotlib_env(tmp_path)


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
