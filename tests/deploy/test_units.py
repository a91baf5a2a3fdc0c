"""systemd units: the keys the deployment relies on, and `systemd-analyze verify` where present."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.deploy.conftest import DEPLOY, parse_unit, values

SERVICE = DEPLOY / "systemd" / "avc-lander.service"
MAVPROXY = DEPLOY / "mavproxy" / "avc-lander-mavproxy.service"
ROUTER = DEPLOY / "mavlink-router" / "mavlink-router.service"
UNITS = (SERVICE, MAVPROXY, ROUTER)

# Service-section keys systemd knows (the ones these units use); a typo would be silently ignored
# by systemd with only a warning, so the parser test pins the names.
KNOWN_SERVICE_KEYS = {
    "Type",
    "User",
    "Group",
    "SupplementaryGroups",
    "ExecStart",
    "KillSignal",
    "TimeoutStopSec",
    "Restart",
    "RestartSec",
    "WorkingDirectory",
    "StateDirectory",
    "LogsDirectory",
    "ConfigurationDirectory",
    "StandardOutput",
    "StandardError",
    "SyslogIdentifier",
    "Environment",
    "EnvironmentFile",
    "Nice",
    "CPUSchedulingPolicy",
    "CPUAffinity",
    "IOSchedulingClass",
    "IOSchedulingPriority",
    "LimitNOFILE",
    "LimitNPROC",
    "LimitCORE",
    "MemoryMax",
    "TasksMax",
    "NoNewPrivileges",
    "ProtectSystem",
    "ProtectHome",
    "PrivateTmp",
    "ProtectKernelTunables",
    "ProtectKernelModules",
    "ProtectKernelLogs",
    "ProtectControlGroups",
    "ProtectClock",
    "ProtectHostname",
    "RestrictNamespaces",
    "RestrictRealtime",
    "RestrictSUIDSGID",
    "LockPersonality",
    "RestrictAddressFamilies",
    "DevicePolicy",
    "DeviceAllow",
    "SystemCallArchitectures",
    "SystemCallFilter",
    "CapabilityBoundingSet",
    "AmbientCapabilities",
    "UMask",
    "DynamicUser",
    "IPAddressDeny",
    "IPAddressAllow",
}
KNOWN_UNIT_KEYS = {
    "Description",
    "Documentation",
    "Wants",
    "After",
    "Before",
    "Conflicts",
    "StartLimitIntervalSec",
    "StartLimitBurst",
}


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_unit_structure(unit: Path) -> None:
    s = parse_unit(unit)
    assert set(s) == {"Unit", "Service", "Install"}
    assert {k for k, _ in s["Unit"]} <= KNOWN_UNIT_KEYS
    assert {k for k, _ in s["Service"]} <= KNOWN_SERVICE_KEYS
    assert values(s, "Service", "Restart") == ["on-failure"]
    assert values(s, "Service", "Type") == ["simple"]
    assert values(s, "Service", "StandardOutput") == ["journal"]
    assert values(s, "Install", "WantedBy") == ["multi-user.target"]
    assert "network-online.target" in " ".join(values(s, "Unit", "After"))
    assert values(s, "Unit", "Wants") == ["network-online.target"]
    # hardening that must not break UDP (the MAVLink link) or the serial port
    families = " ".join(values(s, "Service", "RestrictAddressFamilies")).split()
    assert "AF_INET" in families
    assert not values(s, "Service", "PrivateNetwork")
    # loopback must stay open: UDP to and from the router
    assert values(s, "Service", "IPAddressDeny") in ([], ["any"])
    if values(s, "Service", "IPAddressDeny"):
        assert values(s, "Service", "IPAddressAllow") == ["localhost"]
    assert not values(s, "Service", "PrivateDevices")
    dev = values(s, "Service", "DeviceAllow")
    assert "char-ttyACM rw" in dev and "char-ttyAMA rw" in dev
    assert "dialout" in values(s, "Service", "SupplementaryGroups")
    assert values(s, "Service", "NoNewPrivileges") == ["yes"]
    assert values(s, "Service", "CapabilityBoundingSet") == [""]


def test_service_unit_runs_the_service_as_its_user() -> None:
    s = parse_unit(SERVICE)
    assert values(s, "Service", "ExecStart") == [
        "/opt/avc-lander/venv/bin/avc-lander run --config /etc/avc-lander/config.toml"
    ]
    assert values(s, "Service", "User") == ["avc-lander"]
    assert values(s, "Service", "KillSignal") == ["SIGTERM"]  # graceful shutdown path
    assert values(s, "Service", "IPAddressDeny") == ["any"]  # only the local router reaches it
    assert "LimitNOFILE" in {k for k, _ in s["Service"]}
    assert "MemoryMax" in {k for k, _ in s["Service"]}
    after = " ".join(values(s, "Unit", "After")).split()
    assert "mavlink-router.service" in after and "avc-lander-mavproxy.service" in after


def test_router_units_start_before_the_service_and_exclude_each_other() -> None:
    mp = parse_unit(MAVPROXY)
    assert values(mp, "Unit", "Before") == ["avc-lander.service"]
    assert values(mp, "Unit", "Conflicts") == ["mavlink-router.service"]
    assert values(mp, "Service", "ExecStart") == ["/opt/avc-lander/bin/avc-lander-mavproxy"]
    rt = parse_unit(ROUTER)
    assert values(rt, "Service", "ExecStart") == ["/usr/bin/mavlink-routerd -c /etc/mavlink-router/main.conf"]


def _stub(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("#!/bin/sh\nexit 0\n")
    path.chmod(0o755)


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_systemd_analyze_verify(unit: Path, tmp_path: Path) -> None:
    """systemd's own parser: no unknown keys, no bad values. Executables are pointed at stubs under
    tmp_path (verify insists they exist); nothing else is changed."""
    prefix = tmp_path / "opt"
    _stub(prefix / "venv" / "bin" / "avc-lander")
    _stub(prefix / "bin" / "avc-lander-mavproxy")
    _stub(tmp_path / "usr" / "bin" / "mavlink-routerd")
    text = (
        unit.read_text().replace("/opt/avc-lander", str(prefix)).replace("/usr/bin/", f"{tmp_path}/usr/bin/")
    )
    out = tmp_path / unit.name
    out.write_text(text)
    env = dict(os.environ, SYSTEMD_LOG_LEVEL="warning")
    r = subprocess.run(
        ["systemd-analyze", "verify", str(out)], capture_output=True, text=True, timeout=60, env=env
    )
    problems = [line for line in (r.stdout + r.stderr).splitlines() if line.strip()]
    assert r.returncode == 0, r.stdout + r.stderr
    assert not problems, "\n".join(problems)
