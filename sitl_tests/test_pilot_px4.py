"""Genuine PX4 SITL (SIH) forwards the service's STATUSTEXT to its GCS link (issue 15).

Runs only where PX4 SITL is built: ``AVC_PX4_BUILD=/path/to/build/px4_sitl_default`` (see
../shared/PX4-SITL.md); skipped otherwise. PX4 instance 5 (system 6: onboard link 14585 -> 14545,
GCS link 18575), so it does not meet a two-instance harness on instances 0 and 1. The GCS here is a
pymavlink socket that says HEARTBEAT to PX4's GCS port (PX4 then streams to it); the service runs
as `avc-lander run` on the onboard link and, with no carrier, says "waiting for carrier".
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[1]
INSTANCE = 5


def _build() -> Path | None:
    name = os.environ.get("AVC_PX4_BUILD")
    p = Path(name).expanduser() if name else None
    return p if p is not None and (p / "bin" / "px4").is_file() else None


@pytest.mark.skipif(_build() is None, reason="PX4 SITL not built here (set AVC_PX4_BUILD)")
@pytest.mark.timeout(180)
def test_px4_sitl_forwards_the_service_statustext_to_the_gcs(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import common as mavlink2

    build = _build()
    assert build is not None
    sysid = INSTANCE + 1
    root = tmp_path / "rootfs"
    root.mkdir()
    env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim", HEADLESS="1")
    with (root / "px4.log").open("w") as log:
        px4 = subprocess.Popen(
            [str(build / "bin" / "px4"), "-d", "-i", str(INSTANCE), str(build / "etc"), "-w", str(root)],
            cwd=root,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    tx = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    texts: list[tuple[int, str]] = []
    px4_heartbeats = 0
    stop = threading.Event()

    def listen() -> None:
        nonlocal px4_heartbeats
        last = 0.0
        while not stop.is_set():
            if time.monotonic() - last > 0.5:  # a GCS heartbeat: PX4's GCS link streams to us
                gcs.sendto(tx.heartbeat_encode(6, 8, 0, 0, 4).pack(tx), ("127.0.0.1", 18570 + INSTANCE))
                last = time.monotonic()
            try:
                data = gcs.recv(65536)
            except TimeoutError:
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_srcSystem() != sysid:
                    continue
                if m.get_srcComponent() == 191 and m.get_type() == "STATUSTEXT":
                    texts.append((int(m.severity), str(m.text)))
                elif m.get_srcComponent() == 1 and m.get_type() == "HEARTBEAT":
                    px4_heartbeats += 1

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    try:
        cfg = tmp_path / "service.toml"
        cfg.write_text(f"[vehicle]\nsystem_id = {sysid}\n[carrier]\nsystem_id = 200\n")
        deadline = time.monotonic() + 40
        while px4_heartbeats < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert px4_heartbeats >= 2, (
            "PX4 SITL did not come up on its GCS link: " + (root / "px4.log").read_text()[-1500:]
        )
        svc = subprocess.run(
            [
                sys.executable,
                "-m",
                "companion.cli",
                "run",
                "--connect",
                f"udpin://127.0.0.1:{14540 + INSTANCE}",
                "--config",
                str(cfg),
                "--timeout",
                "12",
                "--quiet",
            ],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=REPO,
        )
        time.sleep(1.0)
    finally:
        stop.set()
        th.join(2.0)
        gcs.close()
        px4.send_signal(signal.SIGINT)
        try:
            px4.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(px4.pid, signal.SIGKILL)
        shutil.rmtree(root, ignore_errors=True)
    assert (6, "avc: vehicle seen, waiting for carrier") in texts, (texts, svc.stderr[-1500:])
