"""`check`'s forwarding row (issue 15): PX4 passes the companion's messages to the GCS only when
MAV_x_FORWARD is 1 on the companion's instance (the Onboard one) and on the GCS's instance."""

from __future__ import annotations

from companion import preflight as pf

BASE: dict[str, float] = {
    "MAV_SYS_ID": 1,
    "COM_OF_LOSS_T": 1.0,
    "COM_OBL_RC_ACT": 5,
    "MPC_THR_HOVER": 0.5,
    # PX4's defaults: TELEM1 (MAV_0) Normal with forwarding, TELEM2 (MAV_1) Onboard without
    "MAV_0_CONFIG": 101,
    "MAV_0_MODE": 0,
    "MAV_0_FORWARD": 1,
    "MAV_1_CONFIG": 102,
    "MAV_1_MODE": 2,
    "MAV_1_FORWARD": 0,
}


def fwd_row(params: dict[str, float]) -> pf.CheckRow:
    (r,) = pf.forwarding_rows(params)
    rows = [x for x in pf.check_params(params, pf.Expectations()) if x.name == pf.FORWARD_ROW]
    assert rows == [r]  # part of the px4 rows
    return r


def test_px4_defaults_do_not_forward_the_companion_and_say_how() -> None:
    r = fwd_row(BASE)
    assert r.status is pf.Status.WARN and not r.blocks_flight
    assert r.found == "MAV_1 (TELEM2): 0, MAV_0 (TELEM1): 1"
    assert "param set MAV_1_FORWARD 1" in r.fix and "reboot" in r.fix


def test_forwarding_on_both_sides_is_ok() -> None:
    r = fwd_row({**BASE, "MAV_1_FORWARD": 1})
    assert r.status is pf.Status.OK and r.fix == ""


def test_companion_forwards_but_the_gcs_link_does_not() -> None:
    r = fwd_row({**BASE, "MAV_1_FORWARD": 1, "MAV_0_FORWARD": 0})
    assert r.status is pf.Status.WARN
    assert "param set MAV_0_FORWARD 1" in r.fix


def test_the_companion_instance_is_the_onboard_one() -> None:
    params = {**BASE, "MAV_1_MODE": 0, "MAV_2_CONFIG": 103, "MAV_2_MODE": 2, "MAV_2_FORWARD": 0}
    r = fwd_row(params)
    assert r.status is pf.Status.WARN and "param set MAV_2_FORWARD 1" in r.fix
    # no Onboard instance at all: cannot tell which one, says what to do
    r = fwd_row({**BASE, "MAV_1_MODE": 0})
    assert r.status is pf.Status.WARN and "no MAV_x in Onboard mode" in r.found
    assert "MAV_x_FORWARD 1" in r.fix


def test_sitl_without_serial_link_parameters_is_only_information() -> None:
    """Genuine PX4 SITL answered none of MAV_0..2_MODE/CONFIG/FORWARD (measured): its UDP links
    come from the start-up script, all with forwarding on (it forwarded the service's STATUSTEXT)."""
    params = {k: v for k, v in BASE.items() if not k.startswith("MAV_")}
    r = fwd_row(params)
    assert r.status is pf.Status.INFO and "PX4 SITL" in r.found


def test_unreadable_forwarding_parameter_is_only_information() -> None:
    params = {k: v for k, v in BASE.items() if k != "MAV_1_FORWARD"}
    r = fwd_row(params)
    assert r.status is pf.Status.INFO and "not readable" in r.found


def test_the_check_reads_the_forwarding_parameters() -> None:
    for i in range(3):
        assert f"MAV_{i}_FORWARD" in pf.ALL_PARAMS


def test_px4_sitl_as_measured_is_information_not_a_hardware_fix() -> None:
    """PX4 SITL (SIH, PX4 main 02e73e3b) answered MAV_x_MODE and MAV_x_FORWARD but no MAV_x_CONFIG
    (measured with PARAM_REQUEST_READ): its links are the start-up script's, so neither row may
    tell the user to set a TELEM port."""
    params = {
        **{k: v for k, v in BASE.items() if "CONFIG" not in k},
        "MAV_1_MODE": 2,
        "MAV_1_FORWARD": 0,
        "SYS_HITL": 0,
    }
    assert pf.px4_sitl(params)
    rows = {r.name: r for r in pf.check_params(params, pf.Expectations())}
    for name in (pf.FORWARD_ROW, "onboard link (MAV_x_MODE/CONFIG)"):
        assert rows[name].status is pf.Status.INFO and rows[name].fix == "", rows[name]
        assert "PX4 SITL" in rows[name].found
    # hardware answers MAV_x_CONFIG: the rows judge it as before
    assert not pf.px4_sitl({**BASE, "SYS_HITL": 0})
    assert fwd_row({**BASE, "SYS_HITL": 0}).status is pf.Status.WARN
    # parameters not readable at all: not taken for SITL
    assert not pf.px4_sitl({k: v for k, v in BASE.items() if "CONFIG" not in k})
