"""deploy/install.sh into a temporary prefix (no root, no systemd): venv, package from this
checkout, config copied only when absent, idempotent re-run, uninstall that keeps the config.

Both install tests use pip (the package index for the build backend, and for the dependencies in
the full one), so they are marked slow."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.deploy.conftest import DEPLOY

INSTALL = DEPLOY / "install.sh"


def _install(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("VIRTUAL_ENV")}
    return subprocess.run(
        ["sh", str(INSTALL), *args], capture_output=True, text=True, timeout=timeout, env=env
    )


def test_bad_options_are_refused(tmp_path: Path) -> None:
    r = _install("--frobnicate")
    assert r.returncode == 2 and "unknown option --frobnicate" in r.stderr
    r = _install("--prefix", str(tmp_path / "p"), "--no-systemd", "--python", "/nonexistent/python3")
    assert r.returncode == 2 and "not found" in r.stderr
    assert not (tmp_path / "p").exists()


def test_uninstall_refuses_a_foreign_directory(tmp_path: Path) -> None:
    victim = tmp_path / "precious"
    (victim / "bin").mkdir(parents=True)
    (victim / "data.txt").write_text("keep me")
    r = _install("--prefix", str(victim), "--no-systemd", "--uninstall")
    assert r.returncode == 2 and "not installed by install.sh" in r.stderr
    assert (victim / "data.txt").read_text() == "keep me" and (victim / "bin").is_dir()


@pytest.mark.slow
def test_install_rerun_uninstall(tmp_path: Path) -> None:
    prefix = tmp_path / "avc"
    args = ("--prefix", str(prefix), "--no-systemd", "--no-deps", "--python", sys.executable)
    r = _install(*args)
    assert r.returncode == 0, r.stdout + r.stderr
    exe = prefix / "bin" / "avc-lander"
    help_ = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert help_.returncode == 0 and "check" in help_.stdout and "preflight" in help_.stdout
    check_help = subprocess.run(
        [str(exe), "check", "--help"], capture_output=True, text=True, timeout=60, cwd=tmp_path
    )
    assert check_help.returncode == 0 and "--carrier-sysid" in check_help.stdout
    cfg = prefix / "etc" / "config.toml"
    assert cfg.read_text() == (DEPLOY / "config.toml").read_text()
    wrapper = (prefix / "bin" / "avc-lander-mavproxy").read_text()
    assert f"{prefix}/venv/bin/mavproxy.py" in wrapper and "/opt/avc-lander" not in wrapper
    # the installed package is a copy, not a link into this checkout
    loc = subprocess.run(
        [str(prefix / "venv" / "bin" / "python"), "-c", "import companion.cli as c; print(c.__file__)"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert loc.stdout.strip().startswith(str(prefix / "venv"))
    # typed packages (PEP 561) and the licence travel with the installed package
    site = Path(loc.stdout.strip()).parent.parent
    for pkg in ("companion", "mav_link", "planning", "tracking"):
        assert (site / pkg / "py.typed").is_file(), pkg
    assert [p.name for p in site.glob("avc_lander-*.dist-info/licenses/LICENSE")] == ["LICENSE"]

    # a user's edit survives a re-run (upgrade)
    cfg.write_text('scenario = "paper-1"\n')
    r = _install(*args)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "kept existing" in r.stdout and "upgrading in place" in r.stdout
    assert cfg.read_text() == 'scenario = "paper-1"\n'

    r = _install(*args, "--uninstall")
    assert r.returncode == 0, r.stdout + r.stderr
    assert not (prefix / "venv").exists() and not (prefix / "bin").exists()
    assert cfg.read_text() == 'scenario = "paper-1"\n'  # configuration is the user's
    r = _install(*args, "--uninstall")  # idempotent
    assert r.returncode == 0 and "nothing to remove" in r.stdout


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_full_install_with_dependencies_plans(tmp_path: Path) -> None:
    """The fresh-machine path: dependencies from the index, then a real plan from the installed
    package (scenario files shipped as package data) and the check's own input validation."""
    prefix = tmp_path / "avc"
    r = _install("--prefix", str(prefix), "--no-systemd", "--python", sys.executable, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    exe = str(prefix / "bin" / "avc-lander")
    out = tmp_path / "PLAN.json"
    p = subprocess.run(
        [exe, "plan", "paper-1", "--out", str(out)], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert p.returncode == 0, p.stdout + p.stderr
    assert out.is_file() and out.stat().st_size > 0
    c = subprocess.run(
        [exe, "check", "--config", str(prefix / "etc" / "config.toml"), "--connect", "bogus://x"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert c.returncode == 2 and "unknown scheme" in c.stderr
    # direct serial links work without a router: pyserial is in the venv
    s = subprocess.run(
        [str(prefix / "venv" / "bin" / "python"), "-c", "import serial; print(serial.__version__)"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert s.returncode == 0, s.stderr
    # the exact versions of deploy/constraints.txt, and no matplotlib (plots are the [plot] extra)
    venv_py = str(prefix / "venv" / "bin" / "python")
    code = (
        "import importlib.metadata as m, json, re\n"
        "print(json.dumps({re.sub(r'[-_.]+', '-', d.metadata['Name']).lower(): d.version "
        "for d in m.distributions()}))"
    )
    got = json.loads(subprocess.run([venv_py, "-c", code], capture_output=True, text=True, timeout=60).stdout)
    pins = {}
    for line in (DEPLOY / "constraints.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            name, _, version = line.partition("==")
            pins[name] = version
    assert "matplotlib" not in got
    wrong = {k: (got[k], v) for k, v in pins.items() if k in got and got[k] != v}
    assert not wrong, f"installed != constraints: {wrong}"
    assert {"numpy", "scipy", "cvxpy", "clarabel", "casadi", "pymavlink", "pymap3d", "pyserial"} <= set(got)


def test_help_documents_every_option() -> None:
    r = _install("--help")
    assert r.returncode == 0
    import re

    parsed = set(re.findall(r"^\s+(--[a-z-]+)\)", INSTALL.read_text(), flags=re.M))
    assert {"--prefix", "--uninstall", "--no-systemd", "--with-mavproxy", "--wheels"} <= parsed
    for opt in parsed:
        assert opt in r.stdout, opt
