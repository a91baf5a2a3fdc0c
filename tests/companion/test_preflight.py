"""Preflight rules (companion.preflight) on hand-made observations: every threshold both ways."""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest

from companion import preflight as pf
from planning.model import QuadrotorParams

EXP = pf.Expectations()
GOOD_PARAMS: dict[str, float] = {
    "MAV_SYS_ID": 1,
    "COM_OF_LOSS_T": 1.0,
    "COM_OBL_RC_ACT": 5,
    "MPC_THR_HOVER": 0.5,
    "MAV_1_CONFIG": 102,
    "MAV_1_MODE": 2,
    "MAV_FWDEXTSP": 1,
    "MC_ROLLRATE_MAX": 220.0,
    "MC_PITCHRATE_MAX": 220.0,
    "MC_YAWRATE_MAX": 200.0,
    "COM_RCL_EXCEPT": 4,
    "COM_DISARM_LAND": 2.0,
    "MC_ROLL_P": 4.0,
    "MC_PITCH_P": 4.0,
}


def row(rows: list[pf.CheckRow], name_part: str) -> pf.CheckRow:
    hits = [r for r in rows if name_part in r.name]
    assert len(hits) == 1, (name_part, [r.name for r in rows])
    return hits[0]


def with_param(name: str, value: float) -> dict[str, float]:
    return {**GOOD_PARAMS, name: value}


# ------------------------------------------------------------------------------------- params


def test_good_params_pass() -> None:
    rows = pf.check_params(GOOD_PARAMS, EXP)
    assert pf.flight_ok(rows)
    assert all(r.status in (pf.Status.OK, pf.Status.INFO) for r in rows)


@pytest.mark.parametrize(
    ("value", "status"),
    [(0.1, "FAIL"), (0.2, "OK"), (1.0, "OK"), (1.5, "WARN"), (2.0, "WARN"), (2.5, "FAIL"), (0.0, "FAIL")],
)
def test_offboard_loss_timeout(value: float, status: str) -> None:
    r = row(pf.check_params(with_param("COM_OF_LOSS_T", value), EXP), "COM_OF_LOSS_T")
    assert r.status.value == status
    assert r.found == f"{value:.2f} s"
    if status != "OK":
        assert "COM_OF_LOSS_T" in r.fix


def test_offboard_loss_timeout_longer_than_the_service_makes_its_setpoints_safe_to_hold_warns() -> None:
    """limits.hold_s = 0.8: PX4 may hold a setpoint at most 0.6 s (the link's 0.2 s apart), so its
    default 1.0 s is a warning naming both; with the envelope off the plain 0.2..1.0 range holds."""
    short = dataclasses.replace(EXP, hold_s=0.8)
    r = row(pf.check_params(with_param("COM_OF_LOSS_T", 1.0), short), "COM_OF_LOSS_T")
    assert r.status.value == "WARN" and r.expected == "0.2 .. 0.60 s"
    assert "param set COM_OF_LOSS_T 0.6" in r.fix and "limits.hold_s" in r.fix
    assert row(pf.check_params(with_param("COM_OF_LOSS_T", 0.5), short), "COM_OF_LOSS_T").status.value == "OK"
    off = dataclasses.replace(EXP, hold_s=0.0)
    assert row(pf.check_params(with_param("COM_OF_LOSS_T", 1.0), off), "COM_OF_LOSS_T").status.value == "OK"


@pytest.mark.parametrize(
    ("action", "status"),
    [
        (0, "OK"),
        (5, "OK"),
        (1, "WARN"),
        (2, "WARN"),
        (3, "WARN"),
        (4, "FAIL"),
        (6, "FAIL"),
        (7, "FAIL"),
        (42, "FAIL"),
    ],
)
def test_offboard_loss_action(action: int, status: str) -> None:
    r = row(pf.check_params(with_param("COM_OBL_RC_ACT", action), EXP), "COM_OBL_RC_ACT")
    assert r.status.value == status
    if action == 4:
        assert "Land" in r.found and "carrier" in r.fix


