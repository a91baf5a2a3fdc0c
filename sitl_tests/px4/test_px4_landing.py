"""The service against genuine PX4 SITL (SIH quadx), judged on SIH's ground truth (issue 9).

Each test starts two fresh PX4 instances (lander, carrier), so they run one at a time (~1 min each).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from types import ModuleType

import pytest

pytestmark = [pytest.mark.sitl, pytest.mark.px4, pytest.mark.slow, pytest.mark.timeout(240)]


def _say(res: object, tmp: Path) -> str:
    text = json.dumps(res.to_json(), indent=1)  # type: ignore[attr-defined]
    (tmp / "RESULT.json").write_text(text)
    return text


def test_static_carrier_on_the_ground_lands_on_the_pad(
    px4: ModuleType, px4_build: Path, tmp_path: Path
) -> None:
    res = px4.fly_static(px4_build, tmp_path / "run")
    why = _say(res, tmp_path)
    assert res.report.get("final_state") == "landed", why
    assert res.touchdown_error_m is not None and res.touchdown_error_m <= 0.10, why
    assert res.lander_height_above_pad_m is not None and abs(res.lander_height_above_pad_m) < 0.15, why
    assert not res.lander_armed, why
    assert res.max_tilt_deg < 40.0, why


def test_rehearsal_on_a_circling_carrier_holds_above_its_pad(
    px4: ModuleType, px4_build: Path, tmp_path: Path
) -> None:
    """SIH vehicles never touch: on the carrier flying a 1 m/s circle the landing is a rehearsal
    (mission.rehearsal_clearance_m 0.5 m): station keeping on SIH's truth <= 0.10 m RMS over 5 s,
    never near the carrier, and the lander ends in PX4's HOLD in the air."""
    res = px4.fly_rehearsal(px4_build, tmp_path / "run")
    why = _say(res, tmp_path)
    assert res.report.get("final_state") == "rehearsed", why
    assert res.rehearsal_window_s is not None and res.rehearsal_window_s >= 4.9, why
    assert res.rehearsal_truth_rms_m is not None and res.rehearsal_truth_rms_m <= 0.10, why
    assert res.closest_above_carrier_m is not None and res.closest_above_carrier_m > 0.25, why
    assert res.lander_mode == (px4.PX4_MAIN_AUTO, px4.PX4_SUB_LOITER) and res.lander_armed, why
    assert res.impact_speed_mps is None, why  # never within 0.3 m of the ground
    assert res.max_tilt_deg < 40.0, why


def test_service_killed_mid_approach_px4_failsafe_takes_over(
    px4: ModuleType, px4_build: Path, tmp_path: Path
) -> None:
    """PX4 holds the last setpoint ~1 s, then its offboard-loss failsafe flies the vehicle (HOLD or
    RTL without RC, depending on parameters): within 2.5 s of the kill it is in an AUTO mode, never
    back in OFFBOARD, and it ends holding in the air or landed and disarmed, never in a hard impact."""
    res = px4.fly(px4_build, tmp_path / "run", "kill")
    why = _say(res, tmp_path)
    assert res.fault_s is not None, why
    after = [m for m in res.lander_modes if m[0] > res.fault_s]
    assert after and after[0][1] == px4.PX4_MAIN_AUTO and after[0][0] - res.fault_s < 2.5, why
    # never back in OFFBOARD while armed (after a disarm PX4's heartbeat may say OFFBOARD again:
    # measured, PX4-SITL.md)
    assert all(m[1] != px4.PX4_MAIN_OFFBOARD for m in after if m[3]), why
    holding = res.lander_armed and res.lander_mode == (px4.PX4_MAIN_AUTO, px4.PX4_SUB_LOITER)
    assert holding or not res.lander_armed, why
    assert res.impact_speed_mps is None or res.impact_speed_mps < 1.5, why
    assert res.max_tilt_deg < 40.0, why


@pytest.mark.parametrize("case", ["carrier-cut", "pilot-hold"])
def test_fault_ends_with_px4_holding_in_the_air(
    px4: ModuleType, px4_build: Path, tmp_path: Path, case: str
) -> None:
    res = px4.fly(px4_build, tmp_path / "run", case)
    why = _say(res, tmp_path)
    assert res.report.get("final_state") in ("holding", "aborted"), why
    assert res.lander_mode == (px4.PX4_MAIN_AUTO, px4.PX4_SUB_LOITER), why
    assert res.lander_armed, why
    assert res.impact_speed_mps is None, why  # never within 0.3 m of the ground
    assert res.max_tilt_deg < 40.0, why


def test_check_passes_against_the_two_sih_instances(px4: ModuleType, px4_build: Path, tmp_path: Path) -> None:
    """Issue "Land on genuine PX4": `avc-lander check --connect ... --carrier-connect ...` against
    PX4's standard two-instance layout (lander on 14540, carrier on 14541, both on the ground) exits
    0, the carrier's rows measured on its own link."""
    import subprocess
    import sys

    work = tmp_path / "run"
    _scen, cfg = px4.write_inputs(work)
    out_json = work / "CHECK.json"
    with px4.px4_pair(px4_build, work, vision=True):
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "companion.cli",
                "check",
                "--connect",
                "udpin://127.0.0.1:14540",
                "--carrier-connect",
                "udpin://127.0.0.1:14541",
                "--carrier-sysid",
                "2",
                "--config",
                str(cfg),
                "--skip-planner",
                "--json",
                str(out_json),
            ],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=px4.REPO,
        )
    (tmp_path / "CHECK.txt").write_text(r.stdout + r.stderr)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = {row["name"]: row for row in json.loads(out_json.read_text())["rows"]}
    assert rows["carrier HEARTBEAT (system 2)"]["status"] == "OK", r.stdout
    assert rows["autopilot HEARTBEAT (system 1)"]["status"] == "OK", r.stdout
    # nothing false: no warning, no fix for hardware SITL does not have (MAV_x_CONFIG, TELEM ports);
    # the host's CPU load may warn only when it is true (two PX4 instances and the harness run on
    # this 2-core machine beside the check: a load average above 2 is a fact, not a false alarm)
    warned = [n for n, row in rows.items() if row["status"] not in ("OK", "INFO")]
    if "CPU load" in warned:
        load_now = os.getloadavg()[0] / (os.cpu_count() or 1)
        assert load_now > 0.7, (rows["CPU load"], load_now)  # the 1-min average decays slowly
        warned.remove("CPU load")
    assert warned == [], r.stdout
    for name in ("onboard link (MAV_x_MODE/CONFIG)", "companion messages to the GCS (MAV_x_FORWARD)"):
        assert "PX4 SITL" in rows[name]["found"] and not rows[name]["fix"], rows[name]
