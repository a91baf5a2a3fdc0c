"""The routed path for real: mock -> MAVProxy (started by deploy's wrapper script, as the unit does)
-> `avc-lander check`, plus the router's second output (the ground station's port) carrying PX4's
telemetry. Only loopback addresses are used; every wait is bounded; every subprocess is stopped in
``finally``."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.launcher import service_airframe_for
from mav_link.codec import Decoder, DecoderConfig
from sitl_tests.conftest import expect_landing
from sitl_tests.test_check import REPO, free_udp_port, mock, rows_named, run_check, stop

WRAPPER = REPO / "deploy" / "mavproxy" / "avc-lander-mavproxy"
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


def start_router(master_port: int, service_port: int, gcs_port: int, cwd: Path) -> subprocess.Popen[bytes]:
    env = {
        "PATH": os.environ["PATH"],
        "HOME": str(cwd),  # MAVProxy looks for ~/.mavinit.scr: keep it in the test's directory
        "AVC_MAVPROXY": str(MAVPROXY),
        "AVC_MASTER": f"udpin:127.0.0.1:{master_port}",
        "AVC_OUT_SERVICE": f"udp:127.0.0.1:{service_port}",
        "AVC_OUT_GCS": f"udp:127.0.0.1:{gcs_port}",
        "MPLBACKEND": "Agg",
    }
    with (cwd / "mavproxy.log").open("w") as log:
        return subprocess.Popen(["sh", str(WRAPPER)], cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT)


def gcs_heartbeat_systems(sock: socket.socket, timeout_s: float) -> set[int]:
    """System ids whose autopilot HEARTBEAT arrived on the ground-station port (decoded by the codec)."""
    dec = Decoder(DecoderConfig(vehicle_system_id=None, carrier_system_id=2))
    seen: set[int] = set()
    deadline = time.monotonic() + timeout_s
    sock.settimeout(0.2)
    while time.monotonic() < deadline and seen != {1, 2}:
        try:
            data, _ = sock.recvfrom(65536)
        except TimeoutError:
            continue
        for m in dec.parse_frames(data):
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                seen.add(m.get_srcSystem())
    return seen


@pytest.mark.sitl
@pytest.mark.shares_cores  # a link check through the router, no flight: with the numeric tests
@pytest.mark.timeout(180)
def test_check_through_mavproxy(tmp_path: Path) -> None:
    master, service, gcs = free_udp_port(), free_udp_port(), free_udp_port()
    router = None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs_sock:
        gcs_sock.bind(("127.0.0.1", gcs))
        try:
            router = start_router(master, service, gcs, tmp_path)
            time.sleep(1.0)  # MAVProxy binds its master port before the mock starts sending
            assert router.poll() is None, (tmp_path / "mavproxy.log").read_text()
            with mock(master, tmp_path / "mock.log"):
                assert gcs_heartbeat_systems(gcs_sock, 20.0) == {1, 2}, (
                    tmp_path / "mavproxy.log"
                ).read_text()
                rc, out, data = run_check(service, tmp_path, "--skip-planner", "--listen", "4")
            assert router.poll() is None, "router died: " + (tmp_path / "mavproxy.log").read_text()
        finally:
            stop(router)
    # config defaults (hover 0.5 on both sides): only warnings may remain
    assert rc == 0, out
    # uplink through the router: parameters answered, TIMESYNC round trips measured
    assert rows_named(data, "MPC_THR_HOVER")[0]["found"] == "0.500 (config 0.500)"
    assert rows_named(data, "COM_OBL_RC_ACT")[0]["status"] == "OK"
    assert rows_named(data, "round trip (TIMESYNC)")[0]["found"].endswith("samples)")
    # downlink: the service's telemetry rates survive the hop
    for name in ("vehicle position rate", "vehicle attitude rate", "carrier position rate"):
        assert rows_named(data, name)[0]["status"] == "OK", out
    # the router neither duplicates nor reorders (one route, sequence numbers passed through)
    for sid in (1, 2):
        assert rows_named(data, f"packet sequence (system {sid})")[0]["status"] == "OK", out
    log = (tmp_path / "mavproxy.log").read_text()
    assert "Detected vehicle 1:1" in log and "Detected vehicle 2:1" in log


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_service_lands_through_mavproxy(tmp_path: Path) -> None:
    """The service flies the landing (static carrier, paper-1) with MAVProxy's extra hop between it
    and the mock: telemetry down, arming / OFFBOARD / setpoints up, all through the router.
    Needs the CPU the service needs: on a loaded 2-core machine replans arrive late and the
    landing can end in a go-around or a hold (the assertion then names the failsafes)."""
    import json

    master, service, gcs = free_udp_port(), free_udp_port(), free_udp_port()
    cfg = tmp_path / "config.toml"
    # the vehicle the mock's default profile flies (px4-sih: SIH's airframe)
    cfg.write_text(f'scenario = "paper-1"\n[vehicle]\nairframe = "{service_airframe_for(())}"\n')
    report = tmp_path / "REPORT.json"
    router = None
    try:
        router = start_router(master, service, gcs, tmp_path)
        time.sleep(1.0)
        assert router.poll() is None, (tmp_path / "mavproxy.log").read_text()
        with mock(master, tmp_path / "mock.log", "--scenario", "paper-1", duration_s=200.0):
            r = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "companion.cli",
                    "run",
                    "--connect",
                    f"udpin://127.0.0.1:{service}",
                    "--config",
                    str(cfg),
                    "--auto-start",
                    "--quiet",
                    "--report",
                    str(report),
                    "--timeout",
                    "150",
                ],
                cwd=REPO,
                capture_output=True,
                text=True,
                timeout=240,
            )
        assert router.poll() is None, "router died: " + (tmp_path / "mavproxy.log").read_text()
    finally:
        stop(router)
    mock_log = (tmp_path / "mock.log").read_text()
    assert report.exists(), r.stdout + r.stderr + mock_log
    rep = json.loads(report.read_text())
    expect_landing(rep, r.stdout + r.stderr + mock_log)
    assert r.returncode == 0, r.stdout + r.stderr + mock_log
    # the hop must not starve the link: no telemetry watchdog, no lost OFFBOARD (replan faults
    # from CPU load on a shared machine may cost a go-around, which is part of landing)
    link_faults = {"vehicle_telemetry_lost", "carrier_telemetry_lost", "left_offboard"}
    assert not [f for f in rep["failsafes"] if f["fault"] in link_faults], rep["failsafes"]
    assert rep["malformed_messages"] == 0
    assert rep["setpoint_rate_hz"] > 2.0  # PX4 leaves OFFBOARD below 2 Hz
    assert "crash" not in mock_log
    log = (tmp_path / "mavproxy.log").read_text()
    assert "Mode OFFBOARD" in log  # the mode change went up through the router and came back