@pytest.mark.parametrize(("hover", "status"), [(0.5, "OK"), (0.54, "OK"), (0.43, "WARN"), (0.65, "FAIL")])
def test_hover_thrust_against_mpc_thr_hover(hover: float, status: str) -> None:
    exp = dataclasses.replace(EXP, hover_thrust_normalized=hover)
    r = row(pf.check_params(GOOD_PARAMS, exp), "MPC_THR_HOVER")
    assert r.status.value == status
    if status == "FAIL":
        # the fix names the value to configure and the size of the error, independently computed
        assert "hover_thrust_normalized = 0.50" in r.fix
        acc = 9.81 * abs(hover - 0.5) / 0.5
        assert f"~{acc:.1f} m/s^2" in r.fix


@pytest.mark.parametrize(("gain", "status"), [(4.0, "OK"), (4.3, "OK"), (6.5, "WARN"), (3.0, "WARN")])
def test_attitude_gain_against_the_configured_lead(gain: float, status: str) -> None:
    """The attitude setpoint leads by 1 / vehicle.attitude_p_gain: PX4's MC_ROLL_P / MC_PITCH_P
    more than 10 % from it is a WARN whose fix names the value to configure."""
    rows = pf.check_params({**GOOD_PARAMS, "MC_ROLL_P": gain, "MC_PITCH_P": gain}, EXP)
    for name in ("MC_ROLL_P vs", "MC_PITCH_P vs"):
        r = row(rows, name)
        assert r.status.value == status, r
        assert r.found == f"{gain:.2f} (config 4.00)"
        if status == "WARN":
            assert f"vehicle.attitude_p_gain = {gain:.2f}" in r.fix
    assert pf.flight_ok(rows)  # it flies, less precisely: never a FAIL


def test_missing_required_param_fails_missing_optional_is_info() -> None:
    params = {k: v for k, v in GOOD_PARAMS.items() if k not in ("MPC_THR_HOVER", "MAV_FWDEXTSP")}
    rows = pf.check_params(params, EXP)
    assert row(rows, "MPC_THR_HOVER").status is pf.Status.FAIL
    assert not [r for r in rows if "MAV_FWDEXTSP" in r.name]  # optional: simply not shown
    assert not pf.flight_ok(rows)


def test_system_id_mismatch_blocks() -> None:
    r = row(pf.check_params(with_param("MAV_SYS_ID", 7), EXP), "MAV_SYS_ID")
    assert r.status is pf.Status.FAIL and r.found == "7"


def test_onboard_link_instances() -> None:
    rows = pf.check_params(with_param("MAV_1_MODE", 0), EXP)  # Normal instead of Onboard
    r = row(rows, "onboard link")
    assert r.status is pf.Status.WARN and "TELEM2/Normal" in r.found
    # another instance in Onboard mode is fine
    params = {**with_param("MAV_1_MODE", 0), "MAV_2_CONFIG": 103, "MAV_2_MODE": 2}
    assert row(pf.check_params(params, EXP), "onboard link").status is pf.Status.OK
    # Onboard but disabled instance does not count
    params = {**GOOD_PARAMS, "MAV_1_CONFIG": 0}
    assert row(pf.check_params(params, EXP), "onboard link").status is pf.Status.WARN


def test_rate_limits_against_planner_body_rate() -> None:
    exp = dataclasses.replace(EXP, vehicle=QuadrotorParams(body_rate_max_radps=2.0))  # 114.6 deg/s
    rows = pf.check_params(with_param("MC_ROLLRATE_MAX", 100.0), exp)
    assert row(rows, "MC_ROLLRATE_MAX").status is pf.Status.FAIL
    assert row(rows, "MC_PITCHRATE_MAX").status is pf.Status.OK
    rows = pf.check_params(with_param("MC_YAWRATE_MAX", 100.0), exp)
    assert row(rows, "MC_YAWRATE_MAX").status is pf.Status.WARN  # yaw: not blocking


