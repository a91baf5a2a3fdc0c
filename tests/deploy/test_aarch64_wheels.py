"""deploy/constraints.txt: complete for the runtime dependencies, the versions the tests run with,
and (slow, the package index) every pin resolves to aarch64 wheels for CPython 3.11 and 3.12
through pip's own resolver (deploy/check-wheels.py), which names a package that has none."""

from __future__ import annotations

import importlib.metadata as md
import importlib.util
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from tests.deploy.conftest import DEPLOY, REPO

CONSTRAINTS = DEPLOY / "constraints.txt"
CHECK = DEPLOY / "check-wheels.py"


def _load_check():  # the script as a module (its file name has a dash)
    spec = importlib.util.spec_from_file_location("check_wheels", CHECK)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def test_constraints_pin_every_runtime_and_plot_dependency() -> None:
    pins = _load_check().read_pins(CONSTRAINTS)
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    direct = project["dependencies"] + project["optional-dependencies"]["plot"]
    names = {_canon(re.split(r"[<>=!~;\[ ]", d, maxsplit=1)[0]) for d in direct}
    assert names <= set(pins), names - set(pins)
    assert "matplotlib" in pins and "pytest" not in pins and "mypy" not in pins  # no test tools
    assert pins["pymavlink"] == "2.4.50"  # the dialect the codec was written against


def test_the_tests_run_with_the_pinned_versions() -> None:
    """What this test run imports is what the flight install gets (install.sh uses the pins)."""
    pins = _load_check().read_pins(CONSTRAINTS)
    installed = {_canon(d.metadata["Name"]): d.version for d in md.distributions()}
    venv_tools = {"setuptools", "pip", "wheel"}  # a venv brings its own (osqp declares setuptools)
    wrong = {
        k: (installed[k], v)
        for k, v in pins.items()
        if k in installed and installed[k] != v and k not in venv_tools
    }
    assert not wrong, f"installed (left) != deploy/constraints.txt (right): {wrong}"


def test_read_pins_refuses_what_is_not_an_exact_pin(tmp_path: Path) -> None:
    mod = _load_check()
    bad = tmp_path / "c.txt"
    bad.write_text("# header\nnumpy==2.4.6\nscipy>=1.11\n")
    with pytest.raises(ValueError, match=r"c.txt:3: 'scipy>=1.11' is not NAME==VERSION"):
        mod.read_pins(bad)
    bad.write_text("# nothing\n")
    with pytest.raises(ValueError, match="no pins"):
        mod.read_pins(bad)


def _run_check(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(CHECK), *args], capture_output=True, text=True, timeout=900, cwd=REPO
    )


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_every_pin_has_aarch64_wheels_for_cpython_311_and_312() -> None:
    r = _run_check("--python", "3.11", "3.12", "--arch", "aarch64")
    assert r.returncode == 0, r.stdout + r.stderr
    n = len(_load_check().read_pins(CONSTRAINTS))
    for py in ("3.11", "3.12"):
        assert f"CPython {py} linux aarch64: {n} pins: ok" in r.stdout


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_pin_without_an_aarch64_wheel_is_named(tmp_path: Path) -> None:
    """docopt 0.6.2 is published as a source archive only."""
    c = tmp_path / "constraints.txt"
    c.write_text("numpy==2.4.6\ndocopt==0.6.2\n")
    r = _run_check("--constraints", str(c), "--python", "3.11")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "CPython 3.11 linux aarch64: no wheel for docopt==0.6.2" in r.stderr
    assert "numpy" not in r.stderr
