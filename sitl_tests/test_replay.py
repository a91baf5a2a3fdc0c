"""``avc-lander replay`` on the recorded logs: decoding, estimation and plans; nothing is sent."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.sitl

DATA = Path(__file__).resolve().parent / "data"


def replay(log: str, tmp_path: Path, *extra: str) -> tuple[int, str, dict]:
    rep = tmp_path / "REPLAY.json"
    p = subprocess.run(
        [sys.executable, "-m", "companion.cli", "replay", str(DATA / log), "--report", str(rep), *extra],
        capture_output=True,
        text=True,
        timeout=240,
    )
    return p.returncode, p.stdout + p.stderr, json.loads(rep.read_text())


def test_replay_carrier_and_lander_plans_toward_the_carrier(tmp_path: Path) -> None:
    rc, out, r = replay("px4_sih_carrier_and_lander.tlog", tmp_path, "--max-plans", "3")
    assert rc == 0, out
    assert r["records"] == 66824
    assert r["carrier_present"] is True
    # the carrier has its own EKF origin: related to the lander's frame through global positions
    assert r["carrier_frame_sources"].get("GLOBAL_VIA_ORIGIN", 0) > 3000
    assert "LOCAL_NED" not in r["carrier_frame_sources"]
    ce = r["carrier_estimator"]
    assert ce["updates"] > 3000 and ce["residual_pos_rms_m"] < 0.2
    assert ce["prediction_error_m"]["0.5s"]["p50"] < 0.5
    assert r["plans"] == 3 and r["plan_ms"]["p50"] > 0
    assert sum(r["plan_status"].values()) == 3
    assert r["messages"]["2:GLOBAL_POSITION_INT"] == 3702
    assert r["decoder"]["bad_crc"] == 0
    # the service's guidance core ran on the log: carrier estimate -> READY (it streams hold
    # setpoints while the vehicle is armed and airborne: computed, none sent)
    g = r["guidance"]
    assert [m["to"] for m in g["mission"]][:2] == ["WAIT_CARRIER", "READY"]
    assert g["ticks"] > 1000 and g["setpoints_computed_not_sent"] > 100
    assert g["nmpc_ms"]["p50"] is not None


def test_replay_without_carrier_says_so(tmp_path: Path) -> None:
    rc, out, r = replay("px4_sih_link_loss.tlog", tmp_path)
    assert rc == 0, out
    assert "no carrier (system 2) in this log" in out
    assert r["carrier_present"] is False and r["plans"] == 0
    g = r["guidance"]  # the core waited for the carrier and never engaged
    assert g["final_state"] == "WAIT_CARRIER" and g["setpoints_computed_not_sent"] == 0


def test_replay_counts_bad_packets_of_a_foreign_autopilot_log(tmp_path: Path) -> None:
    rc, out, r = replay("dronekit_arducopter_flight.tlog", tmp_path)
    assert rc == 0, out
    assert r["rejected"]["bad_crc"] == 1314  # ArduPilot-dialect message 142 (see the data README)
    assert r["carrier_present"] is False