def test_external_setpoints_off_blocks() -> None:
    assert row(pf.check_params(with_param("MAV_FWDEXTSP", 0), EXP), "MAV_FWDEXTSP").status is pf.Status.FAIL


@pytest.mark.parametrize(
    ("ptype", "fmt", "value"),
    [(6, "<i", 102), (6, "<i", -3), (5, "<I", 4000000000), (1, "<B", 200), (4, "<h", -2)],
)
def test_param_bytewise_decoding(ptype: int, fmt: str, value: int) -> None:
    raw = struct.pack(fmt, value).ljust(4, b"\x00")
    wire = struct.unpack("<f", raw)[0]
    assert pf.decode_param_value(wire, ptype) == value


def test_real32_param_passes_through() -> None:
    assert pf.decode_param_value(0.4375, 9) == 0.4375


# ------------------------------------------------------------------------------------- link


def monitor(
    *,
    vehicle_hz: dict[str, float],
    carrier_hz: dict[str, float] | None = None,
    duration_s: float = 4.0,
    signed: bool = False,
    autopilot: int = 12,
) -> pf.LinkMonitor:
    """A monitor fed with evenly spaced messages at the given rates (receive clock from 100 s)."""
    mon = pf.LinkMonitor()
    t0 = 100.0
    for sysid, rates in ((1, vehicle_hz), (2, carrier_hz or {})):
        for mtype, hz in rates.items():
            n = round(hz * duration_s)
            for k in range(n):
                t = t0 + k / hz
                mon.on_message(sysid, 1, mtype, t, signed)
                if mtype == "HEARTBEAT":
                    mon.on_heartbeat(pf.Heartbeat(sysid, 1, 2, autopilot if sysid == 1 else 12, 0, 0, t))
    mon.finish(t0 + duration_s)
    return mon


FACTS = pf.StateFacts(vehicle_has_kinematics=True, carrier_frame_source="LOCAL_NED", decoded=1000)
PX4_HZ = {"HEARTBEAT": 1.0, "ATTITUDE": 100.0, "LOCAL_POSITION_NED": 30.0, "EXTENDED_SYS_STATE": 5.0}
CARRIER_HZ = {"HEARTBEAT": 1.0, "LOCAL_POSITION_NED": 30.0}


def test_link_good() -> None:
    mon = monitor(vehicle_hz=PX4_HZ, carrier_hz=CARRIER_HZ)
    rows = pf.check_link(mon, FACTS, EXP, 4.0)
    assert pf.flight_ok(rows), pf.format_table(rows)
    r = row(rows, "vehicle position rate")
    assert r.status is pf.Status.OK and r.found.startswith("30.0 Hz (LOCAL_POSITION_NED)")
    assert row(rows, "vehicle attitude rate").found.startswith("100.0 Hz")


@pytest.mark.parametrize(("hz", "status"), [(30.0, "OK"), (15.0, "WARN"), (4.0, "FAIL")])
def test_position_rate_thresholds(hz: float, status: str) -> None:
    mon = monitor(vehicle_hz={**PX4_HZ, "LOCAL_POSITION_NED": hz}, carrier_hz=CARRIER_HZ)
    assert row(pf.check_link(mon, FACTS, EXP, 4.0), "vehicle position rate").status.value == status


def test_attitude_rate_takes_the_best_source() -> None:
    rates = {"HEARTBEAT": 1.0, "ATTITUDE_QUATERNION": 10.0, "LOCAL_POSITION_NED": 30.0}
    mon = monitor(vehicle_hz=rates, carrier_hz=CARRIER_HZ)
    r = row(pf.check_link(mon, FACTS, EXP, 4.0), "vehicle attitude rate")
    assert r.status is pf.Status.WARN and "ATTITUDE_QUATERNION" in r.found


def test_no_autopilot_heartbeat_blocks_and_names_what_was_seen() -> None:
    mon = monitor(vehicle_hz={}, carrier_hz=CARRIER_HZ)
    rows = pf.check_link(mon, pf.StateFacts(), EXP, 10.0)
    r = row(rows, "autopilot HEARTBEAT")
    assert r.status is pf.Status.FAIL and "systems seen: 2" in r.found and "10.0 s" in r.found


