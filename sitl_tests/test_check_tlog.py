"""`avc-lander check --connect LOG.tlog` on the real recorded logs (PX4 SITL SIH; an ArduCopter
flight): link rows computed from the replay and recomputed here independently with pymavlink."""

from __future__ import annotations

from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mav_link.tlog import iter_tlog
from sitl_tests.test_check import REPO, rows_named, run_check_args

DATA = REPO / "sitl_tests" / "data"


def independent_rate_hz(path: Path, sysid: int, msg_type: str) -> float:
    """Packets of msg_type from (sysid, component 1) / (last record time - that component's first
    packet)."""
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    first: float | None = None
    last = 0.0
    n = 0
    for rec in iter_tlog(path):
        last = rec.t_s
        try:
            msgs = mav.parse_buffer(rec.data) or []
        except Exception:
            continue
        for m in msgs:
            if m.get_type() == "BAD_DATA" or m.get_srcSystem() != sysid or m.get_srcComponent() != 1:
                continue
            if first is None:
                first = rec.t_s
            if m.get_type() == msg_type:
                n += 1
    assert first is not None
    return n / (last - first)


def found_hz(row: dict) -> float:
    return float(row["found"].split()[0])


@pytest.mark.timeout(180)
def test_px4_two_vehicle_log_passes(tmp_path: Path) -> None:
    log = DATA / "px4_sih_carrier_and_lander.tlog"
    rc, out, data = run_check_args(tmp_path, "--connect", str(log), "--skip-planner")
    assert rc == 0, out
    att = rows_named(data, "vehicle attitude rate")[0]
    pos = rows_named(data, "vehicle position rate")[0]
    car = rows_named(data, "carrier position rate")[0]
    assert "(ATTITUDE)" in att["found"] and "(LOCAL_POSITION_NED)" in pos["found"]
    assert found_hz(att) == pytest.approx(independent_rate_hz(log, 1, "ATTITUDE"), abs=0.05)
    assert found_hz(pos) == pytest.approx(independent_rate_hz(log, 1, "LOCAL_POSITION_NED"), abs=0.05)
    assert found_hz(car) == pytest.approx(independent_rate_hz(log, 2, "GLOBAL_POSITION_INT"), abs=0.05)
    # the log's README: ATTITUDE ~96 Hz, LOCAL_POSITION_NED ~29 Hz on each onboard link
    assert 90.0 < found_hz(att) <= 100.0 and 25.0 < found_hz(pos) <= 30.0
    # the two EKF origins differ (README), so the carrier comes in through the global position
    assert rows_named(data, "carrier in vehicle frame")[0]["found"] == "GLOBAL_VIA_ORIGIN"
    for sid in (1, 2):
        assert rows_named(data, f"packet sequence (system {sid})")[0]["status"] == "OK"
    assert rows_named(data, "parameters")[0]["found"] == "not readable from a recorded log"


@pytest.mark.timeout(180)
def test_px4_single_vehicle_log_needs_no_carrier_only_when_told(tmp_path: Path) -> None:
    log = DATA / "px4_sih_offboard_attitude.tlog"
    rc, out, data = run_check_args(tmp_path, "--connect", str(log), "--skip-planner")
    assert rc == 1, out
    assert [r["name"] for r in data["rows"] if r["status"] == "FAIL"] == ["carrier HEARTBEAT (system 2)"]
    rc, out, data = run_check_args(tmp_path, "--connect", str(log), "--skip-planner", "--carrier-sysid", "0")
    assert rc == 0, out


@pytest.mark.timeout(180)
def test_ardupilot_log_is_refused(tmp_path: Path) -> None:
    log = DATA / "dronekit_arducopter_flight.tlog"
    rc, out, data = run_check_args(tmp_path, "--connect", str(log), "--skip-planner", "--carrier-sysid", "0")
    assert rc == 1, out
    hb = rows_named(data, "autopilot HEARTBEAT")[0]
    assert hb["status"] == "FAIL" and hb["found"].startswith("autopilot 3")  # MAV_AUTOPILOT_ARDUPILOTMEGA
    att = rows_named(data, "vehicle attitude rate")[0]
    assert att["status"] == "FAIL"
    assert found_hz(att) == pytest.approx(independent_rate_hz(log, 1, "ATTITUDE"), abs=0.05)
