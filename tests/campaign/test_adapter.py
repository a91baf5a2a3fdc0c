"""``run_one`` flies the service's guidance core (VirtualFlight) against the mock's world: each
case parameter lands in the world it describes (checked on the world, no flight), and a flight
goes through the service's own failsafes (a long link dropout ends in HOLD)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from companion.campaign.adapter import TurningCarrier, _world, run_one, unsupported_for
from companion.campaign.space import load_space, sample_cases
from companion.campaign.spec import CaseSpec, load_case
from planning.carrier import CircleCarrier, StaticCarrier
from planning.scenario import load_scenario

CHEAP = Path(__file__).parent / "cheap_space.toml"


def _case(profile: str, **kw: object) -> CaseSpec:
    case = sample_cases(load_space(CHEAP), 1, seed=11, profile=profile)[0]
    return dataclasses.replace(case, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("profile", ["ideal", "px4-sih"])
def test_every_case_parameter_is_in_the_world(profile: str) -> None:
    case = _case(
        profile,
        carrier_motion="turn",
        carrier_speed_mps=1.2,
        carrier_heading_deg=30.0,
        turn_angle_deg=45.0,
        turn_rate_degps=60.0,
        turn_at_s=1.5,
        start_horizontal_m=4.0,
        start_bearing_deg=180.0,
        start_height_m=1.0,
        wind_speed_mps=2.0,
        wind_direction_deg=90.0,
        gust_std_mps=0.4,
        mass_error=0.08,
        inertia_error_x=0.1,
        inertia_error_y=-0.2,
        inertia_error_z=0.05,
        hover_thrust_error=0.04,
        command_latency_ms=20.0,
        compute_factor=2.0,
        nmpc_base_ms=2.0,
        estimate="mocap",
        pos_noise_m=0.004,
        vel_noise_mps=0.02,
        pos_bias_std_m=0.01,
    )
    w = _world(case)
    mc = w.cfg
    assert isinstance(mc.carrier, TurningCarrier) and mc.carrier.turn_at_s == 1.5
    base = load_scenario(case.base_scenario)
    pad0 = mc.carrier.position_m(0.0) + base.pad_offset_m
    behind = pad0 + 4.0 * np.array([math.cos(math.radians(210)), math.sin(math.radians(210)), 0.0])
    np.testing.assert_allclose(mc.start_state[0:3], behind + np.array([0.0, 0.0, 1.0]), atol=1e-12)
    d = mc.disturbances
    np.testing.assert_allclose(d.wind_mean_enu_mps, (0.0, 2.0, 0.0), atol=1e-12)
    assert d.gust_std_mps == 0.4 and d.mass_error_fraction == 0.08
    assert d.latency_s == pytest.approx(0.020 + 2.0 * 0.002)
    j0 = base.params.inertia_kgm2
    np.testing.assert_allclose(mc.params.inertia_kgm2, (j0[0] * 1.1, j0[1] * 0.8, j0[2] * 1.05))
    prof = mc.profile
    assert prof is not None and prof.estimator.kind == "vision"
    assert prof.estimator.pos_noise_m == (0.004, 0.004) and prof.estimator.pos_bias_m == (0.01, 0.01)
    if profile == "px4-sih":
        assert prof.vehicle_model == "sih"
        assert prof.airframe.rotor_thrust_max_n == pytest.approx(5.0 / 1.04)
        assert prof.airframe.inertia_kgm2 == pytest.approx((0.025 * 1.1, 0.025 * 0.8, 0.030 * 1.05))
    else:
        assert mc.hover_thrust_normalized == pytest.approx(0.5 * 1.08 * 1.04)
    assert unsupported_for(case) == ()


def test_carriers_and_the_gps_estimate() -> None:
    assert isinstance(_world(_case("ideal", carrier_motion="static")).cfg.carrier, StaticCarrier)
    circ = _case("ideal", carrier_motion="circle", carrier_speed_mps=1.0, circle_radius_m=2.0)
    assert isinstance(_world(circ).cfg.carrier, CircleCarrier)
    gps = _case("px4-sih", estimate="gps", pos_noise_m=0.02, pos_bias_std_m=0.03)
    est = _world(gps).cfg.profile.estimator
    assert est.kind == "gps" and est.pos_noise_m == (0.02, 0.02) and est.pos_bias_m == (0.03, 0.03)
    assert unsupported_for(gps) == ()
    ideal_gps = dataclasses.replace(gps, profile="ideal")
    assert _world(ideal_gps).cfg.profile.estimator.kind == "vision"
    assert len(unsupported_for(ideal_gps)) == 1 and "origin" in unsupported_for(ideal_gps)[0]


@pytest.mark.slow
def test_a_long_link_dropout_ends_in_the_services_hold() -> None:
    case = _case(
        "ideal",
        carrier_motion="static",
        start_horizontal_m=2.5,
        dropout_at_s=1.0,
        dropout_s=1.2,  # beyond timeouts.vehicle_hold_s (0.8 s): not ridden out wherever it falls
        estimate="mocap",
        max_time_s=10.0,
    )
    o = run_one(case)
    assert o.outcome == "holding" and o.cause == "hold:vehicle_telemetry_lost", o
    assert any(f.startswith("vehicle_telemetry_lost") for f in o.failsafes)
    assert o.unsupported == ()


@pytest.mark.slow
def test_a_link_cut_in_the_terminal_descent_is_taken_back_and_lands() -> None:
    """A 0.46 s cut of both directions of the vehicle's link 3.4 s into the terminal descent
    (campaign case c00170): the HOLD asked for at 0.3 s is lost with the link, PX4 flies the
    descent's last setpoint; the telemetry back, the mission takes the vehicle back (a go-around)
    and lands. Before, it streamed nothing and the vehicle met the pad at 0.96 m/s."""
    case = load_case(Path(__file__).parent / "data" / "dropout_in_descent.toml")
    assert case.dropout_s == pytest.approx(0.463, abs=1e-3)
    o = run_one(case)
    assert o.outcome == "landed", (o.cause, o.detail, o.events[-12:])
    assert o.failsafes and o.failsafes[0].startswith("vehicle_telemetry_lost")
    back = [e for e in o.events if "taking the vehicle back from DESCEND" in e]  # events: text only
    assert len(back) == 1, o.events
    assert any("go-around" in e for e in o.events)
    assert o.relative_speed_mps is not None and o.relative_speed_mps < 0.5