def test_non_px4_autopilot_blocks() -> None:
    mon = monitor(vehicle_hz=PX4_HZ, carrier_hz=CARRIER_HZ, autopilot=3)  # ArduPilot
    assert row(pf.check_link(mon, FACTS, EXP, 4.0), "autopilot HEARTBEAT").status is pf.Status.FAIL


def test_carrier_missing_and_unplaceable() -> None:
    mon = monitor(vehicle_hz=PX4_HZ)
    r = row(pf.check_link(mon, FACTS, EXP, 4.0), "carrier HEARTBEAT")
    assert r.status is pf.Status.FAIL
    mon = monitor(vehicle_hz=PX4_HZ, carrier_hz=CARRIER_HZ)
    facts = dataclasses.replace(FACTS, carrier_frame_source=None)
    r = row(pf.check_link(mon, facts, EXP, 4.0), "carrier in vehicle frame")
    assert r.status is pf.Status.FAIL and "GPS_GLOBAL_ORIGIN" in r.fix
    # no carrier configured: nothing about it blocks
    exp = dataclasses.replace(EXP, carrier_system_id=None)
    assert pf.flight_ok(pf.check_link(monitor(vehicle_hz=PX4_HZ), FACTS, exp, 4.0))


@pytest.mark.parametrize(("hz", "status"), [(30.0, "OK"), (10.0, "WARN"), (3.0, "FAIL")])
def test_carrier_rate_thresholds(hz: float, status: str) -> None:
    mon = monitor(vehicle_hz=PX4_HZ, carrier_hz={"HEARTBEAT": 1.0, "GLOBAL_POSITION_INT": hz})
    assert row(pf.check_link(mon, FACTS, EXP, 4.0), "carrier position rate").status.value == status


def test_timesync_round_trip_and_offset() -> None:
    mon = monitor(vehicle_hz=PX4_HZ, carrier_hz=CARRIER_HZ)
    for k in range(5):  # remote clock 1000 s ahead, RTT 10 ms
        sent = 100.0 + k
        mon.on_timesync(pf.TimesyncSample(sent, sent + 0.010, sent + 0.005 + 1000.0))
    rows = pf.check_link(mon, FACTS, EXP, 4.0)
    r = row(rows, "round trip")
    assert r.status is pf.Status.OK and r.found.startswith("10.0 ms median")
    assert row(rows, "clock offset").found == "PX4 - companion = +1000.000 s"
    slow = pf.LinkMonitor()
    slow.on_timesync(pf.TimesyncSample(0.0, 0.1, 0.05))
    slow.on_timesync(pf.TimesyncSample(0.0, -1.0, 0.05))  # impossible sample is dropped
    assert len(slow.timesync) == 1
    assert row(pf._clock_rows(slow), "round trip").status is pf.Status.WARN
    slow.timesync[0] = pf.TimesyncSample(0.0, 0.3, 0.15)
    assert row(pf._clock_rows(slow), "round trip").status is pf.Status.FAIL


def test_system_time_and_no_clock_info() -> None:
    mon = pf.LinkMonitor()
    assert row(pf._clock_rows(mon), "round trip").status is pf.Status.WARN
    mon.on_system_time(1_700_000_120.0, 1_700_000_000.0)
    r = row(pf._clock_rows(mon), "SYSTEM_TIME")
    assert r.status is pf.Status.WARN and "+120.0 s" in r.found
    mon.on_system_time(0.0, 1_700_000_000.0)
    assert row(pf._clock_rows(mon), "SYSTEM_TIME").status is pf.Status.INFO


