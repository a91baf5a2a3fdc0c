"""What the pilot sees (issue 15): a pymavlink client on the mock's GCS link (as QGroundControl on
PX4's, the companion's messages forwarded by the autopilot) receives the service's STATUSTEXT
sequence from engagement to LANDED, and the CRITICAL text of a failsafe with its reason; the
texts match what the service's own .tlog says it sent."""

from __future__ import annotations

import socket
import struct
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from sitl_tests.conftest import expect_landing, free_port

pytestmark = pytest.mark.sitl


@dataclass
class GcsClient:
    """pymavlink on udpin:127.0.0.1:PORT, collecting what component 191 sends, until stopped."""

    port: int
    texts: list[tuple[int, str]] = field(default_factory=list)  # (severity, text)
    values: list[tuple[str, float]] = field(default_factory=list)
    autopilot_heartbeats: int = 0

    def __post_init__(self) -> None:
        from pymavlink import mavutil

        self._conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}", dialect="common")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            msg: Any = self._conn.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            t = msg.get_type()
            if msg.get_srcSystem() == 1 and msg.get_srcComponent() == 191:
                if t == "STATUSTEXT":
                    self.texts.append((int(msg.severity), str(msg.text)))
                elif t == "NAMED_VALUE_FLOAT":
                    self.values.append((str(msg.name), float(msg.value)))
            elif t == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.autopilot_heartbeats += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._conn.close()


def _sent_texts(tlog: Path) -> list[tuple[int, str]]:
    from pymavlink.dialects.v20 import common as mavlink2

    from mav_link.tlog import iter_tlog

    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    out = []
    for rec in iter_tlog(tlog):
        for m in mav.parse_buffer(rec.data) or []:
            if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == 191:
                out.append((int(m.severity), str(m.text)))
    return out


def _fly_watched(fly, tmp_path: Path, **kw: Any) -> tuple[Any, GcsClient]:
    gcs = GcsClient(free_port())
    try:
        f = fly(mock_args=["--gcs-target", f"127.0.0.1:{gcs.port}"], **kw)
    finally:
        gcs.close()
    assert gcs.autopilot_heartbeats >= 3, "the GCS link carried no vehicle heartbeat"
    assert gcs.texts == _sent_texts(tmp_path / "service.tlog"), "forwarded texts != texts sent"
    for sev, text in gcs.texts:
        assert text.startswith("avc: ") and len(text) <= 50, text
        assert sev in (2, 4, 6), (sev, text)
    return f, gcs


INFO, WARNING, CRITICAL = 6, 4, 2


def test_a_landing_shows_the_pilot_engagement_to_landed(fly, tmp_path: Path) -> None:
    f, gcs = _fly_watched(fly, tmp_path, scenario="paper-4")
    expect_landing(f.report, f.output)
    info = [t for s, t in gcs.texts if s == INFO]
    expected = [
        "avc: ENGAGED, APPROACH to carrier",
        "avc: DESCEND in landing cone",
        "avc: TOUCHDOWN on pad, checking",
        "avc: touchdown safe, DISARM",
        "avc: LANDED on carrier, disarmed",
    ]
    seq = [t for t in info if t in expected]
    crit = [t for s, t in gcs.texts if s == CRITICAL]
    if not f.report["failsafes"]:  # the nominal landing: exactly these, nothing critical
        assert seq == expected, gcs.texts
        assert not crit, gcs.texts
    else:  # a go-around on the way (a busy computer): each failsafe said, then the landing again
        counted = sum(int(t.rsplit("(x", 1)[1][:-1]) if t.endswith(")") and "(x" in t else 1 for t in crit)
        assert counted == len(f.report["failsafes"]), (gcs.texts, f.report["failsafes"])
        assert "avc: APPROACH again after go-around" in info, gcs.texts
        last = len(seq) - 1 - seq[::-1].index("avc: DESCEND in landing cone")
        assert seq[0] == expected[0] and seq[last:] == expected[1:], gcs.texts
    # the touchdown figures the pilot reads are the service's own
    td = [t for t in info if t.startswith("avc: touchdown ") and "off centre" in t]
    assert len(td) == 1 and f"{f.report['touchdown_error_m']:.2f}m" in td[0], (
        td,
        f.report["touchdown_error_m"],
    )
    # distance to the pad plotted at ~2 Hz, down to the pad at the end
    dpad = [v for n, v in gcs.values if n == "avc_dpad"]
    assert len(dpad) >= 2 * 5, len(dpad)
    assert max(dpad) > 1.0 and min(dpad) < 0.3, (max(dpad), min(dpad))
    assert len([v for n, v in gcs.values if n == "avc_vrel"]) == len(dpad)


def test_a_failsafe_shows_its_critical_text_with_the_reason(fly, tmp_path: Path) -> None:
    """Carrier telemetry cut for 1.5 s during the approach: ABORT -> GO-AROUND, then a landing."""
    f, gcs = _fly_watched(fly, tmp_path, proxy_args=["--cut-carrier", "0.8,1.5"], timeout_s=60)
    assert "carrier_telemetry_lost" in f.failsafe_faults, f.output[-3000:]
    crit = [t for s, t in gcs.texts if s == CRITICAL]
    # one CRITICAL per failsafe in the report (a repeat of one kind within 3 s is merged: "(xN)"),
    # the first the carrier's (under load a later "no plan" failsafe has been seen too)
    counted = sum(int(t.rsplit("(x", 1)[1][:-1]) if t.endswith(")") and "(x" in t else 1 for t in crit)
    assert counted == len(f.report["failsafes"]), (gcs.texts, f.report["failsafes"])
    text = crit[0]
    assert text.startswith("avc: ABORT carrier lost ") and text.endswith("s -> GO-AROUND 1/1"), text
    age_s = float(text.split("carrier lost ")[1].split("s ")[0])
    assert 0.5 <= age_s < 1.5, text  # past the 0.5 s watchdog, within the cut
    if f.report["final_state"] == "landed":
        info = [t for s, t in gcs.texts if s == INFO]
        assert (
            "avc: APPROACH again after go-around" in info and info[-1] == "avc: LANDED on carrier, disarmed"
        )


@pytest.mark.timeout(240)
def test_check_reads_the_companion_links_forwarding(tmp_path: Path) -> None:
    """`avc-lander check` against the mock: MAV_1 (the Onboard instance) forwards (1, as PX4 SITL's
    links all do); after a PARAM_SET MAV_1_FORWARD 0 it warns and says how to turn it on."""
    from pymavlink.dialects.v20 import common as mavlink2

    from sitl_tests.test_check import mock, rows_named, run_check

    port = free_port()
    with mock(port, tmp_path / "mock.log") as bind:
        _rc, out, data = run_check(port, tmp_path, "--skip-planner")
        (r,) = rows_named(data, "MAV_x_FORWARD")
        assert (r["status"], r["found"]) == ("OK", "MAV_1 (TELEM2): 1"), out
        tx = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            raw = struct.unpack("<f", struct.pack("<i", 0))[0]  # PX4: int32 bytewise in the float
            s.sendto(tx.param_set_encode(1, 1, b"MAV_1_FORWARD", raw, 6).pack(tx), ("127.0.0.1", bind))
        _rc, out, data = run_check(port, tmp_path, "--skip-planner")
    (r,) = rows_named(data, "MAV_x_FORWARD")
    assert (r["status"], r["found"]) == ("WARN", "MAV_1 (TELEM2): 0"), out
    assert "param set MAV_1_FORWARD 1" in r["fix"]
    assert "MAV_x_FORWARD" in out  # printed in the table too
