"""``avc-lander replay`` on the recorded logs: decoding, estimation and plans; nothing is sent."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

# Not ``sitl``: a replay reads a file in log time (nothing flies in real time, no socket), so it runs
# with the numeric tests on the pytest-xdist workers. The replays whose outcome depends on plan
# timing fix it (``--compute-ms``); the others assert nothing about timing.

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


def test_replay_of_a_genuine_px4_landing_runs_the_service_core_to_the_same_touchdown(tmp_path: Path) -> None:
    """A landing the service flew on genuine PX4 SIH (both links in one tlog, sitl_tests/data/ORIGIN.md):
    replayed, the same guidance core walks the same mission states and measures the touchdown the
    service reported in flight; and that touchdown agrees with SIH's ground truth of the run."""
    import csv
    import math

    name = "px4_sih_static_landing"
    # plans answered 80 ms after they are asked for, in log time (the flown replans' p50 was 80 ms):
    # with their measured compute time, four busy processes beside it made them late and the
    # replayed core went to HOLD where the flight had landed
    rc, out, r = replay(
        f"{name}.tlog",
        tmp_path,
        "--config",
        str(DATA / f"{name}.service.toml"),
        "--max-plans",
        "4",
        "--compute-ms",
        "80",
    )
    assert rc == 0, out
    assert r["carrier_present"] is True
    # both EKFs on external vision in one frame: the carrier's own local position is used as is,
    # once both origins are heard (before, its global position through the lander's home: 37 of
    # 777 samples in this recording)
    src = r["carrier_frame_sources"]
    assert set(src) <= {"LOCAL_NED", "GLOBAL_VIA_HOME"} and src["LOCAL_NED"] >= 0.9 * sum(src.values()), src
    assert r["plans"] == 4 and r["plan_status"].get("converged", 0) >= 3
    flown = json.loads((DATA / f"{name}.report.json").read_text())
    g = r["guidance"]
    flown_path = [e["state"] for e in flown["event_log"] if e["kind"] == "transition"]
    replay_path = [e["state"] for e in g["event_log"] if e["kind"] == "transition"]
    assert replay_path == flown_path, (replay_path, flown_path)
    assert flown_path[-4:] == ["DESCEND", "TOUCHDOWN", "DISARM", "LANDED"]
    assert g["final_state"] == flown["final_state"] == "landed"
    assert g["setpoints_computed_not_sent"] > 300
    assert abs(g["touchdown_error_m"] - flown["touchdown_error_m"]) < 0.01
    assert abs(g["touchdown_relative_speed_mps"] - flown["touchdown_relative_speed_mps"]) < 0.05
    # independent: SIH's truth at the end (NED, lander's home) puts the lander this far from the pad
    last: dict[str, list[float]] = {}
    with (DATA / f"{name}_truth.csv").open() as f:
        for row in csv.DictReader(f):
            last[row["vehicle"]] = [float(row["n_m"]), float(row["e_m"]), float(row["d_m"])]
    truth_err = math.hypot(last["lander"][0] - last["carrier"][0], last["lander"][1] - last["carrier"][1])
    assert abs(truth_err - g["touchdown_error_m"]) < 0.06, (truth_err, g["touchdown_error_m"])
    assert abs(last["lander"][2] - last["carrier"][2]) < 0.1  # on the carrier's ground
