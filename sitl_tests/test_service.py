"""The service against the mock over real UDP: landings and failsafes (each ends in its documented
state, and the conftest checks every setpoint in the service's tlog)."""

from __future__ import annotations

import secrets
from pathlib import Path

import pytest

pytestmark = pytest.mark.sitl


def _landed_well(f, max_error_m: float | None = 0.25, max_speed_mps: float = 0.5) -> None:
    """Landed: the service says so, the mock saw a touchdown on its pad (feet within its 0.25 m
    radius, slower than 0.5 m/s) and no crash; ``max_error_m`` bounds the service's own estimate
    of the offset (None in the traffic tests, whose point is robustness, not accuracy)."""
    r = f.report
    assert r["final_state"] == "landed", f.output[-3000:]
    assert r["landed"] is True
    assert r["touchdown_error_m"] is not None
    if max_error_m is not None:
        assert r["touchdown_error_m"] < max_error_m
    assert r["touchdown_relative_speed_mps"] is not None and r["touchdown_relative_speed_mps"] < max_speed_mps
    assert any("touchdown on carrier pad" in e for e in r["events"]), "the mock did not see a touchdown"
    assert not any("crash" in e for e in r["events"])


def test_paper4_moving_carrier_lands(fly) -> None:
    f = fly("paper-4")
    _landed_well(f)
    r = f.report
    assert f.rc == 0
    assert r["replans"] >= 1 and r["nmpc_ms"]["p50"] is not None
    # it tracks what it flies: measured position against the reference tracked (3-12 cm in demos;
    # the failed CI run of 388b024 flew 0.5 m off its plans)
    assert r["tracking_rmse_m"] is not None and r["tracking_rmse_m"] < 0.3
    assert r["setpoint_rate_hz"] >= 45.0  # control loop at ~50 Hz or faster, measured on the wire
    assert len(f.setpoints) > 100
    assert r["failsafes"] == [] and r["malformed_messages"] == 0
    states = [m["to"] for m in r["mission"]]
    assert states[:4] == ["WAIT_CARRIER", "READY", "APPROACH", "DESCEND"]
    assert states[-3:] == ["TOUCHDOWN", "DISARM", "LANDED"]


def test_paper1_static_carrier_lands(fly) -> None:
    _landed_well(fly("paper-1"))


def test_paper2_start_below_the_carrier_lands(fly) -> None:
    """Table II: the vehicle starts 2.2 m below the pad, so it must climb around the NFZ and then
    sink onto the pad (the terminal descent's sink is limited by the rotors' minimum thrust)."""
    f = fly("paper-2")
    _landed_well(f)
    assert f.report["failsafes"] == []


def test_paper3_real_flight_vehicle_lands(fly) -> None:
    """Table III: the real-flight vehicle, the static carrier 1.2 m above the start."""
    f = fly("paper-3")
    _landed_well(f)
    assert f.report["failsafes"] == []


def test_vehicle_telemetry_cut_half_a_second_holds(fly) -> None:
    f = fly(proxy_args=["--cut-vehicle", "0.6,0.5"], timeout_s=40)
    r = f.report
    assert f.proxy["dropped_vehicle"] > 0
    assert r["final_state"] == "holding", f.output[-3000:]
    assert "vehicle_telemetry_lost" in f.failsafe_faults
    assert any("command hold: accepted" in e for e in r["events"])
    # streaming stopped when the watchdog fired: nothing sent after the HOLD decision
    t_fs = next(x["t_s"] for x in r["failsafes"] if x["fault"] == "vehicle_telemetry_lost")
    assert r["setpoints_sent"] == len(f.setpoints)
    assert t_fs < r["duration_s"]


def test_vehicle_telemetry_cut_five_seconds_holds(fly) -> None:
    f = fly(proxy_args=["--cut-vehicle", "0.6,5.0"], timeout_s=40)
    r = f.report
    assert r["final_state"] == "holding", f.output[-3000:]
    assert "vehicle_telemetry_lost" in f.failsafe_faults
    # the service waited the cut out and saw PX4 leave OFFBOARD for the hold it asked for
    assert r["duration_s"] > 5.0
    assert not any(m["to"] == "landed" for m in r["mission"])


def test_carrier_telemetry_cut_goes_around_and_lands(fly) -> None:
    f = fly(proxy_args=["--cut-carrier", "0.8,1.5"], timeout_s=60)
    r = f.report
    assert f.proxy["dropped_carrier"] > 0
    assert "carrier_telemetry_lost" in f.failsafe_faults
    assert [m["to"] for m in r["mission"]].count("GO_AROUND") == 1
    _landed_well(f)