def test_signing_states() -> None:
    facts = FACTS
    unsigned = monitor(vehicle_hz=PX4_HZ, carrier_hz=CARRIER_HZ)
    signed = monitor(vehicle_hz=PX4_HZ, carrier_hz=CARRIER_HZ, signed=True)
    keyed = dataclasses.replace(EXP, signing=True)
    assert row(pf.check_link(unsigned, facts, EXP, 4.0), "signing").status is pf.Status.INFO
    assert row(pf.check_link(signed, facts, keyed, 4.0), "signing").status is pf.Status.OK
    r = row(pf.check_link(signed, facts, EXP, 4.0), "signing")  # PX4 signs, we have no key
    assert r.status is pf.Status.FAIL and "signing_key" in r.fix
    nothing = monitor(vehicle_hz={}, carrier_hz={})
    r = row(pf.check_link(nothing, dataclasses.replace(facts, bad_signature=40), keyed, 4.0), "signing")
    assert r.status is pf.Status.FAIL and "40 rejected" in r.found and "mismatch" in r.fix
    r = row(pf.check_link(signed, dataclasses.replace(facts, bad_signature=3), keyed, 4.0), "signing")
    assert r.status is pf.Status.WARN


def test_warning_status_texts_are_shown() -> None:
    mon = monitor(vehicle_hz=PX4_HZ, carrier_hz=CARRIER_HZ)
    mon.on_status_text(1, 4, "Preflight Fail: Accel Sensor 0 missing")
    mon.on_status_text(1, 6, "Takeoff detected")  # info: not shown
    rows = pf.check_link(mon, FACTS, EXP, 4.0)
    texts = [r.found for r in rows if "STATUSTEXT" in r.name]
    assert texts == ["Preflight Fail: Accel Sensor 0 missing"]


# ------------------------------------------------------------------------------------- config


def test_default_config_is_sane() -> None:
    rows = pf.check_config(EXP)
    assert pf.flight_ok(rows)
    p = QuadrotorParams()
    tw = 4 * p.rotor_thrust_max_n / (p.mass_kg * p.gravity_mps2)
    assert row(rows, "thrust-to-weight").found.startswith(f"{tw:.2f}")


def test_config_thrust_to_weight_and_hover_range() -> None:
    heavy = QuadrotorParams(mass_kg=1.9)  # 4 x 5 N = 20 N vs 18.6 N weight
    rows = pf.check_config(dataclasses.replace(EXP, vehicle=heavy))
    assert row(rows, "thrust-to-weight").status is pf.Status.FAIL
    too_heavy = QuadrotorParams(mass_kg=2.2)  # hover 5.4 N per rotor > 5 N max
    assert (
        row(pf.check_config(dataclasses.replace(EXP, vehicle=too_heavy)), "hover inside").status
        is pf.Status.FAIL
    )
    assert (
        row(pf.check_config(dataclasses.replace(EXP, hover_thrust_normalized=0.75)), "hover thrust").status
        is pf.Status.WARN
    )
    assert (
        row(pf.check_config(dataclasses.replace(EXP, hover_thrust_normalized=0.9)), "hover thrust").status
        is pf.Status.FAIL
    )


def test_config_full_thrust_from_thrust_map() -> None:
    """Linear map through hover: full thrust = weight / hover thrust (computed here by hand)."""
    p = QuadrotorParams()  # 4 x 5 N = 20 N planned max
    weight = p.mass_kg * p.gravity_mps2
    r = row(pf.check_config(dataclasses.replace(EXP, hover_thrust_normalized=0.5)), "full thrust")
    assert r.status is pf.Status.WARN and r.found.startswith(f"{weight / 0.5:.1f} N")
    r = row(pf.check_config(dataclasses.replace(EXP, hover_thrust_normalized=0.3)), "full thrust")
    assert r.status is pf.Status.OK and weight / 0.3 >= 0.95 * 20.0


def test_config_ids_tilt_rate() -> None:
    assert (
        row(pf.check_config(dataclasses.replace(EXP, carrier_system_id=1)), "system ids").status
        is pf.Status.FAIL
    )
    assert row(pf.check_config(dataclasses.replace(EXP, max_tilt_deg=70.0)), "tilt").status is pf.Status.FAIL
    assert (
        row(pf.check_config(dataclasses.replace(EXP, setpoint_rate_hz=10.0)), "setpoint rate").status
        is pf.Status.FAIL
    )


