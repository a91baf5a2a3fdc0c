"""What the pilot sees (issue 15): a pymavlink client on the mock's GCS link (as QGroundControl on
PX4's, the companion's messages forwarded by the autopilot) receives the service's STATUSTEXT
sequence from engagement to LANDED; the texts match what the service's own .tlog says it sent.
The CRITICAL text of a failsafe with its reason is checked on a virtual flight
(``test_failsafes_virtual.py``), from the bytes the core's messenger sent."""

from __future__ import annotations

import socket
import struct
from pathlib import Path

import pytest

from sitl_tests.conftest import WatchedFlight, expect_landing, free_port
from sitl_tests.pilot_texts import assert_landing_texts

pytestmark = pytest.mark.sitl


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


def test_a_landing_shows_the_pilot_engagement_to_landed(paper4_watched: WatchedFlight) -> None:
    """The paper-4 landing (shared with test_service.py): the texts reach the ground station
    through the autopilot's forwarding as the service's tlog says it sent them, in order; the
    distance to the pad is plotted at ~2 Hz. (A failsafe's CRITICAL text, with its reason, is
    checked in virtual time: test_failsafes_virtual.py's carrier cut.)"""
    w = paper4_watched
    f, gcs = w.flight, w.gcs
    expect_landing(f.report, f.output)
    assert gcs.autopilot_heartbeats >= 3, "the GCS link carried no vehicle heartbeat"
    assert gcs.texts == _sent_texts(w.tlog), "forwarded texts != texts sent"
    assert_landing_texts(gcs.texts, f.report)
    dpad = [v for n, v in gcs.values if n == "avc_dpad"]
    assert len(dpad) >= 2 * 5, len(dpad)
    assert max(dpad) > 1.0 and min(dpad) < 0.3, (max(dpad), min(dpad))
    assert len([v for n, v in gcs.values if n == "avc_vrel"]) == len(dpad)


@pytest.mark.timeout(240)
@pytest.mark.shares_cores  # a link check, no flight: with the numeric tests (conftest.py)
def test_check_reads_the_companion_links_forwarding(tmp_path: Path) -> None:
    """`avc-lander check` against the mock: MAV_1 (the Onboard instance) forwards (1, as PX4 SITL's
    links all do); after a PARAM_SET MAV_1_FORWARD 0 it warns and says how to turn it on."""
    from pymavlink.dialects.v20 import common as mavlink2

    from sitl_tests.test_check import SHORT_LISTEN, mock, rows_named, run_check

    port = free_port()
    with mock(port, tmp_path / "mock.log") as bind:
        _rc, out, data = run_check(port, tmp_path, "--skip-planner", *SHORT_LISTEN)
        (r,) = rows_named(data, "MAV_x_FORWARD")
        assert (r["status"], r["found"]) == ("OK", "MAV_1 (TELEM2): 1"), out
        tx = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            raw = struct.unpack("<f", struct.pack("<i", 0))[0]  # PX4: int32 bytewise in the float
            s.sendto(tx.param_set_encode(1, 1, b"MAV_1_FORWARD", raw, 6).pack(tx), ("127.0.0.1", bind))
        _rc, out, data = run_check(port, tmp_path, "--skip-planner", *SHORT_LISTEN)
    (r,) = rows_named(data, "MAV_x_FORWARD")
    assert (r["status"], r["found"]) == ("WARN", "MAV_1 (TELEM2): 0"), out
    assert "param set MAV_1_FORWARD 1" in r["fix"]
    assert "MAV_x_FORWARD" in out  # printed in the table too