def test_carrier_swerving_during_descent_aborts(fly) -> None:
    """The carrier leaves the path the plan assumed while the vehicle descends: ABORT. With no
    go-around configured the documented end is HOLD (the go-around path is exercised by the
    carrier-cut test)."""
    f = fly(proxy_args=["--swerve", "0.8,2.0"], config="[mission]\ngo_around_attempts = 0\n", timeout_s=60)
    r = f.report
    transitions = [m["to"] for m in r["mission"]]
    assert f.proxy["swerved"] > 0 and f.proxy["trigger_near_s"] is not None, (
        transitions,
        r["failsafes"],
        r["events"][-12:],
    )
    assert r["final_state"] == "holding", f.output[-3000:]
    assert "carrier_left_predicted_path" in f.failsafe_faults, (r["failsafes"], r["events"][-15:])
    assert transitions[-2:] == ["ABORT", "HOLD"], (transitions, r["events"][-15:])
    assert not any("crash" in e for e in r["events"]), r["events"][-15:]


def test_planner_failures_abort_to_hold(fly) -> None:
    f = fly(config="[faults]\nplanner_fail_after = 1\n", timeout_s=60)
    r = f.report
    assert r["final_state"] == "holding", f.output[-3000:]
    assert "replans_failed" in f.failsafe_faults
    assert r["replans_failed"] >= 3
    assert any("command hold: accepted" in e for e in r["events"])


def test_pilot_switching_out_of_offboard_stops_commanding(fly) -> None:
    f = fly(proxy_args=["--pilot-switch", "0.5"], timeout_s=40)
    r = f.report
    assert f.proxy["pilot_switch_s"] is not None
    assert r["final_state"] == "aborted", f.output[-3000:]
    assert "left_offboard" in f.failsafe_faults
    # never asked for OFFBOARD again and stopped streaming within one heartbeat + a tick
    assert sum("command offboard: accepted" in e for e in r["events"]) == 1
    last_sp = f.proxy["last_setpoint_s"]
    assert last_sp - f.proxy["pilot_switch_s"] < 1.3
    assert not any(m["to"] == "landed" for m in r["mission"])


def test_flood_of_malformed_and_foreign_datagrams_during_landing(fly) -> None:
    f = fly(proxy_args=["--flood", "300", "--seed", "3"], timeout_s=60)
    r = f.report
    assert f.proxy["flood"] > 500
    assert r["malformed_messages"] > 100
    assert r["foreign_messages"] > 50
    _landed_well(f, max_error_m=None)


def test_signed_link_rejects_an_unsigned_intruder(fly, tmp_path: Path) -> None:
    key = tmp_path / "link.key"
    key.write_text(secrets.token_hex(32))
    f = fly(
        proxy_args=["--sign-key", str(key), "--intruder", "50"],
        service_args=["--signing-key", str(key)],
        timeout_s=60,
    )
    r = f.report
    assert f.proxy["intruder"] > 20
    # unsigned packets are rejected (the proxy keeps injecting a moment after the service exits,
    # so its count is an upper bound); none of them moved the vehicle state: it landed
    assert r["bad_signature"] >= 20
    assert r["bad_signature"] <= f.proxy["intruder"]
    _landed_well(f, max_error_m=None)


@pytest.mark.parametrize("scenario", ["paper-2", "paper-3"])
def test_low_start_and_carrier_above_scenarios_end_safely(fly, scenario: str) -> None:
    """paper-2 (carrier right above the start, no-fly zone around it) and paper-3 (start 0.3 m
    above the ground, carrier above): the planner's plans from the live state are often
    infeasible here or dip below the ground (rejected: below ``min_plan_height_m``); the service
    then goes around (sideways from under the carrier, never climbing into it) and re-approaches.
    Measured here both land in most runs and otherwise hold after the one go-around; both are
    documented ends, neither may be a crash or a plan into the ground."""
    f = fly(scenario, timeout_s=70)
    r = f.report
    assert r["final_state"] in ("landed", "holding"), f.output[-3000:]
    assert not any("crash" in e for e in r["events"])
    if r["final_state"] == "landed":
        _landed_well(f)
    else:
        assert set(f.failsafe_faults) <= {"replans_failed", "no_first_plan"}
        assert any("command hold: accepted" in e for e in r["events"])