def test_expectations_from_service_config() -> None:
    from companion.config import ServiceConfig, VehicleConfig

    cfg = dataclasses.replace(ServiceConfig(), vehicle=VehicleConfig(system_id=3, hover_thrust=0.42))
    exp = pf.expectations_from_config(cfg, QuadrotorParams())
    assert exp.vehicle_system_id == 3 and exp.hover_thrust_normalized == 0.42
    assert exp.replan_period_s == pytest.approx(1.0 / cfg.rates.replan_hz)
    assert exp.first_plan_s == cfg.timeouts.first_plan_s and exp.signing is False
    assert exp.planner_start_s == cfg.timeouts.planner_start_s


# ------------------------------------------------------------------------------------- planner


def timing(
    replans: tuple[float, ...], max_n: float = 10.0, first_ms: float = 120.0, warm_ms: float = 900.0
) -> pf.PlannerTiming:
    return pf.PlannerTiming("paper-1", 50.0, warm_ms, first_ms, replans, max_n, "converged")


@pytest.mark.parametrize(
    ("ms", "status"),
    [((40.0, 60.0, 50.0), "OK"), ((150.0, 140.0, 900.0), "WARN"), ((700.0, 650.0, 800.0), "WARN")],
)
def test_planner_replan_median(ms: tuple[float, ...], status: str) -> None:
    """Slow replans warn (the configured rate is not reached) but do not block: the tracker keeps
    the last good plan."""
    rows = pf.check_planner(timing(ms), EXP)
    r = row(rows, "replan time")
    assert r.status.value == status
    assert r.found.startswith(f"{sorted(ms)[1]:.0f} ms")
    assert pf.flight_ok(rows)


def test_planner_first_plan_and_start_up_limits() -> None:
    exp = dataclasses.replace(EXP, first_plan_s=3.0, planner_start_s=60.0)
    assert row(pf.check_planner(timing((50.0,), first_ms=2900.0), exp), "first plan (").status is pf.Status.OK
    r = row(pf.check_planner(timing((50.0,), first_ms=3100.0), exp), "first plan (")
    assert r.status is pf.Status.FAIL and "abort" in r.fix
    r = row(pf.check_planner(timing((50.0,), warm_ms=61_000.0), exp), "build + warm-up")
    assert r.status is pf.Status.FAIL and r.found == "50 + 61000 ms"


def test_planner_thrust_and_failure() -> None:
    p = QuadrotorParams()
    full = p.mass_kg * p.gravity_mps2 / 0.5
    assert row(pf.check_planner(timing((50.0,), full * 0.9), EXP), "first plan thrust").status is pf.Status.OK
    assert (
        row(pf.check_planner(timing((50.0,), full * 1.1), EXP), "first plan thrust").status is pf.Status.WARN
    )
    r = pf.check_planner(None, EXP, error="SolverError: infeasible")
    assert not pf.flight_ok(r) and "SolverError" in r[0].found
    assert not pf.flight_ok(pf.check_planner(timing(()), EXP))
    assert math.isnan(timing((1.0,), float("nan")).max_collective_thrust_n)
    assert not [x for x in pf.check_planner(timing((1.0,), float("nan")), EXP) if "thrust" in x.name]


# ------------------------------------------------------------------------------------- output


def test_table_and_exit_code() -> None:
    rows = pf.check_params(with_param("COM_OBL_RC_ACT", 4), EXP)
    text = pf.format_table(rows)
    assert "FAIL" in text and "COM_OBL_RC_ACT" in text and "-> fix: param set COM_OBL_RC_ACT 5" in text
    assert text.splitlines()[-1].startswith("NOT READY: 1 check(s) block a flight")
    assert pf.exit_code(rows) == 1
    ok = pf.check_params(GOOD_PARAMS, EXP)
    assert pf.exit_code(ok) == 0 and pf.format_table(ok).splitlines()[-1].startswith("READY")
    js = pf.rows_to_json(rows)
    assert {"group", "name", "status", "found", "expected", "fix"} == set(js[0])


