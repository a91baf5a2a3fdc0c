"""The alignment gate of the terminal descent (mission.align_*), in a closed-loop landing of the
guidance core against the px4-sih mock in virtual time (the campaign's run_one)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from companion.campaign.adapter import run_one
from companion.campaign.spec import load_case

DATA = Path(__file__).parent / "data"
CASE = DATA / "gusty_sliding_touchdown.toml"


def test_a_gust_near_the_pad_stops_the_descent_at_the_gate_instead_of_a_sliding_touchdown() -> None:
    """Without the gate this case touched down 0.27 m off the centre sliding at 0.56 m/s (a crash
    on the mock). With it the descent stops at the gate until aligned: never a crash, and the
    event says why. (Since the attitude setpoint leads by 1 / PX4's attitude gain the case's own
    gusts, std 0.78 m/s, no longer push the vehicle off the centre at the gate: it lands without
    stopping there; at std 1.0 m/s they do, and that is the case the gate is tested on.)"""
    assert run_one(load_case(CASE)).outcome == "landed"
    out = run_one(dataclasses.replace(load_case(CASE), gust_std_mps=1.0))
    assert out.outcome != "crashed", out.detail
    assert any("alignment gate" in e for e in out.events), out.events[-10:]


def test_a_slowly_circling_carrier_is_landed_on_with_its_turn_predicted() -> None:
    """A carrier circling at 0.37 rad/s: flown as a straight line (the filter's 2-sigma test) the
    lander hovered outside the pad centre at the gate until the run timed out; with the turn held
    for turn_confirm_s the prediction carries the centripetal acceleration and it lands."""
    out = run_one(load_case(DATA / "circling_carrier_slow_turn.toml"))
    assert out.outcome == "landed", (out.cause, out.detail, out.events[-10:])
    assert out.touchdown_error_m < 0.15
    assert out.relative_speed_mps < 0.5


def test_no_touchdown_where_holding_station_over_the_pad_needs_more_tilt_than_the_legs_take() -> None:
    """A carrier circling into a 2.4 m/s wind on SIH's drag: holding station over the pad needs
    17-22 deg of tilt. It touched down at 21 deg before (the gate passed on a measured 14 deg),
    where the mock's legs tip over: now it never crashes (the gate needs the tilt to hold station
    over the pad for ALIGN_NEED_HORIZON_S within ALIGN_TILT_DEG, or the descent is refused)."""
    out = run_one(load_case(DATA / "tilted_touchdown_circle_wind.toml"))
    assert out.outcome != "crashed", (out.cause, out.detail)
    gate = [e for e in out.events if "alignment gate" in e]
    assert all("to stay over the pad" in e for e in gate), gate
