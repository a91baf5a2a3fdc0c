"""`avc-lander check` and MAVLink 2 signing, on real signed/unsigned bytes over loopback UDP.

The mock does not sign, so a small sender in this test plays PX4's signing side: HEARTBEAT (PX4,
quadrotor) and ATTITUDE from system 1, signed with a key or not, packed by pymavlink with
mav_link.signing's setup. The check runs as a subprocess with or without ``signing.key_file``."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mav_link.signing import setup_signing
from sitl_tests.test_check import free_udp_port, rows_named, run_check, write_config

pytestmark = pytest.mark.shares_cores  # a link check, no flight: with the numeric tests (conftest.py)
KEY_HEX = "a1" * 32
OTHER_HEX = "5c" * 32


def px4_like_sender(port: int, key_hex: str | None, stop: threading.Event) -> threading.Thread:
    def loop() -> None:
        mav = mavlink2.MAVLink(None, 1, 1)
        if key_hex is not None:
            setup_signing(mav, bytes.fromhex(key_hex))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            k = 0
            while not stop.is_set():
                if k % 25 == 0:
                    hb = mav.heartbeat_encode(2, 12, 157, 4 << 16 | 3 << 24, 4)
                    s.sendto(hb.pack(mav), ("127.0.0.1", port))
                att = mav.attitude_encode(k * 20, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                s.sendto(att.pack(mav), ("127.0.0.1", port))
                k += 1
                time.sleep(0.02)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    return t


def check_with(tmp_path: Path, sender_key: str | None, service_key: str | None) -> tuple[int, str, dict]:
    port = free_udp_port()
    cfg_text = "[carrier]\nsystem_id = 2\n"
    if service_key is not None:
        key = tmp_path / "mavlink.key"
        key.write_text(service_key + "\n")
        cfg_text += f'[signing]\nkey_file = "{key}"\n'
    cfg = write_config(tmp_path, cfg_text)
    stop = threading.Event()
    t = px4_like_sender(port, sender_key, stop)
    try:
        return run_check(
            port,
            tmp_path,
            "--config",
            str(cfg),
            "--skip-planner",
            "--carrier-sysid",
            "0",
            "--timeout",
            "3",
            "--listen",
            "1.5",
        )
    finally:
        stop.set()
        t.join(timeout=5)


@pytest.mark.sitl
@pytest.mark.timeout(60)
def test_same_key_verified(tmp_path: Path) -> None:
    _rc, out, data = check_with(tmp_path, KEY_HEX, KEY_HEX)  # rc: no position stream here
    row = rows_named(data, "MAVLink 2 signing")[0]
    assert row["status"] == "OK" and "frames verified" in row["found"], out
    assert rows_named(data, "autopilot HEARTBEAT")[0]["status"] == "OK"


@pytest.mark.sitl
@pytest.mark.timeout(60)
@pytest.mark.parametrize("sender_key", [None, OTHER_HEX], ids=["px4-unsigned", "px4-other-key"])
def test_signing_mismatch_blocks(tmp_path: Path, sender_key: str | None) -> None:
    rc, out, data = check_with(tmp_path, sender_key, KEY_HEX)
    assert rc == 1, out
    row = rows_named(data, "MAVLink 2 signing")[0]
    assert row["status"] == "FAIL" and "rejected as bad signature" in row["found"], out
    assert int(row["found"].split("(")[1].split()[0]) > 10  # every frame was rejected and counted
    assert "signing mismatch" in row["fix"]
    assert rows_named(data, "autopilot HEARTBEAT")[0]["status"] == "FAIL"


@pytest.mark.sitl
@pytest.mark.timeout(60)
def test_px4_signs_but_service_has_no_key(tmp_path: Path) -> None:
    rc, out, data = check_with(tmp_path, KEY_HEX, None)
    assert rc == 1, out
    row = rows_named(data, "MAVLink 2 signing")[0]
    assert row["status"] == "FAIL" and "PX4 signs" in row["found"], out