# ------------------------------------------------------------------------------------- sequence


def test_seq_stats_counts_loss_duplicates_and_reordering() -> None:
    st = pf.SeqStats()
    for s in [250, 251, 252, 255, 0, 1, 1, 2, 200, 3]:
        st.add(s)
    assert st.received == 10
    # 252 -> 255: 2 lost; 255 -> 0: the wrap, none lost; 1 -> 1: duplicate;
    # 2 -> 200: 198 forward is more than half the circle (58 back): out of order;
    # 200 -> 3: 59 forward, 58 lost
    assert st.lost == 2 + 58
    assert st.duplicates == 1
    assert st.backwards == 1
    assert st.loss_fraction == pytest.approx(st.lost / (st.received + st.lost))


def _seq_monitor(seqs: list[int]) -> pf.LinkMonitor:
    mon = monitor(vehicle_hz=PX4_HZ, carrier_hz=CARRIER_HZ)
    for k, s in enumerate(seqs):
        mon.on_message(1, 1, "ATTITUDE", 100.0 + 0.01 * k, False, s)
    return mon


def test_sequence_rows() -> None:
    clean = _seq_monitor([k % 256 for k in range(600)])
    assert row(pf.check_link(clean, FACTS, EXP, 4.0), "packet sequence (system 1)").status is pf.Status.OK
    lossy = _seq_monitor([(3 * k) % 256 for k in range(600)])
    r = row(pf.check_link(lossy, FACTS, EXP, 4.0), "packet sequence (system 1)")
    assert r.status is pf.Status.WARN and "lossy" in r.fix  # 2 of 3 lost
    dup = _seq_monitor([(k // 2) % 256 for k in range(600)])
    r = row(pf.check_link(dup, FACTS, EXP, 4.0), "packet sequence (system 1)")
    assert r.status is pf.Status.WARN and "twice" in r.fix
    # two senders with one system id: two interleaved counters at different phases
    two = _seq_monitor([((k // 2) + (97 if k % 2 else 0)) % 256 for k in range(600)])
    r = row(pf.check_link(two, FACTS, EXP, 4.0), "packet sequence (system 1)")
    assert r.status is pf.Status.FAIL and "two senders use system id 1" in r.fix
    few = _seq_monitor([0, 100, 200])  # too few packets to judge: no row
    assert not [x for x in pf.check_link(few, FACTS, EXP, 4.0) if "packet sequence" in x.name]


def test_host_rows_warn_on_a_busy_board_and_judge_the_units_priorities() -> None:
    unit = "[Service]\nExecStart=/opt/avc-lander/venv/bin/avc-lander run\nNice=-5\n"
    rows = pf.check_host(0.6, 2, unit, "/etc/systemd/system/avc-lander.service")
    assert row(rows, "CPU load").status is pf.Status.OK
    r = row(rows, "service unit priority")
    assert r.status is pf.Status.OK and "Nice=-5" in r.found
    assert row(pf.check_host(3.1, 2, unit, "u"), "CPU load").status is pf.Status.WARN
    low = "[Service]\nNice=5\n"
    assert row(pf.check_host(0.1, 2, low, "u"), "service unit priority").status is pf.Status.WARN
    rt = "[Service]\nNice=-5\nCPUSchedulingPolicy=fifo\n"
    assert row(pf.check_host(0.1, 2, rt, "u"), "service unit priority").status is pf.Status.FAIL
    missing = row(pf.check_host(0.1, 2, None, "/nowhere"), "service unit priority")
    assert missing.status is pf.Status.INFO and "/nowhere" in missing.found
    # the shipped unit passes its own check
    from pathlib import Path

    shipped = (Path(__file__).resolve().parents[2] / "deploy/systemd/avc-lander.service").read_text()
    assert row(pf.check_host(0.1, 2, shipped, "u"), "service unit priority").status is pf.Status.OK
