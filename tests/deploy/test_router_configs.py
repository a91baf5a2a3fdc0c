"""mavlink-router main.conf (INI) and the MAVProxy wrapper: the routes the service relies on."""

from __future__ import annotations

import configparser
import os
import subprocess
import sys
from pathlib import Path

from tests.deploy.conftest import DEPLOY, REPO

MAIN_CONF = DEPLOY / "mavlink-router" / "main.conf"
WRAPPER = DEPLOY / "mavproxy" / "avc-lander-mavproxy"
ENV_FILE = DEPLOY / "mavproxy" / "mavproxy.env"


def _conf() -> configparser.ConfigParser:
    cp = configparser.ConfigParser(interpolation=None, comment_prefixes=("#",), inline_comment_prefixes=None)
    cp.optionxform = str.lower  # type: ignore[assignment,method-assign]  # mavlink-router: case-insensitive
    cp.read_string(MAIN_CONF.read_text(encoding="utf-8"))
    return cp


def test_main_conf_routes_serial_to_service_and_gcs() -> None:
    cp = _conf()
    uarts = [s for s in cp.sections() if s.lower().startswith("uartendpoint ")]
    udps = {s: cp[s] for s in cp.sections() if s.lower().startswith("udpendpoint ")}
    assert len(uarts) == 1
    uart = cp[uarts[0]]
    assert uart["device"] in ("/dev/ttyAMA0", "/dev/ttyACM0")
    assert int(uart["baud"]) == 921600
    targets = {(u["address"], int(u["port"]), u["mode"].lower()) for u in udps.values()}
    assert targets == {("127.0.0.1", 14540, "normal"), ("127.0.0.1", 14550, "normal")}
    assert int(cp["General"]["tcpserverport"]) == 0  # nothing else may reach the FC


def test_main_conf_has_no_end_of_line_comments() -> None:
    """mavlink-router only allows comments on lines of their own."""
    for n, line in enumerate(MAIN_CONF.read_text().splitlines(), 1):
        body = line.strip()
        if body and not body.startswith("#"):
            assert "#" not in body, f"main.conf:{n}: comment after a value: {line!r}"


def test_service_default_port_matches_router() -> None:
    from companion import cmd_check

    assert cmd_check.DEFAULT_CONNECT.endswith(":14540")


def _run_wrapper(tmp_path: Path, **env: str) -> list[str]:
    stub = tmp_path / "mavproxy.py"
    out = tmp_path / "argv.txt"
    stub.write_text(f'#!/bin/sh\nfor a in "$@"; do echo "$a"; done > {out}\n')
    stub.chmod(0o755)
    full = {"PATH": os.environ["PATH"], "AVC_MAVPROXY": str(stub), **env}
    r = subprocess.run(["sh", str(WRAPPER)], env=full, capture_output=True, text=True, timeout=20)
    assert r.returncode == 0, r.stderr
    return out.read_text().splitlines()


def test_mavproxy_wrapper_defaults(tmp_path: Path) -> None:
    argv = _run_wrapper(tmp_path)
    assert argv[:3] == [
        "--master=/dev/ttyACM0,921600",
        "--out=udp:127.0.0.1:14540",
        "--out=udp:127.0.0.1:14550",
    ]
    assert {
        "--daemon",
        "--non-interactive",
        "--no-state",
        "--streamrate=-1",
        "--default-modules=signing",
    } <= set(argv)


def test_mavproxy_wrapper_env_overrides(tmp_path: Path) -> None:
    argv = _run_wrapper(
        tmp_path, AVC_MASTER="/dev/ttyAMA0,921600", AVC_OUT_GCS="", AVC_MAVPROXY_ARGS="--mav20 --nowait"
    )
    assert argv[0] == "--master=/dev/ttyAMA0,921600"
    assert [a for a in argv if a.startswith("--out=")] == ["--out=udp:127.0.0.1:14540"]
    assert argv[-2:] == ["--mav20", "--nowait"]


def test_env_file_matches_wrapper_defaults() -> None:
    env = dict(
        line.split("=", 1) for line in ENV_FILE.read_text().splitlines() if line and not line.startswith("#")
    )
    assert env["AVC_MASTER"] == "/dev/ttyACM0,921600"
    assert env["AVC_OUT_SERVICE"] == "udp:127.0.0.1:14540"
    assert env["AVC_OUT_GCS"] == "udp:127.0.0.1:14550"
    assert env["AVC_MAVPROXY_MODULES"] == "signing"


def test_wrapper_options_exist_in_installed_mavproxy() -> None:
    """Every option the wrapper passes is one this MAVProxy knows (from its own --help)."""
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    r = subprocess.run(
        [sys.executable, str(mavproxy), "--help"], capture_output=True, text=True, timeout=60, cwd=REPO
    )
    assert r.returncode == 0, r.stderr
    for opt in (
        "--master",
        "--out",
        "--streamrate",
        "--no-state",
        "--daemon",
        "--non-interactive",
        "--default-modules",
    ):
        assert opt in r.stdout, opt
